"""Camera sources for the daemon: newest frame only, reported and retried.

``OpenCVCamera`` opens a V4L2 device (``/dev/video0`` or ``0``), any URL or
file that OpenCV/FFmpeg opens (RTSP, HTTP MJPEG, .mp4), or a GStreamer
pipeline (a string containing ``!``). Reading blocks, so it runs in its own
thread and keeps only the newest frame: the detector never works on a
backlog. A camera that cannot be opened, or stops giving frames, is
reported (``status``) and reopened every ``retry_s``; meanwhile there are
no frames, which the policy treats as no detection and the supervisor, after
``camera_timeout_s``, as a lost camera.

Frame times are the daemon's monotonic clock at capture (s).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from touchdownd.records import Frame

log = logging.getLogger(__name__)


class CameraUnavailable(RuntimeError):
    """A camera source that cannot be used at all (named, with why)."""


def check_source(source: str) -> None:
    """Fail early on a source that can never work: a missing device or file."""
    if source.startswith("/dev/") and not Path(source).exists():
        raise CameraUnavailable(f"camera {source!r}: no such device")
    if "://" not in source and "!" not in source and not source.isdigit() and not source.startswith("/dev/"):
        if not Path(source).exists():
            raise CameraUnavailable(f"camera {source!r}: no such file (expected a device, URL, file or pipeline)")


@dataclass(frozen=True)
class CameraStatus:
    open: bool
    frames: int
    last_frame_t: float
    fps: float
    error: str


class OpenCVCamera:
    """A threaded OpenCV capture that keeps the newest frame."""

    def __init__(
        self,
        source: str,
        name: str,
        retry_s: float = 2.0,
        loop_file: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        check_source(source)
        self.source = source
        self.name = name
        self.retry_s = retry_s
        self.loop_file = loop_file
        self._clock = clock
        self._lock = threading.Lock()
        self._latest: Frame | None = None
        self._seq = 0
        self._frames = 0
        self._error = ""
        self._open = False
        self._stop = threading.Event()
        self._times: list[float] = []
        self._thread = threading.Thread(target=self._run, name=f"camera-{name}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def _capture(self) -> Any:
        if "!" in self.source:
            return cv2.VideoCapture(self.source, cv2.CAP_GSTREAMER)
        if self.source.isdigit():
            return cv2.VideoCapture(int(self.source))
        return cv2.VideoCapture(self.source)

    def _run(self) -> None:
        while not self._stop.is_set():
            cap = self._capture()
            if not cap.isOpened():
                self._set_error(f"cannot open {self.source}; retrying every {self.retry_s:g} s")
                cap.release()
                self._stop.wait(self.retry_s)
                continue
            self._open = True
            self._error = ""
            fps = cap.get(cv2.CAP_PROP_FPS)
            pace = 1.0 / fps if self.loop_file and fps and 1.0 <= fps <= 240.0 else 0.0
            due = time.monotonic()
            while not self._stop.is_set():
                ok, img = cap.read()
                if not ok or img is None:
                    if self.loop_file and cap.set(cv2.CAP_PROP_POS_FRAMES, 0):
                        continue
                    self._set_error(f"{self.source} stopped giving frames; reopening")
                    break
                self._publish(img)
                if pace:  # a file plays at its frame rate, like a camera (decode time included)
                    due = max(due + pace, time.monotonic() - pace)
                    self._stop.wait(max(0.0, due - time.monotonic()))
            cap.release()
            self._open = False
            self._stop.wait(self.retry_s)

    def _set_error(self, msg: str) -> None:
        if msg != self._error:
            log.warning("camera %s: %s", self.name, msg)
        self._error = msg

    def _publish(self, img: np.ndarray) -> None:
        t = self._clock()
        with self._lock:
            self._seq += 1
            self._frames += 1
            self._latest = Frame(t=t, seq=self._seq, source=self.name, image=img)
            self._times.append(t)
            if len(self._times) > 30:
                del self._times[0]

    def latest(self) -> Frame | None:
        with self._lock:
            return self._latest

    def status(self) -> CameraStatus:
        with self._lock:
            ts = list(self._times)
            last = self._latest.t if self._latest is not None else float("-inf")
        fps = (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 1 and ts[-1] > ts[0] else 0.0
        return CameraStatus(self._open, self._frames, last, round(fps, 1), self._error)
