"""The classify loop: newest camera frame -> terrain-classifier worker -> newest site estimate.

Runs only when ``daemon.classifier.enabled``. Like the detect loop it takes
the newest valid frame whenever the worker is free (at most
``max_rate_hz``), never queues, and replaces a worker that dies, errs or
takes longer than ``safety.worker_timeout_s`` (a failed start is retried
1 s later). Each result is a ``SiteEstimate`` record in the flight log and
the newest one is in the status socket's ``classifier``. Nothing here
commands the vehicle: the estimates are for the unmarked-ground policy.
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
from touchdownd.perception.markers import validate_frame
from touchdownd.perception.worker import ClassifierWorker
from touchdownd.records import Frame, SiteEstimate

log = logging.getLogger("touchdownd")


class ClassifyLoop:
    """Owns the classifier worker and the newest site estimate."""

    def __init__(
        self,
        cfg: Config,
        camera: Any,
        clock: Callable[[], float],
        record: Callable[[Any], None],
        errors: deque[str],
        factory: Callable[[], ClassifierWorker] | None = None,
    ) -> None:
        self.cfg = cfg
        c = cfg.daemon.classifier
        self.camera = camera
        self.clock = clock
        self.record = record
        self.errors = errors
        self.factory = factory or (lambda: ClassifierWorker(c.model or None, c.edgetpu, c.threads))
        model = cfg.cameras[cfg.daemon.camera.model]
        self.sizes = (model.processing_resolution, model.resolution)
        self.period_s = 1.0 / c.max_rate_hz
        self.worker: ClassifierWorker | None = None
        self.alive = False
        self.restarts = 0
        self.frames = 0
        self.estimate: SiteEstimate | None = None
        self.compute_s = math.nan
        self._said_device = False

    def status(self, now: float) -> dict[str, Any]:
        est = self.estimate
        info = self.worker.info if self.worker is not None else {}
        return {
            "alive": self.alive,
            "restarts": self.restarts,
            "frames": self.frames,
            "model": info.get("model"),
            "runtime": info.get("runtime"),
            "device": info.get("device"),
            "compute_ms": round(1e3 * self.compute_s, 1) if math.isfinite(self.compute_s) else None,
            "last": None
            if est is None
            else {
                "age_s": now - est.t,
                "central_safe": est.central_safe,
                "central_share": est.central_share,
                "safe_share": est.safe_share,
            },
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
            asked = self.cfg.daemon.classifier.edgetpu
            if asked and self.worker.info.get("device") != "edgetpu" and not self._said_device:
                self._said_device = True
                self.errors.append("classifier: the Edge TPU delegate did not load; running on the CPU")
        except Exception as e:
            self.errors.append(f"classifier worker start failed: {e}")
            log.error("classifier worker start failed: %s", e)
            await asyncio.sleep(1.0)

    async def run(self) -> None:
        timeout = self.cfg.daemon.safety.worker_timeout_s
        last_seq = -1
        next_t = -math.inf
        while True:
            if self.worker is None:
                await self.restart()
                continue
            frame: Frame | None = self.camera.latest()
            now = self.clock()
            if frame is None or frame.seq == last_seq or now < next_t:
                await asyncio.sleep(0.005)
                continue
            last_seq = frame.seq
            if validate_frame(frame.image, self.sizes) is not None:
                continue  # the detect loop counts and logs bad frames
            next_t = now + self.period_s
            worker = self.worker
            try:
                await asyncio.to_thread(worker.submit, frame)  # (grey conversion in submit, off the loop)
                t0 = self.clock()
                res = None
                while res is None:
                    res = await asyncio.to_thread(worker.result, 0.05)
                    if res is None and self.clock() - t0 > timeout:
                        raise RuntimeError(f"classification took over {timeout:g} s: worker wedged")
            except Exception as e:  # the daemon goes on; the estimate goes stale
                self.alive = False
                self.errors.append(f"classifier: {e}")
                log.error("classifier worker: %s; restarting it", e)
                await self.restart()
                continue
            if res.error is not None:  # one frame it could not classify: said, not fatal
                self.errors.append(f"classifier: frame {frame.seq}: {res.error}")
                continue
            self.frames += 1
            self.compute_s = res.compute_s
            if res.site is not None:
                self.estimate = res.site
                self.record(res.site)
