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

Nothing ends the loop but its cancellation: an answer that cannot be used
(``touchdownd.perception.worker.result_problem``: not a ``WorkerResult``,
wrong types or lengths, a number not finite), an exception making the next
input (``next_job``) or using an answer (``take``), each is counted
(``rejected`` in the status), said in the errors and the log (at most every
``REJECT_LOG_S``, with the count) and the loop goes on with the next input;
the worker is kept (it is not its failure).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from touchdownd.config import Config
from touchdownd.perception.worker import FrameWorker, WorkerResult, result_problem

log = logging.getLogger("touchdownd")

IDLE_S = 0.005  # how long the loop sleeps when there is no new input (s)
RETRY_S = 1.0  # after a failed worker start (s)
REJECT_LOG_S = 5.0  # a rejection is said in the errors and the log at most this often (s; all are counted)


class RejectCounter:
    """Counts what a loop could not use (``n``) and says it (``errors``, the log, as ``name``) at
    most every ``REJECT_LOG_S``, with the count so far; ``last``: the newest reason."""

    def __init__(self, name: str, errors: deque[str]) -> None:
        self.name = name
        self.errors = errors
        self.n = 0
        self.last = ""
        self._said_t = -math.inf  # time.monotonic: the log's pace is real time, whatever the daemon's clock

    def add(self, why: str) -> None:
        self.n += 1
        self.last = why[:300]
        now = time.monotonic()
        if now - self._said_t >= REJECT_LOG_S:
            self._said_t = now
            self.errors.append(f"{self.name}: {self.last} ({self.n} rejected so far)")
            log.warning("%s: %s (%d rejected so far)", self.name, self.last, self.n)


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
        self.rejections = RejectCounter(self.name, errors)
        self._next_t = -math.inf  # when the next input may be taken (s), for ``max_rate_hz``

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
            "rejected": self.rejections.n,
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
        """Until cancelled: nothing else ends it (the module docstring)."""
        while True:
            try:
                await self._turn()
            except Exception as e:  # (what _turn does not catch itself: a hook's or a record's)
                self.rejections.add(f"{type(e).__name__}: {e}")
                await asyncio.sleep(IDLE_S)

    async def _turn(self) -> None:
        """One input to the worker and its answer used, or a short wait when there is none."""
        if self.worker is None:
            await self.restart()
            return
        now = self.clock()
        try:
            job = self.next_job(now) if now >= self._next_t else None
        except Exception as e:  # an input that could not be made: the next one is tried
            self.rejections.add(f"next input: {type(e).__name__}: {e}")
            job = None
        if job is None:
            await asyncio.sleep(IDLE_S)
            return
        self._next_t = now + self.period_s
        timeout = self.cfg.daemon.safety.worker_timeout_s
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
            return
        why = result_problem(res)
        if why is not None:  # an answer that cannot be used: counted, and the next input taken
            self.rejections.add(f"answer not used: {why}")
            return
        if res.error is not None:  # one input it could not process: said, not fatal
            self.errors.append(f"{self.name}: frame {res.seq}: {res.error}")
            return
        self.frames += 1
        self.compute_s = res.compute_s
        try:
            self.take(res, job)
        except Exception as e:  # the answer could not be used: the state is what take left
            self.rejections.add(f"frame {res.seq}: answer not used: {type(e).__name__}: {e}")
