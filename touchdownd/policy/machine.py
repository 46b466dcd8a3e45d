"""The marked-pad landing policy: Fig. 38 / Table 4 of the source method.

``step(state, observation, now, context) -> (state, command, mode_change)``
is a pure function: no clock, no I/O. The same call runs in the simulator,
the daemon and replay.

Modes and their commands are Table 4; transitions are Fig. 38 with the
timers and objectives of the author's flight code (``SPEC.md`` §2, §6):

* search: static search (2 s, then a 3 s pan scan against the spin: not in
  the source) -> search down (3.4 s; source 10 s) <-> search up (3.2 s;
  source 9.5 s), scan and sweep times x k (k = reference view / view now)
  at rates / k (a slowed sweep tilts in steps, ``search.stare_period_s``:
  not in the source); any search mode -> aim camera on detection. Static search
  restores the camera and zoom the vehicle was handed over with (our
  choice: after a failed recovery the zoomed-out view may be unable to
  see the pad at all). The first static search after engagement holds
  the gimbal where the operator left it (``hold_gimbal_at_engage``);
* aim camera -> aim drone when |phi_u|, |theta_v| < 3 deg;
  aim drone -> approach when |pan to pad| < 3 deg and |phi_u| < 3 deg;
  approach -> yaw alignment when the pad is within 3 deg of the nadir
  (the approach descends once the pad is within ``descend_within_deg`` of
  the nadir, until it spans ``descend_max_pad_deg``: not in the source);
  yaw alignment -> horizontal alignment when |psi| < 1 deg (psi taken to
  the nearest allowed heading, ``align.heading_modulo_deg``);
  horizontal alignment -> descent when both nadir offsets < 2 deg;
  descent -> horizontal alignment when an offset exceeds ``realign_deg``;
  descent -> commit when zoom <= 2 and S_p >= 32 % while aligned (< 2 deg);
  commit -> landed when the
  autopilot reports landed (commit needs no detection);
* loss (no detection for 1 s) in aim camera .. horizontal alignment ->
  zoom out 1; re-detection within 3 s -> the previous mode, later (within
  the 5 s zoom-out) -> aim camera, none -> static search. Loss in descent ->
  zoom out 2 (<= 5 s) -> ascent (0.5 m/s, <= 5 s) -> static search, with
  re-detection in either -> horizontal alignment.

Between detections (frames where the pad was not decoded) a detection up to
``detection_hold_s`` old still steers; older, the vehicle holds still (zero
velocity, gimbal rates zero) until it is re-detected or declared lost:
stale data is no data. Not in the source: far from the pad (aim camera, aim
drone, approach) a pad that decodes only in some frames is still steered
to: its last bearing (gimbal attitude + pixel at the frame's capture,
carried forward by the yaw and gimbal motion since: ``observe``) keeps
steering for ``recovery.memory_s`` (3 s), and only then is the pad lost
(zoom out 1). What bounds it: transitions still need a detection at most
``detection_hold_s`` old, the remembered bearing neither zooms nor
descends, and a vehicle approaching on it moves at most ``memory_s`` x the
clamped horizontal speed (2 m/s forward, 1 m/s right: 6.7 m) after its
last detection before it stops. In the looking-down modes the vehicle is
close above the pad, where a stale bearing is wrong within a second: they
keep the 1 s loss and the hold.

Well-posed forms we use where the text's are not (documented choices):
"pad below" (|pan| < 3 and |tilt + 90| < 3) is tested as the angle from the
nadir < 3 deg, and horizontal offsets are the nadir angles toward forward
and right, both of which stay defined straight above the pad, where pan
does not. Yaw alignment steers psi only once the gimbal points down.

Table 4's per-mode clamps are applied (the author's code did not: its clamp
helper returned its input), then the outer safety clamps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from touchdownd.config import CameraModel, CameraRig, Config, PolicyConfig, SearchConfig
from touchdownd.geometry import fov_deg, wrap_deg
from touchdownd.records import Command, GimbalControl, GimbalSetpoint, Mode, ModeChange, Observation

SEARCH_MODES = (Mode.STATIC_SEARCH, Mode.SEARCH_DOWN, Mode.SEARCH_UP)
# modes that steer on the last bearing for up to recovery.memory_s (the pad
# far away: its bearing barely moves while the vehicle does)
MEMORY_MODES = (Mode.AIM_CAMERA, Mode.AIM_DRONE, Mode.APPROACH)
# modes whose detection loss goes to zoom out 1 (and may come back)
TRACKING_MODES = (
    Mode.AIM_CAMERA,
    Mode.AIM_DRONE,
    Mode.APPROACH,
    Mode.YAW_ALIGNMENT,
    Mode.HORIZONTAL_ALIGNMENT,
)


@dataclass(frozen=True)
class Cameras:
    """The rig's cameras by role, for zoom and stream switching."""

    wide: CameraModel | None
    zoom: CameraModel | None
    ir: CameraModel | None
    by_name: dict[str, CameraModel]

    @staticmethod
    def from_config(cfg: Config, rig: CameraRig | None = None) -> Cameras:
        r = rig or cfg.camera_rig
        get = cfg.cameras.get
        return Cameras(
            wide=get(r.wide) if r.wide else None,
            zoom=get(r.zoom) if r.zoom else None,
            ir=get(r.ir) if r.ir else None,
            by_name={n: cfg.cameras[n] for n in r.cameras},
        )

    @staticmethod
    def single(model: CameraModel) -> Cameras:
        """One camera alone (the daemon's configured camera): no stream switching."""
        return Cameras(
            wide=model if model.kind == "wide" else None,
            zoom=model if model.kind == "zoom" else None,
            ir=model if model.kind == "ir" else None,
            by_name={model.name: model},
        )


@dataclass(frozen=True)
class Context:
    """Everything constant the policy needs: its configuration and the rig."""

    policy: PolicyConfig
    cameras: Cameras


@dataclass(frozen=True)
class PolicyState:
    """The policy's memory between steps (immutable; ``step`` returns a new one).

    ``last_seen_t``: time of the newest detection seen (s). ``previous``: the
    mode zoom out 1 returns to. ``last_aim_t``: the last aim-camera gimbal
    step. ``source``: the camera the policy is using. ``search_source`` /
    ``search_zoom``: the camera and zoom handed over at engagement.
    """

    mode: Mode
    mode_since: float
    source: str
    last_seen_t: float = float("-inf")
    previous: Mode = Mode.STATIC_SEARCH
    last_aim_t: float = float("-inf")
    search_source: str = ""
    search_zoom: float | None = None
    engaged_search: bool = False
    # the last fix on the pad: compass bearing (deg, clockwise from north) and
    # tilt (deg, negative down) of the pad from the vehicle, with the camera
    # and zoom that saw it; NaN bearing = none (or no heading reported)
    fix_bearing_deg: float = float("nan")
    fix_tilt_deg: float = float("nan")
    fix_zoom: float | None = None
    fix_source: str = ""
    # when the sweeps of this search began (s; NaN: not sweeping)
    search_since: float = float("nan")
    # the pose-based baseline's (touchdownd.policy.pose) newest pose: its frame's capture time (s)
    last_pose_t: float = float("-inf")

    @staticmethod
    def initial(now: float, source: str, zoom: float | None = None) -> PolicyState:
        """The state at engagement: searching with the camera and zoom handed over."""
        return PolicyState(
            mode=Mode.STATIC_SEARCH,
            mode_since=now,
            source=source,
            search_source=source,
            search_zoom=zoom,
            engaged_search=True,
        )


def _angle(v: float) -> GimbalSetpoint:
    return GimbalSetpoint(GimbalControl.ANGLE, v)


def _rate(v: float) -> GimbalSetpoint:
    return GimbalSetpoint(GimbalControl.RATE, v)


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def zoom_auto(obs: Observation, state: PolicyState, ctx: Context) -> tuple[float | None, str | None]:
    """Keep S_p within [min, max] with as few changes as possible.

    Returns (zoom target or None, camera to switch to or None). A change aims
    at ``target_pixel_size`` so the next one is far off. Below the zoom
    camera's lowest zoom the stream switches to the wide camera, and back
    when the wide view is too small. No zoom on the IR camera.
    """
    zc = ctx.policy.zoom
    cams = ctx.cameras
    cam = cams.by_name.get(obs.source)
    if cam is None or cam.kind == "ir" or obs.source != state.source or not obs.detected:
        return None, None
    sp = obs.pixel_size
    if not math.isfinite(sp) or sp <= 0 or zc.min_pixel_size <= sp <= zc.max_pixel_size:
        return None, None
    if cam.kind == "zoom":
        desired = obs.zoom * zc.target_pixel_size / sp
        if desired < cam.zoom_min and sp > zc.max_pixel_size and cams.wide is not None:
            return 1.0, cams.wide.name
        z = _clip(desired, cam.zoom_min, cam.zoom_max)
        return (None, None) if abs(z - obs.zoom) < 1e-6 else (z, None)
    # wide camera: only way to grow the pad is the zoom camera
    if sp < zc.min_pixel_size and cams.zoom is not None:
        z = cams.zoom
        # S_p scales with focal length in sensor widths
        ratio = (z.focal_length_mm / z.sensor_width_mm) / (cam.focal_length_mm / cam.sensor_width_mm)
        desired = zc.target_pixel_size / (sp * ratio)
        if desired >= z.zoom_min:
            return _clip(desired, z.zoom_min, z.zoom_max), z.name
    return None, None


def _lens_zoom(obs: Observation) -> float:
    """The lens's zoom now, else the last frame's (may be NaN): a frame may be seconds old."""
    return obs.zoom_now if math.isfinite(obs.zoom_now) else obs.zoom


def _switch_to(cmd: Command, state: PolicyState, source: str) -> tuple[Command, PolicyState]:
    """Command (and remember) a switch to camera ``source``, unless none is named or it is in use."""
    if not source or source == state.source:
        return cmd, state
    return replace(cmd, source=source), replace(state, source=source)


def _zoom_out(obs: Observation, state: PolicyState, ctx: Context) -> tuple[float | None, str | None]:
    cam = ctx.cameras.by_name.get(state.source)
    if cam is None or cam.kind != "zoom":
        return None, None
    zoom = _lens_zoom(obs)
    if zoom <= cam.zoom_min + 1e-6:
        return (1.0, ctx.cameras.wide.name) if ctx.cameras.wide is not None else (None, None)
    return max(cam.zoom_min, zoom * ctx.policy.recovery.zoom_out_step_factor), None


def look_down_zoom_cap(obs: Observation, cam: CameraModel, fill: float) -> float:
    """Largest zoom at which, looking straight down, the pad centre lies within
    ``fill`` of the half field of view on both image axes (forward = image up
    with the gimbal at pan 0). Pinhole: tan(offset) <= fill * sensor / (2 Z F0).
    """
    t = max(
        math.tan(math.radians(min(abs(obs.nadir_forward_deg), 89.0))) / cam.sensor_height_mm,
        math.tan(math.radians(min(abs(obs.nadir_right_deg), 89.0))) / cam.sensor_width_mm,
    )
    if not t > 0.0:
        return math.inf
    return fill / (2.0 * cam.focal_length_mm * t)


def capped_zoom(zoom: float | None, obs: Observation, state: PolicyState, ctx: Context) -> float | None:
    """Apply the looking-down zoom cap to a zoom target (None: no change)."""
    cam = ctx.cameras.by_name.get(state.source)
    zc = ctx.policy.zoom
    if cam is None or cam.kind != "zoom" or obs.source != state.source:
        return zoom
    hi = max(cam.zoom_min, look_down_zoom_cap(obs, cam, zc.look_down_fill))
    if zoom is not None:
        zoom = min(zoom, hi)
        return None if abs(zoom - obs.zoom) < 1e-6 else zoom
    if obs.zoom > max(cam.zoom_min, look_down_zoom_cap(obs, cam, zc.look_down_fill_max)) + 1e-6:
        return hi
    return None


def clamp(cmd: Command, ctx: Context, ir: bool) -> Command:
    """Table 4 clamps, then the outer safety clamps (speed, yaw, gimbal)."""
    c = ctx.policy.clamps
    vmax = c.max_speed_ir_m_s if ir else c.max_speed_m_s

    def vel(v: float, lims: tuple[float, float]) -> float:
        return _clip(_clip(v, *lims), -vmax, vmax)

    def gim(sp: GimbalSetpoint | None, lims: tuple[float, float]) -> GimbalSetpoint | None:
        if sp is None:
            return None
        if sp.control is GimbalControl.ANGLE:
            return GimbalSetpoint(sp.control, _clip(sp.value, *lims))
        return GimbalSetpoint(sp.control, _clip(sp.value, -c.gimbal_rate_deg_s, c.gimbal_rate_deg_s))

    yaw = _clip(_clip(cmd.yaw_rate_deg_s, *c.yaw_rate_deg_s), -c.max_yaw_rate_deg_s, c.max_yaw_rate_deg_s)
    return replace(
        cmd,
        forward_m_s=vel(cmd.forward_m_s, c.forward_m_s),
        right_m_s=vel(cmd.right_m_s, c.right_m_s),
        up_m_s=vel(cmd.up_m_s, c.up_m_s),
        yaw_rate_deg_s=yaw,
        pan=gim(cmd.pan, c.gimbal_pan_deg),
        tilt=gim(cmd.tilt, c.gimbal_tilt_deg),
    )


def _transition(
    state: PolicyState, obs: Observation, now: float, ctx: Context, seen: bool, lost: bool
) -> tuple[Mode, str] | None:
    """The next mode and why, or None to stay."""
    p = ctx.policy
    m = state.mode
    dt = now - state.mode_since
    if m is Mode.LANDED:
        return None
    if m is Mode.COMMIT:
        return (Mode.LANDED, "autopilot reports landed") if obs.landed else None
    if m in SEARCH_MODES:
        if seen:
            return Mode.AIM_CAMERA, "pad detected"
        if glimpsed(obs, state, now, ctx):
            return Mode.AIM_CAMERA, "pad detected while the camera moved (not used to aim)"
        return search_timers(state, obs, now, ctx)
    r = p.recovery
    if m is Mode.ZOOM_OUT_1:
        if seen:
            if dt <= r.reacquire_window_s:
                return state.previous, f"re-detected after {dt:.1f} s"
            return Mode.AIM_CAMERA, f"re-detected after {dt:.1f} s (> {r.reacquire_window_s:g} s)"
        if dt >= r.zoom_out_max_s:
            return Mode.STATIC_SEARCH, "not re-detected while zooming out"
        return None
    if m is Mode.ZOOM_OUT_2:
        if seen:
            return Mode.HORIZONTAL_ALIGNMENT, "re-detected while zooming out"
        if dt >= r.zoom_out_max_s:
            return Mode.ASCENT, "not re-detected while zooming out"
        return None
    if m is Mode.ASCENT:
        if seen:
            return Mode.HORIZONTAL_ALIGNMENT, "re-detected while climbing"
        if dt >= r.ascent_max_s:
            return Mode.STATIC_SEARCH, "not re-detected while climbing"
        return None
    if lost:
        if m is Mode.DESCENT:
            return Mode.ZOOM_OUT_2, f"pad lost for {r.detection_lost_s:g} s"
        window = max(r.detection_lost_s, r.memory_s) if m in MEMORY_MODES else r.detection_lost_s
        return Mode.ZOOM_OUT_1, f"pad lost for {window:g} s"
    if not seen:
        return None
    a, al, d = p.aim, p.align, p.descent
    if m is Mode.AIM_CAMERA:
        if abs(obs.offset_u_deg) < a.aimed_deg and abs(obs.offset_v_deg) < a.aimed_deg:
            return Mode.AIM_DRONE, "camera aimed at the pad"
        # A pad beyond the gimbal's pan range can never be centred by the
        # camera alone (Table 4's aim camera does not yaw): once the tilt is
        # aimed, let aim drone turn the vehicle toward it.
        lo, hi = p.clamps.gimbal_pan_deg
        needed = obs.gimbal_pan_deg + obs.offset_u_deg
        if abs(obs.offset_v_deg) < a.aimed_deg and not lo <= needed <= hi:
            return Mode.AIM_DRONE, f"pad {needed:.0f} deg off the nose, beyond the gimbal's pan range"
    elif m is Mode.AIM_DRONE:
        if abs(obs.pad_pan_deg) < a.aligned_deg and abs(obs.offset_u_deg) < a.aimed_deg:
            return Mode.APPROACH, "vehicle faces the pad"
    elif m is Mode.APPROACH:
        # "below" also means inside the zoomed view once the camera looks
        # straight down (not in the source, whose close threshold ignored zoom)
        close = min(p.approach.close_deg, _look_down_view_deg(obs, ctx))
        if off_nadir_deg(obs) < close:
            return Mode.YAW_ALIGNMENT, "pad below the vehicle"
    elif m is Mode.YAW_ALIGNMENT:
        if _looking_down(obs) and abs(heading_error_deg(obs.relative_yaw_deg, ctx)) < al.yaw_aligned_deg:
            return Mode.HORIZONTAL_ALIGNMENT, "heading aligned with the pad"
    elif m is Mode.HORIZONTAL_ALIGNMENT:
        if _looking_down(obs) and max(abs(obs.nadir_forward_deg), abs(obs.nadir_right_deg)) < al.horizontal_aligned_deg:
            return Mode.DESCENT, "horizontally aligned"
    elif m is Mode.DESCENT:
        if max(abs(obs.nadir_forward_deg), abs(obs.nadir_right_deg)) > d.realign_deg:
            return Mode.HORIZONTAL_ALIGNMENT, "drifted off the pad"
        # commit only while horizontally aligned (the source's descent implies
        # it; with our re-align hysteresis the offset could otherwise be 3 deg)
        aligned = max(abs(obs.nadir_forward_deg), abs(obs.nadir_right_deg)) < al.horizontal_aligned_deg
        if aligned and obs.zoom <= d.commit_max_zoom and obs.pixel_size >= d.commit_min_pixel_size:
            return Mode.COMMIT, f"zoom {obs.zoom:.2f} <= {d.commit_max_zoom:g}, S_p {obs.pixel_size:.2f}"
    return None


def search_timers(state: PolicyState, obs: Observation, now: float, ctx: Context) -> tuple[Mode, str] | None:
    """A search mode's next mode on its timers (static search -> sweeps, down <-> up), or None."""
    s = ctx.policy.search
    m = state.mode
    dt = now - state.mode_since
    if m is Mode.STATIC_SEARCH:
        total = s.static_duration_s + _pan_scan_s(state, obs, ctx)
        return (Mode.SEARCH_DOWN, f"static search {total:.1f} s over") if dt >= total else None
    # The sweeps switch on their timers only (the gimbal rests at its
    # limit meanwhile): unequal periods keep the sweep out of step with
    # the revolution. At the source's rates, switching at the tilt limits
    # instead gives a 4:1 resonance that never looks at some headings.
    k = _sweep_slowdown(state, obs, ctx, now)
    if m is Mode.SEARCH_DOWN and dt >= s.down_max_s * k:
        return Mode.SEARCH_UP, f"search down {s.down_max_s * k:.1f} s over"
    if m is Mode.SEARCH_UP and dt >= s.up_max_s * k:
        return Mode.SEARCH_DOWN, f"search up {s.up_max_s * k:.1f} s over"
    return None


def glimpsed(obs: Observation, state: PolicyState, now: float, ctx: Context) -> bool:
    """A detection not used to aim (``Observation.glimpse_t``) is fresh and newer than the mode:
    the pad is in view but its bearing unknown. It stops a search; aim camera
    then holds the camera still until a detection it can aim by."""
    hold = ctx.policy.recovery.detection_hold_s
    return now - obs.glimpse_t <= hold and obs.glimpse_t >= state.mode_since - hold


def remembered(obs: Observation, ctx: Context) -> bool:
    """The observation's detection is at most ``recovery.memory_s`` old (its bearing may steer far from the pad)."""
    return obs.detected and obs.age_s <= ctx.policy.recovery.memory_s and math.isfinite(obs.offset_u_deg)


def _search_slowdown(state: PolicyState, obs: Observation, ctx: Context) -> float:
    """Factor (>= 1) by which the sweeps slow down (rates divided, timers multiplied).

    The search rates apply to a view ``search.rate_reference_fov_deg`` wide;
    a narrower view (zoomed in, or a longer lens) sweeps proportionally
    slower, so the image moves at the same pixel speed (the same motion
    blur) and each sweep's strip still overlaps the last. 0 disables it
    (the source's fixed rates).
    """
    ref = ctx.policy.search.rate_reference_fov_deg
    cam = ctx.cameras.by_name.get(state.source)
    if ref <= 0.0 or cam is None:
        return 1.0
    zoom = _lens_zoom(obs)
    if not math.isfinite(zoom):
        zoom = cam.zoom_min
    return max(1.0, ref / fov_deg(cam, zoom)[0])


def _sweep_slowdown(state: PolicyState, obs: Observation, ctx: Context, now: float) -> float:
    """The sweeps' slowdown factor: ``_search_slowdown``, raised to at least
    ``search.slow_min_k`` once the sweeps have turned the vehicle
    ``slow_after_turns`` times without finding the pad (not in the source).

    A fast sweep blurs a small pad under a long exposure (windy seed 39: 27 m
    away at zoom 1, 1/125 s: 7 px of tilt blur on a 53 px pad, in view in 485
    frames, decoded in none); slowed by k > 1 the sweep is stepped
    (``stare_period_s``), its still frames blurred only by the slower spin.
    The first turn keeps the full speed: most pads are found in it.
    """
    k = _search_slowdown(state, obs, ctx)
    s = ctx.policy.search
    if s.slow_after_turns <= 0.0 or not math.isfinite(state.search_since) or s.yaw_rate_deg_s == 0.0:
        return k
    turn_s = 360.0 * k / abs(s.yaw_rate_deg_s)
    if now - state.search_since >= s.slow_after_turns * turn_s:
        return max(k, s.slow_min_k)
    return k


def _sweep_tilt_rate(s: SearchConfig, k: float, t: float) -> float:
    """Tilt speed (deg/s, >= 0) of a sweep ``t`` s into it, slowed by ``k``.

    Smooth: ``tilt_rate / k``. With ``stare_period_s`` (not in the source) a
    slowed sweep moves in steps instead: each period it tilts at the full
    ``tilt_rate`` for 1/k of the period, then holds still for the rest. The
    average speed, and so the ground covered per sweep, is the same, but the
    still frames carry no tilt blur: a small pad in a zoomed view, smeared
    over more pixels than its cells by a moving camera, decodes there.
    """
    if s.stare_period_s <= 0.0 or k <= 1.0:
        return s.tilt_rate_deg_s / k
    phase = (t % s.stare_period_s) / s.stare_period_s
    return s.tilt_rate_deg_s if phase < 1.0 / k else 0.0


def _frame_fov_deg(obs: Observation, ctx: Context) -> float | None:
    """The narrower field of view (deg) of the frame's camera at the frame's zoom (None: unknown camera)."""
    cam = ctx.cameras.by_name.get(obs.source)
    return None if cam is None else min(fov_deg(cam, obs.zoom))


def _look_down_view_deg(obs: Observation, ctx: Context) -> float:
    """Off-nadir angle (deg) that still shows, looking down at the frame's zoom,
    within ``look_down_fill_max`` of the smaller half field of view."""
    fov = _frame_fov_deg(obs, ctx)
    if fov is None:
        return math.inf
    half = math.tan(math.radians(fov / 2.0))
    return math.degrees(math.atan(ctx.policy.zoom.look_down_fill_max * half))


def off_nadir_deg(obs: Observation) -> float:
    """The pad's angle from the nadir (deg), from its nadir offsets toward forward and right."""
    return math.degrees(
        math.atan(
            math.hypot(math.tan(math.radians(obs.nadir_forward_deg)), math.tan(math.radians(obs.nadir_right_deg)))
        )
    )


def pad_angle_deg(obs: Observation, ctx: Context) -> float:
    """The pad's angular extent (deg) along the frame's narrower field of view:
    ``pixel_size`` x that FOV at the frame's zoom (inf for an unknown source)."""
    fov = _frame_fov_deg(obs, ctx)
    if fov is None or not math.isfinite(obs.pixel_size):
        return math.inf
    return obs.pixel_size * fov


def _descend_in_approach(obs: Observation, ctx: Context) -> bool:
    """Not in the source (Table 4 approaches level): the approach's last
    stretch, with the pad within ``descend_within_deg`` of the nadir, is
    slow (forward ~ 2.82 sin(angle from the nadir): a time constant of
    height / 2.82 m/s), so the vehicle descends through it, inside that cone
    over the pad, until the pad spans ``descend_max_pad_deg``."""
    ap = ctx.policy.approach
    return (
        ap.descend_within_deg > 0.0
        and off_nadir_deg(obs) < ap.descend_within_deg
        and pad_angle_deg(obs, ctx) < ap.descend_max_pad_deg
    )


def _descent_rate(obs: Observation, ctx: Context) -> float:
    """Descent speed (m/s, negative down): ``fast_up_m_s`` while the pad spans
    less than ``fast_max_pad_deg`` (high above it), else ``up_m_s``. Not in
    the source, which descends at one speed."""
    d = ctx.policy.descent
    if d.fast_max_pad_deg > 0.0 and pad_angle_deg(obs, ctx) < d.fast_max_pad_deg:
        return d.fast_up_m_s
    return d.up_m_s


def _looking_down(obs: Observation) -> bool:
    return abs(obs.gimbal_tilt_deg + 90.0) < 2.0


def _fix_search_zoom(state: PolicyState) -> float | None:
    """The wider of the last fix's zoom and the hand-over zoom: the pad may have
    moved (or the fix was at the lens's narrowest, where it was lost)."""
    zs = [z for z in (state.fix_zoom, state.search_zoom) if z is not None]
    return min(zs) if zs else None


def _look_at_fix(cmd: Command, state: PolicyState, obs: Observation, ctx: Context) -> tuple[Command, PolicyState]:
    """Static search after a loss: camera, zoom and gimbal back on the last fix.

    The fix's bearing is carried through the vehicle's yaw since (heading
    only, no position). A bearing beyond the gimbal's pan range turns the
    vehicle toward it.
    """
    c = ctx.policy.clamps
    pan = wrap_deg(state.fix_bearing_deg - obs.heading_deg)
    lo, hi = c.gimbal_pan_deg
    excess = pan - _clip(pan, lo, hi)
    cmd = replace(
        cmd,
        pan=_angle(_clip(pan, lo, hi)),
        tilt=_angle(_clip(state.fix_tilt_deg, *c.gimbal_tilt_deg)),
        yaw_rate_deg_s=ctx.policy.aim.drone_yaw_gain * excess,
        zoom=_fix_search_zoom(state),
    )
    return _switch_to(cmd, state, state.fix_source)


def _pan_scan_s(state: PolicyState, obs: Observation, ctx: Context) -> float:
    """Length (s) of the pan scan that ends a static search (0: none)."""
    s = ctx.policy.search
    if s.pan_scan_deg <= 0.0 or s.pan_scan_rate_deg_s <= 0.0:
        return 0.0
    return s.pan_scan_deg / (s.pan_scan_rate_deg_s / _search_slowdown(state, obs, ctx))


def _pan_scan_tilt_deg(state: PolicyState, obs: Observation, ctx: Context) -> float:
    """Gimbal tilt (deg, 0 level, -90 down) of the pan scan.

    Where the pad was last seen, if a fix is remembered; else
    ``static_tilt_deg``, raised for a zoomed view so that its top edge is
    where the widest view's would be (a pad that needs the zoom is farther,
    so nearer the horizon).
    """
    if math.isfinite(state.fix_tilt_deg):
        return state.fix_tilt_deg
    tilt = ctx.policy.search.static_tilt_deg
    cam = ctx.cameras.by_name.get(state.source)
    zoom = _lens_zoom(obs)
    if cam is None or not math.isfinite(zoom):
        return tilt
    return tilt + (fov_deg(cam, cam.zoom_min)[1] - fov_deg(cam, zoom)[1]) / 2.0


def _pan_scan(
    cmd: Command, state: PolicyState, obs: Observation, ctx: Context, t: float
) -> tuple[Command, PolicyState]:
    """Static search, after its hold: the gimbal pans against the coming spin, the vehicle still.

    Not in the source (pan 0, the vehicle then spinning clockwise): the
    camera first looks up to ``pan_scan_deg`` the other way (left for a
    clockwise spin), where the spin would come last, after turning up to
    330 deg; a pad found there is turned to the short way. The sweeps then
    bring the pan back to 0 while they spin. ``t``: seconds since the hold
    ended. The static search's zoom; its tilt as in ``_pan_scan_tilt_deg``.
    """
    s = ctx.policy.search
    rate = s.pan_scan_rate_deg_s / _search_slowdown(state, obs, ctx)
    side = -1.0 if s.yaw_rate_deg_s >= 0.0 else 1.0
    pan = side * min(rate * t, s.pan_scan_deg)
    tilt = _pan_scan_tilt_deg(state, obs, ctx)
    c = ctx.policy.clamps
    cmd = replace(cmd, pan=_angle(_clip(pan, *c.gimbal_pan_deg)), tilt=_angle(_clip(tilt, *c.gimbal_tilt_deg)))
    return _switch_to(cmd, state, state.search_source)


def heading_error_deg(psi: float, ctx: Context) -> float:
    """psi (the pad's heading from the vehicle's, deg clockwise) reduced to the nearest allowed
    landing heading.

    ``align.heading_modulo_deg`` 360 is the source's one heading; 90 lets a
    square pad be landed on along any of its four sides (at most 45 deg to turn).
    """
    m = ctx.policy.align.heading_modulo_deg
    if m >= 360.0 or not math.isfinite(psi):
        return psi
    return psi - m * round(psi / m)


def tracking_rates(obs: Observation, ctx: Context) -> dict[str, GimbalSetpoint]:
    """Gimbal pan and tilt rates that centre the pad (``aim.tracking_gain`` x its pixel offsets); the
    pan is body-relative, so it also cancels the vehicle's own yaw rate (``aim.yaw_feedforward``)."""
    a = ctx.policy.aim
    ff = obs.yaw_rate_deg_s if a.yaw_feedforward and math.isfinite(obs.yaw_rate_deg_s) else 0.0
    return {
        "pan": _rate(a.tracking_gain * obs.offset_u_deg - ff),
        "tilt": _rate(a.tracking_gain * obs.offset_v_deg),
    }


def _command(state: PolicyState, obs: Observation, now: float, ctx: Context, seen: bool) -> tuple[Command, PolicyState]:
    """Table 4: the command of ``state.mode`` for this observation."""
    p = ctx.policy
    m = state.mode
    cmd = Command(t=now, mode=m)
    down = {"pan": _angle(0.0), "tilt": _angle(-90.0)}
    if m is Mode.STATIC_SEARCH:
        scan_t = now - state.mode_since - p.search.static_duration_s
        if scan_t >= 0.0 and _pan_scan_s(state, obs, ctx) > 0.0:
            return _pan_scan(cmd, state, obs, ctx, scan_t)
        if state.engaged_search and p.search.hold_gimbal_at_engage:
            # "holding the camera still": at hand-over the operator has
            # usually aimed (and zoomed) the camera at the pad; keep it there
            return cmd, state
        if p.search.last_bearing_first and math.isfinite(state.fix_bearing_deg) and math.isfinite(obs.heading_deg):
            return _look_at_fix(cmd, state, obs, ctx)
        cmd = replace(cmd, pan=_angle(p.search.static_pan_deg), tilt=_angle(p.search.static_tilt_deg))
        # A search restarted after a loss first restores the camera and zoom
        # the vehicle was handed over with: zoom out leaves a zoom at which the
        # pad, as far as it was at engagement, may be too small to detect.
        if state.search_source:
            cmd, state = _switch_to(replace(cmd, zoom=state.search_zoom), state, state.search_source)
        return cmd, state
    if m in (Mode.SEARCH_DOWN, Mode.SEARCH_UP):
        sign = -1.0 if m is Mode.SEARCH_DOWN else 1.0
        k = _sweep_slowdown(state, obs, ctx, now)
        return (
            replace(
                cmd,
                yaw_rate_deg_s=p.search.yaw_rate_deg_s / k,
                pan=_angle(0.0),
                tilt=_rate(sign * _sweep_tilt_rate(p.search, k, now - state.mode_since)),
            ),
            state,
        )
    if m is Mode.LANDED:
        return cmd, state
    if m is Mode.COMMIT:
        return replace(cmd, up_m_s=p.descent.up_m_s, land=True, **down), state
    if m in (Mode.ZOOM_OUT_1, Mode.ZOOM_OUT_2):
        zoom, source = _zoom_out(obs, state, ctx)
        if source is not None:
            state = replace(state, source=source)
        g = {} if m is Mode.ZOOM_OUT_2 else {"pan": _rate(0.0), "tilt": _rate(0.0)}
        return replace(cmd, zoom=zoom, source=source, **g), state
    if m is Mode.ASCENT:
        return replace(cmd, up_m_s=p.recovery.ascent_up_m_s), state
    # tracking modes: steer on a fresh detection (far away: or on the
    # remembered bearing), else hold still
    looks_down = m in (Mode.YAW_ALIGNMENT, Mode.HORIZONTAL_ALIGNMENT, Mode.DESCENT)
    if not seen and not (m in MEMORY_MODES and remembered(obs, ctx)):
        if looks_down:
            return replace(cmd, **down), state
        if m is Mode.AIM_CAMERA and math.isfinite(state.last_aim_t):
            return cmd, state  # the last angle step's target holds
        # no step yet (entered on a detection it could not aim by): stop the search's sweep
        return replace(cmd, pan=_rate(0.0), tilt=_rate(0.0)), state
    if seen:  # the zoom follows fresh pixel sizes only
        zoom, source = zoom_auto(obs, state, ctx)
        if source is not None:
            state = replace(state, source=source)
        elif looks_down:
            zoom = capped_zoom(zoom, obs, state, ctx)
        cmd = replace(cmd, zoom=zoom, source=source)
    a = p.aim
    track = tracking_rates(obs, ctx)
    if m is Mode.AIM_CAMERA:
        if now - state.last_aim_t >= a.camera_interval_s:
            state = replace(state, last_aim_t=now)
            return (
                replace(
                    cmd,
                    pan=_angle(obs.gimbal_pan_deg + a.camera_gain * obs.offset_u_deg),
                    tilt=_angle(obs.gimbal_tilt_deg + a.camera_gain * obs.offset_v_deg),
                ),
                state,
            )
        return cmd, state
    if m is Mode.AIM_DRONE:
        return replace(cmd, yaw_rate_deg_s=a.drone_yaw_gain * obs.pad_pan_deg, **track), state
    if m is Mode.APPROACH:
        ap = p.approach
        return (
            replace(
                cmd,
                forward_m_s=ap.forward_gain * math.cos(math.radians(obs.pad_tilt_deg)),
                right_m_s=ap.right_gain * math.sin(math.radians(obs.pad_pan_deg)),
                up_m_s=_descent_rate(obs, ctx) if seen and _descend_in_approach(obs, ctx) else 0.0,
                **track,
            ),
            state,
        )
    al = p.align
    nf, nr = obs.nadir_forward_deg, obs.nadir_right_deg
    if m is Mode.YAW_ALIGNMENT:
        yaw = al.yaw_gain * heading_error_deg(obs.relative_yaw_deg, ctx) if _looking_down(obs) else 0.0
        return (
            replace(
                cmd,
                yaw_rate_deg_s=yaw,
                forward_m_s=al.yaw_hold_gain * math.sin(math.radians(nf)),
                right_m_s=al.yaw_hold_gain * math.sin(math.radians(nr)),
                **down,
            ),
            state,
        )
    if m is Mode.HORIZONTAL_ALIGNMENT:
        return replace(cmd, forward_m_s=al.horizontal_gain * nf, right_m_s=al.horizontal_gain * nr, **down), state
    d = p.descent
    return (
        replace(
            cmd,
            forward_m_s=d.horizontal_gain * nf,
            right_m_s=d.horizontal_gain * nr,
            up_m_s=_descent_rate(obs, ctx),
            **down,
        ),
        state,
    )


def step(
    state: PolicyState, obs: Observation, now: float, ctx: Context
) -> tuple[PolicyState, Command, ModeChange | None]:
    """Advance the policy to ``now`` (s) with the latest observation.

    Returns the new state, the clamped command for this instant, and the mode
    change that happened (or None).
    """
    r = ctx.policy.recovery
    last_seen = state.last_seen_t
    if obs.detected and obs.detection_t > last_seen:
        last_seen = obs.detection_t
    if obs.glimpse_t > last_seen and now - obs.glimpse_t <= r.detection_hold_s:
        last_seen = obs.glimpse_t  # the pad is still there (bearing unknown): not lost
    fresh = fresh_detection(obs, ctx)
    window = max(r.detection_lost_s, r.memory_s) if state.mode in MEMORY_MODES else r.detection_lost_s
    lost = now - last_seen > window
    seen = _seen(state, obs, ctx)
    state = replace(state, last_seen_t=last_seen)
    if fresh:
        state = remember_fix(state, obs)
    change: ModeChange | None = None
    nxt = _transition(state, obs, now, ctx, seen, lost)
    if nxt is not None:
        mode, reason = nxt
        change = ModeChange(t=now, previous=state.mode, mode=mode, reason=reason)
        state = enter(state, mode, now)
    state, cmd = command(state, obs, now, ctx)
    return state, cmd, change


def remember_fix(state: PolicyState, obs: Observation) -> PolicyState:
    """``state`` with the fix of a fresh detection (its compass bearing, tilt, zoom and camera),
    which a static search after a loss looks at first (``search.last_bearing_first``)."""
    if not (math.isfinite(obs.heading_deg) and math.isfinite(obs.pad_pan_deg)):
        return state
    return replace(
        state,
        fix_bearing_deg=wrap_deg(obs.heading_deg + obs.pad_pan_deg) % 360.0,
        fix_tilt_deg=obs.pad_tilt_deg,
        fix_zoom=obs.zoom,
        fix_source=obs.source,
    )


def enter(state: PolicyState, mode: Mode, now: float) -> PolicyState:
    """``state`` on entering ``mode`` at ``now`` (s): its clock restarts, zoom out 1 remembers where
    to return, a sweep keeps when the sweeps began."""
    sweeps = (Mode.SEARCH_DOWN, Mode.SEARCH_UP)
    since = state.search_since if state.mode in sweeps else now
    return replace(
        state,
        mode=mode,
        mode_since=now,
        previous=state.mode if mode is Mode.ZOOM_OUT_1 else state.previous,
        last_aim_t=float("-inf"),
        engaged_search=False,
        search_since=since if mode in sweeps else float("nan"),
    )


def fresh_detection(obs: Observation, ctx: Context) -> bool:
    """The observation's detection is recent enough to steer by (``detection_hold_s``)."""
    return obs.detected and obs.age_s <= ctx.policy.recovery.detection_hold_s and math.isfinite(obs.offset_u_deg)


def _seen(state: PolicyState, obs: Observation, ctx: Context) -> bool:
    """Fresh, and newer than the mode's start: a re-detection only counts after the mode began."""
    return fresh_detection(obs, ctx) and obs.detection_t >= state.mode_since - ctx.policy.recovery.detection_hold_s


def command(state: PolicyState, obs: Observation, now: float, ctx: Context) -> tuple[PolicyState, Command]:
    """The clamped command of ``state.mode`` for this observation, with no transition: what
    ``step`` sends after its transition, for a policy that chose the mode itself (the
    unmarked-ground landing, ``touchdownd.policy.unmarked``)."""
    cmd, state = _command(state, obs, now, ctx, _seen(state, obs, ctx))
    return state, clamp_for(cmd, state, ctx)


def clamp_for(cmd: Command, state: PolicyState, ctx: Context) -> Command:
    """``clamp`` with the speed limit of the camera in use (the IR camera's is lower)."""
    cam = ctx.cameras.by_name.get(state.source)
    return clamp(cmd, ctx, cam is not None and cam.kind == "ir")
