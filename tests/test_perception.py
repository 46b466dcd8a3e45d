"""Pad recognition on rendered frames with known truth; bad frames; the worker process."""

from __future__ import annotations

import math

import numpy as np
import pytest

from touchdownd.geometry import pad_direction
from touchdownd.observe import observe
from touchdownd.perception.markers import PadDetector, detector_struct, make_detector, validate_frame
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
    assert math.dist(det.center_px, uv[0]) < 1.0
    # pad size: the projected extent of the pad's outer square
    e = cfg.pads[pad_name].extent_m / 2
    corners = np.array([[x, y, 0.0] for x in (-e, e) for y in (-e, e)])
    h = math.radians(heading)
    rot = np.array([[math.cos(h), math.sin(h), 0], [-math.sin(h), math.cos(h), 0], [0, 0, 1]])
    cuv, _ = project(corners @ rot.T, pose, intrinsics(cam, zoom))
    w, hh = cam.processing_resolution
    truth_size = max(np.ptp(cuv[:, 0]) / w, np.ptp(cuv[:, 1]) / hh)
    assert det.pixel_size == pytest.approx(truth_size, rel=0.05)
    if abs(pose.tilt_deg + 90) < 1e-6:
        # straight down with the camera yawed 0: in-image rotation is the pad heading
        assert abs((det.rotation_deg - heading + 180) % 360 - 180) < 1.0
    if dist == 0.0:
        assert 2 not in det.marker_ids and 1 in det.marker_ids  # recognised from the inner markers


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
    c = detector_struct(make_detector("tag36h11", 1, 1))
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


def test_worker_rescales_stream_resolution_frames(cfg):
    cam = cfg.cameras["h20t-zoom"]
    img = scene(cfg, "visual-concentric").render(cam, 3.0, look_at(30, 15), PadPlacement(0, 0, 0))
    import cv2

    full = cv2.resize(img, cam.resolution, interpolation=cv2.INTER_LINEAR)
    with DetectionWorker(cfg.pads["visual-concentric"], cfg.detector, dict(cfg.cameras)) as w:
        w.submit(Frame(0.0, 1, "h20t-zoom", full))
        res = w.result(30.0)
        assert res is not None and res.detection is not None
        assert res.detection.frame_size == (800, 600)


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
        K = np.diag([w / cam.processing_resolution[0], h / cam.processing_resolution[1], 1.0]) @ K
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
