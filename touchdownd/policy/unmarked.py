"""The unmarked-ground landing policy (SPEC.md §4.3, which the source did not build).

``step(state, observation, inputs, now, context) -> (state, command,
mode_change)`` is pure, like the marked-pad machine
(``touchdownd.policy.machine``), whose search and angle-only approach it
reuses rather than copies. What it adds:

* **search** (static search, search down/up: the marked machine's spin and
  sweep, the classifier running): a fresh classifier frame's best candidate
  (``touchdownd.perception.candidates``) not near rejected ground is
  *picked* -> aim camera. ``candidate_id`` counts the picks: the caller
  starts a ground tracker (``touchdownd.perception.track``) on each new
  one, and from then on hands in the tracked point as the Observation (a
  Detection of it through ``touchdownd.observe``), so the marked machine's
  aim camera -> aim drone -> approach steer to it by angles alone;
* the approach's "pad below the vehicle" goes to **horizontal alignment**
  (there is no pad heading to align to), and its "horizontally aligned" to
  **site descent**: down at ``descent_m_s`` (``descent_fast_m_s`` above
  ``fast_above_m``) while aligned (the marked
  descent's gains), by the functional altitude (the depth camera's, or a
  rangefinder's; where neither reaches the ground, the caller's ground-map
  estimate, lowered by its uncertainty: ``TerrainInputs.altitude_measured``
  False) until a *measured* altitude enters the check window's top
  (``geometric.eval_altitude_m``) -> **site check** (which reads measured
  altitudes only);
* **site check**: down at ``check_m_s`` through the window while the
  geometric check runs (``check_id`` counts the checks: the caller resets
  the check's site window on each new one); at the window's bottom the
  verdict decides: a geometric estimate no older than ``verdict_max_age_s``,
  newer than the check's start, over at least ``check_min_frames`` frames,
  safe by the window rule -> **commit** (the autopilot's LAND, as the marked
  commit); otherwise -> **site rejected**;
* **site rejected**: climb at ``reject_climb_m_s`` for at least
  ``reject_climb_s`` and until back at the height the candidate was picked
  at (by the displacement; at most ``reject_climb_max_s``): the search
  height was clear all round, and the approach may have come down among
  trees (the marked approach descends near the nadir);
  remembering the rejected ground as a vector from the vehicle (straight
  down, the functional altitude long) and the vehicle's displacement then;
  candidates whose direction comes within ``reject_radius_m`` of it (or
  ``exclude_deg``) are not picked again. Then static search, or **gave
  up** after ``max_rejections``;
* **site shift** (issue 28: the depth camera choosing the spot): a check that
  fails at the window's bottom (or sees an obstacle under the airframe) does not
  reject the site at once while the caller's ground map holds a disc its fused
  depth calls level (``TerrainInputs.shifts_ne_m``, fresh within
  ``SHIFT_MAX_AGE_S``) within ``shift_max_m`` and at least ``SHIFT_MIN_M`` from
  every spot of this site already checked: the target moves there (by the
  displacement, at most ``shift_speed_m_s``), the vehicle climbs back to the
  window's top, and once within ``shift_arrive_m`` the site descent and a new
  check run over the new spot, held by the displacement (the tracked point no
  longer marks it). At most ``max_shifts`` a site; not arrived within
  ``shift_timeout_s``: rejected;
* **exploring** (issue 28: search that explores): a search that has gone
  ``explore_after_s`` without a pick flies, while it spins and sweeps, along
  the caller's ground-map vector (``TerrainInputs.explore_ne_m``:
  ``touchdownd.groundmap.explore``, the most promising and then the least
  known ground, within ``explore_radius_m`` of the engagement point) at most
  ``explore_speed_m_s``, at the height it searches at;
* **gave up** (also after ``max_time_s`` engaged, from any mode but commit):
  the vehicle holds still and the daemon hands back into its fallback mode.
  It never lands blind.

Loss and stale data: a candidate lost (no tracked point for
``recovery.detection_lost_s``; the marked machine's zoom out 1) before the
descent goes back to static search, unrejected, and for ``lost_memory_s``
nothing within ``lost_exclude_deg`` of its direction is picked; lost during the site
descent or check it is held by the displacement where it was last seen, when
that was within ``lost_hold_m`` of the point below the vehicle (the check reads
the ground under the airframe, not the tracked point: the tracker's loss close
to the ground, where the view's scale changes fastest, need not end the site),
and otherwise rejected (the vehicle is low over ground it can no longer see).
A functional altitude older than ``altitude_max_age_s`` holds
the height (stale is no data); stale altitude, or no fresh verdict in the
check, for ``no_data_timeout_s`` rejects the site. A site descent by the map's
estimate alone that reaches the check window's top (the estimate, lowered by
its uncertainty, at or below it: the ground within the depth camera's reach)
with still no measured altitude holds its height, and after
``no_data_timeout_s`` more without one rejects the site: nothing returns from
ground that near (water, glass), and descending on by the estimate would be
descending blind. In the check, anything under
the airframe more than ``obstacle_m`` above the ground below (``clearance_m``
against the functional altitude: a canopy's edge, a roof's) rejects it at once
(only there: above the window one pixel of disparity is metres of depth); the
descent speed goes by the nearer of the two. The commit needs a site safety
above ``commit_min_safety`` too. Pilot takeover is the
supervisor's, as for the marked pad.

Gimbal slew: while a candidate is tracked (the approach, the site descent and
check), each angle setpoint moves the gimbal at most ``gimbal_slew_deg_s``
from its reported attitude per control period, and a target the marked
machine set once (its aim steps) is followed over the next periods
(``UnmarkedState.aim_target``). A servo gimbal jumps to any angle at once (the
SITL one does, and reports it): the tracker cannot follow a 70 deg jump
between two frames, but it follows rotations it can predict from frame to
frame. Rate setpoints are the marked machine's, already bounded.

Displacement (``TerrainInputs.displacement_ned_m``): the vehicle's, since
engagement, integrated by the caller from the autopilot's velocity (m,
north-east-down); it only carries rejected ground along.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np

from touchdownd.config import GeometricConfig, UnmarkedConfig
from touchdownd.geometry import rotate_heading, wrap_deg
from touchdownd.perception.candidates import Candidate
from touchdownd.policy.machine import SEARCH_MODES, Context, PolicyState, clamp
from touchdownd.policy.machine import command as pad_command
from touchdownd.policy.machine import step as pad_step
from touchdownd.records import Command, GeometricEstimate, GimbalControl, GimbalSetpoint, Mode, ModeChange, Observation

# the marked machine's modes the approach runs in
APPROACH_MODES = (Mode.AIM_CAMERA, Mode.AIM_DRONE, Mode.APPROACH, Mode.HORIZONTAL_ALIGNMENT)
OWN_MODES = (Mode.SITE_DESCENT, Mode.SITE_CHECK, Mode.SITE_SHIFT, Mode.SITE_REJECTED, Mode.GAVE_UP)
DEPTH_MODES = (Mode.SITE_DESCENT, Mode.SITE_CHECK, Mode.SITE_SHIFT)  # the depth camera is read in these
SHIFT_MAX_AGE_S = 1.0  # the map's level discs older than this are not shifted to
SHIFT_MIN_M = 1.0  # a shift goes at least this far from every spot of the site already checked
SHIFT_GAIN_PER_S = 0.8  # horizontal speed (m/s) per m still to go, to the target held by displacement
SHIFT_CLIMB_M_S = 0.5  # back up to the window's top while shifting
SHIFT_ABOVE_M = 0.3  # ... to this much above it


@dataclass(frozen=True)
class TerrainInputs:
    """What the unmarked policy reads besides the tracked point's Observation, at one step.

    ``candidates``: the newest classifier frame's, best first, with ``candidates_t`` its capture
    time (s); ``geometric``: the geometric check's newest estimate (or None); ``altitude_m``: the
    functional altitude (m above the ground below, NaN: none) measured at ``altitude_t`` (s), with
    ``clearance_m`` the drop to the nearest surface under the airframe in the same frame (NaN: none);
    ``displacement_ned_m``: the vehicle's since engagement (m, north-east-down);
    ``shifts_ne_m``: vectors (m, north, east) from the vehicle to discs near it that the ground
    map's fused depth calls level (nearest first), computed at ``shifts_t`` (s); ``explore_ne_m``:
    a vector (m, north, east) from the vehicle to where the map says the search should look from
    next (``touchdownd.groundmap.explore``; None: nowhere), computed at ``explore_t`` (s);
    ``altitude_measured``: ``altitude_m`` is the depth camera's or a rangefinder's reading, not the
    ground map's estimate (``touchdownd.groundmap.altitude.functional_altitude``), which sets the
    descent's speed but never starts or ends the check."""

    candidates: tuple[Candidate, ...] = ()
    candidates_t: float = -math.inf
    geometric: GeometricEstimate | None = None
    altitude_m: float = math.nan
    altitude_t: float = -math.inf
    clearance_m: float = math.nan
    displacement_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shifts_ne_m: tuple[tuple[float, float], ...] = ()
    shifts_t: float = -math.inf
    explore_ne_m: tuple[float, float] | None = None
    explore_t: float = -math.inf
    altitude_measured: bool = True


@dataclass(frozen=True)
class Rejected:
    """Ground turned down: its vector from the vehicle (m, north-east-down) when it was, and the
    vehicle's displacement then (m, NED)."""

    vector_ned_m: tuple[float, float, float]
    displacement_ned_m: tuple[float, float, float]


@dataclass(frozen=True)
class UnmarkedContext:
    """The constant part: the marked machine's context, this policy's and the check's config."""

    pad: Context
    unmarked: UnmarkedConfig
    geometric: GeometricConfig

    @functools.cached_property
    def approach(self) -> Context:
        """The marked machine's context this policy runs its search and approach with: the pad's,
        its approach gains times ``approach_gain_scale`` (ground has no marker to keep in view up
        close: the end of the approach, where cos(tilt) is small, need not crawl), speeds still
        under the same clamps."""
        a = self.pad.policy.approach
        k = self.unmarked.approach_gain_scale
        ap = replace(a, forward_gain=a.forward_gain * k, right_gain=a.right_gain * k)
        return replace(self.pad, policy=replace(self.pad.policy, approach=ap))


@dataclass(frozen=True)
class UnmarkedState:
    """The policy's memory (immutable). ``pad``: the marked machine's state, whose ``mode`` is this
    policy's in the search and approach modes; ``mode``/``mode_since``: this policy's mode and when
    it began (s); ``engaged_t``: when it was handed over (s). ``candidate`` (and ``candidate_id``,
    counting picks), ``check_id`` (counting checks), ``rejected``, ``rejections``; ``last_data_t``:
    the last time the descent or check had fresh data (s); ``search_d_m``: the vehicle's
    displacement down (m, NED) when the candidate was picked (the search height, clear all round:
    a rejection climbs back to it);
    ``lost``: candidates lost before the descent, as (unit direction in NED, when lost (s));
    ``aim_target``: gimbal angles (deg) the slew limit is still moving to (module docstring);
    ``hold_ne``: a shifted spot, or the site where the tracker lost it (displacement north, east,
    m), the descent holds over instead of the tracked point; ``site_ne``: where the tracked point
    was last seen in this site descent or check (displacement north, east, m); ``shifts`` how
    many this site had and ``tried_ne`` the site's spots checked
    and failed (displacement north, east, m); ``search_t0``: when the search last began (s: the
    engagement, or a return to the search from any other mode); ``blind_t``: since when the site
    descent has been at the check window's top by the map's estimate with no measured altitude
    (s; NaN: it is not)."""

    pad: PolicyState
    mode: Mode
    mode_since: float
    engaged_t: float
    candidate: Candidate | None = None
    candidate_id: int = 0
    check_id: int = 0
    check_t: float = math.nan
    rejected: tuple[Rejected, ...] = field(default_factory=tuple)
    rejections: int = 0
    last_data_t: float = math.nan
    search_d_m: float = math.nan
    lost: tuple[tuple[tuple[float, float, float], float], ...] = field(default_factory=tuple)
    aim_target: tuple[float | None, float | None] = (None, None)  # (pan, tilt) deg still to slew to
    hold_ne: tuple[float, float] | None = None
    site_ne: tuple[float, float] | None = None
    shifts: int = 0
    tried_ne: tuple[tuple[float, float], ...] = field(default_factory=tuple)
    search_t0: float = math.nan
    blind_t: float = math.nan

    @staticmethod
    def initial(now: float, source: str, zoom: float | None = None) -> UnmarkedState:
        """The state at engagement: searching with the camera and zoom handed over."""
        pad = PolicyState.initial(now, source, zoom)
        return UnmarkedState(pad=pad, mode=pad.mode, mode_since=now, engaged_t=now, search_t0=now)


def _down() -> dict[str, GimbalSetpoint]:
    return {"pan": GimbalSetpoint(GimbalControl.ANGLE, 0.0), "tilt": GimbalSetpoint(GimbalControl.ANGLE, -90.0)}


def excluded(
    cand: Candidate, state: UnmarkedState, inputs: TerrainInputs, heading_deg: float, cfg: UnmarkedConfig
) -> bool:
    """Whether ``cand`` points at ground already rejected: within ``reject_radius_m`` of it as seen
    from here (an angle: atan(radius / distance)), or within ``exclude_deg`` of its direction. With
    no heading the rejected ground cannot be placed: every candidate is then excluded while any
    is remembered (never retry blind)."""
    if not state.rejected:
        return False
    if not math.isfinite(heading_deg):
        return True
    d = np.array(cand.direction, float)
    d /= np.linalg.norm(d)
    now = np.array(inputs.displacement_ned_m, float)
    for rej in state.rejected:
        rel = np.array(rej.vector_ned_m) - (now - np.array(rej.displacement_ned_m))
        dist = float(np.linalg.norm(rel))
        if dist < cfg.reject_radius_m:
            return True  # right above it still
        r = rotate_heading(rel / dist, heading_deg)  # NED is the heading frame at heading 0
        limit = max(math.radians(cfg.exclude_deg), math.atan(cfg.reject_radius_m / dist))
        if math.acos(max(-1.0, min(1.0, float(r @ d)))) < limit:
            return True
    return False


def _fresh_altitude(
    inputs: TerrainInputs, now: float, cfg: UnmarkedConfig, measured_only: bool = False
) -> float | None:
    """The functional altitude (m) when fresh (and, with ``measured_only``, measured: the depth
    camera's or a rangefinder's, not the map's estimate); None otherwise."""
    alt = inputs.altitude_m
    if measured_only and not inputs.altitude_measured:
        return None
    if math.isfinite(alt) and alt > 0.0 and now - inputs.altitude_t <= cfg.altitude_max_age_s:
        return alt
    return None


def _blind(mode: Mode, inputs: TerrainInputs, now: float, ctx: UnmarkedContext) -> bool:
    """A site descent at the check window's top by the map's (lowered) estimate with no measured
    altitude: the ground should be within the depth camera's reach, and nothing returns from it."""
    if mode is not Mode.SITE_DESCENT or _fresh_altitude(inputs, now, ctx.unmarked, measured_only=True) is not None:
        return False
    alt = _fresh_altitude(inputs, now, ctx.unmarked)
    return alt is not None and alt <= ctx.geometric.eval_altitude_m[1]


def _has_data(mode: Mode, state: UnmarkedState, inputs: TerrainInputs, now: float, cfg: UnmarkedConfig) -> bool:
    """The site descent has a fresh functional altitude; the check also a geometric verdict newer
    than its start and no older than ``verdict_max_age_s``."""
    if _fresh_altitude(inputs, now, cfg, measured_only=mode is Mode.SITE_CHECK) is None:
        return False
    if mode in (Mode.SITE_DESCENT, Mode.SITE_SHIFT):
        return True
    g = inputs.geometric
    return g is not None and g.t >= state.check_t and now - g.t <= cfg.verdict_max_age_s


def _verdict(state: UnmarkedState, inputs: TerrainInputs, now: float, ctx: UnmarkedContext) -> tuple[bool, str]:
    """(safe, why) of the check that began at ``state.check_t``."""
    g, u = inputs.geometric, ctx.unmarked
    if g is None or g.t < state.check_t:
        return False, "no geometric verdict since the check began"
    if now - g.t > u.verdict_max_age_s:
        return False, f"the geometric verdict is {now - g.t:.1f} s old"
    if g.site_frames < u.check_min_frames:
        return False, f"only {g.site_frames} frames in the window (< {u.check_min_frames})"
    safety = g.site_safety
    need = max(ctx.geometric.site_safe_fraction, u.commit_min_safety)
    if not (math.isfinite(safety) and safety > need):
        return False, f"site safety {safety:.2f} <= {need:g}"
    return True, f"site safety {safety:.2f} over {g.site_frames} frames"


def _reject(state: UnmarkedState, inputs: TerrainInputs, why: str) -> tuple[UnmarkedState, Mode, str]:
    alt = inputs.altitude_m if math.isfinite(inputs.altitude_m) and inputs.altitude_m > 0 else 0.0
    rej = Rejected((0.0, 0.0, float(alt)), tuple(float(v) for v in inputs.displacement_ned_m))  # type: ignore[arg-type]
    state = replace(state, rejected=(*state.rejected, rej), rejections=state.rejections + 1, hold_ne=None)
    return state, Mode.SITE_REJECTED, f"site rejected: {why}"


def _reject_or_shift(
    state: UnmarkedState, inputs: TerrainInputs, now: float, u: UnmarkedConfig, why: str
) -> tuple[UnmarkedState, Mode, str]:
    """A failed check: shift to the nearest level disc the map holds (module docstring), or reject."""
    here = (float(inputs.displacement_ned_m[0]), float(inputs.displacement_ned_m[1]))
    tried = (*state.tried_ne, here)
    if u.shift_max_m > 0 and state.shifts < u.max_shifts and now - inputs.shifts_t <= SHIFT_MAX_AGE_S:
        for vn, ve in inputs.shifts_ne_m:
            d = math.hypot(vn, ve)
            if not (math.isfinite(d) and d <= u.shift_max_m):
                continue
            target = (here[0] + vn, here[1] + ve)
            if any(math.hypot(target[0] - a, target[1] - b) < SHIFT_MIN_M for a, b in tried):
                continue
            st = replace(state, hold_ne=target, shifts=state.shifts + 1, tried_ne=tried)
            return st, Mode.SITE_SHIFT, f"{why}: shifting {d:.1f} m to level ground ({st.shifts} of {u.max_shifts})"
    return _reject(replace(state, tried_ne=tried), inputs, why)


def _site_ne(obs: Observation, inputs: TerrainInputs, now: float, u: UnmarkedConfig) -> tuple[float, float] | None:
    """Where the tracked point lies (displacement north, east, m): the vehicle's displacement plus
    the point's nadir angles times the fresh functional altitude, turned from the heading frame into
    north-east; None without a fresh altitude or a heading."""
    alt = _fresh_altitude(inputs, now, u)
    if alt is None or not math.isfinite(obs.heading_deg):
        return None
    fwd = alt * math.tan(math.radians(obs.nadir_forward_deg))
    right = alt * math.tan(math.radians(obs.nadir_right_deg))
    if not (math.isfinite(fwd) and math.isfinite(right)):
        return None
    ne = rotate_heading(np.array([fwd, right, 0.0]), -obs.heading_deg)
    return float(inputs.displacement_ned_m[0] + ne[0]), float(inputs.displacement_ned_m[1] + ne[1])


def _hold_velocity(
    state: UnmarkedState, inputs: TerrainInputs, heading_deg: float, u: UnmarkedConfig
) -> tuple[float, float]:
    """(forward, right) m/s toward the held spot ``state.hold_ne`` by the displacement, at most
    ``shift_speed_m_s``; (0, 0) without a heading to turn north/east into the vehicle's axes."""
    if state.hold_ne is None:
        return 0.0, 0.0
    dn = state.hold_ne[0] - inputs.displacement_ned_m[0]
    de = state.hold_ne[1] - inputs.displacement_ned_m[1]
    return _toward(dn, de, u.shift_speed_m_s, heading_deg)


def _toward(dn: float, de: float, speed_max: float, heading_deg: float) -> tuple[float, float]:
    """(forward, right) m/s along the vector (m, north, east), at most ``speed_max`` and
    ``SHIFT_GAIN_PER_S`` per m still to go; (0, 0) without a heading or a finite vector."""
    dist = math.hypot(dn, de)
    if not (math.isfinite(dist) and math.isfinite(heading_deg)) or dist < 1e-6:
        return 0.0, 0.0
    speed = min(speed_max, SHIFT_GAIN_PER_S * dist)
    h = math.radians(heading_deg)
    fwd = dn * math.cos(h) + de * math.sin(h)
    right = -dn * math.sin(h) + de * math.cos(h)
    return speed * fwd / dist, speed * right / dist


def _own_transition(
    state: UnmarkedState,
    obs: Observation,
    inputs: TerrainInputs,
    now: float,
    ctx: UnmarkedContext,
    seen: bool,
    lost: bool,
) -> tuple[UnmarkedState, Mode, str] | None:
    """The next of this policy's own modes (site descent, check, rejected), or None."""
    u, m = ctx.unmarked, state.mode
    dt = now - state.mode_since
    if m is Mode.SITE_REJECTED:
        # back up to the height it searched at (the approach may have come down among trees), at
        # least reject_climb_s
        down = inputs.displacement_ned_m[2]
        below = math.isfinite(state.search_d_m) and down > state.search_d_m
        if dt < u.reject_climb_s or (below and dt < u.reject_climb_max_s):
            return None
        if state.rejections >= u.max_rejections:
            return state, Mode.GAVE_UP, f"{state.rejections} sites rejected (max {u.max_rejections})"
        return state, Mode.STATIC_SEARCH, f"climbed {dt:.0f} s: searching again"
    if m not in (Mode.SITE_DESCENT, Mode.SITE_CHECK, Mode.SITE_SHIFT):
        return None
    if lost and state.hold_ne is None:
        # held where it was last seen in this descent, if that is within lost_hold_m of the point
        # below the vehicle (the check reads the ground under the airframe); else rejected
        site, here = state.site_ne, inputs.displacement_ned_m
        off = math.inf if site is None else math.hypot(site[0] - here[0], site[1] - here[1])
        if site is None or u.lost_hold_m <= 0 or off > u.lost_hold_m:
            return _reject(state, inputs, "candidate lost while low over it")
        why = f"site lost by the tracker {off:.1f} m from below the vehicle: held by the displacement"
        return replace(state, hold_ne=site), m, why
    alt = _fresh_altitude(inputs, now, u)
    measured = _fresh_altitude(inputs, now, u, measured_only=True)
    last = now if _has_data(m, state, inputs, now, u) else state.last_data_t
    if math.isfinite(last) and now - last > u.no_data_timeout_s:
        what = "functional altitude" if alt is None else "geometric verdict"
        return _reject(state, inputs, f"no fresh {what} for {now - last:.1f} s")
    # (in the window only: higher up, one pixel of disparity is metres of depth)
    obstacle = alt - inputs.clearance_m if alt is not None and math.isfinite(inputs.clearance_m) else 0.0
    lo, hi = ctx.geometric.eval_altitude_m
    if m is Mode.SITE_SHIFT:
        if dt > u.shift_timeout_s:
            return _reject(state, inputs, f"shift not arrived within {u.shift_timeout_s:g} s")
        assert state.hold_ne is not None
        here = inputs.displacement_ned_m
        togo = math.hypot(state.hold_ne[0] - here[0], state.hold_ne[1] - here[1])
        if togo <= u.shift_arrive_m and measured is not None and measured >= hi:
            return state, Mode.SITE_DESCENT, f"shifted: over the new spot at {measured:.1f} m"
        return None
    if m is Mode.SITE_CHECK and measured is not None and obstacle > u.obstacle_m:
        return _reject_or_shift(
            state, inputs, now, u, f"something {obstacle:.1f} m above the ground below is under the airframe"
        )
    if m is Mode.SITE_DESCENT:
        d = ctx.pad.policy.descent
        held = state.hold_ne is not None
        if not held and seen and max(abs(obs.nadir_forward_deg), abs(obs.nadir_right_deg)) > d.realign_deg:
            return state, Mode.HORIZONTAL_ALIGNMENT, "drifted off the site"
        # the window is entered by a measured altitude only: the map's estimate errs low (by its
        # sigma) and would start the check above the depth camera's window
        if measured is not None and measured <= hi:
            nxt = replace(state, check_id=state.check_id + 1, check_t=now)
            return nxt, Mode.SITE_CHECK, f"functional altitude {measured:.1f} m: in the check window ({lo:g}-{hi:g} m)"
        if _blind(m, inputs, now, ctx) and math.isfinite(state.blind_t) and now - state.blind_t > u.no_data_timeout_s:
            return _reject(
                state,
                inputs,
                f"no depth return {now - state.blind_t:.1f} s with the map's ground {alt:.1f} m below "
                "(within the depth camera's reach): water or a drop-out",
            )
        return None
    if measured is not None and measured <= lo:
        safe, why = _verdict(state, inputs, now, ctx)
        if safe:
            return state, Mode.COMMIT, f"geometric check: {why}"
        return _reject_or_shift(state, inputs, now, u, why)
    return None


def _own_command(
    state: UnmarkedState, obs: Observation, inputs: TerrainInputs, now: float, ctx: UnmarkedContext, seen: bool
) -> Command:
    """The command of this policy's own modes."""
    u, m = ctx.unmarked, state.mode
    cmd = Command(t=now, mode=m)
    if m is Mode.GAVE_UP:
        return replace(cmd, pan=GimbalSetpoint(GimbalControl.RATE, 0.0), tilt=GimbalSetpoint(GimbalControl.RATE, 0.0))
    if m is Mode.SITE_REJECTED:
        return replace(cmd, up_m_s=u.reject_climb_m_s, **_down())
    alt = _fresh_altitude(inputs, now, u, measured_only=m is Mode.SITE_CHECK)
    if state.hold_ne is not None:
        fwd, right = _hold_velocity(state, inputs, obs.heading_deg, u)
        if m is Mode.SITE_SHIFT:
            top = ctx.geometric.eval_altitude_m[1] + SHIFT_ABOVE_M
            up = SHIFT_CLIMB_M_S if alt is not None and alt < top else 0.0
            return replace(cmd, forward_m_s=fwd, right_m_s=right, up_m_s=up, **_down())
        cmd = replace(cmd, forward_m_s=fwd, right_m_s=right, **_down())
        if alt is None or _blind(m, inputs, now, ctx):
            return cmd
        near = min(alt, inputs.clearance_m) if math.isfinite(inputs.clearance_m) else alt
        fast = u.descent_fast_m_s if near > u.fast_above_m else u.descent_m_s
        return replace(cmd, up_m_s=u.check_m_s if m is Mode.SITE_CHECK else fast)
    # site descent / check: keep over the point (the marked descent's gains), descend on fresh data
    d = ctx.pad.policy.descent
    nf = obs.nadir_forward_deg if seen else 0.0
    nr = obs.nadir_right_deg if seen else 0.0
    rate = 0.0
    if alt is not None and seen and not _blind(m, inputs, now, ctx):
        if m is Mode.SITE_CHECK:
            rate = u.check_m_s
        else:
            near = min(alt, inputs.clearance_m) if math.isfinite(inputs.clearance_m) else alt
            rate = u.descent_fast_m_s if near > u.fast_above_m else u.descent_m_s
    return replace(cmd, forward_m_s=d.horizontal_gain * nf, right_m_s=d.horizontal_gain * nr, up_m_s=rate, **_down())


def _clamp(cmd: Command, ctx: UnmarkedContext) -> Command:
    """The marked machine's clamps (Table 4's, then the outer ones); in this policy's own modes the
    vertical speed is bounded by ``max_descent_m_s`` / ``max_climb_m_s`` instead of Table 4's
    (the pad's, for its final descent), still within the outer
    ``max_speed_m_s``."""
    out = clamp(cmd, ctx.pad, False)
    if cmd.mode in OWN_MODES:
        u, vmax = ctx.unmarked, ctx.pad.policy.clamps.max_speed_m_s
        up = min(max(cmd.up_m_s, -u.max_descent_m_s, -vmax), u.max_climb_m_s, vmax)
        out = replace(out, up_m_s=up)
    return out


def _explore(
    cmd: Command, state: UnmarkedState, obs: Observation, inputs: TerrainInputs, now: float, ctx: UnmarkedContext
) -> Command:
    """The search's command, flown along the map's exploration vector (``inputs.explore_ne_m``, at
    most ``explore_speed_m_s``) once the search has gone ``explore_after_s`` without a pick, while
    the vector is fresh (``SHIFT_MAX_AGE_S``) and the heading known; otherwise unchanged. The spin
    and sweep go on: the classifier keeps looking as the vehicle moves."""
    u = ctx.unmarked
    if u.explore_speed_m_s <= 0 or not now - state.search_t0 >= u.explore_after_s:
        return cmd
    v = inputs.explore_ne_m
    if v is None or now - inputs.explore_t > SHIFT_MAX_AGE_S:
        return cmd
    fwd, right = _toward(v[0], v[1], u.explore_speed_m_s, obs.heading_deg)
    if fwd == 0.0 and right == 0.0:
        return cmd
    return clamp(replace(cmd, forward_m_s=fwd, right_m_s=right), ctx.pad, False)


def _pick(
    state: UnmarkedState, obs: Observation, inputs: TerrainInputs, now: float, ctx: UnmarkedContext
) -> Candidate | None:
    u = ctx.unmarked
    if now - inputs.candidates_t > u.candidate_max_age_s:
        return None
    for c in inputs.candidates:
        if not excluded(c, state, inputs, obs.heading_deg, u) and not _was_lost(c, state, obs.heading_deg, now, u):
            return c
    return None


def _was_lost(cand: Candidate, state: UnmarkedState, heading_deg: float, now: float, u: UnmarkedConfig) -> bool:
    """Whether ``cand`` points within ``lost_exclude_deg`` of a candidate lost in the last
    ``lost_memory_s`` (the tracker could not hold that ground: trying it again at once wastes the
    time the loss took). Without a heading the directions cannot be compared: not excluded."""
    if not state.lost or not math.isfinite(heading_deg):
        return False
    d = np.array(cand.direction, float)
    d /= np.linalg.norm(d)
    cos_lim = math.cos(math.radians(u.lost_exclude_deg))
    for ned, t in state.lost:
        if now - t <= u.lost_memory_s and float(rotate_heading(np.array(ned), heading_deg) @ d) >= cos_lim:
            return True
    return False


def _lost_entry(state: UnmarkedState, heading_deg: float, now: float) -> tuple[tuple[float, float, float], float]:
    """The current candidate's direction in NED (from the heading frame at ``heading_deg``)."""
    assert state.candidate is not None
    d = np.array(state.candidate.direction, float)
    ned = rotate_heading(d / np.linalg.norm(d), -heading_deg)
    return (float(ned[0]), float(ned[1]), float(ned[2])), now


TRACK_MODES = (*APPROACH_MODES, Mode.SITE_DESCENT, Mode.SITE_CHECK, Mode.SITE_SHIFT)  # a candidate is tracked in these


def _slewed(
    state: UnmarkedState, cmd: Command, obs: Observation, ctx: UnmarkedContext
) -> tuple[UnmarkedState, Command]:
    """The gimbal slew limit (module docstring): angle setpoints at most one period's
    ``gimbal_slew_deg_s`` from the reported attitude, the rest kept in ``aim_target``."""
    rate = ctx.unmarked.gimbal_slew_deg_s
    if state.mode not in TRACK_MODES or rate <= 0:
        return (replace(state, aim_target=(None, None)) if state.aim_target != (None, None) else state), cmd
    step_deg = rate / ctx.pad.policy.control_rate_hz
    target = list(state.aim_target)
    out: dict[str, GimbalSetpoint] = {}
    axes = (("pan", cmd.pan, obs.gimbal_pan_deg), ("tilt", cmd.tilt, obs.gimbal_tilt_deg))
    for i, (axis, sp, at) in enumerate(axes):
        if sp is not None and sp.control is GimbalControl.RATE:
            target[i] = None
            continue
        goal = sp.value if sp is not None else target[i]
        if goal is None or not math.isfinite(at):
            continue  # nothing to move to, or no attitude to move from: the setpoint as it is
        err = wrap_deg(goal - at) if axis == "pan" else goal - at
        if abs(err) <= step_deg:
            out[axis], target[i] = GimbalSetpoint(GimbalControl.ANGLE, goal), None
        else:
            out[axis] = GimbalSetpoint(
                GimbalControl.ANGLE,
                wrap_deg(at + math.copysign(step_deg, err)) if axis == "pan" else at + math.copysign(step_deg, err),
            )
            target[i] = goal
    return replace(state, aim_target=(target[0], target[1])), _clamp(replace(cmd, **out), ctx)


def step(
    state: UnmarkedState, obs: Observation, inputs: TerrainInputs, now: float, ctx: UnmarkedContext
) -> tuple[UnmarkedState, Command, ModeChange | None]:
    """Advance to ``now`` (s) with the tracked point's ``obs`` (Observation.nothing when there is
    none) and ``inputs``. Returns the new state, the clamped command and the mode change (or None)."""
    state, cmd, change = _step(state, obs, inputs, now, ctx)
    state, cmd = _slewed(state, cmd, obs, ctx)
    return state, cmd, change


def _step(
    state: UnmarkedState, obs: Observation, inputs: TerrainInputs, now: float, ctx: UnmarkedContext
) -> tuple[UnmarkedState, Command, ModeChange | None]:
    """``step`` before the gimbal slew limit."""
    u = ctx.unmarked
    r = ctx.pad.policy.recovery
    prev_mode = state.mode
    change: ModeChange | None = None

    def go(st: UnmarkedState, mode: Mode, why: str) -> UnmarkedState:
        nonlocal change
        change = ModeChange(t=now, previous=prev_mode, mode=mode, reason=why)
        pad = st.pad
        if mode in SEARCH_MODES or mode in APPROACH_MODES or mode in (Mode.COMMIT, Mode.LANDED):
            pad = replace(pad, mode=mode, mode_since=now, last_aim_t=-math.inf, engaged_search=False)
        if mode is Mode.STATIC_SEARCH:
            st = replace(st, candidate=None)
        if mode in SEARCH_MODES and prev_mode not in SEARCH_MODES:
            st = replace(st, search_t0=now)
        return replace(st, pad=pad, mode=mode, mode_since=now)

    # giving up on time: from anything but a commit that is already landing
    if state.mode not in (Mode.COMMIT, Mode.LANDED, Mode.GAVE_UP) and now - state.engaged_t > u.max_time_s:
        state = go(state, Mode.GAVE_UP, f"no site landed on within {u.max_time_s:g} s")
        return state, _clamp(_own_command(state, obs, inputs, now, ctx, False), ctx), change

    fresh = obs.detected and obs.age_s <= r.detection_hold_s and math.isfinite(obs.offset_u_deg)
    seen = fresh and obs.detection_t >= state.mode_since - r.detection_hold_s
    last_seen = max(state.pad.last_seen_t, obs.detection_t if obs.detected else -math.inf)
    lost = now - last_seen > r.detection_lost_s

    if state.mode in OWN_MODES:
        if state.mode is not Mode.GAVE_UP:
            state = replace(state, pad=replace(state.pad, last_seen_t=last_seen))
            if state.mode in (Mode.SITE_DESCENT, Mode.SITE_CHECK) and state.hold_ne is None and seen:
                site = _site_ne(obs, inputs, now, u)
                if site is not None:
                    state = replace(state, site_ne=site)
            nxt = _own_transition(state, obs, inputs, now, ctx, seen, lost)
            if nxt is not None:
                st, mode, why = nxt
                state = go(st, mode, why)
            if state.mode in (Mode.SITE_DESCENT, Mode.SITE_CHECK) and _has_data(state.mode, state, inputs, now, u):
                state = replace(state, last_data_t=now)
            if not _blind(state.mode, inputs, now, ctx):
                state = replace(state, blind_t=math.nan) if math.isfinite(state.blind_t) else state
            elif not math.isfinite(state.blind_t):
                state = replace(state, blind_t=now)
        if state.mode in OWN_MODES:
            return state, _clamp(_own_command(state, obs, inputs, now, ctx, seen), ctx), change

    # search: pick a candidate
    if state.mode in SEARCH_MODES:
        cand = _pick(state, obs, inputs, now, ctx)
        if cand is not None:
            state = replace(
                state,
                candidate=cand,
                candidate_id=state.candidate_id + 1,
                search_d_m=inputs.displacement_ned_m[2],
                hold_ne=None,
                site_ne=None,
                shifts=0,
                tried_ne=(),
            )
            why = (
                f"candidate {state.candidate_id} at pan {cand.pan_deg:.0f}, tilt {cand.tilt_deg:.0f} deg "
                f"(up to {cand.radius_bound_m:.0f} m within {u.max_range_m:g} m)"
            )
            state = go(state, Mode.AIM_CAMERA, why)
            # the candidate was seen in that classifier frame: its loss counts from then
            state = replace(state, pad=replace(state.pad, last_seen_t=inputs.candidates_t))
            # the tracked point arrives from the next step on: this one holds the camera still
            cmd = Command(
                t=now,
                mode=Mode.AIM_CAMERA,
                pan=GimbalSetpoint(GimbalControl.RATE, 0.0),
                tilt=GimbalSetpoint(GimbalControl.RATE, 0.0),
            )
            return state, clamp(cmd, ctx.pad, False), change

    # the marked machine's search, approach and commit
    # in the search a tracked point (an abandoned candidate's, still on its way) is never a find:
    # only a pick leaves the search
    pad_obs = replace(obs, detected=False) if state.mode in SEARCH_MODES else obs
    pad, cmd, pad_change = pad_step(state.pad, pad_obs, now, ctx.approach)
    if pad_change is None:
        if pad.mode in SEARCH_MODES:
            cmd = _explore(cmd, state, obs, inputs, now, ctx)
        return replace(state, pad=pad, mode=pad.mode), cmd, change
    target = pad_change.mode
    if target is Mode.YAW_ALIGNMENT:
        state = go(
            replace(state, pad=pad), Mode.HORIZONTAL_ALIGNMENT, "site below the vehicle (no heading to align to)"
        )
    elif target is Mode.DESCENT:
        state = go(
            replace(state, pad=pad, last_data_t=now, blind_t=math.nan),
            Mode.SITE_DESCENT,
            "horizontally aligned over the site",
        )
    elif target in (Mode.ZOOM_OUT_1, Mode.ZOOM_OUT_2):
        lost = state.lost
        if state.candidate is not None and math.isfinite(obs.heading_deg):
            keep = tuple(e for e in lost if now - e[1] <= u.lost_memory_s)
            lost = (*keep, _lost_entry(state, obs.heading_deg, now))
        state = go(replace(state, pad=pad, lost=lost), Mode.STATIC_SEARCH, f"candidate lost ({pad_change.reason})")
    else:
        change = ModeChange(t=now, previous=prev_mode, mode=target, reason=pad_change.reason)
        state = replace(state, pad=pad, mode=target, mode_since=now)
        if target is Mode.STATIC_SEARCH:
            state = replace(state, candidate=None)
        if target in SEARCH_MODES:
            if prev_mode not in SEARCH_MODES:
                state = replace(state, search_t0=now)
            cmd = _explore(cmd, state, obs, inputs, now, ctx)
        return state, cmd, change
    # entered a mode the marked machine did not choose: its command for that mode
    if state.mode in OWN_MODES:
        return state, _clamp(_own_command(state, obs, inputs, now, ctx, seen), ctx), change
    pad, cmd = pad_command(state.pad, obs, now, ctx.approach)
    return replace(state, pad=pad), cmd, change
