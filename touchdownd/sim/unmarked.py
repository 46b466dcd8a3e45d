"""Closed loop on unmarked ground: terrain renderer -> candidates -> tracker -> policy -> vehicle.

The marked-pad simulator's loop (``touchdownd.sim.runner``) for the
unmarked-ground landing (``touchdownd.policy.unmarked``), over a terrain
model (``touchdownd.sim.terrain_world``). Time is simulated; runs are
seeded and repeatable.

Clocks: physics 100 Hz; the gimbal camera at ``frame_hz`` (10 Hz, rendered
at 640x480, tracked every frame); the classifier on every
``classify_every``-th frame while searching (its safe mask: the shipped
model with its post-processing, or ``oracle``: the rendered labels); the
depth camera (the D455, fixed to the frame and looking down; the simulated
vehicle flies level, so gravity is the optical axis) at ``depth_hz`` (10 Hz,
848x480) in the site check, at ``depth_descent_hz`` (5 Hz) and 424x240 on
the way down to it, where only the functional altitude is read; the policy at
the control rate. Only frames something reads are rendered: while searching
the classifier's (640x480, every ``classify_every``-th), while tracking the
tracker's (rendered at 640x480 and area-resized to the 320x240 it tracks at,
as the daemon resizes the camera's frames).

A candidate picked in a classifier frame is tracked from that frame on; its
tracked point becomes a ``Detection`` (the record the marked-pad path uses)
whose ``pixel_size`` is the candidate's inscribed disc, scaled as the
tracker's similarity scales, and ``touchdownd.observe`` turns it into the
policy's Observation. The depth verdicts' functional altitude is the
policy's altitude.

Modelled as in the marked simulator: wind (``WindParams``) on the vehicle,
gimbal jitter (the rendered view is off the reported attitude by a normal
``gimbal_jitter_deg``), and latency: what a frame yields (candidates, the
tracked point, a depth verdict) reaches the policy ``latency_s`` after its
capture. Not modelled: bad frames, rolling shutter, the vehicle's tilt in
wind (it flies level).

With the model (``oracle=False``) the classifier's E2 history is reset
whenever the camera turned more than 1 deg between two classified frames
(``touchdownd.perception.site.HISTORY_STILL_DEG``): averaging maps of different ground is not evidence.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from touchdownd.config import Config
from touchdownd.flightlog import FlightLog, json_ready
from touchdownd.geometry import angles_of_direction, enu_to_heading, project_direction, rotate_heading
from touchdownd.groundmap.altitude import GroundHeight, functional_altitude
from touchdownd.groundmap.candidates import DiscRule, level_discs
from touchdownd.groundmap.candidates import candidates as map_candidates
from touchdownd.groundmap.depth import depth_ground, fuse
from touchdownd.groundmap.explore import ExploreRule, explore_target
from touchdownd.groundmap.grid import SNAPSHOT_EVERY_S, GroundMap, MapPose, snapshot
from touchdownd.groundmap.votes import fuse_classified, vetted
from touchdownd.observe import observe
from touchdownd.perception.candidates import Candidate, CandidateRule
from touchdownd.perception.geometric import GeometricCheck
from touchdownd.perception.overlay import draw_geometric, tint_safe
from touchdownd.perception.site import SiteTracker, to_track, track_size
from touchdownd.perception.track import CameraView
from touchdownd.policy.machine import SEARCH_MODES, Cameras, Context
from touchdownd.policy.unmarked import DEPTH_MODES, SHIFT_MIN_M, TerrainInputs, UnmarkedContext, UnmarkedState, step
from touchdownd.records import Detection, GeometricEstimate, Mode, ModeChange, Telemetry
from touchdownd.sim.render import CameraPose
from touchdownd.sim.runner import Annotator
from touchdownd.sim.terrain_world import TerrainWorld, Touchdown
from touchdownd.sim.vehicle import Vehicle, VehicleParams, Wind, WindParams

PHYSICS_DT = 0.01
FRAME_SIZE = (640, 480)
EXPLORE_EDGE_M = 15.0  # the search explores no nearer than this to the survey's edge (m)
TRACK_SIZE = track_size(FRAME_SIZE)  # the tracker's frames (320x240): the camera's at half resolution
DEPTH_SIZE = (848, 480)
DEPTH_DESCENT_SIZE = (424, 240)  # the D455's low mode: the descent reads only the functional altitude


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
    track_start_failures: int = 0  # candidates whose ground had too little texture to track
    explored_s: float = 0.0  # time the search flew toward the map's exploration target (s)
    altitude_from_map: dict[str, int] = field(default_factory=dict)  # depth frames without the camera's altitude
    untrackable: int = 0  # candidates of classified frames dropped for want of texture (never offered)
    track_losses: int = 0  # tracks lost after they began
    checks: list[dict[str, Any]] = field(default_factory=list)  # each check's verdict and the truth below
    picks: list[dict[str, Any]] = field(default_factory=list)  # each pick's ground and its truth
    mode_time_s: dict[str, float] = field(default_factory=dict)  # simulated seconds spent in each mode
    shifts: int = 0  # site shifts (a failed check moved to level ground the map held)
    ground_map: dict[str, Any] = field(default_factory=dict)  # the map's summary at the end
    path: list[tuple[float, float, float, float]] = field(default_factory=list)  # (t, x, y, z) every 0.5 s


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
    depth_hz: float = 10.0,
    depth_descent_hz: float = 5.0,
    latency_s: float = 0.0,
    wind: WindParams | None = None,
    gimbal_jitter_deg: float = 0.0,
    classifier: Any = None,
    out_dir: Path | None = None,
    video: bool = False,
    on_mode: Callable[[ModeChange], None] | None = None,
    ground_map: bool = False,
) -> UnmarkedResult:
    """Fly one seeded unmarked landing from ``start`` (module docstring). With ``out_dir`` it
    writes a run folder: ``flight.jsonl`` (the flight log), ``frames.png`` (the frame strip with
    the classifier's and the geometric check's overlays), ``track.png`` (the path over the
    terrain) and, with ``video``, ``camera.mp4``; ``on_mode`` hears each mode change.

    The ground map (``touchdownd.groundmap``) always runs: every classifier frame's votes and
    every depth frame's heights are fused, each frame's candidates are vetted by it, the level
    discs a failed check may shift to, the search's exploration vector and (where the depth camera
    has no reading) the functional altitude come from it. ``ground_map`` (experimental): the
    candidates are instead the map's own safe discs in view, each handed to the policy as a
    candidate of that frame."""
    wall0 = time.perf_counter()
    rec = _Recorder(out_dir, {"scenario": "unmarked", "seed": seed, "start": asdict(start)}, video, camera_name)
    rng = np.random.default_rng(seed)
    cam = cfg.cameras[camera_name]
    stereo = cfg.stereo_cameras["d455"]
    imager = cfg.cameras[stereo.imager]
    reach_m = stereo.depth_range_m[1]  # the depth camera's far range: drop-outs nearer are water
    u = cfg.policy.unmarked
    ctx = UnmarkedContext(Context(cfg.policy, Cameras.single(cam)), u, cfg.geometric)
    rule = CandidateRule.of(u)
    clf: Any = None
    post: Any = None
    if not oracle:
        from touchdownd.perception.classifier import FrameDecider, PostProcessing, TerrainClassifier

        clf = classifier if classifier is not None else TerrainClassifier(None, threads=1)
        post = FrameDecider(PostProcessing())
    jitter_rng = np.random.default_rng(seed + 5)
    veh = Vehicle(
        VehicleParams(),
        Wind(wind or WindParams(), np.random.default_rng(seed + 13)),
        x=start.x,
        y=start.y,
        z=start.z,
        heading_deg=start.heading_deg,
        ground_m=world.ground_m,
    )
    veh.gimbal.pan_deg, veh.gimbal.tilt_deg = 0.0, start.gimbal_tilt_deg
    veh.source = cam.name
    state = UnmarkedState.initial(0.0, cam.name, 1.0)
    site = SiteTracker(cam, rule, post.reset if post is not None else None)
    home_up = world.ground_m(start.x, start.y)  # the local frame's ground: what "altitude above home" is above
    gmap = GroundMap.around(start.y, start.x)
    disc = DiscRule(need_radius_m=u.need_radius_m)
    explore_rule = ExploreRule(radius_m=u.explore_radius_m)
    # the search explores surveyed ground only: past the survey's edge the renderer draws none,
    # and its unknown would draw the search on forever (a real camera would see ground there)
    surveyed = world.inside(EXPLORE_EDGE_M)
    check = GeometricCheck(cfg.geometric, stereo, imager, DEPTH_SIZE)
    altimeter = GeometricCheck(cfg.geometric, stereo, imager, DEPTH_DESCENT_SIZE)
    inputs = TerrainInputs()
    det: tuple[Detection, Telemetry] | None = None
    tracked_id = checked_id = 0
    seq = 0
    t = 0.0
    next_frame = next_depth = next_ctrl = 0.0
    ctrl_dt = 1.0 / cfg.policy.control_rate_hz
    modes = [state.mode.value]
    mode_time: dict[str, float] = {}
    mode_t0 = 0.0
    n_shifts = 0
    explored_s = 0.0  # time the search flew toward the map's exploration target
    altitude_sources: dict[str, int] = {}  # depth frames whose altitude came from the map, by source
    path: list[tuple[float, float, float, float]] = []
    changes: list[str] = []
    displacement = np.zeros(3)
    frames_since = 0
    checks: list[dict[str, Any]] = []
    picks: list[dict[str, Any]] = []  # each picked candidate's ground truth (``_pick_truth``)
    seen_from: dict[int, tuple[float, tuple[float, float, float]]] = {}  # classified frame -> (heading, camera)
    outcome, reason = "timeout", f"no landing within {time_limit_s:g} s"
    gave_up_t: float | None = None
    pending_seq: int | None = None  # the classified frame the policy's candidates came from
    # what frames yield, on its way to the policy: (visible at, kind, payload)
    pending: list[tuple[float, str, Any]] = []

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
            jit = jitter_rng.normal(0.0, gimbal_jitter_deg, 2) if gimbal_jitter_deg > 0 else np.zeros(2)
            pose = CameraPose(
                cx,
                cy,
                cz,
                veh.heading_deg + veh.gimbal.pan_deg + float(jit[0]),
                max(-90.0, veh.gimbal.tilt_deg + float(jit[1])),
            )
            tel = telemetry(t)
            cv = CameraView(1.0, tel.gimbal_pan_deg, tel.gimbal_tilt_deg, tel.heading_deg)
            seq += 1
            frames_since += 1
            classify = state.mode in SEARCH_MODES and frames_since >= classify_every
            starting = state.candidate_id != tracked_id and state.candidate is not None and pending_seq is not None
            tracking = starting or (site.tracking and state.candidate is not None)
            # only what is read is rendered: classifier frames at full size, tracking frames at half
            grey_track: np.ndarray | None = None
            if classify:
                frames_since = 0
                # a colour model sees the camera's colour (where the survey has it: else grey, which
                # the shipped pair's grey model takes and a colour-only model refuses, naming itself)
                colour = getattr(clf, "channels", 1) == 3 and world.renderer.model.colour is not None
                view = world.gimbal_view(cam, 1.0, pose, FRAME_SIZE, rng, colour)
                site.before_classify(cv)
                frame = view.colour if colour else view.grey
                safe = view.safe & view.ground if clf is None else post(clf.predict(frame))[2]
                # where the renderer has no ground (sky, and past the survey's edge, where a real
                # camera would see ground the survey does not hold) the classifier's output is
                # withheld: no candidate there, and no vote (a share of 0.5)
                rendered = _at_size(view.ground, safe.shape)
                found = site.classified(seq, view.grey, safe & rendered, cv)
                camera_enu = (cx, cy, cz - home_up)
                if not ground_map:
                    share = np.where(rendered, safe.astype(np.float32), np.float32(0.5))
                    ground = _fuse_votes(gmap, cam, tel, camera_enu, share, t)
                    here = (cy, cx, -(cz - home_up))
                    found = list(vetted(gmap, t, here, tel.heading_deg, -ground.ground_up_m, found, u.map_min_p_safe,
                                        u.max_range_m))  # fmt: skip
                else:
                    found = _map_candidates(gmap, disc, cam, tel, (cx, cy, cz - home_up), safe, t, rule)
                seen_from[seq] = (veh.heading_deg, veh.camera_position())
                seen_from.pop(seq - 8 * classify_every, None)
                rec.classified(t, state.mode, view.grey, safe, found)
                target = explore_target(gmap, t, (cy, cx), (start.y, start.x), explore_rule, surveyed)
                vec = None if target is None else (target.north_m, target.east_m)
                pending.append((t + latency_s, "explore", (vec, t)))
                grey_track = site.small(seq)
                pending.append((t + latency_s, "candidates", (tuple(found), t, seq)))
            elif tracking:
                # rendered at the camera's size and area-resized, as the daemon resizes the camera's
                # frames (and as the classified frame the track starts in was): a frame rendered at
                # the tracker's size aliases fine texture far away, and the tracker loses the ground
                grey_track = to_track(world.gimbal_view(cam, 1.0, pose, FRAME_SIZE, rng).grey, TRACK_SIZE)
                rec.tracked(t, state.mode, grey_track, det[0] if det is not None else None)
            if starting and grey_track is not None and pending_seq is not None:
                tracked_id = state.candidate_id
                c = state.candidate
                assert c is not None
                det = None
                d0 = site.start(pending_seq, (c.u, c.v), c.rho_deg, FRAME_SIZE, t, seq, cam.name, grey_track, cv)
                if d0 is not None:
                    pending.append((t + latency_s, "point", (tracked_id, d0, tel)))
            elif tracking and grey_track is not None and site.tracking:
                d1 = site.track_scaled(t, seq, cam.name, grey_track, cv, FRAME_SIZE)
                if d1 is not None:
                    pending.append((t + latency_s, "point", (tracked_id, d1, tel)))
        if state.mode in DEPTH_MODES and t >= next_depth - 1e-9 and not veh.landed:
            # from now (+=, from a start long past, would render a burst to catch up)
            next_depth = t + 1.0 / (depth_hz if state.mode is Mode.SITE_CHECK else depth_descent_hz)
            if state.check_id != checked_id:
                checked_id = state.check_id
                check.reset()
            if state.mode is Mode.SITE_CHECK:
                pair = world.depth_pair(stereo, imager, veh.x, veh.y, veh.z, veh.heading_deg, DEPTH_SIZE, rng)
                verdict, mask, drop = check(pair.first.grey, pair.second, np.array([0.0, 0.0, 1.0]))
                rec.checked(t, pair.first.grey, drop, mask, verdict, check.window.safety)
                est: GeometricEstimate | None = check.estimate(t, seq, stereo.name, verdict)
                used = check
            else:
                # on the way down only the functional altitude is read: the camera's low mode
                pair = world.depth_pair(stereo, imager, veh.x, veh.y, veh.z, veh.heading_deg, DEPTH_DESCENT_SIZE, rng)
                verdict, _, drop = altimeter(pair.first.grey, pair.second, np.array([0.0, 0.0, 1.0]))
                est = None
                used = altimeter
            here = (veh.y, veh.x, -(veh.z - home_up))  # the depth camera, local NED (north, east, down)
            ground = depth_ground(drop, used.intrinsics, DOWN, verdict.altitude_m)
            if ground is not None:
                fuse(gmap, ground, MapPose(t, *here, veh.heading_deg), veh.heading_deg, t, reach_m)
            level = tuple(level_discs(gmap, t, here[:2], u.shift_max_m, min_m=SHIFT_MIN_M)) if u.shift_max_m > 0 else ()
            # the depth camera's altitude, else the map's, conservatively (``functional_altitude``)
            fa = functional_altitude(gmap, verdict.altitude_m, *here)
            alt = fa.altitude_m if fa is not None else math.nan
            measured = fa is not None and fa.measured
            if fa is not None and not measured:
                altitude_sources[fa.source] = altitude_sources.get(fa.source, 0) + 1
            pending.append((t + latency_s, "depth", (est, (alt, measured), verdict.clearance_m, t, level)))
        while pending and pending[0][0] <= t + 1e-9:
            _, kind, payload = pending.pop(0)
            if kind == "candidates":
                found_t, cap_t, pending_seq = payload[0], payload[1], payload[2]
                inputs = replace(inputs, candidates=found_t, candidates_t=cap_t)
            elif kind == "explore":
                inputs = replace(inputs, explore_ne_m=payload[0], explore_t=payload[1])
            elif kind == "point":
                if payload[0] == tracked_id and site.tracking:  # not from a tracker dropped since
                    det = (payload[1], payload[2])
                    rec.write(det[0])
            else:
                est, (alt, measured), clear, cap_t, level = payload
                inputs = replace(inputs, altitude_m=alt, clearance_m=clear, altitude_t=cap_t, shifts_ne_m=level,
                                 shifts_t=cap_t, altitude_measured=measured)  # fmt: skip
                if est is not None:
                    inputs = replace(inputs, geometric=est)
                    rec.write(est)
        if t >= next_ctrl - 1e-9:
            next_ctrl += ctrl_dt
            now_tel = telemetry(t)
            obs = (
                observe(det[0], det[1], now_tel, cam)
                if det is not None and site.tracking
                else observe(None, None, now_tel, None)
            )
            inputs = replace(inputs, displacement_ned_m=tuple(float(v) for v in displacement))
            state, cmd, change = step(state, obs, inputs, t, ctx)
            rec.control(t, now_tel, obs, inputs, cmd, (veh.x, veh.y, veh.z))
            if state.mode in SEARCH_MODES and math.hypot(cmd.forward_m_s, cmd.right_m_s) > 0:
                explored_s += ctrl_dt
            rec.ground_map(t, gmap)
            if not path or t - path[-1][0] >= 0.5:
                path.append((round(t, 2), round(veh.x, 2), round(veh.y, 2), round(veh.z, 2)))
            if change is not None:
                mode_time[change.previous.value] = mode_time.get(change.previous.value, 0.0) + t - mode_t0
                mode_t0 = t
                n_shifts += change.mode is Mode.SITE_SHIFT
            if change is not None and state.candidate_id > len(picks) and state.candidate is not None:
                heading, camera = seen_from.get(pending_seq or -1, (veh.heading_deg, veh.camera_position()))
                pick = _pick_truth(world, cfg, heading, camera, state.candidate, t)
                # how much the map knew when the pick was made (cells of 0.5 m)
                summ = gmap.summary(t)
                pick["map_known"], pick["map_with_depth"] = summ["known"], summ["with_depth"]
                picks.append(pick)
            # (a site the tracker lost in the check is held: a change to the same mode, not a verdict)
            if change is not None and change.previous is Mode.SITE_CHECK and change.mode is not Mode.SITE_CHECK:
                # the truth under the vehicle where the check decided (the policy never sees it)
                td = world.touchdown(veh.x, veh.y, veh.z, (0.0, 0.0, 0.0))
                pick = picks[-1] if picks else {}
                checks.append(
                    {
                        "t": round(t, 2),
                        "verdict": change.mode.value,
                        "x_m": round(veh.x, 2),
                        "y_m": round(veh.y, 2),
                        "label_safe": td.label_safe,
                        "vehicle_safe": td.vehicle_safe,
                        # how far the check happened from the ground the candidate pointed at when picked
                        "from_pick_m": round(math.hypot(veh.x - pick["x_m"], veh.y - pick["y_m"]), 2)
                        if pick.get("x_m") is not None
                        else None,
                    }
                )
            if change is not None:
                rec.change(change)
                if on_mode is not None:
                    on_mode(change)
                modes.append(change.mode.value)
                changes.append(f"{t:7.2f} s {change.previous.value} -> {change.mode.value}: {change.reason}")
                if change.mode in (Mode.STATIC_SEARCH, Mode.SITE_REJECTED, Mode.GAVE_UP):
                    site.stop()
                    det = None
                    tracked_id = -1  # drops the old tracker's points still on their way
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
        touchdown = world.touchdown(veh.x, veh.y, veh.z, veh.touchdown_velocity)
    mode_time[state.mode.value] = mode_time.get(state.mode.value, 0.0) + t - mode_t0
    rec.close(world, checks, touchdown)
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
        track_start_failures=site.start_failures,
        untrackable=site.untrackable,
        track_losses=site.losses,
        checks=checks,
        picks=picks,
        mode_time_s={k: round(v, 2) for k, v in mode_time.items()},
        shifts=n_shifts,
        explored_s=round(explored_s, 2),
        altitude_from_map=altitude_sources,
        ground_map=gmap.summary(t),
        path=path,
    )


class _Recorder:
    """The run folder of one run (``run_unmarked``'s ``out_dir``); does nothing without one."""

    def __init__(self, out_dir: Path | None, meta: dict[str, Any], video: bool, camera: str) -> None:
        self.out_dir = out_dir
        self.log: FlightLog | None = None
        self.annot: Annotator | None = None
        self.path: list[tuple[float, float, float, float]] = []  # (t, x, y, z)
        self.force = True  # the next frame goes into the strip (a mode began)
        self.last_check_thumb = -math.inf
        self.last_snapshot = -math.inf
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            self.log = FlightLog(out_dir / "flight.jsonl", meta=meta)
            # what replay (touchdownd.replay) rebuilds the policy from
            self.log.write_raw(
                {
                    "type": "policy_start",
                    "t": 0.0,
                    "policy": "unmarked",
                    "source": camera,
                    "zoom": 1.0,
                    "cameras": [camera],
                }
            )
            self.annot = Annotator(out_dir / "camera.mp4" if video else None)

    def write(self, record: object) -> None:
        if self.log is not None:
            self.log.write(record)

    def control(
        self, t: float, tel: Telemetry, obs: Any, inputs: TerrainInputs, cmd: Any, xyz: tuple[float, float, float]
    ) -> None:
        if self.log is None:
            return
        self.log.write(tel)
        self.log.write(obs)
        self.log.write_raw({"type": "terrain_inputs", "t": t, **json_ready(inputs)})
        self.log.write(cmd)
        if not self.path or t - self.path[-1][0] >= 0.5:
            self.path.append((t, *xyz))
            self.log.write_raw({"type": "vehicle", "t": t, "x_m": xyz[0], "y_m": xyz[1], "z_m": xyz[2]})

    def ground_map(self, t: float, gmap: GroundMap) -> None:
        """The map's snapshot every ``SNAPSHOT_EVERY_S`` (the daemon's record and rate)."""
        if self.log is not None and t - self.last_snapshot >= SNAPSHOT_EVERY_S:
            self.last_snapshot = t
            self.log.write_raw(snapshot(gmap, t))

    def change(self, c: ModeChange) -> None:
        self.write(c)
        self.force = True

    def _thumb(self, vis: np.ndarray, label: str, t: float, det: Detection | None, force: bool = False) -> None:
        if self.annot is not None:
            self.annot.add_bgr(vis, label, t, det, self.force or force)
            self.force = False

    def classified(self, t: float, mode: Mode, grey: np.ndarray, safe: np.ndarray, found: list[Any]) -> None:
        if self.annot is None:
            return
        vis = tint_safe(grey, safe)
        h, w = grey.shape
        for i, c in enumerate(found):
            cv2.drawMarker(
                vis,
                (int(c.u * w / FRAME_SIZE[0]), int(c.v * h / FRAME_SIZE[1])),
                (255, 255, 0),
                cv2.MARKER_CROSS if i else cv2.MARKER_STAR,
                18 if i else 26,
                2,
            )
        self._thumb(vis, f"t={t:6.1f}s  {mode.value}  classifier: {len(found)} candidates", t, None)

    def tracked(self, t: float, mode: Mode, grey: np.ndarray, det: Detection | None) -> None:
        if self.annot is None or mode is Mode.SITE_CHECK:  # the check's frames show the check
            return
        vis = cv2.cvtColor(cv2.resize(grey, FRAME_SIZE, interpolation=cv2.INTER_LINEAR), cv2.COLOR_GRAY2BGR)
        self._thumb(vis, f"t={t:6.1f}s  {mode.value}  tracked site", t, det)

    def checked(
        self, t: float, first: np.ndarray, drop: np.ndarray, mask: np.ndarray, verdict: Any, safety: float
    ) -> None:
        if self.annot is None or not (self.force or t - self.last_check_thumb >= 1.0):
            return
        self.last_check_thumb = t
        vis = draw_geometric(first, drop, mask, verdict)
        shown = f"{safety:.2f}" if math.isfinite(safety) else "-"
        self._thumb(vis, f"t={t:6.1f}s  site_check  geometric: site safety {shown}", t, None, force=True)

    def close(self, world: TerrainWorld, checks: list[dict[str, Any]], touchdown: Touchdown | None) -> None:
        if self.out_dir is None:
            return
        if self.log is not None:
            self.log.close()
        if self.annot is not None:
            self.annot.strip(self.out_dir / "frames.png")
        if self.path:
            cv2.imwrite(str(self.out_dir / "track.png"), track_image(world, self.path, checks, touchdown))


def track_image(
    world: TerrainWorld,
    path: list[tuple[float, float, float, float]],
    checks: list[dict[str, Any]],
    touchdown: Touchdown | None,
    margin_m: float = 20.0,
    px_per_m: float = 4.0,
) -> np.ndarray:
    """The path seen from above over the terrain's grey (BGR): the vehicle's track (blue, lighter
    higher up), each check's spot (green: commit, red: rejected), the touchdown (a white ring)."""
    res = world.model.resolution_m
    xs = [p[1] for p in path] + [c["x_m"] for c in checks]
    ys = [p[2] for p in path] + [c["y_m"] for c in checks]
    h, w = world.model.shape
    c0 = max(0, int((min(xs) - margin_m) / res))
    c1 = min(w, int((max(xs) + margin_m) / res) + 1)
    r0 = max(0, int(-(max(ys) + margin_m) / res))
    r1 = min(h, int(-(min(ys) - margin_m) / res) + 1)
    grey = (np.clip(world.model.grey[r0:r1, c0:c1], 0, 1) * 255).astype(np.uint8)
    k = px_per_m * res
    img = cv2.cvtColor(cv2.resize(grey, None, fx=k, fy=k, interpolation=cv2.INTER_AREA), cv2.COLOR_GRAY2BGR)

    def px(x: float, y: float) -> tuple[int, int]:
        return int(round((x / res - c0) * k)), int(round((-y / res - r0) * k))

    zs = [p[3] for p in path]
    lo, hi = min(zs), max(zs)
    for a, b in zip(path, path[1:], strict=False):
        f = (b[3] - lo) / (hi - lo) if hi > lo else 0.0
        cv2.line(img, px(a[1], a[2]), px(b[1], b[2]), (255, int(80 + 150 * f), int(150 * f)), 2, cv2.LINE_AA)
    for c in checks:
        colour = (0, 220, 0) if c["verdict"] == Mode.COMMIT.value else (0, 0, 255)
        cv2.circle(img, px(c["x_m"], c["y_m"]), int(3 * px_per_m), colour, 2, cv2.LINE_AA)
    if touchdown is not None:
        cv2.circle(img, px(touchdown.x, touchdown.y), int(1.5 * px_per_m), (255, 255, 255), 2, cv2.LINE_AA)
    return img


MAP_GRID = 32  # the classifier mask is fused into the map as this many cells a side
DOWN = np.array([0.0, 0.0, 1.0])  # gravity in the depth camera's frame: the simulated vehicle flies level


def _at_size(mask: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """A boolean pixel mask at another mask's ``shape`` (rows, cols): a cell is set where most of
    what it covers is."""
    if mask.shape == shape:
        return mask
    return cv2.resize(mask.astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_AREA) > 0.5


def _fuse_votes(
    gmap: GroundMap, cam: Any, tel: Telemetry, camera_enu: tuple[float, float, float], safe: np.ndarray, t: float
) -> GroundHeight:
    """Fuse one classifier frame's safe mask or shares (0..1; taken at ``t`` from ``camera_enu``:
    x east, y north, z up above the start's ground) into the map (``touchdownd.groundmap.votes``);
    returns the ground its rays were cut with."""
    x, y, z = camera_enu
    grid = cv2.resize(safe.astype(np.float32), (MAP_GRID, MAP_GRID), interpolation=cv2.INTER_AREA)
    pose = MapPose(t, y, x, -z, tel.heading_deg, 0.0, 0.0, tel.gimbal_pan_deg, tel.gimbal_tilt_deg)
    ground, _ = fuse_classified(gmap, grid, cam, 1.0, FRAME_SIZE, pose, t)
    return ground


def _map_candidates(
    gmap: GroundMap,
    disc: DiscRule,
    cam: Any,
    tel: Telemetry,
    camera_enu: tuple[float, float, float],
    safe: np.ndarray,
    t: float,
    rule: CandidateRule,
) -> list[Candidate]:
    """Fuse one classifier frame (``safe``, taken at ``t`` from ``camera_enu``: x east, y north, z up
    above the start's ground) into the map, and return the map's candidates that lie in this frame
    as the frame's candidates (best first), for the policy and the tracker."""
    x, y, z = camera_enu
    ground = _fuse_votes(gmap, cam, tel, camera_enu, safe, t)
    found, _ = map_candidates(gmap, t, (y, x), disc)
    out: list[Candidate] = []
    for c in found:
        dn, de, dd = c.north_m - y, c.east_m - x, -ground.ground_up_m + z
        rng = math.sqrt(dn * dn + de * de + dd * dd)
        d = np.array([*enu_to_heading(de, dn, tel.heading_deg), dd]) / rng
        px = project_direction(d, FRAME_SIZE, cam, 1.0, tel.gimbal_pan_deg, tel.gimbal_tilt_deg)
        if px is None or not (0 <= px[0] < FRAME_SIZE[0] and 0 <= px[1] < FRAME_SIZE[1]):
            continue  # not in this frame: the tracker could not start on it
        ang = angles_of_direction(d, tel.gimbal_pan_deg, tel.gimbal_tilt_deg)
        if -ang.tilt < rule.min_depression_deg or rng > rule.max_range_m:
            continue
        out.append(
            Candidate(
                u=px[0],
                v=px[1],
                direction=(float(d[0]), float(d[1]), float(d[2])),
                pan_deg=ang.pan,
                tilt_deg=ang.tilt,
                rho_deg=math.degrees(math.atan2(c.radius_m, rng)),
                radius_bound_m=c.radius_m,
                area_share=0.0,
                score=c.score,
            )
        )
    return out[: rule.max_candidates]


def _pick_truth(
    world: TerrainWorld,
    cfg: Config,
    heading_deg: float,
    camera: tuple[float, float, float],
    cand: Any,
    t: float,
) -> dict[str, Any]:
    """Where a picked candidate's direction meets the ground (from the ``camera``'s position and the
    vehicle's heading when its frame was taken) and whether the
    footprint there is safe by the labels: the classifier's and the candidate rule's truth, apart
    from where the approach then went (the policy never sees it)."""
    ned = rotate_heading(np.array(cand.direction, float), -heading_deg)
    hit = world.ray_hit(camera, np.array([ned[1], ned[0], -ned[2]]), 400.0)
    out: dict[str, Any] = {"t": round(t, 2), "x_m": None, "y_m": None, "range_m": None, "label_safe": None}
    if hit is not None:
        td = world.touchdown(hit[0], hit[1], hit[2], (0.0, 0.0, 0.0))
        out.update(
            x_m=round(hit[0], 2),
            y_m=round(hit[1], 2),
            range_m=round(math.dist(camera, hit), 1),
            label_safe=td.label_safe,
            vehicle_safe=td.vehicle_safe,
        )
    return out
