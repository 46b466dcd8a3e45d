"""Closed loop on unmarked ground: terrain renderer -> candidates -> tracker -> policy -> vehicle.

The marked-pad simulator's loop (``touchdownd.sim.runner``) for the
unmarked-ground landing (``touchdownd.policy.unmarked``), over a terrain
model (``touchdownd.sim.terrain_world``). Time is simulated; runs are
seeded and repeatable.

Clocks: physics 100 Hz; the gimbal camera at ``frame_hz`` (10 Hz, rendered
at 640x480, tracked every frame); the classifier on every
``classify_every``-th frame while searching (its safe mask: the shipped
model with its post-processing, or ``oracle``: the rendered labels); the
depth camera at ``depth_hz`` (15 Hz) from the site descent on (the D455 at
848x480, fixed to the frame and looking down; the simulated vehicle flies
level, so gravity is the optical axis), ``depth_descent_hz`` (5 Hz) on the way
down to the check window: only the functional altitude is read there; the
policy at the control rate.

A candidate picked in a classifier frame is tracked from that frame on; its
tracked point becomes a ``Detection`` (the record the marked-pad path uses)
whose ``pixel_size`` is the candidate's inscribed disc, scaled as the
tracker's similarity scales, and ``touchdownd.observe`` turns it into the
policy's Observation. The depth verdicts' functional altitude is the
policy's altitude. Not modelled yet (the marked simulator has them):
latency between capture and decision, wind, gimbal jitter, bad frames.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from touchdownd.config import Config
from touchdownd.geometry import fov_deg
from touchdownd.observe import observe
from touchdownd.perception.candidates import CandidateRule, find_candidates
from touchdownd.perception.geometric import GeometricCheck
from touchdownd.perception.track import CameraView, GroundTracker
from touchdownd.policy.machine import Cameras, Context
from touchdownd.policy.unmarked import TerrainInputs, UnmarkedContext, UnmarkedState, step
from touchdownd.records import Detection, GeometricEstimate, Mode, Telemetry
from touchdownd.sim.render import CameraPose
from touchdownd.sim.terrain_world import TerrainWorld, Touchdown
from touchdownd.sim.vehicle import Vehicle, VehicleParams, Wind, WindParams

PHYSICS_DT = 0.01
FRAME_SIZE = (640, 480)
DEPTH_SIZE = (848, 480)


@dataclass(frozen=True)
class UnmarkedStart:
    """Where a run begins (simulator metres, x east, y north, z up; deg)."""

    x: float
    y: float
    z: float
    heading_deg: float
    gimbal_tilt_deg: float = -45.0


@dataclass
class UnmarkedResult:
    """One run: how it ended, the truth where it set down (if it did), what it went through."""

    outcome: str  # "landed", "gave_up" or "timeout"
    reason: str
    touchdown: Touchdown | None
    time_s: float
    modes: list[str]
    candidates_picked: int
    rejections: int
    wall_s: float
    changes: list[str] = field(default_factory=list)


def run_unmarked(
    world: TerrainWorld,
    cfg: Config,
    start: UnmarkedStart,
    seed: int,
    camera_name: str = "h20t-wide",
    oracle: bool = True,
    time_limit_s: float = 240.0,
    frame_hz: float = 10.0,
    classify_every: int = 4,
    depth_hz: float = 15.0,
    depth_descent_hz: float = 5.0,
) -> UnmarkedResult:
    """Fly one seeded unmarked landing from ``start`` (module docstring)."""
    wall0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    cam = cfg.cameras[camera_name]
    stereo = cfg.stereo_cameras["d455"]
    imager = cfg.cameras[stereo.imager]
    u = cfg.policy.unmarked
    ctx = UnmarkedContext(Context(cfg.policy, Cameras.single(cam)), u, cfg.geometric)
    rule = CandidateRule(u.need_radius_m, u.max_range_m, u.min_depression_deg, u.exclude_deg)
    clf: Any = None
    post: Any = None
    if not oracle:
        from touchdownd.perception.classifier import FrameDecider, PostProcessing, TerrainClassifier

        clf, post = TerrainClassifier(None, threads=1), FrameDecider(PostProcessing())
    veh = Vehicle(
        VehicleParams(),
        Wind(WindParams(), np.random.default_rng(seed + 13)),
        x=start.x,
        y=start.y,
        z=start.z,
        heading_deg=start.heading_deg,
        ground_m=world.ground_m,
    )
    veh.gimbal.pan_deg, veh.gimbal.tilt_deg = 0.0, start.gimbal_tilt_deg
    veh.source = cam.name
    state = UnmarkedState.initial(0.0, cam.name, 1.0)
    tracker = GroundTracker(cam)
    check = GeometricCheck(cfg.geometric, stereo, imager, DEPTH_SIZE)
    inputs = TerrainInputs()
    det: tuple[Detection, Telemetry] | None = None
    tracked_id = checked_id = 0
    size0 = 0.0
    scale = 1.0
    seq = 0
    t = 0.0
    next_frame = next_depth = next_ctrl = 0.0
    ctrl_dt = 1.0 / cfg.policy.control_rate_hz
    modes = [state.mode.value]
    changes: list[str] = []
    displacement = np.zeros(3)
    frames_since = 0
    outcome, reason = "timeout", f"no landing within {time_limit_s:g} s"
    gave_up_t: float | None = None
    pending_frame: tuple[np.ndarray, CameraView] | None = None  # the newest classified frame
    hfov = fov_deg(cam, 1.0)[0]

    def telemetry(now: float) -> Telemetry:
        return Telemetry(
            t=now,
            gimbal_pan_deg=veh.gimbal.pan_deg,
            gimbal_tilt_deg=veh.gimbal.tilt_deg,
            zoom=1.0,
            source=cam.name,
            heading_deg=veh.heading_deg,
            landed=veh.landed,
            altitude_m=veh.z,
            yaw_rate_deg_s=veh.yaw_rate_deg_s,
            roll_deg=0.0,
            pitch_deg=0.0,
        )

    while t < time_limit_s:
        if t >= next_frame - 1e-9 and not veh.landed:
            next_frame += 1.0 / frame_hz
            cx, cy, cz = veh.camera_position()
            pose = CameraPose(cx, cy, cz, veh.heading_deg + veh.gimbal.pan_deg, veh.gimbal.tilt_deg)
            view = world.gimbal_view(cam, 1.0, pose, FRAME_SIZE, rng)
            tel = telemetry(t)
            cv = CameraView(1.0, tel.gimbal_pan_deg, tel.gimbal_tilt_deg, tel.heading_deg)
            seq += 1
            frames_since += 1
            searching = state.mode in (Mode.STATIC_SEARCH, Mode.SEARCH_DOWN, Mode.SEARCH_UP)
            if searching and frames_since >= classify_every:
                frames_since = 0
                if clf is None:
                    safe = view.safe & view.ground
                else:
                    _, _, safe = post(clf.predict(view.grey))
                found = find_candidates(safe, FRAME_SIZE, cam, 1.0, tel.gimbal_pan_deg, tel.gimbal_tilt_deg, rule)
                inputs = replace(inputs, candidates=tuple(found), candidates_t=t)
                pending_frame = (view.grey, cv)
            if state.candidate_id != tracked_id and state.candidate is not None and pending_frame is not None:
                tracked_id = state.candidate_id
                c = state.candidate
                grey0, cv0 = pending_frame
                det = None
                if tracker.start(grey0, (c.u, c.v), cv0):
                    size0 = 2.0 * c.rho_deg / hfov
                    scale = 1.0
                    pt = tracker.update(view.grey, cv) if grey0 is not view.grey else tracker.point
                    if pt is not None:
                        det = (_detection(t, seq, cam.name, pt, size0), tel)
            elif tracker.point is not None and state.candidate is not None:
                pt = tracker.update(view.grey, cv)
                if pt is not None:
                    scale *= tracker.last_scale
                    det = (_detection(t, seq, cam.name, pt, min(1.0, size0 * scale)), tel)
        if state.mode in (Mode.SITE_DESCENT, Mode.SITE_CHECK) and t >= next_depth - 1e-9 and not veh.landed:
            # from now (+=, from a start long past, would render a burst to catch up)
            next_depth = t + 1.0 / (depth_hz if state.mode is Mode.SITE_CHECK else depth_descent_hz)
            if state.check_id != checked_id:
                checked_id = state.check_id
                check.reset()
            pair = world.depth_pair(stereo, imager, veh.x, veh.y, veh.z, veh.heading_deg, DEPTH_SIZE, rng)
            verdict, _, _ = check(pair.first.grey, pair.second, np.array([0.0, 0.0, 1.0]))
            est = GeometricEstimate(
                t, seq, stereo.name, DEPTH_SIZE, cfg.geometric.rule, verdict, check.window.safety, check.window.frames
            )
            inputs = replace(inputs, geometric=est, altitude_m=verdict.altitude_m, altitude_t=t)
        if t >= next_ctrl - 1e-9:
            next_ctrl += ctrl_dt
            now_tel = telemetry(t)
            obs = (
                observe(det[0], det[1], now_tel, cam)
                if det is not None and tracker.point is not None
                else observe(None, None, now_tel, None)
            )
            inputs = replace(inputs, displacement_ned_m=tuple(float(v) for v in displacement))
            state, cmd, change = step(state, obs, inputs, t, ctx)
            if change is not None:
                modes.append(change.mode.value)
                changes.append(f"{t:7.2f} s {change.previous.value} -> {change.mode.value}: {change.reason}")
                if change.mode is Mode.STATIC_SEARCH:
                    tracker = GroundTracker(cam)
                    det = None
            veh.apply(cmd)
            if state.mode is Mode.GAVE_UP and gave_up_t is None:
                gave_up_t = t
            if state.mode is Mode.LANDED:
                outcome, reason = "landed", "autopilot reports landed"
                break
        if gave_up_t is not None and t - gave_up_t > 1.0:
            outcome, reason = "gave_up", changes[-1] if changes else "gave up"
            break
        if veh.landed and state.mode is not Mode.COMMIT and state.mode is not Mode.LANDED:
            outcome, reason = "landed", f"touched the ground in {state.mode.value} (not a commit)"
            break
        veh.step(PHYSICS_DT, (1.0, 1.0), 1.0)
        # NED displacement: north, east, down
        displacement += np.array([veh.velocity[1], veh.velocity[0], -veh.velocity[2]]) * PHYSICS_DT
        t += PHYSICS_DT
    touchdown = None
    if veh.landed and veh.touchdown_velocity is not None:
        touchdown = world.touchdown(veh.x, veh.y, veh.z, veh.touchdown_velocity, cfg)
    return UnmarkedResult(
        outcome=outcome,
        reason=reason,
        touchdown=touchdown,
        time_s=round(t, 2),
        modes=modes,
        candidates_picked=state.candidate_id,
        rejections=state.rejections,
        wall_s=time.perf_counter() - wall0,
        changes=changes,
    )


def _detection(t: float, seq: int, source: str, pt: tuple[float, float], pixel_size: float) -> Detection:
    return Detection(
        t, seq, source, FRAME_SIZE, "site", (float(pt[0]), float(pt[1])), float(pixel_size), 0.0, (), 100.0
    )
