"""The classify loop: newest camera frame -> terrain-classifier worker -> site estimates, candidates, the tracked point.

Runs only when ``daemon.classifier.enabled``. A ``WorkerLoop``
(``touchdownd.daemon.workerloop``): the newest valid frame whenever the
worker is free, never a queue, a worker that dies, errs or wedges
replaced. Each classification is a ``SiteEstimate`` record in the flight
log and the newest one is in the status socket's ``classifier``.

Two ways of running:

* **advisory** (not engaged on unmarked ground): frames are classified at
  most ``max_rate_hz``; nothing else;
* **site** (``want``: the controller, engaged on unmarked ground, says each
  tick what the policy needs): each frame travels with the camera's view at
  its capture (zoom, gimbal pan/tilt, heading: the telemetry paired with the
  frame's capture time, ``view_at``; a frame without one is not used: stale
  is no data). While the policy searches, frames are classified (at most
  ``max_rate_hz``) and their candidates kept (``candidates``, with the
  frame's capture time and number); once it picks one, every new frame
  tracks it (``touchdownd.perception.site``: the tracker starts in the
  classified frame the candidate came from) and the tracked point is
  ``point`` (a ``Detection``) with the telemetry at its capture
  (``point_tel``); a lost track stays lost (``point`` None) until the next
  pick.

Nothing here commands the vehicle.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from touchdownd.config import Config
from touchdownd.daemon.workerloop import WorkerLoop
from touchdownd.perception.candidates import Candidate, CandidateRule
from touchdownd.perception.markers import validate_frame
from touchdownd.perception.track import CameraView
from touchdownd.perception.worker import SITE_CLASSIFY, SITE_START, SITE_TRACK, ClassifierWorker, WorkerResult
from touchdownd.records import Detection, Frame, SiteEstimate, Telemetry

TRACK_RATE_HZ = 30.0  # the most frames a second the loop takes (tracking takes every new one)


@dataclass(frozen=True)
class SiteJob:
    """One frame for the worker: ``op`` None (advisory), ``SITE_CLASSIFY``, ``SITE_START`` or
    ``SITE_TRACK``; the view and telemetry at its capture; for a start, the candidate (its pick
    number and the frame it was found in)."""

    frame: Frame
    op: float | None = None
    view: CameraView | None = None
    tel: Telemetry | None = None
    candidate_id: int = 0
    start: tuple[int, float, float, float] | None = None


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
        model = cfg.cameras[cfg.daemon.camera.model]
        rule = CandidateRule.of(cfg.policy.unmarked)
        big = (max(model.resolution[0], 1920), max(model.resolution[1], 1440))
        super().__init__(
            cfg,
            factory
            or (
                lambda: ClassifierWorker(c.model or None, c.edgetpu, c.threads, max_frame=big, camera=model, rule=rule)
            ),
            clock,
            record,
            errors,
            TRACK_RATE_HZ,
        )
        self.camera = camera
        self.classify_period_s = 1.0 / c.max_rate_hz
        self.sizes = (model.processing_resolution, model.resolution)
        self.estimate: SiteEstimate | None = None
        self._said_device = False
        self._last_seq = -1
        self._next_classify = -math.inf
        # the unmarked landing's (see the module docstring)
        self.view_at: Callable[[float], Telemetry | None] = lambda t: None
        self.active = False
        self.want_classify = False
        self.want_track: tuple[int, int, Candidate] | None = None  # (pick number, found in frame, candidate)
        self.candidates: tuple[Candidate, ...] = ()
        self.candidates_t = -math.inf
        self.candidates_seq = -1
        # the newest classified frame's estimate with the telemetry at its capture (the ground map's)
        self.classified: tuple[SiteEstimate, Telemetry] | None = None
        self.point: Detection | None = None
        self.point_tel: Telemetry | None = None
        self.track_id = 0  # the pick the worker was last told to track
        self.track_lost = False
        self.no_view = 0  # frames not used: no telemetry at their capture

    # ------------------------------------------------------------ the unmarked landing's
    def begin_site(self, view_at: Callable[[float], Telemetry | None]) -> None:
        """Engaged on unmarked ground: frames carry their view (``view_at``: telemetry at a capture
        time, s); everything of an earlier engagement is forgotten."""
        self.view_at = view_at
        self.active = True
        self.want_classify, self.want_track = True, None
        self.candidates, self.candidates_t, self.candidates_seq = (), -math.inf, -1
        self.classified = None
        self.point, self.point_tel, self.track_id, self.track_lost = None, None, 0, False
        self.reset_soon()

    def end_site(self) -> None:
        """The engagement ended: back to advisory classification."""
        self.active = False
        self.want_classify, self.want_track = False, None
        self.point, self.point_tel = None, None
        self.reset_soon()

    def want(self, classify: bool, track: tuple[int, int, Candidate] | None) -> None:
        """What the policy needs now: classified frames, and/or the candidate (pick number, the
        frame it was found in, the candidate) tracked; None: no track (the point is dropped)."""
        self.want_classify = classify
        if track is None or (self.want_track is not None and track[0] != self.want_track[0]):
            self.point, self.point_tel, self.track_lost = None, None, False
        self.want_track = track

    def status(self, now: float) -> dict[str, Any]:
        est = self.estimate
        info = self.worker.info if self.worker is not None else {}
        return {
            **self.base_status(),
            "site": {
                "active": self.active,
                "candidates": len(self.candidates),
                "candidates_age_s": now - self.candidates_t if math.isfinite(self.candidates_t) else None,
                "track_id": self.track_id,
                "tracking": self.point is not None,
                "frames_without_view": self.no_view,
            },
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

    def next_job(self, now: float) -> SiteJob | None:
        frame: Frame | None = self.camera.latest()
        if frame is None or frame.seq == self._last_seq:
            return None
        classify_due = now >= self._next_classify
        track = self.want_track if self.active else None
        tracking = track is not None and not self.track_lost
        if not tracking and not classify_due:
            return None  # (the frame stays the newest: it may be taken when a classification is due)
        self._last_seq = frame.seq
        if validate_frame(frame.image, self.sizes) is not None:
            return None  # the detect loop counts and logs bad frames
        if not self.active:
            self._next_classify = now + self.classify_period_s
            return SiteJob(frame)
        tel = self.view_at(frame.t)
        if tel is None or not all(
            math.isfinite(v) for v in (tel.zoom, tel.gimbal_pan_deg, tel.gimbal_tilt_deg, tel.heading_deg)
        ):
            self.no_view += 1
            return None
        view = CameraView(tel.zoom, tel.gimbal_pan_deg, tel.gimbal_tilt_deg, tel.heading_deg)
        if tracking:
            assert track is not None
            cid, from_seq, c = track
            if cid != self.track_id:
                start = (from_seq, c.u, c.v, c.rho_deg)
                return SiteJob(frame, SITE_START, view, tel, cid, start)
            return SiteJob(frame, SITE_TRACK, view, tel, cid)
        if not self.want_classify:
            return None
        self._next_classify = now + self.classify_period_s
        return SiteJob(frame, SITE_CLASSIFY, view, tel)

    def submit(self, worker: Any, job: SiteJob) -> None:
        if job.op is None:
            worker.submit(job.frame)  # (grey conversion in submit, off the loop)
        else:
            assert job.view is not None
            worker.submit_site(job.frame, job.op, job.view, job.start)
        if job.op == SITE_START:
            self.track_id = job.candidate_id

    def take(self, res: WorkerResult, job: SiteJob) -> None:
        if res.site is not None:
            self.estimate = res.site
            self.record(res.site)
        if res.candidates is not None and self.active:
            self.candidates, self.candidates_t, self.candidates_seq = res.candidates, job.frame.t, job.frame.seq
            if res.site is not None and job.tel is not None:
                self.classified = (res.site, job.tel)
        if job.op in (SITE_START, SITE_TRACK):
            track = self.want_track
            if not self.active or track is None or track[0] != job.candidate_id:
                return  # a point of a track dropped since
            if res.detection is None:
                self.point, self.point_tel, self.track_lost = None, None, True
                return
            self.point, self.point_tel = res.detection, job.tel
            self.record(res.detection)
