"""The detect loop: newest camera frame -> detection worker -> newest detection.

Frames that fail validation are counted and logged, never detected; stale
frames are skipped, never queued. A worker that dies, raises, or takes longer
than ``safety.worker_timeout_s`` is replaced; a failed start is retried 1 s
later. Changing the pad (an accepted engage naming another pad) happens
here too, off the control tick: the tick asks with ``want_pad`` and waits for
``ready_for(pad)``.

A detection is paired with the telemetry at its frame's capture time
(``Frame.t``, an estimate +- the camera's ``jitter_s``). When the gimbal pan,
tilt or the heading may have moved by more than the pad's own angular size
within that window (``touchdownd.observe.straddle``), the detection is not
used: it is counted (``discarded``) and logged as ``DetectionDiscarded``. A
frame so fresh that the window reaches past the newest telemetry waits (at
most ``jitter_s`` + ``COVER_WAIT_S``) for the telemetry to catch up; still
uncovered, it is discarded.

``paused`` (set by the controller while it lands on unmarked ground, where
no pad is looked for): frames are still validated and counted (the
camera's health is the same), but none goes to the detector: its CPU is
the classifier's and the tracker's.

Nothing ends the loop but its cancellation: an answer that cannot be used
(``touchdownd.perception.worker.result_problem``) or an exception using a
detection or reading the camera is counted (``rejections``), said in the
errors and the log (at most every ``workerloop.REJECT_LOG_S``) and the next
frame is taken; the newest detection stays the last good one.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from touchdownd.config import Config
from touchdownd.daemon.workerloop import RejectCounter
from touchdownd.observe import pad_angular_size_deg, straddle
from touchdownd.perception.markers import validate_frame
from touchdownd.perception.worker import DetectionWorker, result_problem
from touchdownd.records import Detection, DetectionDiscarded, DropCounter, Frame, FrameDropped, Telemetry

log = logging.getLogger("touchdownd")

COVER_WAIT_S = 0.15  # beyond the jitter, how long a fresh frame waits for telemetry past its window (3 ticks)


class DetectLoop:
    """Owns the detection worker and the newest detection.

    ``pair(t)``: the telemetry at capture time ``t`` (s); ``history()``: the
    recorded telemetry samples, oldest first; ``record(rec)``: write a record
    to the current flight log (if any).
    """

    def __init__(
        self,
        cfg: Config,
        camera: Any,
        worker_factory: Callable[[str], DetectionWorker],
        clock: Callable[[], float],
        pair: Callable[[float], Telemetry | None],
        record: Callable[[Any], None],
        errors: deque[str],
        history: Callable[[], Sequence[Telemetry]],
    ) -> None:
        self.cfg = cfg
        self.paused = False  # (module docstring)
        self.camera = camera
        self.worker_factory = worker_factory
        self.clock = clock
        self.pair = pair
        self.history = history
        self.record = record
        self.errors = errors
        model = cfg.cameras[cfg.daemon.camera.model]
        self.sizes = (model.processing_resolution, model.resolution)
        self.pad = cfg.pad
        self.wanted_pad = cfg.pad
        self.worker: DetectionWorker | None = None
        self.alive = False
        self.restarts = 0
        self.detection: Detection | None = None
        self.detection_at: Telemetry | None = None
        self.drops = DropCounter()
        self.discarded = 0  # detections not used: the frame may straddle a move
        self.glimpse_t = -math.inf  # capture time of the newest of them (Observation.glimpse_t)
        self.last_valid_frame_t = -math.inf
        self.rejections = RejectCounter("detection", errors)  # answers not used (module docstring)
        self._last_seq = -1  # the newest frame taken
        self._lock = asyncio.Lock()  # one start/replace at a time

    def want_pad(self, pad: str) -> None:
        """Ask for a worker for ``pad`` (the loop switches at its next turn)."""
        self.wanted_pad = pad

    def ready_for(self, pad: str) -> bool:
        return self.pad == pad and self.worker is not None and self.alive and not self._lock.locked()

    def reset(self) -> None:
        """A new engagement: forget the last detection and the worker's tracking state."""
        self.detection = None
        self.glimpse_t = -math.inf
        if self.worker is not None:
            with contextlib.suppress(Exception):
                self.worker.reset()

    async def start(self) -> None:
        self.worker = await asyncio.to_thread(self.worker_factory, self.pad)
        self.alive = True

    async def close(self) -> None:
        if self.worker is not None:
            await asyncio.to_thread(self.worker.close)

    async def run(self) -> None:
        """Until cancelled: nothing else ends it (the module docstring)."""
        while True:
            try:
                await self._turn()
            except Exception as e:  # a camera, a record or a pairing that raised: the next frame is taken
                self.rejections.add(f"{type(e).__name__}: {e}")
                await asyncio.sleep(0.005)

    async def _turn(self) -> None:
        """The newest frame to the worker and its detection used, or a short wait when there is none."""
        if (self.worker is None or self.wanted_pad != self.pad) and not self._lock.locked():
            await self.restart(self.wanted_pad)  # a failed start is retried (1 s apart)
            return
        frame = self.camera.latest()
        if frame is None or frame.seq == self._last_seq or self.worker is None:
            await asyncio.sleep(0.005)
            return
        self._last_seq = frame.seq
        bad = validate_frame(frame.image, self.sizes)
        if bad is not None:
            n = self.drops.add(bad.split(" (")[0])
            if n == 1 or n % 100 == 0:
                self.errors.append(f"frame dropped ({n}x): {bad}")
                log.warning("dropped frame %d: %s (%d so far)", frame.seq, bad, n)
            self.record(FrameDropped(frame.t, frame.seq, frame.source, bad))
            return
        self.last_valid_frame_t = frame.t
        if self.paused:
            return
        timeout = self.cfg.daemon.safety.worker_timeout_s
        worker = self.worker
        try:
            await asyncio.to_thread(worker.submit, frame)
            t0 = self.clock()
            res = None
            while res is None:
                res = await asyncio.to_thread(worker.result, 0.05)
                if res is None and self.clock() - t0 > timeout:
                    raise RuntimeError(f"detection took over {timeout:g} s: worker wedged")
        except Exception as e:  # whatever the worker did, the daemon goes on (and the supervisor holds)
            if worker is not self.worker or self._lock.locked():
                return  # it was being replaced while we used it
            self.alive = False
            self.errors.append(str(e))
            log.error("detection worker: %s; restarting it", e)
            await self.restart(self.wanted_pad)
            return
        why = result_problem(res) or (f"the worker's error: {res.error}" if res.error is not None else None)
        if why is not None:
            self.rejections.add(f"frame {frame.seq}: answer not used: {why}")
            return
        if res.detection is not None and self.pad == self.wanted_pad:
            try:
                await self.use(frame, res.detection)
            except Exception as e:  # the newest detection stays the last good one
                self.rejections.add(f"frame {frame.seq}: detection not used: {type(e).__name__}: {e}")

    async def use(self, frame: Frame, det: Detection) -> None:
        """Pair ``det`` (from ``frame``) with the telemetry at its capture time,
        unless the frame may straddle a move (module docstring)."""
        jitter = self.camera.status().jitter_s
        end = frame.t + jitter
        for _ in range(int((jitter + COVER_WAIT_S) / 0.01) + 1):  # real time, whatever the clock
            hist = self.history()
            if hist and hist[-1].t >= end:
                break
            await asyncio.sleep(0.01)
        at = self.pair(frame.t)
        if at is None:
            return
        camera = self.cfg.cameras.get(det.source, self.cfg.cameras[self.cfg.daemon.camera.model])
        why = straddle(list(self.history()), frame.t, jitter, pad_angular_size_deg(det, camera, at.zoom))
        if why is not None:
            self.discarded += 1
            self.glimpse_t = max(self.glimpse_t, frame.t)
            if self.discarded == 1 or self.discarded % 100 == 0:
                log.info("detection in frame %d not used: %s (%d so far)", frame.seq, why, self.discarded)
            self.record(DetectionDiscarded(frame.t, frame.seq, frame.source, why))
            return
        self.detection, self.detection_at = det, at
        self.record(det)

    async def restart(self, pad: str | None = None) -> None:
        """Close the current worker (if any) and start one for ``pad``; on failure wait 1 s and leave none.

        With no worker the supervisor refuses engagement / holds, and the loop
        calls this again.
        """
        async with self._lock:
            if pad is not None:
                self.pad = pad
            old = self.worker
            self.worker = None
            self.alive = False
            if old is not None:
                with contextlib.suppress(Exception):
                    await asyncio.to_thread(old.close)
            try:
                self.worker = await asyncio.to_thread(self.worker_factory, self.pad)
                self.alive = True
                self.restarts += 1
            except Exception as e:
                self.errors.append(f"worker start failed: {e}")
                log.error("worker start failed: %s", e)
                await asyncio.sleep(1.0)
