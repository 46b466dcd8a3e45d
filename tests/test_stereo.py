"""The stereo depth path on a real pair with ground truth, and its input checks."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import skimage.data as skimage_data

from touchdownd.camera_model import CameraModel, StereoCameraModel
from touchdownd.config import load_config
from touchdownd.perception.stereo import MatcherParams, StereoError, StereoMatcher, depth_image, disparity_range

# the calibration of the down-sampled pair, from skimage.data.stereo_motorcycle's docstring
MB_F_PX, MB_BASELINE_M, MB_DOFFS_PX = 994.978, 0.193001, 31.086


def _motorcycle() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    left, right, gt = skimage_data.stereo_motorcycle()
    return cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), cv2.cvtColor(right, cv2.COLOR_RGB2GRAY), gt


def _mb_camera(w: int, h: int, arrangement: str = "horizontal") -> tuple[StereoCameraModel, CameraModel]:
    # a 10 um pixel pitch: focal_length_mm / pitch = the focal length in pixels
    imager = CameraModel(
        name="middlebury",
        kind="depth",
        sensor_width_mm=w * 0.01,
        sensor_height_mm=h * 0.01,
        focal_length_mm=MB_F_PX * 0.01,
        resolution=(w, h),
        processing_resolution=(w, h),
    )
    stereo = StereoCameraModel(
        name="middlebury",
        imager="middlebury",
        baseline_m=MB_BASELINE_M,
        arrangement=arrangement,
        depth_range_m=(1.0, 100.0),
    )
    return stereo, imager


def _score(disp: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    has_gt = np.isfinite(gt)
    covered = np.isfinite(disp) & has_gt
    bad = (np.abs(disp - gt) > 2.0) & covered
    return covered.sum() / has_gt.sum(), bad.sum() / covered.sum()


def test_motorcycle_coverage_and_bad2():
    """Middlebury 2014 Motorcycle (quarter size): the project's matcher with its default settings
    (64 disparities: the pair's disparities reach 60 px) covers >= 85 % of the ground-truth pixels
    with < 7 % of them off by more than 2 px (measured: 0.871 and 0.060; docs/unmarked.md)."""
    left, right, gt = _motorcycle()
    h, w = left.shape
    stereo, imager = _mb_camera(w, h)
    m = StereoMatcher(stereo, imager, params=MatcherParams(num_disparities=64), doffs_px=MB_DOFFS_PX)
    coverage, bad2 = _score(m.disparity(left, right), gt)
    assert coverage >= 0.85, coverage
    assert bad2 < 0.07, bad2
    # depth from disparity with the pair's principal-point offset: Z = f B / (d + doffs)
    z = m.depth_of(np.array([[40.0, np.nan]], np.float32))
    assert z[0, 0] == pytest.approx(MB_F_PX * MB_BASELINE_M / (40.0 + MB_DOFFS_PX), rel=1e-5)
    assert np.isnan(z[0, 1])


def test_vertical_pair_is_the_transposed_horizontal_one():
    """A vertical pair (the Matrice's downward cameras) is the horizontal one turned by a transpose:
    the matcher must give exactly the transposed disparity."""
    left, right, gt = _motorcycle()
    left, right = left[:240, :320], right[:240, :320]
    h, w = left.shape
    stereo_h, imager_h = _mb_camera(w, h)
    stereo_v, imager_v = _mb_camera(h, w, "vertical")
    dh = StereoMatcher(stereo_h, imager_h, params=MatcherParams(num_disparities=64)).disparity(left, right)
    dv = StereoMatcher(stereo_v, imager_v, params=MatcherParams(num_disparities=64)).disparity(
        np.ascontiguousarray(left.T), np.ascontiguousarray(right.T)
    )
    assert dv.shape == (w, h)
    np.testing.assert_array_equal(dv.T, dh)
    assert np.isfinite(dh).mean() > 0.5


def test_matcher_rejects_bad_pairs():
    stereo, imager = _mb_camera(64, 48)
    m = StereoMatcher(stereo, imager, params=MatcherParams(num_disparities=16))
    ok = np.zeros((48, 64), np.uint8)
    with pytest.raises(StereoError, match="shapes differ"):
        m.disparity(ok, np.zeros((48, 63), np.uint8))
    with pytest.raises(StereoError, match="expects 64x48"):
        m.disparity(np.zeros((40, 64), np.uint8), np.zeros((40, 64), np.uint8))
    with pytest.raises(StereoError, match="uint8"):
        m.disparity(ok.astype(np.float32), ok.astype(np.float32))
    with pytest.raises(StereoError, match="2-D"):
        m.disparity(np.zeros(5, np.uint8), np.zeros(5, np.uint8))


def test_depth_image_stream():
    raw = np.array([[0, 1000, 65535], [250, 4000, 12000]], np.uint16)
    z = depth_image(raw, 0.001, (0.3, 10.0))
    assert np.isnan(z[0, 0]) and z[0, 1] == pytest.approx(1.0) and np.isnan(z[0, 2])
    assert np.isnan(z[1, 0]) and z[1, 1] == pytest.approx(4.0) and np.isnan(z[1, 2])
    with pytest.raises(StereoError, match="uint16"):
        depth_image(raw.astype(np.float32))
    with pytest.raises(StereoError, match="depth scale"):
        depth_image(raw, 0.0)


def test_config_stereo_cameras():
    """The shipped depth cameras load, reference a depth imager, and reach their near range."""
    cfg = load_config()
    assert {"d455", "m350-down"} <= set(cfg.stereo_cameras)
    d455 = cfg.stereo_cameras["d455"]
    assert d455.arrangement == "horizontal" and d455.attitude == "imu" and d455.baseline_m == pytest.approx(0.095)
    m350 = cfg.stereo_cameras["m350-down"]
    assert m350.arrangement == "vertical" and m350.attitude == "vehicle"
    for st in cfg.stereo_cameras.values():
        imager = cfg.cameras[st.imager]
        assert imager.kind == "depth"
        m = StereoMatcher(st, imager)
        assert m.params.num_disparities % 16 == 0
        assert m.f_px * st.baseline_m / m.params.num_disparities <= st.depth_range_m[0]
    # D455's depth field of view, about 87 x 58 deg at 1280x720 (Intel's datasheet)
    imager = cfg.cameras[d455.imager]
    hfov = 2 * np.degrees(np.arctan(imager.sensor_width_mm / (2 * imager.focal_length_mm)))
    vfov = 2 * np.degrees(np.arctan(imager.sensor_height_mm / (2 * imager.focal_length_mm)))
    assert hfov == pytest.approx(87, abs=1.5) and vfov == pytest.approx(58, abs=3)
    assert disparity_range(640.0, 0.1, 1.0) == 64


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"stereo_cameras": {"d455": {"imager": "h20t-wide"}}}, "stereo_cameras.d455.imager = 'h20t-wide'"),
        ({"stereo_cameras": {"d455": {"arrangement": "diagonal"}}}, "arrangement = 'diagonal'"),
        ({"stereo_cameras": {"d455": {"attitude": "gps"}}}, "attitude = 'gps'"),
        ({"stereo_cameras": {"d455": {"depth_range_m": [5.0, 5.0]}}}, "expected near < far"),
        ({"stereo_cameras": {"d455": {"baseline_m": 0.0}}}, "baseline_m = 0.0"),
        ({"geometric": {"contact_radius_m": 0.9, "propeller_radius_m": 0.5}}, "contact_radius_m = 0.9"),
        ({"geometric": {"rule": "lenient"}}, "geometric.rule = 'lenient'"),
        ({"stereo_cameras": {"m350-down": {"mount_yaw_deg": 270.0}}}, "mount_yaw_deg = 270.0"),
        (
            {"daemon": {"geometric": {"enabled": True, "stereo_camera": "zed", "source": "/dev/video2"}}},
            "daemon.geometric.stereo_camera = 'zed': unknown stereo camera",
        ),
        (
            {"daemon": {"geometric": {"enabled": True, "stereo_camera": "d455", "source": "/dev/video2"}}},
            "daemon.geometric.stereo_camera = 'd455': its attitude is 'imu'",
        ),
        ({"daemon": {"geometric": {"enabled": True}}}, "daemon.geometric.source = ''"),
        ({"daemon": {"geometric": {"attitude_max_age_s": 0.0}}}, "daemon.geometric.attitude_max_age_s = 0.0"),
    ],
)
def test_bad_stereo_config_names_the_key(overrides, message):
    from touchdownd.config import ConfigError

    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("(", r"\(")):
        load_config(overrides=overrides)


def test_a_depth_stream_frame_goes_through_the_same_check():
    """The depth-stream adapter: a RealSense-style Z16 frame (mm) of level ground 4.5 m below a
    nadir D455 is judged safe at a 4.5 m functional altitude; with the ground under the right half
    on a level strip narrower than the contact circle (0.8 m between two 30 cm drops) it is not,
    wherever the circle moves. A frame of the wrong size is refused by name."""
    from touchdownd.perception.geometric import GeometricCheck

    cfg = load_config()
    d455 = cfg.stereo_cameras["d455"]
    size = (848, 480)
    check = GeometricCheck(cfg.geometric, d455, cfg.cameras[d455.imager], size)
    level = np.full((size[1], size[0]), 4500, np.uint16)
    down = np.array([0.0, 0.0, 1.0])
    for _ in range(3):
        verdict, _, _ = check.from_depth(depth_image(level, 0.001, d455.depth_range_m), down)
    assert verdict.safe and verdict.altitude_m == pytest.approx(4.5, abs=0.01)
    assert check.window.frames == 3 and check.window.safe
    check.reset()
    step = level.copy()
    cx = size[0] // 2
    step[:, cx + 20 :] = 4800  # 30 cm down from 20 px (~0.2 m) right of the centre ...
    step[:, : cx - 60] = 4800  # ... and from 60 px left of it: 80 px, 0.8 m of level ground
    for _ in range(3):
        verdict, _, _ = check.from_depth(depth_image(step, 0.001, d455.depth_range_m), down)
    assert not verdict.safe and "circle on level ground" in verdict.reason
    with pytest.raises(ValueError, match=r"depth image \(480, 640\)"):
        check.from_depth(np.zeros((480, 640), np.float32), down)
