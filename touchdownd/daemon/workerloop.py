"""What the daemon's advisory perception loops share: own a worker, feed it the newest input, survive it.

A ``WorkerLoop`` takes the newest input whenever its worker is free (at
most ``max_rate_hz``), never queues, and replaces a worker that dies, errs
or takes longer than ``safety.worker_timeout_s`` (a failed start is retried
1 s later). A subclass says what the next input is (``next_job``), how to
hand it over (``submit``) and what to do with the answer (``take``);
``reset_soon`` has the worker forget its state before the next input. The
classify loop (``touchdownd.daemon.classify``) and the geometric loop
(``touchdownd.daemon.geometric``) are two; nothing either does commands the
vehicle. The detect loop (``touchdownd.daemon.detection``) keeps its own
loop: it also switches pads under a lock and pairs detections with
telemetry for the control tick.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import deque
from collections.abc import Callable
from typing import Any

from touchdownd.config import Config
from touchdownd.perception.worker import FrameWorker, WorkerResult

log = logging.getLogger("touchdownd")

IDLE_S = 0.005  # how long the loop sleeps when there is no new input (s)
RETRY_S = 1.0  # after a failed worker start (s)


class WorkerLoop:
    """Owns one worker (``name``, for errors and logs) built by ``factory``; ``record`` writes to
    the flight log, ``errors`` is the status socket's list."""

    name = "worker"

    def __init__(
        self,
        cfg: Config,
        factory: Callable[[], FrameWorker],
        clock: Callable[[], float],
        record: Callable[[Any], None],
        errors: deque[str],
        max_rate_hz: float,
    ) -> None:
        self.cfg = cfg
        self.factory = factory
        self.clock = clock
        self.record = record
        self.errors = errors
        self.period_s = 1.0 / max_rate_hz
        self.worker: Any = None
        self.alive = False
        self.restarts = 0
        self.frames = 0
        self.compute_s = math.nan
        self._reset_wanted = False

    # what a subclass provides
    def next_job(self, now: float) -> Any | None:
        """The next input to hand over, or None when there is none new (called every few ms)."""
        raise NotImplementedError

    def submit(self, worker: Any, job: Any) -> None:
        """Hand ``job`` to the idle worker (runs in a thread: copies and conversions stay off the loop)."""
        raise NotImplementedError

    def take(self, res: WorkerResult, job: Any) -> None:
        """The worker's answer to ``job`` (one without an error)."""
        raise NotImplementedError

    def started(self, worker: Any) -> None:  # noqa: B027 (a hook: most loops need nothing here)
        """Called after each successful worker start."""

    # the mechanism
    def reset_soon(self) -> None:
        """Have the worker forget its state (``FrameWorker.reset``) before the next input: sent from
        the loop's submit thread, so the pipe is never written from two threads at once."""
        self._reset_wanted = True

    def _submit(self, worker: Any, job: Any) -> None:
        if self._reset_wanted:
            self._reset_wanted = False
            worker.reset()
        self.submit(worker, job)

    def base_status(self) -> dict[str, Any]:
        return {
            "alive": self.alive,
            "restarts": self.restarts,
            "frames": self.frames,
            "compute_ms": round(1e3 * self.compute_s, 1) if math.isfinite(self.compute_s) else None,
        }

    async def start(self) -> None:
        await self.restart()

    async def close(self) -> None:
        if self.worker is not None:
            await asyncio.to_thread(self.worker.close)
            self.worker = None

    async def restart(self) -> None:
        old, self.worker, self.alive = self.worker, None, False
        if old is not None:
            with contextlib.suppress(Exception):
                await asyncio.to_thread(old.close)
        try:
            self.worker = await asyncio.to_thread(self.factory)
            self.alive = True
            self.restarts += 1
            self.started(self.worker)
        except Exception as e:
            self.errors.append(f"{self.name} worker start failed: {e}")
            log.error("%s worker start failed: %s", self.name, e)
            await asyncio.sleep(RETRY_S)

    async def run(self) -> None:
        timeout = self.cfg.daemon.safety.worker_timeout_s
        next_t = -math.inf
        while True:
            if self.worker is None:
                await self.restart()
                continue
            now = self.clock()
            job = self.next_job(now) if now >= next_t else None
            if job is None:
                await asyncio.sleep(IDLE_S)
                continue
            next_t = now + self.period_s
            worker = self.worker
            try:
                await asyncio.to_thread(self._submit, worker, job)
                t0 = self.clock()
                res = None
                while res is None:
                    res = await asyncio.to_thread(worker.result, 0.05)
                    if res is None and self.clock() - t0 > timeout:
                        raise RuntimeError(f"{self.name} took over {timeout:g} s: worker wedged")
            except Exception as e:  # the daemon goes on; the estimate goes stale
                self.alive = False
                self.errors.append(f"{self.name}: {e}")
                log.error("%s worker: %s; restarting it", self.name, e)
                await self.restart()
                continue
            if res.error is not None:  # one input it could not process: said, not fatal
                self.errors.append(f"{self.name}: frame {res.seq}: {res.error}")
                continue
            self.frames += 1
            self.compute_s = res.compute_s
            self.take(res, job)
