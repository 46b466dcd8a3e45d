"""The control tick: supervisor first, then (maybe) the policy, then setpoints.

Ordering inside one tick is the safety argument: the supervisor's decision is
taken on this tick's telemetry before the policy runs; its stopping actions
(zero velocity, the fallback mode) go out before any reply or report; and a
STOP decision sends nothing at all (not even a zero setpoint), so a pilot's
mode change is never overridden. Nothing here arms, takes off, or changes
mode except the hand-over mode at engage, LAND at commit, and the configured
fallback after a fault, each confirmed from the heartbeat by the supervisor
(resent while unconfirmed; a failure is reported and the vehicle held).

``daemon.commit: precland``: from the policy's alignment over the pad on
(``STREAM_MODES``), while the supervisor keeps the vehicle ours (ENGAGED, not
STOP) and the autopilot is set up (ArduPilot's PLND_ENABLED/PLND_TYPE read
1/1; PX4's LTEST_SENS_ROT 2), each fresh pad detection goes out once as
LANDING_TARGET (``touchdownd.precland``), after the tick's setpoint. The
same decisions that stop setpoints stop it: a pilot's mode (STOP), stale
telemetry or any fault (HOLDING), the landing, the daemon's end. The commit
is ArduPilot's LAND; on PX4 it is PRECLAND (DO_SET_MODE) when PX4's
landing_target_estimator echoed an estimate within ``PX4_TARGET_FRESH_S``,
else the plain LAND, said by STATUSTEXT either way.

Unmarked ground (an engage with ``Pending.terrain``: NAV_LAND param3 -1,
the socket's ``"terrain": true``): the policy is
``touchdownd.policy.unmarked``; its inputs come from the classify loop
(candidates, the tracked point: ``touchdownd.daemon.classify``) and the
geometric loop (the newest estimate: the functional altitude, the clearance,
the site window, reset at each new check), the displacement from the
autopilot's local position since the engagement. Each tick tells the
classify loop what the policy needs (classified frames while it searches,
the picked candidate tracked from then on). Refused at engage when either
loop is not configured or its worker is not running; a dead worker of
either while engaged is a fault like a dead detector. When the policy gives
up, the supervisor holds still, then hands over to the fallback mode
(``mark_gave_up``): it never lands blind. STATUSTEXT says each pick, each
verdict with its figure and the final decision (the mode changes' reasons).

Clock: ``time.monotonic`` (s) for everything decided on.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import replace
from typing import Any

import numpy as np

from touchdownd.config import Config
from touchdownd.daemon.classify import ClassifyLoop
from touchdownd.daemon.commands import CommandIntake, Pending
from touchdownd.daemon.detection import DetectLoop
from touchdownd.daemon.geometric import GeometricLoop
from touchdownd.daemon.recorder import Recorder
from touchdownd.daemon.supervisor import (
    Action,
    Engagement,
    Health,
    Limits,
    SupervisorState,
    engage_refusal,
    mark_committed,
    mark_fault,
    mark_gave_up,
    supervise,
)
from touchdownd.flightlog import FlightLog, json_ready
from touchdownd.geometry import lens_step
from touchdownd.groundmap.altitude import functional_altitude
from touchdownd.groundmap.candidates import level_discs
from touchdownd.groundmap.explore import ExploreRule, explore_target
from touchdownd.groundmap.grid import SNAPSHOT_EVERY_S, GroundMap, MapPose, snapshot
from touchdownd.groundmap.votes import fuse_classified, vetted
from touchdownd.observe import observe, telemetry_at
from touchdownd.policy import unmarked
from touchdownd.policy.machine import SEARCH_MODES, Cameras, Context, PolicyState, step
from touchdownd.precland import (
    PX4_LTEST_SENS_ROT,
    PX4_PRECLAND,
    PX4_TARGET_FRESH_S,
    PX4_TARGET_HZ,
    STREAM_MODES,
    LandingTarget,
    landing_target,
)
from touchdownd.records import Command, Mode, Observation, Telemetry
from touchdownd.vehicle import mavlink as mv
from touchdownd.vehicle.port import Vehicle, VehicleState

log = logging.getLogger("touchdownd")

POSITIONS_KEPT = 200  # ticks of positions remembered (10 s at 20 Hz)
PAD_SWITCH_S = 15.0  # an engage naming another pad waits this long for its detector to start


class Controller:
    """Owns the engagement: supervisor and policy state, setpoints, the flight log."""

    def __init__(
        self,
        cfg: Config,
        vehicle: Vehicle,
        detect: DetectLoop,
        intake: CommandIntake,
        recorder: Recorder,
        clock: Callable[[], float],
        say: Callable[[str, int], Awaitable[None]],
        errors: deque[str],
        classify: ClassifyLoop | None = None,
        geometric: GeometricLoop | None = None,
    ) -> None:
        self.cfg = cfg
        self.classify = classify
        self.geometric = geometric
        self.vehicle = vehicle
        self.detect = detect
        self.intake = intake
        self.recorder = recorder
        self.clock = clock
        self.say = say
        self.errors = errors
        self.limits: Limits = cfg.daemon.safety
        self.model = cfg.cameras[cfg.daemon.camera.model]
        self.ctx = Context(cfg.policy, Cameras.single(self.model))
        self.sup = SupervisorState()
        self.policy: PolicyState | unmarked.UnmarkedState | None = None
        # the unmarked-ground landing (module docstring)
        self.uctx = unmarked.UnmarkedContext(self.ctx, cfg.policy.unmarked, cfg.geometric)
        self.terrain = False  # this engagement lands on unmarked ground
        self.origin_ned: tuple[float, float, float] = (math.nan, math.nan, math.nan)
        self.displacement: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.picked = 0  # the policy's last pick number seen
        self.checked = 0  # its last check number seen
        self._track_seq = -1  # the classified frame the last pick came from
        self.last_inputs: unmarked.TerrainInputs | None = None
        # the unmarked landing's level discs from the ground map (vectors north, east m; when)
        self.shifts: tuple[tuple[float, float], ...] = ()
        self.explore: tuple[float, float] | None = None  # the search's exploration vector (m, north, east)
        self.explore_t = -math.inf
        self.shifts_t = -math.inf
        self._shift_frames = -1  # the map's depth frames when the shifts were last found
        self._snapshot_t = -math.inf
        # the vehicle's positions (t, north, east, down), to place a classified frame at its capture
        self._positions: deque[tuple[float, float, float, float]] = deque(maxlen=POSITIONS_KEPT)
        self._voted_seq = -1  # the classified frame last voted into the map
        self._ground_down = math.nan  # the ground (NED down, m) that frame's rays were cut with
        self._vetted: tuple[int, tuple[Any, ...]] = (-1, ())  # (its frame, its candidates the map kept)
        self.history: deque[Telemetry] = deque(maxlen=200)  # ~10 s at 20 Hz, to pair frames with telemetry
        self.engage_reply: Callable[..., Any] | None = None
        self.parked: tuple[Pending, float] | None = None  # an engage waiting for its pad's detector (deadline)
        self.log: FlightLog | None = None
        self.last_command: Command | None = None
        self.last_obs: Observation | None = None
        self.land_sent = False
        self.released = True
        self.zoom_sent: float | None = None
        self.zoom_est = cfg.daemon.camera.fixed_zoom  # the lens's zoom as far as we know
        self.zoom_est_t = clock()
        self.ticks = 0
        self.tick_gap_s = 0.0  # s between the starts of the last two ticks (set by the daemon's loop)
        # precision landing (daemon.commit: precland)
        self.precland = cfg.daemon.commit == "precland"
        self.plnd_params: dict[str, int | None] = {}  # the autopilot's PLND_ENABLED/PLND_TYPE as last read
        self.plnd_commit: bool | None = None  # this engagement's commit: True precland, False plain, None not yet
        self.lt_seq = -1  # the frame of the last LANDING_TARGET sent
        self.lt_sent = 0
        self.last_lt: LandingTarget | None = None
        self._param_task: asyncio.Task[None] | None = None

    # ------------------------------------------------------------ what we know
    def telemetry(self, vs: VehicleState, now: float) -> Telemetry:
        dm = self.cfg.daemon.camera
        zoom = dm.fixed_zoom
        if dm.zoom_control:
            if now - vs.zoom_t <= self.limits.gimbal_timeout_s and math.isfinite(vs.zoom):
                zoom = self.zoom_est = vs.zoom
            else:
                # no zoom report: the lens is assumed to move toward the last
                # command at its rated speed (zoom_rate_per_s, a factor per second)
                zoom = self.zoom_est = lens_step(
                    self.zoom_est, self.zoom_sent, self.model.zoom_rate_per_s, now - self.zoom_est_t
                )
            self.zoom_est_t = now
        return Telemetry(
            t=now,
            gimbal_pan_deg=vs.gimbal_pan_deg,
            gimbal_tilt_deg=vs.gimbal_tilt_deg,
            zoom=zoom,
            source=self.model.name,
            heading_deg=vs.heading_deg,
            flight_mode=vs.flight_mode,
            armed=vs.armed,
            landed=not vs.in_air,
            altitude_m=vs.altitude_m,
            yaw_rate_deg_s=vs.yaw_rate_deg_s,
            roll_deg=vs.roll_deg,
            pitch_deg=vs.pitch_deg,
        )

    def health(self, vs: VehicleState, now: float) -> Health:
        return Health(
            t=now,
            # fresh = the attitude *and* the heartbeat (the mode) within telemetry_timeout_s
            telemetry_t=min(vs.t, vs.heartbeat_t),
            heartbeat_t=vs.heartbeat_t,
            flight_mode=vs.flight_mode,
            armed=vs.armed,
            in_air=vs.in_air,
            north_m=vs.north_m,
            east_m=vs.east_m,
            altitude_m=vs.altitude_m,
            battery_pct=vs.battery_pct,
            worker_alive=self.workers_alive(),
            # frames that fail validation do not count: a camera sending only
            # wrong-sized or corrupt frames is a lost camera
            camera_frame_t=self.detect.last_valid_frame_t,
            mode_refused_t=vs.mode_refused_t,
            land_refused_t=vs.land_refused_t,
            refusal=vs.refusal,
            link_overloaded=self.vehicle.overloaded(now),
            tick_gap_s=self.tick_gap_s,
        )

    def workers_alive(self) -> bool:
        """The workers this engagement needs are running: the detector's for a pad, the
        classifier's and the geometric check's for unmarked ground."""
        if not self.terrain:
            return self.detect.alive
        return bool(
            self.classify is not None and self.classify.alive and self.geometric is not None and self.geometric.alive
        )

    def terrain_refusal(self, running: bool = False) -> str | None:
        """Why an unmarked-ground engage cannot be taken (None: it can): the classifier or the
        depth source not configured; with ``running``, also their workers not running."""
        if self.classify is None:
            return "no classifier configured (daemon.classifier.enabled)"
        if self.geometric is None:
            return "no depth source configured (daemon.geometric.enabled)"
        if running and not self.classify.alive:
            return "classifier worker not running"
        if running and not self.geometric.alive:
            return "geometric worker not running"
        return None

    def at(self, t: float) -> Telemetry | None:
        """The recorded telemetry interpolated to ``t`` (s, a frame's capture time;
        ``touchdownd.observe.telemetry_at``: nearest-before lagged a moving gimbal
        by up to one tick)."""
        return telemetry_at(self.history, t)

    def can_observe(self, tel: Telemetry, now: float, vs: VehicleState) -> bool:
        """A detection can be turned into angles now: the gimbal attitude is fresh (within
        ``gimbal_timeout_s``) and the heading known. Otherwise the policy sees nothing."""
        return now - vs.gimbal_t <= self.limits.gimbal_timeout_s and math.isfinite(tel.heading_deg)

    def observation(self, tel: Telemetry, now: float, vs: VehicleState) -> Observation:
        det = self.detect.detection
        if not self.can_observe(tel, now, vs):
            last = det.t if det is not None else -math.inf
            return Observation.nothing(now, tel, last)
        return replace(observe(det, self.detect.detection_at, tel, self.model), glimpse_t=self.detect.glimpse_t)

    def record(self, rec: Any) -> None:
        if self.log is not None:
            self.log.write(rec)

    # ------------------------------------------------------------ requests
    async def _next_request(self, now: float, health: Health) -> Pending | None:
        """This tick's request: an abort first; an engage naming another pad is
        parked (answered "in progress") while the detect loop loads that pad."""
        if self.parked is not None:
            p, deadline = self.parked
            abort = self.intake.take(now, engages=False)
            if abort is not None or p.cancelled:
                self.parked = None
                await _maybe_await(p.reply(False, "aborted while loading the pad", True, True))
                return abort
            if self.detect.ready_for(p.pad):
                self.parked = None
                return p
            if now > deadline:
                self.parked = None
                why = f"engage failed: the detector for pad {p.pad} did not start within {PAD_SWITCH_S:g} s"
                await _maybe_await(p.reply(False, why, True, True))
                await self.say(why, 4)
            return None
        p = self.intake.take(now)
        if p is not None and p.terrain and self.sup.engagement is Engagement.IDLE:
            why = self.terrain_refusal(running=True)
            if why is not None:
                await _maybe_await(p.reply(False, why, True))
                await self.say(f"engage refused: unmarked ground: {why}", 4)
                return None
            return p
        if p is None or p.request.kind != "engage" or p.terrain or p.pad == self.detect.pad:
            return p
        if self.sup.engagement is not Engagement.IDLE:
            return p  # the supervisor answers (already engaged, holding)
        why = engage_refusal(replace(health, worker_alive=True), self.limits)
        if why is not None:
            await _maybe_await(p.reply(False, why, True))
            await self.say(f"engage refused: {why}", 4)
            return None
        self.detect.want_pad(p.pad)
        self.parked = (p, now + PAD_SWITCH_S)
        await _maybe_await(p.reply(True, f"loading pad {p.pad}", False))
        return None

    # ------------------------------------------------------------ the tick
    async def tick(self) -> None:
        """One control period: supervisor, then (maybe) policy and setpoints.

        Never raises: an exception inside the tick is logged, reported, and the vehicle, if
        ours, held (zero velocity, then the fallback) from the next tick on."""
        now = self.clock()
        try:
            await self._tick(now)
        except Exception as e:
            log.exception("control tick failed")
            why = f"internal error in the control tick: {type(e).__name__}: {e}"
            self.errors.append(why)
            if self.sup.engagement is not Engagement.IDLE:
                self.sup = mark_fault(self.sup, now, why)
                await self._zero()
            await self.say(why, 2)
        self.ticks += 1

    async def _reports(self, now: float) -> None:
        """What the vehicle link has to report (a receive task restarted): STATUSTEXT and flight log."""
        for text in self.vehicle.drain_reports():
            self.errors.append(text)
            await self.say(text, 3)
            if self.log is not None:
                self.log.write_raw({"type": "link_report", "t": now, "text": text})

    async def _tick(self, now: float) -> None:
        vs = self.vehicle.state()
        tel = self.telemetry(vs, now)
        self.history.append(tel)
        health = self.health(vs, now)
        pending = await self._next_request(now, health)
        req = pending.request if pending is not None else None
        was = self.sup.engagement
        self.sup, dec = supervise(self.sup, health, now, self.limits, req)
        if was is Engagement.IDLE and self.sup.engagement is not Engagement.IDLE and pending is not None:
            self.terrain = pending.terrain  # this engagement's kind, before anything starts
        # 1. the safety actions first
        if dec.action is Action.STOP:
            if dec.release_gimbal and not self.released:
                await self._release()
        elif dec.action is Action.ZERO:
            await self._zero()
        if dec.set_mode is not None:
            await self._set_mode(dec.set_mode)
        if dec.land:
            await self._land()
        if dec.engaged_now:
            self._start_engagement(now)  # ready before anyone is told "engaged"
            self.check_precland_soon()  # parameters may have changed since the last look (off the tick)
        # 2. answers and reports
        if pending is not None and dec.answer is not None:
            ok, reason = dec.answer
            # an accepted engage that still waits for the hand-over mode is answered again when it shows
            waiting = ok and pending.request.kind == "engage" and self.sup.engagement is Engagement.ENGAGING
            await _maybe_await(pending.reply(ok, reason, not waiting))
            if not ok:
                await self.say(f"{pending.request.kind} refused: {reason}", 4)
            if waiting:
                self.engage_reply = pending.reply
        for e in dec.events:
            await self.say(
                e, 6 if not any(w in e for w in ("fault", "aborted", "failed", "refused", "not confirmed")) else 4
            )
        if dec.engaged_now:
            if self.engage_reply is not None:
                await _maybe_await(self.engage_reply(True, "engaged", True))
                self.engage_reply = None
        if was is Engagement.ENGAGING and self.sup.engagement is Engagement.IDLE and self.engage_reply is not None:
            await _maybe_await(self.engage_reply(False, self.sup.reason, True, True))
            self.engage_reply = None
        if self.sup.engagement is Engagement.HOLDING and self.log is None:
            self._start_log(now)  # a late hand-over mode: held without an engagement log yet
        if self.sup.engagement is Engagement.IDLE and was is not Engagement.IDLE:
            self._end_engagement()
        # 3. the policy, only when the supervisor allows it
        if dec.action is Action.POLICY and isinstance(self.policy, unmarked.UnmarkedState):
            await self._terrain_tick(tel, now, vs)
        elif dec.action is Action.POLICY and isinstance(self.policy, PolicyState):
            obs = self.observation(tel, now, vs)
            self.policy, cmd, change = step(self.policy, obs, now, self.ctx)
            self.last_obs, self.last_command = obs, cmd
            if change is not None:
                await self.say(f"{change.mode.value} ({change.reason})", 6)
            await self._execute(cmd, vs, now)
            if self.log is not None:
                self.log.write(tel)
                self.log.write(obs)
                self.log.write(cmd)
                if change is not None:
                    self.log.write(change)
        elif self.log is not None and dec.action is Action.ZERO:
            self.log.write(tel)
        # 4. precision landing: after the setpoint, while the vehicle is ours and the policy descends or has committed
        if self._streaming(dec.action):
            await self._landing_target(now, vs)
        await self._reports(now)

    # ------------------------------------------------------------ unmarked ground
    def terrain_inputs(self, vs: VehicleState, now: float) -> unmarked.TerrainInputs:
        """What the unmarked policy reads this tick besides the tracked point (module docstring)."""
        assert self.classify is not None and self.geometric is not None
        here = (vs.north_m, vs.east_m, -vs.altitude_m)
        if all(math.isfinite(v) for v in here):
            if not all(math.isfinite(v) for v in self.origin_ned):
                self.origin_ned = here
            self.displacement = tuple(a - b for a, b in zip(here, self.origin_ned, strict=True))  # type: ignore[assignment]
        site, est = self.classify, self.geometric.estimate
        self._find_shifts(vs, now)
        candidates = self._map_votes(vs)
        alt, alt_t, clear, measured = math.nan, -math.inf, math.nan, True
        if est is not None and math.isfinite(est.verdict.altitude_m):
            alt, alt_t, clear = est.verdict.altitude_m, est.t, est.verdict.clearance_m
        elif self.policy is not None and self.policy.mode in unmarked.DEPTH_MODES:
            # no depth reading: the map's altitude, conservatively (``functional_altitude``), as of
            # this tick's position
            fa = functional_altitude(self.geometric.ground_map, math.nan, *here)
            if fa is not None and math.isfinite(vs.t):
                alt, alt_t, measured = fa.altitude_m, vs.t, fa.measured
        return unmarked.TerrainInputs(
            candidates=candidates,
            candidates_t=site.candidates_t,
            geometric=est,
            altitude_m=alt,
            altitude_t=alt_t,
            clearance_m=clear,
            displacement_ned_m=self.displacement,
            shifts_ne_m=self.shifts,
            shifts_t=self.shifts_t,
            explore_ne_m=self.explore,
            explore_t=self.explore_t,
            altitude_measured=measured,
        )

    def _position_at(self, t: float) -> tuple[float, float, float] | None:
        """(north, east, down) of the vehicle at the tick nearest ``t`` (s), or None when none is
        within the ground map's ``max_pose_age_s``."""
        if not self._positions:
            return None
        at = min(self._positions, key=lambda p: abs(p[0] - t))
        gm = self.geometric.ground_map if self.geometric is not None else None
        limit = gm.cfg.max_pose_age_s if gm is not None else 0.25
        return at[1:] if abs(at[0] - t) <= limit else None

    def _map_votes(self, vs: VehicleState) -> tuple[Any, ...]:
        """Vote the newest classified frame into the ground map (once), and return its candidates
        less those the map's fused votes call unsafe (``touchdownd.groundmap.votes``); a frame
        that cannot be placed (no position at its capture) is counted in the map's rejections and
        its candidates are handed on unvetted (the approach and the check still judge them)."""
        assert self.classify is not None and self.geometric is not None
        site, gmap = self.classify, self.geometric.ground_map
        here = (vs.north_m, vs.east_m, -vs.altitude_m)
        if all(math.isfinite(v) for v in here) and (not self._positions or vs.t > self._positions[-1][0]):
            self._positions.append((vs.t, *here))
        if gmap is None or site.classified is None:
            return site.candidates
        est, tel = site.classified
        pos = self._position_at(est.t)
        if est.seq != self._voted_seq:
            self._voted_seq = est.seq
            if pos is None:
                gmap.reject("no position at the classified frame's capture")
            else:
                g = est.grid_size
                share = np.asarray(est.grid, np.float32).reshape(g, g) / 100.0
                pose = MapPose(est.t, *pos, tel.heading_deg, tel.roll_deg, tel.pitch_deg, tel.gimbal_pan_deg,
                               tel.gimbal_tilt_deg)  # fmt: skip
                zoom = tel.zoom if math.isfinite(tel.zoom) else 1.0
                ground, _ = fuse_classified(gmap, share, self.model, zoom, est.frame_size, pose, est.t)
                self._ground_down = -ground.ground_up_m
                self._explore_from(vs, est.t)
        if site.candidates_seq != self._vetted[0]:
            kept = site.candidates
            if pos is not None and est.seq == site.candidates_seq and math.isfinite(self._ground_down):
                p_min, max_range = self.cfg.policy.unmarked.map_min_p_safe, self.cfg.policy.unmarked.max_range_m
                kept = vetted(gmap, est.t, pos, tel.heading_deg, self._ground_down, site.candidates, p_min, max_range)
            self._vetted = (site.candidates_seq, kept)
        return self._vetted[1]

    def _explore_from(self, vs: VehicleState, now: float) -> None:
        """Where the search should look next (``touchdownd.groundmap.explore``), from the vehicle's
        position now, within ``explore_radius_m`` of where the engagement began; None without a
        position."""
        assert self.geometric is not None and self.geometric.ground_map is not None
        u = self.cfg.policy.unmarked
        self.explore, self.explore_t = None, now
        if not all(math.isfinite(v) for v in (vs.north_m, vs.east_m, *self.origin_ned[:2])):
            return
        rule = ExploreRule(radius_m=u.explore_radius_m)
        target = explore_target(self.geometric.ground_map, now, (vs.north_m, vs.east_m), self.origin_ned[:2], rule)
        self.explore = None if target is None else (target.north_m, target.east_m)

    def _find_shifts(self, vs: VehicleState, now: float) -> None:
        """The ground map (made at the first finite position of the engagement) and, while the
        depth camera runs and a depth frame was fused since, the level discs a failed check may
        shift to (``touchdownd.groundmap.candidates.level_discs``, from the vehicle's position now)."""
        assert self.geometric is not None
        gm = self.geometric
        if gm.ground_map is None and math.isfinite(vs.north_m) and math.isfinite(vs.east_m):
            gm.ground_map = GroundMap.around(vs.north_m, vs.east_m)
        mode = self.policy.mode if self.policy is not None else None
        u = self.cfg.policy.unmarked
        if gm.ground_map is None or mode not in unmarked.DEPTH_MODES or gm.ground_frames == self._shift_frames:
            return
        if not (math.isfinite(vs.north_m) and math.isfinite(vs.east_m)) or u.shift_max_m <= 0:
            return
        self._shift_frames = gm.ground_frames
        here = (vs.north_m, vs.east_m)
        self.shifts = tuple(level_discs(gm.ground_map, now, here, u.shift_max_m, min_m=unmarked.SHIFT_MIN_M))
        self.shifts_t = now

    def map_status(self, now: float) -> dict[str, Any] | None:
        """The status socket's ``ground_map``: the map's summary (cells known, safe, with depth,
        frames used and rejected), the nearest level disc (m north, east from the vehicle) and its age."""
        gm = self.geometric.ground_map if self.geometric is not None else None
        if gm is None:
            return None
        best = self.shifts[0] if self.shifts else None
        return {
            **gm.summary(now),
            "depth_frames": self.geometric.ground_frames if self.geometric is not None else 0,
            "nearest_level_ne_m": None if best is None else [round(best[0], 2), round(best[1], 2)],
            "level_discs": len(self.shifts),
            "level_age_s": now - self.shifts_t if math.isfinite(self.shifts_t) else None,
            "explore_ne_m": None if self.explore is None else [round(self.explore[0], 2), round(self.explore[1], 2)],
        }

    def terrain_observation(self, tel: Telemetry, now: float, vs: VehicleState) -> Observation:
        """The tracked point as the policy's Observation (nothing on a stale gimbal or heading)."""
        assert self.classify is not None
        det, at_frame = self.classify.point, self.classify.point_tel
        last = self.policy.pad.last_seen_t if isinstance(self.policy, unmarked.UnmarkedState) else -math.inf
        if not self.can_observe(tel, now, vs):
            return Observation.nothing(now, tel, last)
        return observe(det, at_frame, tel, self.model)

    async def _terrain_tick(self, tel: Telemetry, now: float, vs: VehicleState) -> None:
        """One step of the unmarked policy, then tell the loops what it needs next."""
        assert isinstance(self.policy, unmarked.UnmarkedState)
        assert self.classify is not None and self.geometric is not None
        obs = self.terrain_observation(tel, now, vs)
        inputs = self.terrain_inputs(vs, now)
        seq = self.classify.candidates_seq  # the frame this tick's candidates came from
        self.policy, cmd, change = unmarked.step(self.policy, obs, inputs, now, self.uctx)
        st = self.policy
        self.last_obs, self.last_command, self.last_inputs = obs, cmd, inputs
        if st.candidate_id != self.picked:
            self.picked, self._track_seq = st.candidate_id, seq
        tracked = st.candidate is not None and st.mode in unmarked.TRACK_MODES
        track = (st.candidate_id, self._track_seq, st.candidate) if tracked else None
        self.classify.want(st.mode in SEARCH_MODES, track)
        if st.check_id != self.checked:
            self.checked = st.check_id
            self.geometric.reset_window()
        if st.mode is Mode.GAVE_UP and change is not None:
            self.sup = mark_gave_up(self.sup, now, change.reason)
        if change is not None:
            await self.say(f"{change.mode.value} ({change.reason})", 4 if change.mode is Mode.GAVE_UP else 6)
        await self._execute(cmd, vs, now)
        if self.log is not None:
            self.log.write(tel)
            self.log.write(obs)
            self.log.write_raw({"type": "terrain_inputs", "t": now, **json_ready(inputs)})
            self.log.write(cmd)
            if change is not None:
                self.log.write(change)
            gmap = self.geometric.ground_map
            if gmap is not None and now - self._snapshot_t >= SNAPSHOT_EVERY_S:
                self._snapshot_t = now
                origin = [v if math.isfinite(v) else None for v in self.origin_ned]
                self.log.write_raw({**snapshot(gmap, now), "engaged_origin_ned_m": origin})

    # ------------------------------------------------------------ precision landing
    @property
    def precland_ready(self) -> bool:
        """The autopilot is set up for our LANDING_TARGETs at the last look: ArduPilot said
        PLND_ENABLED 1 and PLND_TYPE 1 (MAVLink); PX4 said LTEST_SENS_ROT 2, the sensor mounting
        (yaw 90) under which its landing_target_estimator reads our body-frame angles as we mean them."""
        p = self.plnd_params
        if "LTEST_SENS_ROT" in p:
            return p["LTEST_SENS_ROT"] == PX4_LTEST_SENS_ROT
        return p.get("PLND_ENABLED") == 1 and p.get("PLND_TYPE") == 1

    def precland_words(self) -> str:
        """The autopilot's precland parameters, in words ("?" = no answer)."""
        return ", ".join(f"{k}={'?' if v is None else v}" for k, v in self.plnd_params.items()) or "not read yet"

    async def check_precland(self) -> None:
        """Read PLND_ENABLED (and, when 1, PLND_TYPE: ArduPilot hides it otherwise) and say when a
        precland commit will not be possible. Slow (a missing answer takes MAVSDK's ~3 s): never on the tick."""
        if not self.precland:
            return
        got: dict[str, int | None]
        if self.vehicle.state().autopilot == "px4":
            got = {"LTEST_SENS_ROT": await self.vehicle.param_int("LTEST_SENS_ROT")}
            self.plnd_params = got
            if self.precland_ready:  # its estimate, echoed: the evidence a PRECLAND commit needs
                await self.vehicle.request_stream("LANDING_TARGET", PX4_TARGET_HZ)
            else:
                await self.say(
                    f"precland: PX4 not set up ({self.precland_words()}; needs landing_target_estimator "
                    "with LTEST_SENS_ROT=2): the commit will be a plain LAND",
                    4,
                )
            return
        got = {"PLND_ENABLED": await self.vehicle.param_int("PLND_ENABLED")}
        if got["PLND_ENABLED"] == 1:
            got["PLND_TYPE"] = await self.vehicle.param_int("PLND_TYPE")
        self.plnd_params = got
        if not self.precland_ready:
            await self.say(
                f"precland: autopilot not set up ({self.precland_words()}; needs PLND_ENABLED=1, PLND_TYPE=1): "
                "the commit will be a plain LAND",
                4,
            )

    def check_precland_soon(self) -> None:
        """Start ``check_precland`` in the background (one at a time; errors are reported, never raised)."""
        if not self.precland or (self._param_task is not None and not self._param_task.done()):
            return

        async def run() -> None:
            try:
                await self.check_precland()
            except Exception as e:
                self.errors.append(f"precland parameters: {e}")
                log.error("precland parameters: %s", e)

        self._param_task = asyncio.create_task(run(), name="precland-params")

    async def stop_background(self) -> None:
        """End a parameter read still under way (the daemon is stopping)."""
        t = self._param_task
        if t is not None and not t.done():
            t.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t

    def _streaming(self, action: Action) -> bool:
        if not self.precland or self.policy is None or self.plnd_commit is False:
            return False
        if self.sup.engagement is not Engagement.ENGAGED or action is Action.STOP:
            return False
        return self.policy.mode.value in STREAM_MODES and self.precland_ready

    async def _landing_target(self, now: float, vs: VehicleState) -> None:
        """The freshest detection, once, as LANDING_TARGET; nothing for a stale one or a stale gimbal."""
        if now - vs.gimbal_t > self.limits.gimbal_timeout_s:
            return
        lt = landing_target(
            self.detect.detection,
            self.detect.detection_at,
            self.model,
            now,
            self.cfg.policy.recovery.detection_hold_s,
            self.lt_seq,
        )
        if lt is None:
            return
        self.lt_seq = lt.seq
        try:
            await self.vehicle.landing_target(lt.capture_t, lt.angle_x_rad, lt.angle_y_rad)
        except Exception as e:
            self.errors.append(f"landing target: {e}")
            log.error("landing target failed: %s", e)
            return
        self.lt_sent += 1
        self.last_lt = lt
        if self.log is not None:
            self.log.write_raw(
                {
                    "type": "landing_target",
                    "t": now,
                    "capture_t": lt.capture_t,
                    "age_s": lt.age_s,
                    "seq": lt.seq,
                    "angle_x_deg": math.degrees(lt.angle_x_rad),
                    "angle_y_deg": math.degrees(lt.angle_y_rad),
                }
            )

    # ------------------------------------------------------------ output
    async def _zero(self) -> None:
        try:
            await self.vehicle.send_velocity(0.0, 0.0, 0.0, 0.0)
        except Exception as e:
            self.errors.append(f"zero setpoint: {e}")
            log.error("zero setpoint failed: %s", e)

    async def _widest_view(self) -> None:
        """The autopilot's precision landing steers by the pad to the last metre: zoom fully out at
        the commit, so that the pad (and its nested markers, lower down) stays in view while the
        vehicle descends and drifts. On PX4 SITL a commit at zoom 1.96 lost the pad over the image's
        edge 3.2 m up (the vehicle drifted 0.7 m on PX4's estimate) and PRECLAND landed blind."""
        if not self.cfg.daemon.camera.zoom_control:
            return
        try:  # after LAND/PRECLAND went out: a failure is reported, it never holds the landing
            await self._zoom_to(self.model.zoom_min)
        except Exception as e:
            self.errors.append(f"zoom: {e}")
            log.error("zoom out at the commit failed: %s", e)

    async def _zoom_to(self, z: float) -> None:
        """Ask the lens for zoom factor ``z`` unless it was the last one asked for."""
        if self.zoom_sent is None or abs(z - self.zoom_sent) > 1e-3:
            await self.vehicle.send_zoom(z)
            self.zoom_sent = z

    async def _set_mode(self, mode: str) -> None:
        await self._ask(f"ask for {mode}", lambda: self.vehicle.set_mode(mode))

    async def _land(self) -> None:
        await self._ask("send LAND", self.vehicle.land)

    async def _ask(self, what: str, send: Callable[[], Awaitable[None]]) -> None:
        """Send a mode request; an error is reported and the vehicle is held still (the supervisor retries)."""
        try:
            await send()
        except Exception as e:
            await self._zero()
            why = f"cannot {what}: {e}"
            self.errors.append(why)
            await self.say(why, 3)

    async def _execute(self, cmd: Command, vs: VehicleState, now: float) -> None:
        if cmd.land or cmd.mode is Mode.COMMIT:
            if self.land_sent:
                self.sup = mark_committed(self.sup, self.limits, now)
                return
            self.land_sent = True
            mode = ""  # the autopilot's LAND (NAV_LAND); PX4's precision landing is a mode of its own
            if self.precland:
                px4 = vs.autopilot == "px4"
                echoed = now - vs.autopilot_target_t <= PX4_TARGET_FRESH_S
                self.plnd_commit = self.precland_ready and (echoed or not px4)
                if self.plnd_commit and px4:
                    mode = PX4_PRECLAND
                    await self.say("commit: PRECLAND on PX4's landing target estimate (LANDING_TARGET)", 6)
                elif self.plnd_commit:
                    await self.say("commit: LAND with the autopilot's precision landing (LANDING_TARGET)", 6)
                elif px4 and self.precland_ready:
                    await self.say(
                        f"commit: plain LAND, PX4 reported no landing target estimate for {PX4_TARGET_FRESH_S:g} s "
                        "(is landing_target_estimator started?)",
                        4,
                    )
                else:
                    await self.say(
                        f"commit: plain LAND, precland not set up on the autopilot ({self.precland_words()})", 4
                    )
            self.sup = mark_committed(self.sup, self.limits, now, mode)
            if mode:
                await self._set_mode(mode)
            else:
                await self._land()
            if self.plnd_commit:
                await self._widest_view()
            return
        if cmd.mode is Mode.LANDED:
            return
        await self.vehicle.send_velocity(cmd.forward_m_s, cmd.right_m_s, cmd.up_m_s, cmd.yaw_rate_deg_s)
        pan = vs.gimbal_pan_deg if math.isfinite(vs.gimbal_pan_deg) else 0.0
        tilt = vs.gimbal_tilt_deg if math.isfinite(vs.gimbal_tilt_deg) else -45.0
        target = mv.gimbal_target(cmd.pan, cmd.tilt, pan, tilt)
        if target is not None:
            await self.vehicle.send_gimbal(target)
            self.released = False
        if cmd.zoom is not None and self.cfg.daemon.camera.zoom_control:
            await self._zoom_to(min(max(cmd.zoom, self.model.zoom_min), self.model.zoom_max))

    # ------------------------------------------------------------ engagement
    def _start_engagement(self, now: float) -> None:
        zoom = self.cfg.daemon.camera.fixed_zoom if not self.cfg.daemon.camera.zoom_control else None
        if self.terrain:
            assert self.classify is not None and self.geometric is not None
            self.policy = unmarked.UnmarkedState.initial(now, self.model.name, zoom)
            self.origin_ned, self.displacement = (math.nan, math.nan, math.nan), (0.0, 0.0, 0.0)
            self.picked = self.checked = 0
            self._track_seq = -1
            self.classify.begin_site(self.at)
            self.geometric.reset_window()
            # a new map for each landing, made at the first position (``_find_shifts``)
            self.geometric.ground_map, self.geometric.ground_frames = None, 0
            self.shifts, self.shifts_t, self._shift_frames, self._snapshot_t = (), -math.inf, -1, -math.inf
            self._positions.clear()
            self._voted_seq, self._vetted, self._ground_down = -1, (-1, ()), math.nan
            self.explore, self.explore_t = None, -math.inf
            self.detect.paused = True  # no pad to look for: its CPU is the classifier's
        else:
            self.policy = PolicyState.initial(now, self.model.name, zoom)
        self.land_sent = False
        self.plnd_commit = None
        self.lt_seq = -1
        self.detect.reset()
        if self.log is None:
            self._start_log(now)
        if self.log is not None:
            self.log.write_raw(
                {
                    "type": "policy_start",
                    "t": now,
                    **({"policy": "unmarked"} if self.terrain else {}),
                    "source": self.model.name,
                    "zoom": zoom,
                    "cameras": [self.model.name],
                }
            )

    def _start_log(self, now: float) -> None:
        try:
            self.log = self.recorder.open(
                {
                    "kind": "daemon",
                    "pad": None if self.terrain else self.detect.pad,
                    "terrain": self.terrain,
                    "camera": self.model.name,
                    "connection": self.cfg.daemon.connection,
                }
            )
        except OSError as e:
            self.errors.append(f"flight recorder: {e}")
            self.log = None

    def _end_engagement(self) -> None:
        if self.log is not None:
            self.log.write_raw({"type": "end", "t": self.clock(), "reason": self.sup.reason})
            self.log.close()
            self.log = None
        self.policy = None
        if self.terrain and self.classify is not None:
            self.classify.end_site()
        self.detect.paused = False
        self.terrain = False

    async def _release(self) -> None:
        with contextlib.suppress(Exception):
            await self.vehicle.release_gimbal()
        self.released = True

    async def shutdown(self) -> None:
        """SIGTERM: stop, hand an owned vehicle to the fallback mode (confirmed, bounded), release the gimbal."""
        if self.sup.engagement is Engagement.IDLE:
            return
        lim = self.limits
        vs = self.vehicle.state()
        mine = vs.flight_mode in self.sup.modes
        landing = self.sup.committed and self.sup.request is None  # LAND confirmed: let it land
        if mine and not landing:
            await self._zero()
        words = "vehicle handed back"
        if mine and not landing and lim.fallback_mode:
            end = self.clock() + lim.mode_confirm_s
            next_ask = self.clock()
            while self.vehicle.state().flight_mode != lim.fallback_mode and self.clock() < end:
                if self.clock() >= next_ask:
                    await self._set_mode(lim.fallback_mode)
                    next_ask = self.clock() + lim.mode_retry_s
                await self._zero()
                await asyncio.sleep(0.05)
            now_mode = self.vehicle.state().flight_mode
            if now_mode == lim.fallback_mode:
                words = f"vehicle handed back ({lim.fallback_mode} confirmed)"
            else:
                words = f"{lim.fallback_mode} NOT confirmed within {lim.mode_confirm_s:g} s (vehicle in {now_mode})"
        await self._release()
        await self.say(f"stopped: daemon shutting down; {words}", 4)
        self.sup = replace(self.sup, engagement=Engagement.IDLE, reason="daemon stopped")
        self._end_engagement()


async def _maybe_await(x: Any) -> None:
    if asyncio.iscoroutine(x) or isinstance(x, asyncio.Future):
        await x
