"""Camera sources: missing devices fail early, dead sources are reported and retried."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from touchdownd.daemon.camera import CameraUnavailable, OpenCVCamera, check_source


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
