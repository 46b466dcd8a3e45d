"""Pad recognition on rendered frames with known truth; bad frames; the worker process."""

from __future__ import annotations

import math

import numpy as np
import pytest

from touchdownd.geometry import pad_direction
from touchdownd.observe import observe
from touchdownd.perception.markers import (
    PadDetector,
    detector_struct,
    make_detector,
    quad_decimates,
    search_tiles,
    validate_frame,
)
from touchdownd.perception.worker import DetectionWorker
from touchdownd.records import Frame, Telemetry
from touchdownd.sim.render import Appearance, CameraPose, Renderer, intrinsics, project, sky_mask, world_to_camera
from touchdownd.sim.world import PadPlacement, make_pad_textures


def scene(cfg, pad_name: str, ground: str = "grass", noise: float = 2.0) -> Renderer:
    pad = cfg.pads[pad_name]
    return Renderer(pad, make_pad_textures(pad), ground, np.random.default_rng(3), Appearance(noise_sigma=noise))


def look_at(dist: float, height: float, yaw: float = 0.0) -> CameraPose:
    return CameraPose(0.0, -dist, height, yaw, -math.degrees(math.atan2(height, dist)))


CASES = [
    # pad, camera, distance, height, zoom, pad heading
    ("visual-concentric", "h20t-zoom", 30.0, 15.0, 3.0, 20.0),
    ("visual-concentric", "h20t-zoom", 168.0, 102.0, 17.5, 200.0),
    ("visual-concentric", "h20t-wide", 8.0, 8.0, 1.0, 95.0),
    ("visual-concentric", "h20t-wide", 0.0, 0.6, 1.0, 300.0),  # close: only the inner tags fit
    ("ir-active", "h20t-ir", 12.0, 10.0, 1.0, 45.0),
    ("ir-passive", "h20t-ir", 12.0, 10.0, 1.0, 170.0),
    # a WhyCode pad (touchdownd.perception.whycode through the same Detection record)
    ("whycode-single", "h20t-zoom", 30.0, 15.0, 3.0, 20.0),
    ("whycode-single", "h20t-wide", 8.0, 8.0, 1.0, 95.0),
    ("whycode-single", "h20t-wide", 0.0, 3.0, 1.0, 300.0),
    # a bundle of four: one homography through all the markers seen
    ("whycode-bundle", "h20t-zoom", 30.0, 15.0, 3.0, 20.0),
    ("whycode-bundle", "h20t-wide", 8.0, 8.0, 1.0, 95.0),
    ("whycode-bundle", "h20t-wide", 0.0, 3.0, 1.0, 300.0),
]


@pytest.mark.parametrize("pad_name,cam_name,dist,height,zoom,heading", CASES)
def test_pad_centre_size_and_rotation_match_truth(cfg, pad_name, cam_name, dist, height, zoom, heading):
    cam = cfg.cameras[cam_name]
    r = scene(cfg, pad_name)
    pose = look_at(dist, height)
    if dist == 0.0:
        pose = CameraPose(0.02, -0.03, height, 0.0, -90.0)
    img = r.render(cam, zoom, pose, PadPlacement(0.0, 0.0, heading))
    det, markers = PadDetector(cfg.pads[pad_name], cfg.detector).detect(img, cam, 0.0, 1, cam_name)
    assert det is not None, "pad not found"
    uv, _ = project(np.array([[0.0, 0.0, 0.0]]), pose, intrinsics(cam, zoom))
    # 1 px at the processing resolution (the frame is the stream's, larger)
    assert math.dist(det.center_px, uv[0]) < cam.resolution[0] / cam.processing_resolution[0]
    # pad size: the projected extent of the pad's outer square
    e = cfg.pads[pad_name].extent_m / 2
    corners = np.array([[x, y, 0.0] for x in (-e, e) for y in (-e, e)])
    h = math.radians(heading)
    rot = np.array([[math.cos(h), math.sin(h), 0], [-math.sin(h), math.cos(h), 0], [0, 0, 1]])
    cuv, _ = project(corners @ rot.T, pose, intrinsics(cam, zoom))
    w, hh = cam.resolution
    truth_size = max(np.ptp(cuv[:, 0]) / w, np.ptp(cuv[:, 1]) / hh)
    assert det.pixel_size == pytest.approx(truth_size, rel=0.05)
    if abs(pose.tilt_deg + 90) < 1e-6:
        # straight down with the camera yawed 0: in-image rotation is the pad heading
        assert abs((det.rotation_deg - heading + 180) % 360 - 180) < 1.0
    if dist == 0.0 and pad_name == "visual-concentric":
        assert 2 not in det.marker_ids and 1 in det.marker_ids  # recognised from the inner markers


# Detection regression: seeded renders and what the detector found on them
# with pyapriltags 3.4.3.1 (libapriltag 3.4.3), on frames at the stream's
# full resolution (re-recorded when the detector stopped shrinking frames to
# 800x600 first). Per frame: a whole-frame search at the first
# search_decimate (quad_decimate 2 on a 1920x1440 H20T frame, 1 on the
# 640x512 IR), the tracking window search that follows (ROI, rescaled), the
# whole-frame search at the second (4, or 2 on the IR) and the
# full-resolution search tile holding the pad (the IR frame is one tile).
# Entries: (pad centre u, v px, pixel_size, rotation deg, markers), markers as
# (family, id, hamming, corners u0 v0 .. u3 v3 px). The pupil-apriltags 1.0.4
# (libapriltag 3.1) this replaced found the same markers with the same
# hamming, corners up to 0.32 px away (libapriltag 3.4's bilinear
# refine_edges), nearer the truth (docs/architecture.md "Detector notes").
REGRESSION_FRAMES = {
    # name: pad, camera, zoom, pose, pad heading deg, noise DN, ground
    "visual-30m": ("visual-concentric", "h20t-zoom", 3.0, look_at(30, 15), 20.0, 2.0, "grass"),
    "visual-close": ("visual-concentric", "h20t-wide", 1.0, CameraPose(0.02, -0.03, 0.6, 0, -90), 300.0, 2.0, "grass"),
    "visual-3m-gravel": ("visual-concentric", "h20t-wide", 1.0, CameraPose(0.3, -0.2, 3, 10, -80), 37.0, 4.0, "gravel"),
    "visual-oblique": ("visual-concentric", "h20t-zoom", 2.0, CameraPose(3, -25, 15.3, -5, -30), 0.0, 2.0, "grass"),
    "ir-active-12m": ("ir-active", "h20t-ir", 1.0, look_at(12, 10), 45.0, 2.0, "grass"),
    "ir-passive-6m": ("ir-passive", "h20t-ir", 1.0, CameraPose(0, 0, 6, 0, -90), 0.0, 3.0, "grass"),
}


def regression_detections(cfg, name: str) -> list[tuple]:
    """The searches on one REGRESSION_FRAMES render, as REGRESSION_EXPECTED stores them:
    the first whole-frame search, the tracking window after it, the whole
    frame at the second decimation, and the full-resolution tile holding the
    whole pad, if one does."""
    pad_name, cam_name, zoom, pose, heading, noise, ground = REGRESSION_FRAMES[name]
    cam = cfg.cameras[cam_name]
    img = scene(cfg, pad_name, ground, noise).render(cam, zoom, pose, PadPlacement(0.0, 0.0, heading))
    detector = PadDetector(cfg.pads[pad_name], cfg.detector)
    size = (img.shape[1], img.shape[0])
    decs = quad_decimates(size[0], cam, cfg.detector.search_decimate)
    out = []
    searches = []
    for t in (0.0, 0.1):
        det, markers = detector.detect(img, cam, t, 1, cam_name)
        searches.append(markers)
    searches.append(detector.detect_frame(img, cam, decs[1 % len(decs)]))
    # a tile holding the whole pad (none when the pad lies across tiles: the
    # decimated whole-frame search is the one for such a large pad)
    pts = np.vstack([np.array(m.corners_px) for m in searches[0]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    tiles = [
        b
        for b in search_tiles(size, cam, cfg.detector)
        if b[0] <= lo[0] and b[1] <= lo[1] and hi[0] < b[2] and hi[1] < b[3]
    ]
    if tiles:
        searches.append(detector.detect_tile(img, cam, tiles[0]))
    for step, markers in enumerate(searches):
        det = detector.recognise(markers, size, 0.0, 1, cam_name)
        assert det is not None, f"{name} search {step}: pad not found"
        ms = sorted(
            (m.family, m.tag_id, m.hamming, tuple(round(c, 3) for uv in m.corners_px for c in uv)) for m in markers
        )
        out.append((*(round(c, 3) for c in det.center_px), round(det.pixel_size, 5), round(det.rotation_deg, 3), ms))
    return out


REGRESSION_EXPECTED = {
    "visual-30m": [
        (
            960.442,
            720.454,
            0.10623,
            39.053,
            [
                ("tagCustom48h12", 2, 0, (899.018, 733.279, 989.341, 748.107, 1021.392, 707.727, 932.116, 693.348)),
            ],
        ),
        (
            960.49,
            720.451,
            0.10633,
            39.12,
            [
                ("tagCustom48h12", 2, 0, (898.884, 733.322, 989.366, 748.088, 1021.363, 707.733, 932.192, 693.368)),
            ],
        ),
        (
            960.45,
            720.452,
            0.10627,
            39.11,
            [
                ("tagCustom48h12", 2, 0, (899.016, 733.254, 989.273, 748.103, 1021.433, 707.744, 932.145, 693.296)),
            ],
        ),
    ],
    "visual-close": [
        (
            913.151,
            652.134,
            2.17514,
            -59.963,
            [
                ("tagCustom48h12", 0, 0, (923.218, 689.71, 950.665, 642.054, 903.104, 614.548, 875.616, 662.221)),
                ("tagCustom48h12", 1, 0, (963.435, 840.066, 1100.79, 601.775, 862.866, 464.199, 725.517, 702.494)),
            ],
        ),
        (
            913.153,
            652.108,
            2.17532,
            -59.952,
            [
                ("tagCustom48h12", 0, 0, (923.219, 689.745, 950.373, 642.062, 903.184, 614.64, 875.823, 661.914)),
                ("tagCustom48h12", 1, 0, (963.442, 840.077, 1100.805, 601.775, 862.863, 464.168, 725.513, 702.521)),
            ],
        ),
        (
            913.154,
            652.132,
            2.17529,
            -59.959,
            [
                ("tagCustom48h12", 0, 0, (923.21, 689.735, 950.665, 642.058, 903.107, 614.553, 875.634, 662.179)),
                ("tagCustom48h12", 1, 0, (963.433, 840.071, 1100.787, 601.776, 862.872, 464.182, 725.515, 702.493)),
            ],
        ),
    ],
    "visual-3m-gravel": [
        (
            808.195,
            894.849,
            0.43483,
            27.676,
            [
                ("tagCustom48h12", 1, 0, (770.697, 907.08, 819.611, 932.505, 845.592, 882.688, 796.862, 857.523)),
                ("tagCustom48h12", 2, 0, (619.567, 956.258, 866.423, 1086.943, 993.949, 834.367, 752.663, 711.61)),
            ],
        ),
        (
            808.128,
            894.831,
            0.43488,
            27.688,
            [
                ("tagCustom48h12", 1, 0, (770.792, 906.967, 819.301, 932.412, 845.815, 882.688, 797.05, 857.722)),
                ("tagCustom48h12", 2, 0, (619.744, 956.112, 866.097, 1087.137, 993.906, 834.206, 752.548, 711.727)),
            ],
        ),
        (
            808.201,
            894.865,
            0.43486,
            27.669,
            [
                ("tagCustom48h12", 1, 0, (770.698, 907.087, 819.634, 932.553, 845.575, 882.702, 796.889, 857.518)),
                ("tagCustom48h12", 2, 0, (619.597, 956.281, 866.414, 1086.938, 993.919, 834.376, 752.66, 711.589)),
            ],
        ),
        (
            808.192,
            894.861,
            0.43415,
            27.695,
            [
                ("tagCustom48h12", 0, 0, (800.659, 897.388, 810.478, 902.126, 815.672, 892.447, 805.993, 887.515)),
                ("tagCustom48h12", 1, 0, (770.705, 907.066, 819.602, 932.531, 845.574, 882.66, 796.854, 857.537)),
            ],
        ),
    ],
    "visual-oblique": [
        (
            862.946,
            800.591,
            0.0696,
            12.077,
            [
                ("tagCustom48h12", 2, 0, (822.697, 817.815, 895.496, 821.294, 902.879, 783.502, 831.367, 780.505)),
            ],
        ),
        (
            862.945,
            800.598,
            0.06963,
            12.086,
            [
                ("tagCustom48h12", 2, 0, (822.685, 817.831, 895.481, 821.279, 902.901, 783.495, 831.334, 780.505)),
            ],
        ),
        (
            862.976,
            800.593,
            0.06958,
            12.055,
            [
                ("tagCustom48h12", 2, 0, (822.717, 817.806, 895.497, 821.293, 902.869, 783.537, 831.368, 780.474)),
            ],
        ),
        (
            862.938,
            800.597,
            0.06963,
            12.085,
            [
                ("tagCustom48h12", 2, 0, (822.685, 817.824, 895.481, 821.29, 902.894, 783.497, 831.339, 780.504)),
            ],
        ),
    ],
    "ir-active-12m": [
        (
            320.506,
            256.446,
            0.12727,
            57.371,
            [
                ("tag36h11", 564, 0, (287.912, 256.446, 320.503, 277.761, 353.074, 256.447, 320.509, 236.019)),
            ],
        ),
        (
            320.5,
            256.439,
            0.12725,
            57.35,
            [
                ("tag36h11", 564, 0, (287.919, 256.441, 320.5, 277.777, 353.069, 256.438, 320.5, 236.014)),
            ],
        ),
        (
            320.48,
            256.429,
            0.12736,
            57.394,
            [
                ("tag36h11", 564, 0, (287.92, 256.43, 320.475, 277.775, 353.131, 256.428, 320.484, 236.036)),
            ],
        ),
        (
            320.506,
            256.446,
            0.12727,
            57.371,
            [
                ("tag36h11", 564, 0, (287.912, 256.446, 320.503, 277.761, 353.074, 256.447, 320.509, 236.019)),
            ],
        ),
    ],
    "ir-passive-6m": [
        (
            320.255,
            256.241,
            0.293,
            0.004,
            [
                ("tag36h11", 564, 0, (260.246, 316.255, 380.246, 316.236, 380.245, 196.245, 260.265, 196.246)),
            ],
        ),
        (
            320.243,
            256.226,
            0.29302,
            0.004,
            [
                ("tag36h11", 564, 0, (260.229, 316.248, 380.241, 316.22, 380.235, 196.227, 260.253, 196.24)),
            ],
        ),
        (
            320.258,
            256.243,
            0.293,
            0.004,
            [
                ("tag36h11", 564, 0, (260.249, 316.258, 380.248, 316.238, 380.247, 196.247, 260.268, 196.247)),
            ],
        ),
        (
            320.255,
            256.241,
            0.293,
            0.004,
            [
                ("tag36h11", 564, 0, (260.246, 316.255, 380.246, 316.236, 380.245, 196.245, 260.265, 196.246)),
            ],
        ),
    ],
}


@pytest.mark.parametrize("name", list(REGRESSION_FRAMES))
def test_detections_match_the_recorded_ones(cfg, name):
    """Same markers, hamming, corners and pad fit as recorded (corners and centre to 0.02 px).

    A libapriltag whose corners move (3.1/3.3 -> 3.4.3 moved them by 0.03-0.32
    px per frame), a changed pixel convention (0.5 px) or a broken ROI/scale
    mapping fails here even where the truth tests (1 px) still pass.
    """
    got = regression_detections(cfg, name)
    expected = REGRESSION_EXPECTED[name]
    assert len(got) == len(expected)
    for step, (g, e) in enumerate(zip(got, expected, strict=True)):
        where = f"{name} search {step}"
        assert [m[:3] for m in g[4]] == [m[:3] for m in e[4]], where
        for gm, em in zip(g[4], e[4], strict=True):
            assert gm[3] == pytest.approx(em[3], abs=0.02), f"{where}: {gm[0]} {gm[1]} corners"
        assert g[:2] == pytest.approx(e[:2], abs=0.02), f"{where}: pad centre"
        assert g[2] == pytest.approx(e[2], rel=1e-3), f"{where}: pixel size"
        assert g[3] == pytest.approx(e[3], abs=0.05), f"{where}: rotation"


def test_passive_pad_needs_inversion_and_is_occluded_close_up(cfg):
    cam = cfg.cameras["h20t-ir"]
    r = scene(cfg, "ir-passive", noise=3.0)
    img = r.render(cam, 1.0, CameraPose(0, 0, 6.0, 0, -90), PadPlacement(0, 0, 0))
    assert PadDetector(cfg.pads["ir-passive"], cfg.detector).detect(img, cam, 0, 1, "h20t-ir")[0] is not None
    # the same image is not an active (non-inverted) pad
    assert PadDetector(cfg.pads["ir-active"], cfg.detector).detect(img, cam, 0, 1, "h20t-ir")[0] is None
    # below ~2 m the drone's own warm reflection covers the middle of the pad
    low = r.render(cam, 1.0, CameraPose(0, 0, 1.6, 0, -90), PadPlacement(0, 0, 0))
    assert PadDetector(cfg.pads["ir-passive"], cfg.detector).detect(low, cam, 0, 1, "h20t-ir")[0] is None


def test_visual_pad_is_not_seen_by_the_ir_camera_config(cfg):
    cam = cfg.cameras["h20t-ir"]
    # the visual pad has no IR markers: nothing to look for on an IR frame
    det = PadDetector(cfg.pads["visual-concentric"], cfg.detector)
    assert det.detect(np.full((512, 640), 90, np.uint8), cam, 0, 1, "h20t-ir") == (None, [])


def test_no_false_pad_in_empty_scenes(cfg):
    cam = cfg.cameras["h20t-zoom"]
    det = PadDetector(cfg.pads["visual-concentric"], cfg.detector)
    for ground in ("grass", "gravel", "lava"):
        r = scene(cfg, "visual-concentric", ground, noise=5.0)
        for k in range(4):
            img = r.render(cam, 1.0 + 2 * k, look_at(30, 15 + 5 * k), PadPlacement(500.0, 500.0, 0.0))
            assert det.detect(img, cam, 0.1 * k, k, "h20t-zoom")[0] is None


def test_observation_angles_from_a_rendered_detection(cfg):
    """observe() turns the detection + gimbal attitude into the true direction to the pad."""
    cam = cfg.cameras["h20t-zoom"]
    r = scene(cfg, "visual-concentric")
    heading, pan, tilt = 30.0, -35.0, -30.0  # the pad is ~37 deg left of the nose, ~31 deg down
    pose = CameraPose(3.0, -25.0, 15.3, heading + pan, tilt)
    img = r.render(cam, 2.0, pose, PadPlacement(0.0, 0.0, 0.0))
    det, _ = PadDetector(cfg.pads["visual-concentric"], cfg.detector).detect(img, cam, 0.0, 1, "h20t-zoom")
    assert det is not None
    tel = Telemetry(t=0.0, gimbal_pan_deg=pan, gimbal_tilt_deg=tilt, zoom=2.0, source="h20t-zoom", heading_deg=heading)
    obs = observe(det, tel, tel, cam)
    dx, dy, dz = -3.0, 25.0, -15.3
    h = math.radians(heading)
    fwd, right = dx * math.sin(h) + dy * math.cos(h), dx * math.cos(h) - dy * math.sin(h)
    assert obs.pad_pan_deg == pytest.approx(math.degrees(math.atan2(right, fwd)), abs=0.05)
    assert obs.pad_tilt_deg == pytest.approx(math.degrees(math.atan2(dz, math.hypot(fwd, right))), abs=0.05)
    # carried forward: after the vehicle yawed 10 deg clockwise the pad is 10 deg more to the left
    later = Telemetry(t=0.1, gimbal_pan_deg=pan, gimbal_tilt_deg=tilt, zoom=2.0, source="h20t-zoom", heading_deg=40.0)
    assert observe(det, tel, later, cam).pad_pan_deg == pytest.approx(obs.pad_pan_deg - 10.0, abs=1e-6)
    assert observe(det, tel, later, cam).age_s == pytest.approx(0.1)
    d = pad_direction(*det.center_px, det.frame_size, cam, 2.0, pan, tilt)
    assert d[2] > 0


@pytest.mark.parametrize(
    "image,reason",
    [
        (None, "empty frame"),
        (np.zeros((0, 0), np.uint8), "empty frame"),
        (np.zeros((600, 800), np.float32), "wrong pixel type"),
        (np.zeros((300, 800), np.uint8), "wrong size 800x300"),
        (np.zeros((600, 800, 2), np.uint8), "wrong channel count"),
        ("not an image", "not an image array"),
    ],
)
def test_bad_frames_are_named(image, reason):
    assert reason in validate_frame(image, ((800, 600),))


def test_good_frames_pass():
    assert validate_frame(np.zeros((600, 800), np.uint8), ((800, 600),)) is None
    assert validate_frame(np.zeros((1440, 1920, 3), np.uint8), ((800, 600), (1920, 1440))) is None


def test_detector_struct_layout_matches_libapriltag_defaults():
    """Our ctypes view of apriltag_detector_t reads the library's documented defaults."""
    det = make_detector("tag36h11", 1, 1)  # kept: the view reads the C struct this Detector owns
    c = detector_struct(det)
    assert c.nthreads == 1 and c.quad_decimate == 1.0 and c.refine_edges is True and c.debug is False
    # pyapriltags 3.4.3.1 writes int(0.25) = 0; make_detector restores the library's 0.25
    assert c.decode_sharpening == 0.25
    assert c.qtp.min_cluster_pixels == 5
    assert c.qtp.max_nmaxima == 10
    assert c.qtp.max_line_fit_mse == pytest.approx(10.0)
    assert c.qtp.cos_critical_rad == pytest.approx(math.cos(math.radians(10)), abs=1e-6)


def test_worker_detects_survives_crash_and_restarts(cfg):
    cam = cfg.cameras["h20t-zoom"]
    img = scene(cfg, "visual-concentric").render(cam, 3.0, look_at(30, 15), PadPlacement(0, 0, 0))
    with DetectionWorker(cfg.pads["visual-concentric"], cfg.detector, dict(cfg.cameras)) as w:
        w.submit(Frame(0.0, 1, "h20t-zoom", img))
        res = w.result(30.0)
        assert res is not None and res.detection is not None and res.seq == 1
        with pytest.raises(RuntimeError, match="busy"):
            w.submit(Frame(0.1, 2, "h20t-zoom", img))
            w.submit(Frame(0.2, 3, "h20t-zoom", img))
        w.result(30.0)
        w.crash_for_test()
        w._proc.join(5.0)
        with pytest.raises(RuntimeError, match="died"):  # a broken pipe is a dead worker, not an OSError
            w.submit(Frame(0.25, 3, "h20t-zoom", img))
        w.restart()
        w.submit(Frame(0.26, 3, "h20t-zoom", img))
        w.crash_for_test()
        with pytest.raises(RuntimeError, match="died"):
            for _ in range(50):
                w.result(0.1)
        assert not w.alive
        w.restart()
        assert w.alive and w.restarts == 2
        w.submit(Frame(0.3, 4, "h20t-zoom", img))
        res = w.result(30.0)
        assert res is not None and res.detection is not None


def test_worker_detects_at_the_frame_size_it_is_given(cfg):
    """Frames are not shrunk before detection: a stream-resolution frame gives
    stream-resolution pixels, a processing-resolution one its own."""
    cam = cfg.cameras["h20t-zoom"]
    img = scene(cfg, "visual-concentric").render(cam, 3.0, look_at(30, 15), PadPlacement(0, 0, 0))
    import cv2

    small = cv2.resize(img, cam.processing_resolution, interpolation=cv2.INTER_AREA)
    with DetectionWorker(cfg.pads["visual-concentric"], cfg.detector, dict(cfg.cameras)) as w:
        for frame, size in ((img, cam.resolution), (small, cam.processing_resolution)):
            w.reset()
            w.submit(Frame(0.0, 1, "h20t-zoom", frame))
            res = w.result(30.0)
            assert res is not None and res.detection is not None
            assert res.detection.frame_size == size


def test_sky_corner_shortcut_agrees_with_the_per_pixel_test(cfg):
    """The renderer skips the per-pixel sky test when the frame corners see ground; it must never miss sky."""
    rng = np.random.default_rng(3)
    w, h = 160, 120  # small frames: the property does not depend on the size
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    cam = cfg.cameras["h20t-zoom"]
    seen = {True: 0, False: 0}
    for _ in range(400):
        pose = CameraPose(
            0.0, 0.0, float(rng.uniform(1, 150)), float(rng.uniform(-180, 180)), float(rng.uniform(-90, 5))
        )
        K = intrinsics(cam, float(rng.uniform(1, 17)))
        K = np.diag([w / cam.resolution[0], h / cam.resolution[1], 1.0]) @ K
        A = world_to_camera(pose).T @ np.linalg.inv(K)
        ray_z = A[2, 0] * u + A[2, 1] * v + A[2, 2]
        ray_n = np.hypot(A[0, 0] * u + A[0, 1] * v + A[0, 2], A[1, 0] * u + A[1, 1] * v + A[1, 2])
        brute = ray_z > -(pose.z / 3000.0) * ray_n
        got = sky_mask(A, pose.z, w, h, (u, v))
        seen[bool(brute.any())] += 1
        if brute.any():
            assert got is not None and np.array_equal(got, brute)
        else:
            assert got is None
    assert seen[True] > 20 and seen[False] > 20  # both kinds of frame were tried


def test_a_pad_too_small_for_800x600_decodes_at_full_resolution(cfg):
    """The 1 m pad 44 m below the H20T wide (~31 px): a frame shrunk to 800x600
    (the old path) never finds it; the full-resolution search does within
    one round of tiles, and the tracking window keeps it."""
    import cv2

    cam = cfg.cameras["h20t-wide"]
    pad = cfg.pads["visual-concentric"]
    img = scene(cfg, "visual-concentric").render(cam, 1.0, CameraPose(3.0, -2.0, 44.0, 0, -90), PadPlacement(0, 0, 20))
    old = PadDetector(pad, cfg.detector)
    small = cv2.resize(img, cam.processing_resolution, interpolation=cv2.INTER_AREA)
    assert all(old.detect(small, cam, 0.1 * k, k, cam.name)[0] is None for k in range(4))
    det = PadDetector(pad, cfg.detector)
    tiles = len(search_tiles(cam.resolution, cam, cfg.detector))
    found = [det.detect(img, cam, 0.05 * k, k, cam.name)[0] for k in range(2 * tiles)]
    first = next(k for k, d in enumerate(found) if d is not None)
    d2, _ = det.detect(img, cam, 0.05 * (2 * tiles), 99, cam.name)
    assert d2 is not None and det.last_path == "window", first
    assert 0.02 < d2.pixel_size < 0.032  # a 31 px pad turned 20 deg: a 40 px box in 1440 rows


def test_the_tracking_window_follows_the_pad_by_its_pixel_velocity(cfg):
    """The window is centred where the last two hits say the pad will be: a pad
    moving 120 px per frame (a panning gimbal) stays inside a window that,
    centred on its last position, would have missed it."""
    cam = cfg.cameras["h20t-wide"]
    pad = cfg.pads["visual-concentric"]
    r = scene(cfg, "visual-concentric")
    det = PadDetector(pad, cfg.detector)
    fx = cam.resolution[0] / (2 * math.tan(math.radians(69.9 / 2)))
    centres = []
    for k in range(4):
        # the camera moves east so that the pad moves ~120 px left per frame
        img = r.render(cam, 1.0, CameraPose(k * 120.0 * 8.0 / fx, 0.0, 8.0, 0.0, -90), PadPlacement(0, 0, 0))
        d, _ = det.detect(img, cam, 0.1 * k, k, cam.name)
        assert d is not None, k
        centres.append(d.center_px[0])
        if k >= 2:
            assert det.last_path == "window", k
    assert centres[0] - centres[1] > 100  # it did move
    # without the velocity the window would be centred 120 px behind the pad
    assert det.window(0.4, cam.resolution) is not None
    x0, _, x1, _ = det.window(0.4, cam.resolution)
    assert x0 < centres[-1] - 120 < x1


def test_search_decimates_are_ones_libapriltag_can_do_and_tiles_cover_the_frame(cfg):
    """quad_decimate must be an integer or 1.5 (libapriltag truncates any other
    factor but scales the quads back by the float: every corner misplaced), and the
    full-resolution tiles must cover every pixel with the configured overlap."""
    h20t = cfg.cameras["h20t-wide"]
    assert quad_decimates(1920, h20t, (1.0, 2.0)) == (2.0, 4.0)  # 1920 / 800 = 2.4 -> 2, 4.8 -> 4
    assert quad_decimates(800, h20t, (1.0, 2.0)) == (1.0, 2.0)  # a processing-sized frame: as configured
    assert quad_decimates(1920, h20t, (0.7,)) == (1.5,)  # 1.68 -> 1.5
    assert quad_decimates(640, cfg.cameras["h20t-ir"], (1.0, 2.0)) == (1.0, 2.0)
    for cam, size in ((h20t, (1920, 1440)), (cfg.cameras["fixed-62-1080p"], (1920, 1080))):
        tiles = search_tiles(size, cam, cfg.detector)
        assert len(tiles) == 4
        covered = np.zeros((size[1], size[0]), bool)
        for x0, y0, x1, y1 in tiles:
            covered[y0:y1, x0:x1] = True
            assert (x1 - x0) <= size[0] // 2 + cfg.detector.search_tile_overlap_px
        assert covered.all()
        # neighbours overlap by the configured margin: a pad that small lies whole inside one
        (a, b) = tiles[0], tiles[1]
        assert a[2] - b[0] == cfg.detector.search_tile_overlap_px
    assert search_tiles((640, 512), cfg.cameras["h20t-ir"], cfg.detector) == [(0, 0, 640, 512)]


def test_region_blur_equals_the_whole_frame_blur_around_the_pad():
    """The renderer blurs only the pad's grown box at full resolution: there it must be the whole-frame blur."""
    from touchdownd.sim.render import _blur_region, _motion_blur

    rng = np.random.default_rng(5)
    img = rng.random((300, 400)).astype(np.float32)
    for box, vel, length in (((150, 100, 210, 160), (900.0, -300.0), 9.0), ((0, 250, 60, 300), (0.0, 500.0), 25.0)):
        whole = _motion_blur(img, vel, length)
        part = img.copy()
        _blur_region(part, box, vel, length)
        n = int(length) | 1
        x0, y0, x1, y1 = max(box[0] - n, 0), max(box[1] - n, 0), min(box[2] + n, 400), min(box[3] + n, 300)
        inner = (slice(max(y0, n), min(y1, 300 - n)), slice(max(x0, n), min(x1, 400 - n)))  # away from the frame edge
        np.testing.assert_allclose(part[inner], whole[inner], atol=1e-5)
        outside = np.ones(img.shape, bool)
        outside[y0:y1, x0:x1] = False
        assert np.array_equal(part[outside], img[outside])  # the rest untouched
        assert not np.allclose(part[inner], img[inner])  # and the box was blurred


@pytest.mark.parametrize("ir", [False, True])
def test_exposure_and_noise_in_one_pass_match_the_float_formula(cfg, ir):
    """Gain, bias and noise fused into cv2.addWeighted truncate to uint8 as ``clip(x).astype(uint8)`` does."""
    cam = cfg.cameras["h20t-ir" if ir else "h20t-wide"]
    r = scene(cfg, "ir-active" if ir else "visual-concentric")
    img = np.random.default_rng(1).random(cam.resolution[::-1]).astype(np.float32)
    gain, bias = r._exposure(img, ir)
    gain, bias = gain * 1.3, bias - 20.0  # over-exposed: saturates at both ends
    w, h = cam.resolution
    r._noise_bank(w, h)  # drawn once, from the renderer's rng: before the state is kept
    state = r.rng.bit_generator.state
    got = r._finish(img, gain, bias)
    r.rng.bit_generator.state = state
    oy, ox = r.rng.integers(0, 64, size=2)
    noise = r.appearance.noise_sigma * r._noise_bank(w, h)[oy : oy + h, ox : ox + w]
    want = np.clip(img * gain + bias + noise, 0, 255).astype(np.uint8)
    assert got.dtype == np.uint8 and got.shape == want.shape
    diff = np.abs(got.astype(int) - want)
    assert diff.max() <= 1 and (diff > 0).mean() < 1e-4  # float rounding at integer boundaries only
    assert (want == 255).any() and (want == 0).any()  # clipping was exercised
