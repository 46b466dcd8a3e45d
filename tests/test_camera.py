"""Camera sources: missing devices fail early, dead sources are reported and retried."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from touchdownd.daemon.camera import (
    DEFAULT_LATENCY_S,
    CameraUnavailable,
    OpenCVCamera,
    check_source,
    default_jitter_s,
    source_kind,
)
from touchdownd.records import Frame


@pytest.mark.parametrize("source", ["/dev/video99", "/nonexistent/clip.mp4", "clip-that-is-not-here.avi"])
def test_missing_device_or_file_is_an_error_naming_it(source):
    with pytest.raises(CameraUnavailable, match=source.replace(".", r"\.")):
        check_source(source)


def test_urls_pipelines_and_indexes_are_left_to_opencv():
    for ok in ("rtsp://10.0.0.1/stream", "http://127.0.0.1:8554/stream.mjpg", "videotestsrc ! appsink", "0"):
        check_source(ok)


def test_a_file_plays_newest_frame_first_and_a_dead_url_is_reported_and_retried(tmp_path):
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240))
    for k in range(15):
        w.write(np.full((240, 320, 3), 10 * k, np.uint8))
    w.release()
    cam = OpenCVCamera(str(path), "test", retry_s=0.2, loop_file=True)
    cam.start()
    try:
        end = time.monotonic() + 10
        while cam.status().frames < 20 and time.monotonic() < end:
            time.sleep(0.02)
        st = cam.status()
        assert st.open and st.frames >= 20 and st.error == ""  # looped past the 15-frame file
        f = cam.latest()
        assert f is not None and f.image.shape == (240, 320, 3) and f.seq == st.frames
    finally:
        cam.close()
    dead = OpenCVCamera("http://127.0.0.1:9/none.mjpg", "dead", retry_s=0.2)
    dead.start()
    try:
        end = time.monotonic() + 10
        while not dead.status().error and time.monotonic() < end:
            time.sleep(0.05)
        st = dead.status()
        assert not st.open and "cannot open" in st.error and "retrying" in st.error and dead.latest() is None
    finally:
        dead.close()


# ------------------------------------------------------------------ capture time
@pytest.mark.parametrize(
    "source,kind",
    [
        ("/dev/video0", "v4l2"),
        ("0", "v4l2"),
        ("http://127.0.0.1:8554/stream.mjpg", "http"),
        ("HTTPS://cam.local/mjpg", "http"),
        ("rtsp://10.0.0.1/stream", "rtsp"),
        ("udp://0.0.0.0:5600", "udp"),
        ("rtp://0.0.0.0:5600", "rtp"),
        ("srt://10.0.0.1:9000", "stream"),
        ("videotestsrc ! appsink", "gstreamer"),
        ("clip.mp4", "file"),
    ],
)
def test_each_source_kind_has_a_default_latency(source, kind):
    assert source_kind(source) == kind
    assert kind in DEFAULT_LATENCY_S


def test_capture_time_is_arrival_minus_the_configured_or_default_latency():
    http = OpenCVCamera("http://127.0.0.1:9/x.mjpg", "c", clock=lambda: 100.0)
    assert http.capture_time(100.0) == pytest.approx(100.0 - DEFAULT_LATENCY_S["http"])
    st = http.status()
    assert st.timing == "default latency for http (0.15 s)"
    assert st.jitter_s == pytest.approx(max(0.15 / 2, 1 / 30))  # no frame rate reported yet: 30 fps assumed
    cfgd = OpenCVCamera("rtsp://10.0.0.1/s", "c", latency_s=0.12, jitter_s=0.02)
    assert cfgd.capture_time(50.0) == pytest.approx(49.88)
    assert cfgd.status().timing == "configured latency 0.12 s" and cfgd.status().jitter_s == 0.02
    assert default_jitter_s(0.0, 25.0) == pytest.approx(0.04) and default_jitter_s(0.4, 25.0) == pytest.approx(0.2)


def test_v4l2_buffer_timestamps_are_used_only_while_plausible():
    cam = OpenCVCamera("0", "usb", latency_s=0.08)
    assert cam.capture_time(10.0, 9_970.0) == pytest.approx(9.97)  # the driver's stamp, 30 ms before arrival
    assert cam.status().timing == "v4l2 buffer timestamps"
    assert cam.capture_time(10.0, 0.0) == pytest.approx(9.92)  # 0: before the first frame -> latency
    assert cam.status().timing == "configured latency 0.08 s"
    assert cam.capture_time(10.0, 1.7e12) == pytest.approx(9.92)  # a wall-clock (realtime) stamp: not ours
    assert cam.capture_time(10.0, 10_050.0) == pytest.approx(9.92)  # after arrival: impossible
    assert cam.capture_time(10.0, 8_500.0) == pytest.approx(9.92)  # 1.5 s old: implausible
    assert cam.capture_time(10.0, 9_001.0) == pytest.approx(9.001)  # within 1 s: taken


class _FakeV4L2:
    """What cv2.VideoCapture gives for a UVC camera: frames and CAP_PROP_POS_MSEC buffer stamps."""

    def __init__(self, stamps_ms: list[float]) -> None:
        self.stamps = stamps_ms
        self.k = -1

    def isOpened(self) -> bool:  # noqa: N802 (OpenCV's name)
        return True

    def read(self) -> tuple[bool, np.ndarray | None]:
        time.sleep(0.01)
        self.k += 1
        if self.k >= len(self.stamps):
            time.sleep(0.05)
            return False, None
        return True, np.zeros((8, 8), np.uint8)

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self.stamps[min(self.k, len(self.stamps) - 1)]
        return 30.0 if prop == cv2.CAP_PROP_FPS else 0.0

    def set(self, prop: int, value: float) -> bool:
        return False

    def release(self) -> None:
        pass


def test_the_capture_thread_stamps_frames_with_buffer_time_and_keeps_the_arrival():
    arrivals = iter([5.0, 6.0, 7.0] + [8.0] * 100)

    class Cam(OpenCVCamera):
        def _capture(self):
            return _FakeV4L2([4_990.0, 0.0, 6_995.0])

    cam = Cam("0", "usb", retry_s=5.0, clock=lambda: next(arrivals))
    cam.start()
    try:
        end = time.monotonic() + 5
        while cam.status().frames < 3 and time.monotonic() < end:
            time.sleep(0.01)
    finally:
        cam.close()
    f = cam.latest()
    assert f is not None and f.seq == 3 and f.t == pytest.approx(6.995) and f.arrival_t == 7.0
    st = cam.status()
    assert st.timing == "v4l2 buffer timestamps" and st.jitter_s == pytest.approx(1 / 30)
    assert st.last_frame_t == pytest.approx(6.995)


def test_a_frame_built_without_an_arrival_time_arrives_when_captured():
    f = Frame(1.5, 1, "x", np.zeros((2, 2), np.uint8))
    assert f.arrival_t == 1.5
    assert Frame(1.5, 1, "x", f.image, arrival_t=1.7).arrival_t == 1.7
