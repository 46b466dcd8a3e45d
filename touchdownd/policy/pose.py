"""The source's earlier pose-based policy (§3.5.3), flown as a baseline against the angle-only landing.

**Simulator only.** It steers by the marker's 6-DoF pose, whose orientation is ambiguous
(SPEC.md §3): that is what it is here to show. ``touchdownd bench landing --policy pose`` and
``touchdownd demo --policy pose`` fly it; the daemon has no way to select it.

Its input (``PoseInputs``) is the pose's "where am I relative to the pad": the camera's
position in the pad frame (``PadPose.chosen.camera_m``), turned into the vehicle's heading
frame by the pad's heading *as the same pose gives it* (the pad's forward axis, through the
gimbal's attitude at capture, projected on the level). A solution flip mirrors the position
(SPEC.md §3, Eq. 10-11), so the vehicle is steered toward the mirrored pad: the failure the
source saw in its Figs. 28-29.

Phases (the source's, from search on; our scenarios start airborne, so no take-off):

* search: the angle-only policy's search commands and timers (``machine.command``,
  ``machine.search_timers``), so that both look for the pad alike, with its last fix remembered
  for a search after a loss; not its glimpses (a detection not fit to aim by ends the angle-only
  search): -> approach on a fresh pose;
* approach: P-control on the pose's horizontal offset (``pose.gain_per_s``, at most
  ``pose.max_speed_m_s``), none inside the dead zone (``pose.dead_zone_m``), altitude held; the
  gimbal tracks the pad by its pixel offset and the vehicle yaws toward the gimbal's pan
  (the source: yaw and tilt from the normalized pixel position); within
  ``pose.look_down_within_deg`` of the nadir the gimbal looks straight down. -> yaw alignment
  when the pose puts the pad inside the dead zone;
* yaw alignment: turn to the pad's heading from the pose (``align.yaw_gain``,
  ``align.heading_modulo_deg``), holding position as in approach; -> descent within
  ``pose.yaw_dead_zone_deg``;
* descent: down at ``descent.up_m_s`` while correcting position as in approach, the gimbal
  down; -> commit at or below ``pose.commit_height_m`` (the pose's height) inside the dead zone
  (below that height outside it: hold the height and correct);
* commit -> landed: the angle-only policy's (the autopilot's landing).

A pose or a detection more than ``recovery.detection_hold_s`` old steers nothing (zero
velocity and yaw; the gimbal still in approach, straight down in yaw alignment and descent):
stale data is no data. No detection, or no pose, for ``recovery.detection_lost_s`` in approach,
yaw alignment or descent: back to static search (the source does not say what its policy did). The
angle-only policy's zoom control keeps the pad's size in range (``machine.zoom_auto``). The
commands pass the same clamps (``machine.clamp``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from touchdownd.geometry import camera_to_heading, wrap_deg
from touchdownd.policy import machine
from touchdownd.policy.machine import Context, PolicyState
from touchdownd.records import Command, GimbalControl, GimbalSetpoint, Mode, ModeChange, Observation, PadPose, Telemetry

TRACKING = (Mode.APPROACH, Mode.YAW_ALIGNMENT, Mode.DESCENT)


@dataclass(frozen=True)
class PoseInputs:
    """What the baseline reads from the newest pose at ``t`` (s).

    ``capture_t``: the pose's frame's capture time (s). ``forward_m``, ``right_m``: where the
    pose puts the pad relative to the camera, in the vehicle's heading frame now (m).
    ``height_m``: the camera's height above the pad plane (m; the same in both solutions).
    ``yaw_deg``: the pad's forward axis from the vehicle's heading now, clockwise (deg).
    ``seq``: the frame's.
    """

    t: float
    capture_t: float
    seq: int
    forward_m: float
    right_m: float
    height_m: float
    yaw_deg: float

    @property
    def planar_m(self) -> float:
        return math.hypot(self.forward_m, self.right_m)


def pose_inputs(pose: PadPose, at_capture: Telemetry, now: Telemetry) -> PoseInputs | None:
    """The baseline's input from ``pose`` and the telemetry at its frame's capture and now (None:
    no heading reported, or the pad's forward axis is vertical in the pose)."""
    if not (math.isfinite(at_capture.heading_deg) and math.isfinite(now.heading_deg)):
        return None
    R = pose.chosen.matrix()  # the pad's axes (right, forward, up) in the camera frame
    forward_axis = camera_to_heading(at_capture.gimbal_pan_deg, at_capture.gimbal_tilt_deg) @ R[:, 1]
    if math.hypot(forward_axis[0], forward_axis[1]) < 1e-6:
        return None
    yaw_capture = math.degrees(math.atan2(forward_axis[1], forward_axis[0]))
    yaw = wrap_deg(yaw_capture - (now.heading_deg - at_capture.heading_deg))
    right_c, forward_c, up_c = pose.chosen.camera_m
    # the pad from the camera, in the pad's (right, forward) axes, turned by the pad's heading
    a = math.radians(yaw)
    f, r = -forward_c, -right_c
    fwd = f * math.cos(a) - r * math.sin(a)
    right = f * math.sin(a) + r * math.cos(a)
    return PoseInputs(now.t, pose.t, pose.seq, fwd, right, up_c, yaw)


def _angle(v: float) -> GimbalSetpoint:
    return GimbalSetpoint(GimbalControl.ANGLE, v)


def _rate(v: float) -> GimbalSetpoint:
    return GimbalSetpoint(GimbalControl.RATE, v)


def fresh(inputs: PoseInputs | None, now: float, ctx: Context) -> bool:
    """A pose recent enough to steer by (``recovery.detection_hold_s``)."""
    return inputs is not None and now - inputs.capture_t <= ctx.policy.recovery.detection_hold_s


def _horizontal(inputs: PoseInputs, ctx: Context) -> tuple[float, float]:
    """(forward, right) m/s toward the pad as the pose has it: P-control, nothing in the dead zone."""
    pc = ctx.policy.pose
    d = inputs.planar_m
    if d <= pc.dead_zone_m:
        return 0.0, 0.0
    k = pc.gain_per_s
    f, r = k * inputs.forward_m, k * inputs.right_m
    speed = math.hypot(f, r)
    if speed > pc.max_speed_m_s:
        f, r = f * pc.max_speed_m_s / speed, r * pc.max_speed_m_s / speed
    return f, r


def _transition(
    state: PolicyState, obs: Observation, inputs: PoseInputs | None, now: float, ctx: Context, lost: bool
) -> tuple[Mode, str] | None:
    m = state.mode
    pc = ctx.policy.pose
    ok = fresh(inputs, now, ctx) and inputs is not None and inputs.capture_t >= state.mode_since - 1e-9
    if m is Mode.LANDED:
        return None
    if m is Mode.COMMIT:
        return (Mode.LANDED, "autopilot reports landed") if obs.landed else None
    if m in machine.SEARCH_MODES:
        if ok:
            return Mode.APPROACH, "pad pose"
        return machine.search_timers(state, obs, now, ctx)
    if lost:
        return Mode.STATIC_SEARCH, f"no detection or no pose for {ctx.policy.recovery.detection_lost_s:g} s"
    if not ok:
        return None
    assert inputs is not None
    if m is Mode.APPROACH and inputs.planar_m <= pc.dead_zone_m:
        return Mode.YAW_ALIGNMENT, f"pose: pad within {pc.dead_zone_m:g} m"
    if m is Mode.YAW_ALIGNMENT and abs(machine.heading_error_deg(inputs.yaw_deg, ctx)) < pc.yaw_dead_zone_deg:
        return Mode.DESCENT, f"pose: heading within {pc.yaw_dead_zone_deg:g} deg"
    if m is Mode.DESCENT and inputs.height_m <= pc.commit_height_m and inputs.planar_m <= pc.dead_zone_m:
        return Mode.COMMIT, f"pose: {inputs.height_m:.2f} m above the pad"
    return None


def _command(
    state: PolicyState, obs: Observation, inputs: PoseInputs | None, now: float, ctx: Context
) -> tuple[Command, PolicyState]:
    m = state.mode
    if m not in TRACKING:  # search, commit, landed: the angle-only policy's commands (clamped there)
        state, cmd = machine.command(state, obs, now, ctx)
        return cmd, state
    cmd = Command(t=now, mode=m)
    down = {"pan": _angle(0.0), "tilt": _angle(-90.0)}
    if not (fresh(inputs, now, ctx) and machine.fresh_detection(obs, ctx)):
        # stale: hold still, the gimbal as it is (looking down where the mode looks down)
        return replace(cmd, **(down if m is not Mode.APPROACH else {"pan": _rate(0.0), "tilt": _rate(0.0)})), state
    assert inputs is not None
    p = ctx.policy
    zoom, source = machine.zoom_auto(obs, state, ctx)
    if source is not None:
        state = replace(state, source=source)
    forward, right = _horizontal(inputs, ctx)
    if m is Mode.APPROACH:
        if machine.off_nadir_deg(obs) < p.pose.look_down_within_deg:
            gimbal: dict[str, GimbalSetpoint] = down
            yaw = 0.0
        else:
            gimbal = machine.tracking_rates(obs, ctx)
            yaw = p.aim.drone_yaw_gain * obs.pad_pan_deg
        return replace(
            cmd, forward_m_s=forward, right_m_s=right, yaw_rate_deg_s=yaw, zoom=zoom, source=source, **gimbal
        ), state
    if source is None:
        zoom = machine.capped_zoom(zoom, obs, state, ctx)
    if m is Mode.YAW_ALIGNMENT:
        yaw = p.align.yaw_gain * machine.heading_error_deg(inputs.yaw_deg, ctx)
        return replace(
            cmd, forward_m_s=forward, right_m_s=right, yaw_rate_deg_s=yaw, zoom=zoom, source=source, **down
        ), state
    up = p.descent.up_m_s if inputs.height_m > p.pose.commit_height_m else 0.0
    return replace(cmd, forward_m_s=forward, right_m_s=right, up_m_s=up, zoom=zoom, source=source, **down), state


def step(
    state: PolicyState, obs: Observation, inputs: PoseInputs | None, now: float, ctx: Context
) -> tuple[PolicyState, Command, ModeChange | None]:
    """Advance the baseline to ``now`` (s) with the latest observation and pose inputs (None: no
    pose yet). Returns the new state, the clamped command, and the mode change (or None)."""
    last_seen = state.last_seen_t
    if obs.detected and obs.detection_t > last_seen:
        last_seen = obs.detection_t
    last_pose = state.last_pose_t
    if inputs is not None and inputs.capture_t > last_pose:
        last_pose = inputs.capture_t
    window = ctx.policy.recovery.detection_lost_s
    # a detection that keeps coming without a usable pose must not hover for ever either
    lost = now - last_seen > window or now - last_pose > window
    state = replace(state, last_seen_t=last_seen, last_pose_t=last_pose)
    if machine.fresh_detection(obs, ctx):
        state = machine.remember_fix(state, obs)
    change: ModeChange | None = None
    nxt = _transition(state, obs, inputs, now, ctx, lost)
    if nxt is not None:
        mode, reason = nxt
        change = ModeChange(t=now, previous=state.mode, mode=mode, reason=reason)
        state = machine.enter(state, mode, now)
    cmd, state = _command(state, obs, inputs, now, ctx)
    if state.mode in TRACKING:
        cmd = machine.clamp_for(cmd, state, ctx)
    return state, cmd, change
