"""The geometric loop: newest stereo pair -> geometric-check worker -> newest site verdict.

Runs only when ``daemon.geometric.enabled``. The stereo source is a camera
source (``touchdownd.daemon.camera.OpenCVCamera``) whose frames hold both
rectified images of the pair (``split_pair``). Gravity comes from the
autopilot's attitude nearest the frame's capture time, by the attitude
reports' own arrival times (the loop keeps the last few seconds of them;
``touchdownd.perception.geometric.gravity_from_vehicle`` and the stereo
camera's ``mount_yaw_deg``). A pair that does not split, or with no
attitude report within ``attitude_max_age_s`` of its capture time, is not
checked: it is counted (``skipped``) and said once per reason in the
errors, never guessed at.

A ``WorkerLoop`` (``touchdownd.daemon.workerloop``): the newest pair
whenever the worker is free, never a queue, a worker that dies, errs or
wedges replaced. Each frame's ``GeometricEstimate`` (the decision, the
placed circle, the running site safety) is a flight-log record and the
newest one is in the status socket's ``geometric``. Nothing here commands
the vehicle: the verdict is for the unmarked-ground landing.

Ground map (issue 28): while the unmarked landing runs, ``ground_map`` is its
map (``touchdownd.groundmap``); each frame's ground points from low enough
(``touchdownd.groundmap.depth``) are fused into it with the vehicle's pose
nearest the pair's capture time (local position, altitude above home,
heading; the same attitude reports, within ``attitude_max_age_s``); a pair
with no such pose is counted in the map's rejections, never placed at a
guess.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from touchdownd.camera_model import StereoCameraModel
from touchdownd.config import Config
from touchdownd.daemon.workerloop import WorkerLoop
from touchdownd.groundmap.depth import fuse
from touchdownd.groundmap.grid import GroundMap, MapPose
from touchdownd.perception.geometric import gravity_from_vehicle
from touchdownd.perception.markers import to_gray
from touchdownd.perception.worker import GeometricWorker, WorkerResult
from touchdownd.records import Frame, GeometricEstimate
from touchdownd.vehicle.port import VehicleState

ATTITUDES_KEPT = 500  # attitude reports remembered (seconds at the autopilot's rate: 10 s at 50 Hz)


class PairError(ValueError):
    """A stereo source frame that is not the configured pair (says what it got and wanted)."""


def split_pair(image: np.ndarray, stereo: StereoCameraModel, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(first, second) grey images of ``size`` (w, h) from one source frame holding the pair:
    side by side, first on the left (``horizontal``), or stacked, first on top (``vertical``)."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3):
        got = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
        raise PairError(f"stereo frame: expected a uint8 grey or BGR image, got {got}")
    w, h = size
    side = stereo.arrangement == "horizontal"
    want = (h, 2 * w) if side else (2 * h, w)
    if image.shape[:2] != want:
        how = "side by side" if side else "stacked"
        raise PairError(
            f"stereo frame {image.shape[1]}x{image.shape[0]}: expected the {stereo.name} pair {how}, "
            f"{want[1]}x{want[0]} ({w}x{h} each)"
        )
    grey = to_gray(image)
    if side:
        return np.ascontiguousarray(grey[:, :w]), np.ascontiguousarray(grey[:, w:])
    return np.ascontiguousarray(grey[:h]), np.ascontiguousarray(grey[h:])


@dataclass(frozen=True)
class PairJob:
    """One pair to check: the source frame's time and number, both images, gravity (camera frame)."""

    t: float
    seq: int
    source: str
    first: np.ndarray
    second: np.ndarray
    gravity: np.ndarray


class GeometricLoop(WorkerLoop):
    """Owns the geometric-check worker and the newest estimate. ``stereo_source``: a camera source
    (``latest()``, ``status()``) of pair frames; ``vehicle_state()``: the vehicle's newest state
    (its ``t``: the newest attitude report's arrival, s, the daemon's clock)."""

    name = "geometric"

    def __init__(
        self,
        cfg: Config,
        stereo_source: Any,
        clock: Callable[[], float],
        vehicle_state: Callable[[], VehicleState],
        record: Callable[[Any], None],
        errors: deque[str],
        factory: Callable[[], GeometricWorker] | None = None,
    ) -> None:
        gs = cfg.daemon.geometric
        self.stereo = cfg.stereo_cameras[gs.stereo_camera]
        self.size = tuple(cfg.cameras[self.stereo.imager].resolution)
        super().__init__(
            cfg,
            factory or (lambda: GeometricWorker(cfg, gs.stereo_camera, self.size)),
            clock,
            record,
            errors,
            gs.max_rate_hz,
        )
        self.source = stereo_source
        self.vehicle_state = vehicle_state
        # (t, roll, pitch, north, east, down, heading): the pose at each attitude report
        self._attitudes: deque[tuple[float, ...]] = deque(maxlen=ATTITUDES_KEPT)
        self.ground_map: GroundMap | None = None  # the unmarked landing's, while it runs
        self.ground_frames = 0  # depth frames fused into it
        self.estimate: GeometricEstimate | None = None
        self.skipped: dict[str, int] = {}
        self._said: set[str] = set()
        self._last_seq = -1
        self.window_start_t = -math.inf  # pairs captured before the last reset_window are not the site's

    def reset_window(self) -> None:
        """Start a new site window (the unmarked landing's next check): the worker forgets the
        frames so far before its next pair; an estimate of a pair captured before now is no
        longer ``estimate``."""
        self.reset_soon()
        self.window_start_t = self.clock()
        if self.estimate is not None and self.estimate.t < self.window_start_t:
            self.estimate = None

    def _skip(self, why: str, detail: str) -> None:
        self.skipped[why] = self.skipped.get(why, 0) + 1
        if why not in self._said:  # once per reason: the count is in the status
            self._said.add(why)
            self.errors.append(f"geometric: pair not checked ({why}): {detail}")

    def note_attitude(self) -> None:
        """Remember the vehicle's attitude report if it is a new one (called as the loop polls)."""
        vs = self.vehicle_state()
        if not (math.isfinite(vs.t) and math.isfinite(vs.roll_deg) and math.isfinite(vs.pitch_deg)):
            return
        if not self._attitudes or vs.t > self._attitudes[-1][0]:
            pose = (vs.north_m, vs.east_m, -vs.altitude_m, vs.heading_deg)
            self._attitudes.append((vs.t, vs.roll_deg, vs.pitch_deg, *pose))

    def gravity_at(self, t: float) -> np.ndarray | None:
        """Gravity in the first imager's frame at capture time ``t`` (s) from the attitude report
        nearest it, or None (counted) when there is none within ``attitude_max_age_s``."""
        self.note_attitude()
        if not self._attitudes:
            self._skip("no attitude", "the autopilot has reported no roll/pitch yet")
            return None
        at, roll, pitch = min(self._attitudes, key=lambda a: abs(a[0] - t))[:3]
        limit = self.cfg.daemon.geometric.attitude_max_age_s
        if abs(at - t) > limit:
            gap = f"{abs(at - t):.2f} s"
            self._skip("stale attitude", f"the nearest attitude report is {gap} from the pair (> {limit:g} s)")
            return None
        return gravity_from_vehicle(roll, pitch, self.stereo.mount_yaw_deg)

    def pose_at(self, t: float) -> MapPose | None:
        """The vehicle's pose (``MapPose``, the depth camera looking down; its ``t`` the report's) at
        the report nearest the capture time ``t`` (s), or None when none is within
        ``attitude_max_age_s`` (the map then bounds a report older than the capture by its own
        ``max_pose_age_s``)."""
        if not self._attitudes:
            return None
        a = min(self._attitudes, key=lambda a: abs(a[0] - t))
        if abs(a[0] - t) > self.cfg.daemon.geometric.attitude_max_age_s:
            return None
        at, roll, pitch, north, east, down, heading = a
        return MapPose(at, north, east, down, heading, roll, pitch)

    def next_job(self, now: float) -> PairJob | None:
        self.note_attitude()
        frame: Frame | None = self.source.latest()
        if frame is None or frame.seq == self._last_seq:
            return None
        self._last_seq = frame.seq
        try:
            first, second = split_pair(frame.image, self.stereo, self.size)
        except PairError as e:
            self._skip("bad frame", str(e))
            return None
        gravity = self.gravity_at(frame.t)
        if gravity is None:
            return None
        return PairJob(frame.t, frame.seq, self.stereo.name, first, second, gravity)

    def submit(self, worker: Any, job: PairJob) -> None:
        worker.submit_pair(job.t, job.seq, job.source, job.first, job.second, job.gravity)

    def take(self, res: WorkerResult, job: PairJob) -> None:
        if res.geometric is not None:
            self.record(res.geometric)
            if res.geometric.t >= self.window_start_t:
                self.estimate = res.geometric
        gmap = self.ground_map
        if res.ground is not None and gmap is not None:
            pose = self.pose_at(job.t)
            if pose is None:
                gmap.reject("no pose at the pair's capture time")
            else:
                # a frame that measured no altitude is laid at the map's estimate (``fuse``)
                az, at = pose.heading_deg + self.stereo.mount_yaw_deg, max(job.t, pose.t)
                if fuse(gmap, res.ground, pose, az, at, self.stereo.depth_range_m[1]) is None:
                    self.ground_frames += 1

    def status(self, now: float) -> dict[str, Any]:
        est = self.estimate
        src = self.source.status()
        out: dict[str, Any] = {
            **self.base_status(),
            "stereo_camera": self.stereo.name,
            "rule": self.cfg.geometric.rule,
            "size": list(self.size),
            "source": {"open": src.open, "fps": src.fps, "frames": src.frames, "error": src.error},
            "skipped": dict(self.skipped),
            "last": None,
        }
        if est is not None:
            v = est.verdict
            out["last"] = {
                "age_s": now - est.t,
                "safe": v.safe,
                "reason": v.reason,
                "altitude_m": v.altitude_m if math.isfinite(v.altitude_m) else None,
                "centre_px": list(v.centre_px),
                "radius_px": v.radius_px,
                "outer_radius_px": v.outer_radius_px,
                "in_mask_share": v.in_mask_share,
                "protrusion_share": v.protrusion_share,
                "site_safety": est.site_safety if math.isfinite(est.site_safety) else None,
                "site_frames": est.site_frames,
            }
        return out
