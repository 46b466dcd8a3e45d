"""The bridge's video socket (``psdk/PROTOCOL.md`` "Video"): H.264 access units with a 24-byte
header, decoded into the daemon's camera frames.

Header (big-endian): magic ``TDV1``, payload length (u32), sequence number (u64, +1 per unit),
capture time on the bridge's monotonic clock (ms, u32, wraps), flags (bit 0 key frame, bit 1
discontinuity), 3 reserved bytes. The bridge and the daemon run on one computer, so the capture
time is on the clock the daemon's ``time.monotonic`` reads (Linux CLOCK_MONOTONIC): a frame's
time is that, less ``latency_s`` for what happened before PSDK handed the unit over.

Decoding is FFmpeg's H.264 decoder through PyAV (``pip install 'touchdownd[psdk]'``): a
discontinuity (units dropped, the lens switched) flushes the decoder and waits for the next key
frame, so a half-decoded picture is never a frame. ``PsdkCamera`` has the camera interface the
daemon reads (``start``, ``latest``, ``status``, ``close``; ``touchdownd.daemon.camera``).
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from touchdownd.daemon.camera import CameraStatus, NewestFrame, default_jitter_s
from touchdownd.records import Frame

log = logging.getLogger(__name__)

MAGIC = b"TDV1"
HEADER = struct.Struct(">4sIQIB3x")  # 24 bytes
KEY, DISCONTINUITY = 0x1, 0x2
MAX_UNIT = 8 << 20  # an access unit larger than 8 MB is a broken stream


class VideoError(ValueError):
    """A video frame that breaks the protocol, with what was wrong."""


@dataclass(frozen=True)
class UnitHeader:
    """One access unit's header: ``length`` (bytes), ``seq``, ``capture_ms`` (bridge clock, wraps at
    2^32), ``key``, ``discontinuity``."""

    length: int
    seq: int
    capture_ms: int
    key: bool
    discontinuity: bool

    def pack(self) -> bytes:
        flags = (KEY if self.key else 0) | (DISCONTINUITY if self.discontinuity else 0)
        return HEADER.pack(MAGIC, self.length, self.seq, self.capture_ms & 0xFFFFFFFF, flags)

    @staticmethod
    def unpack(b: bytes) -> UnitHeader:
        magic, n, seq, ms, flags = HEADER.unpack(b)
        if magic != MAGIC:
            raise VideoError(f"video: bad magic {magic!r} (expected {MAGIC!r}): not the bridge's video stream")
        if not 0 < n <= MAX_UNIT:
            raise VideoError(f"video: access unit of {n} bytes (expected 1..{MAX_UNIT})")
        return UnitHeader(n, seq, ms, bool(flags & KEY), bool(flags & DISCONTINUITY))


def age_s(capture_ms: int, now_s: float) -> float:
    """How old (s) a capture time (the bridge's ms clock, wrapped at 2^32) is at ``now_s`` (the same
    clock in seconds)."""
    now_ms = int(now_s * 1000.0) & 0xFFFFFFFF
    return ((now_ms - capture_ms) & 0xFFFFFFFF) / 1000.0


class H264Decoder:
    """Access units in, grey frames out (module docstring)."""

    def __init__(self) -> None:
        try:
            import av
        except ImportError as e:  # the psdk extra
            raise RuntimeError("decoding the DJI video needs PyAV: pip install 'touchdownd[psdk]'") from e
        self._av = av
        self._ctx = av.CodecContext.create("h264", "r")
        self._waiting_key = True
        self.errors = 0

    def decode(self, unit: bytes, key: bool, discontinuity: bool) -> list[np.ndarray]:
        """The pictures (uint8 grey, H x W) this unit completes; none while waiting for a key frame."""
        if discontinuity:
            self._ctx = self._av.CodecContext.create("h264", "r")  # drop what the decoder holds
            self._waiting_key = True
        if self._waiting_key and not key:
            return []
        self._waiting_key = False
        try:
            frames = self._ctx.decode(self._av.Packet(unit))
        except self._av.error.FFmpegError as e:  # a corrupt unit: wait for the next key frame
            self.errors += 1
            self._waiting_key = True
            log.warning("video: undecodable access unit (%s): waiting for a key frame", e)
            return []
        return [f.to_ndarray(format="gray") for f in frames]


class PsdkCamera:
    """The daemon's camera on the bridge's video socket (module docstring). ``name``: the camera
    model in the config; ``latency_s``: PSDK's own delay before the bridge gets a unit."""

    def __init__(
        self,
        path: str,
        name: str,
        latency_s: float = 0.0,
        jitter_s: float | None = None,
        retry_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.path = path
        self.name = name
        self.latency_s = latency_s
        self._jitter_cfg = jitter_s
        self.retry_s = retry_s
        self._clock = clock
        self._newest = NewestFrame(name)
        self._error = ""
        self._open = False
        self.units = 0
        self.gaps = 0  # units missing by their sequence numbers
        self._stop = threading.Event()
        self._sock: socket.socket | None = None
        self._thread = threading.Thread(target=self._run, name=f"psdk-video-{name}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        s = self._sock
        if s is not None:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self._thread.join(5.0)

    def _read(self, s: socket.socket, n: int) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            chunk = s.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("the bridge closed the video socket")
            buf += chunk
        return bytes(buf)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                s.connect(self.path)
            except OSError as e:
                self._set_error(f"no video at {self.path} ({e}); retrying every {self.retry_s:g} s")
                self._stop.wait(self.retry_s)
                continue
            self._sock, self._open, self._error = s, True, ""
            dec = H264Decoder()
            last_seq: int | None = None
            try:
                while not self._stop.is_set():
                    h = UnitHeader.unpack(self._read(s, HEADER.size))
                    unit = self._read(s, h.length)
                    arrival = self._clock()
                    self.units += 1
                    gap = last_seq is not None and h.seq != last_seq + 1
                    if gap:
                        self.gaps += 1
                    last_seq = h.seq
                    for img in dec.decode(unit, h.key, h.discontinuity or gap):
                        self._newest.publish(img, arrival - age_s(h.capture_ms, arrival) - self.latency_s, arrival)
            except (OSError, ConnectionError, VideoError) as e:
                if not self._stop.is_set():
                    self._set_error(f"video stream lost ({e}); reconnecting")
            finally:
                s.close()
                self._sock, self._open = None, False
            self._stop.wait(self.retry_s)

    def _set_error(self, msg: str) -> None:
        if msg != self._error:
            log.warning("camera %s: %s", self.name, msg)
        self._error = msg

    @property
    def jitter_s(self) -> float:
        if self._jitter_cfg is not None:
            return self._jitter_cfg
        return default_jitter_s(self.latency_s, self.fps())

    def fps(self) -> float:
        """By the recent arrivals (NaN: fewer than two frames yet)."""
        fps, _ = self._newest.rate()
        return fps if fps > 0 else math.nan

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
            f"bridge capture times less {self.latency_s:g} s",
            self.jitter_s,
        )


class H264Encoder:
    """Grey frames in, access units out (libx264, for the emulator and tests): ``(unit, key)`` per
    encoded picture, zero-latency (no B-frames), a key frame every ``gop`` pictures."""

    def __init__(self, width: int, height: int, fps: int = 30, gop: int = 30, crf: int = 23) -> None:
        try:
            import av
        except ImportError as e:
            raise RuntimeError("encoding H.264 needs PyAV: pip install 'touchdownd[psdk]'") from e
        self._av = av
        ctx: Any = av.CodecContext.create("libx264", "w")
        ctx.width, ctx.height, ctx.pix_fmt = width, height, "yuv420p"
        ctx.time_base = Fraction(1, fps)
        ctx.framerate = fps
        ctx.gop_size = gop
        ctx.options = {"preset": "ultrafast", "tune": "zerolatency", "crf": str(crf), "bframes": "0"}
        self._ctx = ctx
        self._pts = 0
        self.size = (width, height)

    def encode(self, grey: np.ndarray) -> list[tuple[bytes, bool]]:
        f = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(grey), format="gray").reformat(format="yuv420p")
        f.pts = self._pts
        self._pts += 1
        return [(bytes(p), bool(p.is_keyframe)) for p in self._ctx.encode(f)]


def write_mp4(h264: str | Path, capture_ms: list[int], mp4: str | Path) -> int:
    """Put a raw H.264 stream (access units back to back, as the video socket carries them) into
    an MP4, each picture at its capture time (``capture_ms``, one per unit, ms; evenly at 10 FPS if
    the counts differ). Returns the pictures written. Needs PyAV (the ``psdk`` extra)."""
    import av

    n = 0
    with av.open(str(h264), format="h264") as src, av.open(str(mp4), "w") as dst:
        ins = src.streams.video[0]
        out = dst.add_stream_from_template(ins)
        packets = [p for p in src.demux(ins) if p.size > 0]
        t0 = capture_ms[0] if capture_ms else 0
        even = len(capture_ms) != len(packets)
        last = -1
        for i, p in enumerate(packets):
            pts = i * 100 if even else max(last + 1, (capture_ms[i] - t0) & 0xFFFFFFFF)
            p.stream, p.time_base, p.pts, p.dts, last = out, Fraction(1, 1000), pts, pts, pts
            dst.mux(p)
            n += 1
    return n
