"""The SITL camera bridge: MAVLink pose in, rendered MJPEG out, the pad found in it."""

from __future__ import annotations

import dataclasses
import math
import socket
import time

import cv2
import numpy as np
import pytest
from mavpeer import FakeCopter

from touchdownd.perception.markers import PadDetector
from touchdownd.sitl.bridge import (
    JPEG_QUALITY,
    Bridge,
    PadScene,
    Pose,
    TelemetryReader,
    TerrainScene,
    read_stamp,
    serve,
    stamp,
)
from touchdownd.sitl.fly import JITTER_FLOOR_S, _config, latency_summary, measure_mjpeg_latency


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_bridge_renders_what_the_gimbal_sees_and_serves_it_as_a_camera(cfg):
    udp = free_port(socket.SOCK_DGRAM)
    reader = TelemetryReader(f"udpin:127.0.0.1:{udp}")
    reader.start()
    copter = FakeCopter(udp, heading_deg=30.0, gimbal_pitch_deg=-45.0).start()  # 15 m up at the origin
    # where the camera axis meets the ground: 15 m ahead along heading 30 deg
    north, east = 15.0 * math.cos(math.radians(30.0)), 15.0 * math.sin(math.radians(30.0))
    bridge = Bridge(reader, PadScene(cfg, "h20t-wide", "visual-concentric", (north, east), 0.0, "grass"), 10.0)
    http = free_port(socket.SOCK_STREAM)
    httpd = serve(bridge, "127.0.0.1", http)
    try:
        end = time.monotonic() + 20.0
        while bridge.seq < 2 and time.monotonic() < end:
            time.sleep(0.05)
        assert bridge.seq >= 2, "no frames rendered from the telemetry"
        cap = cv2.VideoCapture(f"http://127.0.0.1:{http}/stream.mjpg")
        assert cap.isOpened()
        ok, img = cap.read()
        cap.release()
        assert ok and img.shape[:2] == (1440, 1920)  # the camera's stream resolution, as the real one delivers
        stamped = read_stamp(img)
        assert stamped is not None and stamped[1] >= 1 and 0.0 < time.monotonic() - stamped[0] < 5.0
        small = cv2.resize(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), (800, 600), interpolation=cv2.INTER_AREA)
        det, _ = PadDetector(cfg.pads["visual-concentric"], cfg.detector).detect(
            small, cfg.cameras["h20t-wide"], 0.0, 1, "h20t-wide"
        )
        assert det is not None, "the pad on the optical axis was not found in the served frame"
        assert det.center_px[0] == pytest.approx(400, abs=20) and det.center_px[1] == pytest.approx(300, abs=20)
        # SITL silent: the stream stops (stale telemetry renders nothing)
        copter.send_attitude = False
        copter.stop()
        time.sleep(1.5)
        assert bridge.render_once() is None
    finally:
        bridge.stop.set()
        httpd.shutdown()
        reader.stop.set()


@pytest.mark.parametrize("shape", [(1440, 1920), (512, 640), (600, 800, 3)])
def test_the_frame_stamp_survives_the_bridges_jpeg(shape, rng):
    img = rng.integers(0, 256, shape, dtype=np.uint8)  # worst case: noise right up to the code
    assert read_stamp(img) is None  # no stamp, no false reading
    t, seq = 86_400.123456, 4_000_000_123
    stamp(img, t, seq)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    back = cv2.imdecode(buf, cv2.IMREAD_COLOR)  # as the daemon decodes it (BGR)
    got = read_stamp(back)
    assert got is not None and got[0] == pytest.approx(t, abs=1e-6) and got[1] == seq
    back[4, 8 * 40 + 4] = 255 - back[4, 8 * 40 + 4]  # one pixel at a block's edge: still read
    assert read_stamp(back) is not None
    back[0:8, 8 * 30 : 8 * 31] = 255 - back[0:8, 8 * 30 : 8 * 31]  # a whole block flipped: refused (CRC)
    assert read_stamp(back) is None
    assert read_stamp(np.zeros((10, 100), np.uint8)) is None  # too small to hold one


def test_latency_summary_gives_the_median_and_a_floored_spread():
    s = latency_summary([0.1 + 0.001 * k for k in range(100)])
    assert s["count"] == 100 and s["p50_ms"] == pytest.approx(149.0) and s["p95_ms"] == pytest.approx(194.0)
    assert s["max_ms"] == pytest.approx(199.0) and s["latency_s"] == pytest.approx(0.149)
    assert s["latency_jitter_s"] == pytest.approx(0.045 if 0.045 > JITTER_FLOOR_S else JITTER_FLOOR_S)
    assert latency_summary([]) == {"count": 0}
    wide = latency_summary([0.1] * 50 + [0.4] * 10)
    assert wide["latency_jitter_s"] == pytest.approx(0.3)


class _StillReader:
    """The bridge's telemetry reader without MAVLink: a fresh pose, always the same."""

    zoom_range = None

    def snapshot(self) -> Pose:
        return Pose(t=time.monotonic(), north=0.0, east=0.0, down=-15.0, heading_deg=0.0, pan_deg=0.0, tilt_deg=-45.0)

    def current_zoom(self) -> float:
        return 1.0


def test_the_mjpeg_latency_is_measured_with_the_daemons_camera_reader(cfg, tmp_path):
    bridge = Bridge(_StillReader(), PadScene(cfg, "h20t-wide", "visual-concentric", (15.0, 0.0), 0.0, "grass"), 10.0)
    http = free_port(socket.SOCK_STREAM)
    httpd = serve(bridge, "127.0.0.1", http)
    try:
        lat = measure_mjpeg_latency(f"http://127.0.0.1:{http}/stream.mjpg", 2.0, 30.0)
    finally:
        bridge.stop.set()
        httpd.shutdown()
    assert lat["count"] >= 5, lat
    # on loopback: encode, send, decode a 1920x1440 JPEG; positive and well under a second
    assert 0.0 < lat["p50_ms"] <= lat["p95_ms"] <= lat["max_ms"] < 1000.0, lat
    assert lat["latency_s"] == pytest.approx(lat["p50_ms"] / 1000, abs=1e-3)
    assert lat["latency_jitter_s"] >= JITTER_FLOOR_S
    # the generated daemon config carries them and loads
    from argparse import Namespace

    from touchdownd.config import load_config

    args = Namespace(
        daemon_connection="udpin://127.0.0.1:5763", bridge_port=http, camera="h20t-zoom", zoom=3.0, commit="touchdownd"
    )
    args.pad = "visual-concentric"
    _config(tmp_path / "d.yaml", args, tmp_path / "s.sock", tmp_path / "flights", lat)
    cam = load_config(tmp_path / "d.yaml").daemon.camera
    assert cam.latency_s == lat["latency_s"] and cam.latency_jitter_s == lat["latency_jitter_s"]


def _small_depth(cfg):
    """The config with the D455's imager at 424x240 (its low mode): a fast pair to render."""
    im = dataclasses.replace(cfg.cameras["d455-depth"], resolution=(424, 240), processing_resolution=(424, 240))
    return dataclasses.replace(cfg, cameras={**cfg.cameras, "d455-depth": im})


def test_the_terrain_scene_puts_sitl_home_on_the_survey_and_its_pair_measures_the_height(cfg):
    """``--survey``: SITL's home at a CRS point of the terrain model, down 0 on its surface there.
    The gimbal frame has the asked size; the depth pair (side by side, the D455's arrangement)
    checked by the geometric check reads the height above the ground; the truth at a touchdown
    is the model's label (the box's top is not safe, the level ground around it is)."""
    from touchdownd.perception.geometric import GeometricCheck
    from touchdownd.sim.terrain_world import box_terrain

    cfg = _small_depth(cfg)
    model = box_terrain()
    home = tuple(float(v) for v in model.crs_of(40 / 0.25, 60 / 0.25))  # 40 m east, 60 m south of the corner
    scene = TerrainScene(cfg, model, home, "h20t-wide", (640, 480))
    assert scene.z0 == pytest.approx(100.0)
    p = Pose(t=time.monotonic(), north=0.0, east=0.0, down=-5.0, heading_deg=30.0, pan_deg=0.0, tilt_deg=-90.0)
    frame = scene(p, 1.0)
    assert frame.shape == (480, 640) and frame.dtype == np.uint8 and frame.std() > 5
    pair = scene.pair(p, 1.0)
    assert pair.shape == (240, 848)
    stereo = cfg.stereo_cameras["d455"]
    check = GeometricCheck(cfg.geometric, stereo, cfg.cameras["d455-depth"], (424, 240))
    verdict, _, _ = check(pair[:, :424], pair[:, 424:], np.array([0.0, 0.0, 1.0]))
    assert verdict.altitude_m == pytest.approx(5.0, abs=0.4)
    assert scene.truth(0.0, 0.0, 0.0)["label_safe"]
    # the box's centre is at (30, -30): 10 m west and 30 m north of home
    top = scene.truth(30.0, -10.0, 0.0)
    assert not top["label_safe"] and top["survey_ground_m"] == pytest.approx(5.0, abs=0.1)
    # served like the pad's frames: stamped, JPEG; the pair unstamped
    b = Bridge(_StillReader(), scene, 10.0)
    img = cv2.imdecode(np.frombuffer(b.render_once(), np.uint8), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (480, 640) and read_stamp(img) is not None
    d = Bridge(_StillReader(), scene.pair, 5.0, stamped=False, quality=95, name="depth")
    img = cv2.imdecode(np.frombuffer(d.render_once(), np.uint8), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (240, 848) and read_stamp(img) is None
    with pytest.raises(ValueError, match="smaller than the 448x16 px stamp"):
        Bridge(_StillReader(), TerrainScene(cfg, model, home, "h20t-wide", (320, 240)), 10.0).render_once()
    with pytest.raises(ValueError, match="outside the survey"):
        TerrainScene(cfg, model, (-1000.0, 0.0), "h20t-wide", (320, 240))


def test_the_unmarked_flights_daemon_config_loads_with_both_workers_on_the_bridges_streams(tmp_path):
    from argparse import Namespace

    from touchdownd.config import load_config
    from touchdownd.sitl.fly import TERRAIN_CAMERA, TERRAIN_DEPTH, TERRAIN_FRAME, _terrain_config

    args = Namespace(
        daemon_connection="tcpout://127.0.0.1:5763",
        bridge_port=8554,
        depth_port=8555,
        camera=TERRAIN_CAMERA,
        zoom=1.0,
        commit="touchdownd",
        pad="visual-concentric",
        terrain=True,
    )
    path = tmp_path / "touchdownd.yaml"
    _terrain_config(
        path, args, tmp_path / "s.sock", tmp_path / "flights", {"latency_s": 0.05, "latency_jitter_s": 0.05}
    )
    cfg = load_config(str(path))
    d = cfg.daemon
    assert d.classifier.enabled and d.geometric.enabled and d.geometric.stereo_camera == "d455"
    assert d.geometric.source == "http://127.0.0.1:8555/stream.mjpg" and d.camera.source.endswith(":8554/stream.mjpg")
    assert d.camera.model == TERRAIN_CAMERA and not d.camera.zoom_control
    assert tuple(cfg.cameras[TERRAIN_CAMERA].resolution) == TERRAIN_FRAME
    assert tuple(cfg.cameras["d455-depth"].resolution) == TERRAIN_DEPTH
    assert cfg.stereo_cameras["d455"].attitude == "vehicle"
