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


# Detection regression: seeded renders and what the detector found on them
# with pyapriltags 3.4.3.1 (libapriltag 3.4.3). Per frame: a whole-frame
# search at quad_decimate 1, the tracking window search that follows (ROI,
# rescaled), and after reset() the whole-frame search at quad_decimate 2.
# Entries: (pad centre u, v px, pixel_size, rotation deg, markers), markers as
# (family, id, hamming, corners u0 v0 .. u3 v3 px). The pupil-apriltags 1.0.4
# (libapriltag 3.1) this replaced found the same markers with the same
# hamming, corners up to 0.32 px away (libapriltag 3.4's bilinear
# refine_edges), nearer the truth (README "Detector notes").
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
    """The three searches on one REGRESSION_FRAMES render, as REGRESSION_EXPECTED stores them."""
    pad_name, cam_name, zoom, pose, heading, noise, ground = REGRESSION_FRAMES[name]
    cam = cfg.cameras[cam_name]
    img = scene(cfg, pad_name, ground, noise).render(cam, zoom, pose, PadPlacement(0.0, 0.0, heading))
    detector = PadDetector(cfg.pads[pad_name], cfg.detector)
    out = []
    for t, reset in ((0.0, False), (0.1, False), (0.2, True)):
        if reset:
            detector.reset()
        det, markers = detector.detect(img, cam, t, 1, cam_name)
        assert det is not None, f"{name} t={t}: pad not found"
        ms = sorted(
            (m.family, m.tag_id, m.hamming, tuple(round(c, 3) for uv in m.corners_px for c in uv)) for m in markers
        )
        out.append((*(round(c, 3) for c in det.center_px), round(det.pixel_size, 5), round(det.rotation_deg, 3), ms))
    return out


REGRESSION_EXPECTED = {
    "visual-30m": [
        (400.449, 300.488, 0.10684, 39.185, [
            ("tagCustom48h12", 2, 0, (374.7, 305.833, 412.517, 312.096, 425.984, 295.188, 388.633, 289.122)),
        ]),
        (400.437, 300.479, 0.10691, 39.181, [
            ("tagCustom48h12", 2, 0, (374.707, 305.822, 412.53, 312.109, 426.023, 295.166, 388.628, 289.121)),
        ]),
        (400.414, 300.488, 0.10677, 39.117, [
            ("tagCustom48h12", 2, 0, (374.749, 305.82, 412.513, 312.105, 426.0, 295.172, 388.593, 289.136)),
        ]),
    ],
    "visual-close": [
        (380.773, 272.014, 2.17537, -59.952, [
            ("tagCustom48h12", 0, 0, (384.973, 287.674, 396.417, 267.806, 376.565, 256.361, 365.143, 276.221)),
            ("tagCustom48h12", 1, 0, (401.711, 350.327, 458.949, 251.042, 359.829, 193.698, 302.587, 292.979)),
        ]),
        (380.781, 271.999, 2.17528, -59.945, [
            ("tagCustom48h12", 0, 0, (384.99, 287.673, 396.27, 267.803, 376.621, 256.404, 365.214, 276.113)),
            ("tagCustom48h12", 1, 0, (401.718, 350.321, 458.927, 251.034, 359.872, 193.69, 302.556, 293.001)),
        ]),
        (380.775, 272.014, 2.17549, -59.952, [
            ("tagCustom48h12", 0, 0, (384.967, 287.683, 396.409, 267.814, 376.577, 256.356, 365.146, 276.206)),
            ("tagCustom48h12", 1, 0, (401.716, 350.326, 458.945, 251.038, 359.832, 193.691, 302.583, 292.992)),
        ]),
    ],
    "visual-3m-gravel": [
        (337.038, 373.147, 0.43465, 27.64, [
            ("tagCustom48h12", 1, 0, (321.37, 378.226, 341.807, 388.825, 352.637, 368.064, 332.363, 357.621)),
            ("tagCustom48h12", 2, 0, (258.485, 398.739, 361.361, 453.22, 414.341, 347.975, 313.847, 296.906)),
        ]),
        (337.068, 373.152, 0.4345, 27.697, [
            ("tagCustom48h12", 1, 0, (321.477, 378.124, 341.602, 388.794, 352.738, 368.129, 332.474, 357.703)),
            ("tagCustom48h12", 2, 0, (258.421, 398.803, 361.355, 453.134, 414.487, 347.917, 313.872, 296.838)),
        ]),
        (337.051, 373.142, 0.43478, 27.65, [
            ("tagCustom48h12", 1, 0, (321.407, 378.228, 341.787, 388.846, 352.655, 368.072, 332.336, 357.622)),
            ("tagCustom48h12", 2, 0, (258.474, 398.757, 361.364, 453.184, 414.42, 347.892, 313.897, 296.814)),
        ]),
    ],
    "visual-oblique": [
        (359.734, 333.767, 0.07038, 12.16, [
            ("tagCustom48h12", 2, 0, (342.731, 340.997, 373.414, 342.355, 376.509, 326.634, 346.384, 325.385)),
        ]),
        (359.647, 333.727, 0.07024, 12.003, [
            ("tagCustom48h12", 2, 0, (342.748, 340.997, 373.427, 342.405, 376.464, 326.494, 346.401, 325.385)),
        ]),
        (359.738, 333.75, 0.07045, 12.223, [
            ("tagCustom48h12", 2, 0, (342.68, 341.008, 373.428, 342.332, 376.489, 326.623, 346.402, 325.389)),
        ]),
    ],
    "ir-active-12m": [
        (320.506, 256.446, 0.12727, 57.371, [
            ("tag36h11", 564, 0, (287.912, 256.446, 320.503, 277.761, 353.074, 256.447, 320.509, 236.019)),
        ]),
        (320.5, 256.439, 0.12725, 57.35, [
            ("tag36h11", 564, 0, (287.919, 256.441, 320.5, 277.777, 353.069, 256.438, 320.5, 236.014)),
        ]),
        (320.48, 256.429, 0.12736, 57.394, [
            ("tag36h11", 564, 0, (287.92, 256.43, 320.475, 277.775, 353.131, 256.428, 320.484, 236.036)),
        ]),
    ],
    "ir-passive-6m": [
        (320.255, 256.241, 0.293, 0.004, [
            ("tag36h11", 564, 0, (260.246, 316.255, 380.246, 316.236, 380.245, 196.245, 260.265, 196.246)),
        ]),
        (320.243, 256.226, 0.29302, 0.004, [
            ("tag36h11", 564, 0, (260.229, 316.248, 380.241, 316.22, 380.235, 196.227, 260.253, 196.24)),
        ]),
        (320.258, 256.243, 0.293, 0.004, [
            ("tag36h11", 564, 0, (260.249, 316.258, 380.248, 316.238, 380.247, 196.247, 260.268, 196.247)),
        ]),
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
