"""The classify loop: newest camera frame -> terrain-classifier worker -> newest site estimate.

Runs only when ``daemon.classifier.enabled``. A ``WorkerLoop``
(``touchdownd.daemon.workerloop``): the newest valid frame whenever the
worker is free (at most ``max_rate_hz``), never a queue, a worker that
dies, errs or wedges replaced. Each result is a ``SiteEstimate`` record in the flight log and
the newest one is in the status socket's ``classifier``. Nothing here
commands the vehicle: the estimates are for the unmarked-ground policy.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any

from touchdownd.config import Config
from touchdownd.daemon.workerloop import WorkerLoop
from touchdownd.perception.markers import validate_frame
from touchdownd.perception.worker import ClassifierWorker, WorkerResult
from touchdownd.records import Frame, SiteEstimate


class ClassifyLoop(WorkerLoop):
    """Owns the classifier worker and the newest site estimate."""

    name = "classifier"

    def __init__(
        self,
        cfg: Config,
        camera: Any,
        clock: Callable[[], float],
        record: Callable[[Any], None],
        errors: deque[str],
        factory: Callable[[], ClassifierWorker] | None = None,
    ) -> None:
        c = cfg.daemon.classifier
        super().__init__(
            cfg,
            factory or (lambda: ClassifierWorker(c.model or None, c.edgetpu, c.threads)),
            clock,
            record,
            errors,
            c.max_rate_hz,
        )
        self.camera = camera
        model = cfg.cameras[cfg.daemon.camera.model]
        self.sizes = (model.processing_resolution, model.resolution)
        self.estimate: SiteEstimate | None = None
        self._said_device = False
        self._last_seq = -1

    def status(self, now: float) -> dict[str, Any]:
        est = self.estimate
        info = self.worker.info if self.worker is not None else {}
        return {
            **self.base_status(),
            "model": info.get("model"),
            "runtime": info.get("runtime"),
            "device": info.get("device"),
            "last": None
            if est is None
            else {
                "age_s": now - est.t,
                "central_safe": est.central_safe,
                "central_share": est.central_share,
                "safe_share": est.safe_share,
            },
        }

    def started(self, worker: Any) -> None:
        asked = self.cfg.daemon.classifier.edgetpu
        if asked and worker.info.get("device") != "edgetpu" and not self._said_device:
            self._said_device = True
            self.errors.append("classifier: the Edge TPU delegate did not load; running on the CPU")

    def next_job(self, now: float) -> Frame | None:
        frame: Frame | None = self.camera.latest()
        if frame is None or frame.seq == self._last_seq:
            return None
        self._last_seq = frame.seq
        if validate_frame(frame.image, self.sizes) is not None:
            return None  # the detect loop counts and logs bad frames
        return frame

    def submit(self, worker: Any, job: Frame) -> None:
        worker.submit(job)  # (grey conversion in submit, off the loop)

    def take(self, res: WorkerResult, job: Frame) -> None:
        if res.site is not None:
            self.estimate = res.site
            self.record(res.site)
