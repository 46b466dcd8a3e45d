"""The SITL camera bridge: MAVLink pose in, rendered MJPEG out, the pad found in it."""

from __future__ import annotations

import math
import socket
import time

import cv2
import pytest
from mavpeer import FakeCopter

from touchdownd.perception.markers import PadDetector
from touchdownd.sitl.bridge import Bridge, TelemetryReader, serve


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
    bridge = Bridge(reader, "h20t-wide", "visual-concentric", (north, east), 0.0, "grass", 10.0)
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
        assert ok and img.shape[:2] == (600, 800)
        det, _ = PadDetector(cfg.pads["visual-concentric"], cfg.detector).detect(
            cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), cfg.cameras["h20t-wide"], 0.0, 1, "h20t-wide"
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
