"""Camera sources for the daemon: newest frame only, reported and retried.

``OpenCVCamera`` opens a V4L2 device (``/dev/video0`` or ``0``), any URL or
file that OpenCV/FFmpeg opens (RTSP, HTTP MJPEG, .mp4), or a GStreamer
pipeline (a string containing ``!``). Reading blocks, so it runs in its own
thread and keeps only the newest frame: the detector never works on a
backlog. A camera that cannot be opened, or stops giving frames, is
reported (``status``) and reopened every ``retry_s``; meanwhile there are
no frames, which the policy treats as no detection and the supervisor, after
``camera_timeout_s``, as a lost camera.

Frame times (s, the daemon's monotonic clock): ``Frame.arrival_t`` is when
the decoded frame reached us, ``Frame.t`` the estimated *capture* time, which
the daemon pairs with telemetry. The capture time is, in order of preference:

1. a V4L2 device's buffer timestamp (OpenCV's V4L2 backend returns it from
   ``CAP_PROP_POS_MSEC``: ``timestamp.tv_sec * 1000 + tv_usec / 1000``, 0
   before the first frame; UVC stamps on CLOCK_MONOTONIC, which is
   ``time.monotonic()`` on Linux), used only while plausible: within
   [arrival - 1 s, arrival];
2. arrival - ``daemon.camera.latency_s`` when configured;
3. arrival - the default latency of the source's kind (``DEFAULT_LATENCY_S``).

The defaults are typical values, not measurements: measure each camera (and
``touchdownd.sitl.fly`` measures the SITL bridge's MJPEG path) and configure
``latency_s``. The capture time's uncertainty (``jitter_s``, either way) is
``daemon.camera.latency_jitter_s`` when set, else max(latency / 2, one frame
period) (with buffer timestamps: one frame period, as a driver may stamp the
start or the end of the frame's readout); the detect loop uses it to refuse
detections whose frame may straddle a gimbal or heading move.

Nothing a source does ends the capture thread: an exception from OpenCV
(opening, reading, a property) is counted (``CameraStatus.read_errors``) and
reported; the thread reads on, and reopens the source after
``MAX_READ_ERRORS`` in a row. A decoded frame that is no image (not a
non-empty uint8 array of (h, w) or (h, w, 1/3/4), ``image_problem``) is
counted (``CameraStatus.rejected``), reported and never published. The
report (``error``) clears at the next good frame; the counts stay.
"""

from __future__ import annotations

import contextlib
import logging
import math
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


# Default capture -> arrival latency (s) per source kind, used when
# daemon.camera.latency_s is null and no buffer timestamps are available.
# Typical values to be measured per camera, not guarantees:
DEFAULT_LATENCY_S: dict[str, float] = {
    # USB UVC: exposure + readout + USB transfer, ~1-2 frame periods at 30 fps
    "v4l2": 0.05,
    # MJPEG over HTTP from a companion computer or IP camera: encode, TCP, decode (0.1-0.2 s)
    "http": 0.15,
    # RTSP / RTP / UDP, usually H.264/H.265: encoder lookahead + jitter buffer (0.2-0.5 s)
    "rtsp": 0.3,
    "rtp": 0.3,
    "udp": 0.3,
    # another URL scheme (srt, tcp, ...): as a network stream
    "stream": 0.3,
    # a GStreamer pipeline: anything from a local v4l2src to a network decoder; a middle value
    "gstreamer": 0.1,
    # a file (tests, replays): a frame counts as captured when it is read
    "file": 0.0,
}
ASSUMED_FPS = 30.0  # the frame period for the default jitter when the source reports no rate
BUFFER_TS_WINDOW_S = 1.0  # a buffer timestamp is plausible within [arrival - this, arrival]
MAX_READ_ERRORS = 5  # exceptions reading frames, in a row, before the source is reopened
ERROR_LOG_S = 60.0  # the same report is logged again at most this often (s)


def image_problem(img: object) -> str | None:
    """Why a decoded frame is no image, or None: it is a non-empty uint8 array, grey (h, w) or
    (h, w, c) with 1, 3 (BGR) or 4 (BGRA) channels. (Its size is the detect loop's to check.)"""
    if not isinstance(img, np.ndarray):
        return f"not an image array ({type(img).__name__})"
    if img.size == 0:
        return f"empty frame (shape {img.shape})"
    if img.dtype != np.uint8:
        return f"wrong pixel type {img.dtype} (expected uint8)"
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (1, 3, 4)):
        return f"wrong array shape {img.shape}"
    return None


def source_kind(source: str) -> str:
    """The key of ``DEFAULT_LATENCY_S`` for a camera ``source`` string."""
    if "!" in source:
        return "gstreamer"
    if source.isdigit() or source.startswith("/dev/"):
        return "v4l2"
    if "://" in source:
        scheme = source.split("://", 1)[0].lower()
        if scheme in ("http", "https"):
            return "http"
        if scheme in ("rtsp", "rtsps", "rtspt"):
            return "rtsp"
        if scheme in ("rtp", "udp"):
            return scheme
        return "file" if scheme == "file" else "stream"
    return "file"


def default_jitter_s(latency_s: float, fps: float) -> float:
    """The capture time's default uncertainty (s): max(latency / 2, one frame period)."""
    period = 1.0 / fps if math.isfinite(fps) and 1.0 <= fps <= 240.0 else 1.0 / ASSUMED_FPS
    return max(latency_s / 2.0, period)


@dataclass(frozen=True)
class CameraStatus:
    """``last_frame_t``: the newest frame's capture time (s). ``timing``: how
    capture times are found ("v4l2 buffer timestamps", "configured latency
    0.12 s", "default latency for http (0.15 s)"); ``jitter_s``: their
    uncertainty (s, either way). ``rejected``: decoded frames that were no image;
    ``read_errors``: exceptions from the source (module docstring)."""

    open: bool
    frames: int
    last_frame_t: float
    fps: float
    error: str
    timing: str = ""
    jitter_s: float = 0.0
    rejected: int = 0
    read_errors: int = 0


class NewestFrame:
    """A camera thread's newest frame and its last 30 arrival times, shared with the daemon's loop
    (thread-safe). ``frames``: how many were published."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._lock = threading.Lock()
        self._latest: Frame | None = None
        self._times: list[float] = []
        self.frames = 0

    def publish(self, img: np.ndarray, t: float, arrival: float) -> None:
        """A frame captured at ``t`` that arrived at ``arrival`` (s)."""
        with self._lock:
            self.frames += 1
            self._latest = Frame(t=t, seq=self.frames, source=self.name, image=img, arrival_t=arrival)
            self._times.append(arrival)
            if len(self._times) > 30:
                del self._times[0]

    def latest(self) -> Frame | None:
        with self._lock:
            return self._latest

    def rate(self) -> tuple[float, float]:
        """(frames per second by the recent arrivals, 0 with fewer than two; the newest capture time,
        -inf: none)."""
        with self._lock:
            ts = list(self._times)
            last = self._latest.t if self._latest is not None else float("-inf")
        fps = (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 1 and ts[-1] > ts[0] else 0.0
        return fps, last


class OpenCVCamera:
    """A threaded OpenCV capture that keeps the newest frame."""

    def __init__(
        self,
        source: str,
        name: str,
        retry_s: float = 2.0,
        loop_file: bool = False,
        clock: Callable[[], float] = time.monotonic,
        latency_s: float | None = None,
        jitter_s: float | None = None,
    ) -> None:
        """``latency_s``/``jitter_s`` (s): ``daemon.camera.latency_s`` /
        ``latency_jitter_s`` (None: the defaults in the module docstring)."""
        check_source(source)
        self.source = source
        self.name = name
        self.retry_s = retry_s
        self.loop_file = loop_file
        self._clock = clock
        self.kind = source_kind(source)
        self.latency_s = latency_s if latency_s is not None else DEFAULT_LATENCY_S[self.kind]
        self._latency_words = (
            f"configured latency {latency_s:g} s"
            if latency_s is not None
            else f"default latency for {self.kind} ({self.latency_s:g} s)"
        )
        self._jitter_cfg = jitter_s
        self._fps_reported = math.nan
        self._timing = self._latency_words
        self._buffer_ts = False
        self._newest = NewestFrame(name)
        self._error = ""
        self._logged = ("", -math.inf)  # the last report logged, and when (time.monotonic)
        self._open = False
        self.rejected = 0  # decoded frames that were no image (module docstring)
        self.read_errors = 0  # exceptions from OpenCV opening or reading the source
        self._stop = threading.Event()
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
            cap: Any = None
            try:
                cap = self._capture()
                if not cap.isOpened():
                    self._set_error(f"cannot open {self.source}; retrying every {self.retry_s:g} s")
                else:
                    self._session(cap)
            except Exception as e:  # OpenCV raising (a pipeline it cannot build, a driver's error): reopen
                self.read_errors += 1
                self._set_error(f"{self.source}: {type(e).__name__}: {e}; reopening")
            finally:
                self._open = False
                if cap is not None:
                    with contextlib.suppress(Exception):
                        cap.release()
            self._stop.wait(self.retry_s)

    def _session(self, cap: Any) -> None:
        """Read an opened source until it stops giving frames (or ``MAX_READ_ERRORS`` exceptions in
        a row) or the camera closes."""
        self._open = True
        self._error = ""
        fps = cap.get(cv2.CAP_PROP_FPS)
        self._fps_reported = float(fps) if fps else math.nan
        pace = 1.0 / fps if self.loop_file and fps and 1.0 <= fps <= 240.0 else 0.0
        due = time.monotonic()
        in_row = 0
        while not self._stop.is_set():
            try:
                ok, img = cap.read()
                if not ok or img is None:
                    if self.loop_file and cap.set(cv2.CAP_PROP_POS_FRAMES, 0):
                        continue
                    self._set_error(f"{self.source} stopped giving frames; reopening")
                    return
                bad = image_problem(img)
                if bad is not None:
                    self.rejected += 1
                    self._set_error(f"frame rejected: {bad}")
                    continue
                self._publish(img, cap.get(cv2.CAP_PROP_POS_MSEC) if self.kind == "v4l2" else math.nan)
            except Exception as e:  # a decode or driver error on one read: the next may be fine
                self.read_errors += 1
                in_row += 1
                if in_row >= MAX_READ_ERRORS:
                    self._set_error(f"{in_row} frame reads failed in a row ({type(e).__name__}: {e}); reopening")
                    return
                self._set_error(f"frame read failed: {type(e).__name__}: {e}")
                continue
            in_row = 0
            self._error = ""  # (a frame again after a failed read or a rejected frame)
            if pace:  # a file plays at its frame rate, like a camera (decode time included)
                due = max(due + pace, time.monotonic() - pace)
                self._stop.wait(max(0.0, due - time.monotonic()))

    def _set_error(self, msg: str) -> None:
        """Report ``msg`` (``status().error``); logged when new, and at most every ``ERROR_LOG_S`` again."""
        now = time.monotonic()
        if msg != self._logged[0] or now - self._logged[1] >= ERROR_LOG_S:
            log.warning("camera %s: %s", self.name, msg)
            self._logged = (msg, now)
        self._error = msg

    def capture_time(self, arrival: float, buffer_ms: float = math.nan) -> float:
        """The capture time (s) of a frame that arrived at ``arrival`` (s), given
        the driver's buffer timestamp ``buffer_ms`` (ms, NaN: none); updates the
        timing reported in ``status``."""
        ts = buffer_ms / 1000.0 if math.isfinite(buffer_ms) and buffer_ms > 0.0 else math.nan
        plausible = arrival - BUFFER_TS_WINDOW_S <= ts <= arrival
        if plausible != self._buffer_ts:
            log.info(
                "camera %s: capture times from %s",
                self.name,
                "v4l2 buffer timestamps" if plausible else f"{self._latency_words} (no plausible buffer timestamps)",
            )
        self._buffer_ts = plausible
        self._timing = "v4l2 buffer timestamps" if plausible else self._latency_words
        return ts if plausible else arrival - self.latency_s

    @property
    def jitter_s(self) -> float:
        """The capture time's uncertainty (s, either way): configured, or the default (module docstring)."""
        if self._jitter_cfg is not None:
            return self._jitter_cfg
        return default_jitter_s(0.0 if self._buffer_ts else self.latency_s, self._fps_reported)

    def _publish(self, img: np.ndarray, buffer_ms: float = math.nan) -> None:
        arrival = self._clock()
        t = self.capture_time(arrival, buffer_ms)
        self._newest.publish(img, t, arrival)

    def latest(self) -> Frame | None:
        return self._newest.latest()

    def status(self) -> CameraStatus:
        fps, last = self._newest.rate()
        return CameraStatus(
            self._open,
            self._newest.frames,
            last,
            round(fps, 1),
            self._error,
            self._timing,
            self.jitter_s,
            self.rejected,
            self.read_errors,
        )
