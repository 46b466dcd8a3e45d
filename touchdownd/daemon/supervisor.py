"""The safety supervisor: who may command the vehicle, and when to stop.

A pure state machine, like the policy: ``supervise(state, health, now,
limits, request)`` -> (state, Decision). The daemon calls it on every control
tick *before* the policy, and does what the decision says:

* ``Action.STOP``: send nothing (and release the gimbal once on the way
  out). Used when touchdownd does not own the vehicle: before an engage, and
  the instant the pilot changes the flight mode.
* ``Action.POLICY``: send the policy's command.
* ``Action.ZERO``: send zero velocity and zero yaw rate (hold still).
* ``Decision.set_mode``: ask the autopilot for this flight mode (DO_SET_MODE);
  ``Decision.land``: send the autopilot's LAND command (NAV_LAND).

Every mode change touchdownd asks for is *confirmed from the heartbeat*: a
request not yet seen is sent again every ``mode_retry_s``; one the autopilot
refuses (a DENIED/FAILED/UNSUPPORTED COMMAND_ACK) or that has not shown after
``mode_confirm_s`` has failed, which is reported (an event and
``SupervisorState.mode_failure``) and never taken for success:

* the hand-over mode: the engage fails (FAILED to the ground station); if it
  still shows within ``engage_timeout_s`` after that (a late GUIDED), the
  vehicle is ours with nobody flying it, so it is held still and handed to
  the fallback like any fault;
* LAND at commit: a fault (hold still, then the fallback);
* the fallback mode: the vehicle stays held still (zero velocity) and the
  request keeps being sent until the autopilot shows it or the pilot takes
  over; "released" is said only once the hand-back is confirmed.

Ownership is explicit: touchdownd commands only after an engage, and only
while the autopilot stays in a mode touchdownd itself asked for (the
hand-over mode, e.g. GUIDED, and after commit the autopilot's LAND). Any
other mode seen with fresh telemetry is the pilot's: stop at once, report
"aborted: pilot", never switch modes afterwards (no BRAKE, no LOITER), with one
exception: when, within ``PILOT_CONFIRM_S``, the autopilot's heartbeat shows
a mode of ours again (the "pilot" mode came from a heartbeat the autopilot
contradicts: on an unsigned link, a forged one), the takeover is reported as
unconfirmed and the configured fallback is asked for once, so the vehicle is
not left in GUIDED with nobody commanding it. Signing closes the forgery.

The link and the daemon's own loop are watched too: inbound MAVLink lost or
shed (``Health.link_overloaded``: the kernel's buffer overflowed, so an
abort may have been lost) and control ticks further apart than
``max_tick_gap_s`` are faults while engaged, and refuse an engage.

Faults while engaged (stale telemetry, a dead worker, no camera frames, a
limit crossed, an operator abort) -> ``HOLDING``: zero velocity for
``hold_s``, then the configured fallback mode once, then done.

Units: s, m, percent. Positions are the autopilot's local north/east (m),
used only for the distance limit, never by the policy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum

from touchdownd.config import SafetyConfig


class Engagement(Enum):
    IDLE = "idle"  # not ours: send nothing
    ENGAGING = "engaging"  # asked for the hand-over mode, waiting to see it
    ENGAGED = "engaged"  # ours: the policy flies
    HOLDING = "holding"  # fault: zero velocity, then the fallback


class Action(Enum):
    STOP = "stop"
    POLICY = "policy"
    ZERO = "zero"


# s after "aborted: pilot" during which a heartbeat back in a mode of ours contradicts the takeover
PILOT_CONFIRM_S = 2.0

# The supervisor's limits and timers are the configuration's ``daemon.safety``
# section itself: one set of names, defaults and bounds.
Limits = SafetyConfig


@dataclass(frozen=True)
class Health:
    """What the supervisor knows at ``t`` (s, daemon monotonic clock).

    ``telemetry_t``: arrival time of the newest vehicle telemetry (-inf: none
    yet), attitude and heartbeat together; ``heartbeat_t``: of the heartbeat
    alone, which is what the flight mode is as fresh as. ``camera_frame_t``:
    of the newest frame. NaN fields: not reported.
    """

    t: float
    telemetry_t: float = -math.inf
    # arrival of the newest autopilot heartbeat: the flight mode and armed state
    # are as fresh as it (None: the same as telemetry_t)
    heartbeat_t: float | None = None
    flight_mode: str = ""
    armed: bool = False
    in_air: bool = False
    north_m: float = math.nan
    east_m: float = math.nan
    altitude_m: float = math.nan
    battery_pct: float = math.nan
    worker_alive: bool = True
    camera_frame_t: float = -math.inf
    # arrival of the newest refusal (DENIED/FAILED/UNSUPPORTED COMMAND_ACK) of a
    # mode request (DO_SET_MODE) and of a LAND (NAV_LAND), and its words
    mode_refused_t: float = -math.inf
    land_refused_t: float = -math.inf
    refusal: str = ""
    # the link lost or shed inbound data within about a second (a command may have been lost)
    link_overloaded: bool = False
    # s since the previous control tick began (the daemon's own loop starved: 0 = on time / first)
    tick_gap_s: float = 0.0


@dataclass(frozen=True)
class ModeRequest:
    """A mode touchdownd asked for and has not yet seen in the heartbeat.

    ``via`` "mode" (DO_SET_MODE) or "land" (NAV_LAND). Times in s. It is sent
    again only while a fresh heartbeat shows the vehicle still in ``from_mode``
    or a mode touchdownd owns: a request is never repeated blind, so it can
    never override a mode change the pilot made while the link was stale.
    """

    mode: str
    via: str
    first_t: float
    sent_t: float
    failed: bool = False
    from_mode: str = ""  # the mode the vehicle was in when asked (it may be sent again only from there or ours)


@dataclass(frozen=True)
class SupervisorState:
    engagement: Engagement = Engagement.IDLE
    since: float = 0.0
    engaged_t: float = math.nan
    origin_ne: tuple[float, float] = (math.nan, math.nan)
    modes: tuple[str, ...] = ()  # modes touchdownd asked for and owns
    reason: str = ""
    fallback_sent: bool = False
    committed: bool = False
    request: ModeRequest | None = None  # a mode change not yet confirmed
    mode_failure: str = ""  # the last mode change that failed, in words ("" = none)
    # after a failed engage: the hand-over mode, and until when its late arrival is taken as ours
    late_mode: str = ""
    late_until: float = -math.inf
    # after "aborted: pilot": the modes that were ours, and until when a heartbeat back in one of
    # them contradicts the takeover (unsigned links: the "pilot" may be a forged heartbeat)
    pilot_modes: tuple[str, ...] = ()
    pilot_until: float = -math.inf


@dataclass(frozen=True)
class Decision:
    action: Action
    set_mode: str | None = None
    release_gimbal: bool = False
    land: bool = False
    events: tuple[str, ...] = ()  # human-readable, for STATUSTEXT and the log
    # answer to this tick's request: (accepted, reason); None = no request
    answer: tuple[bool, str] | None = None
    engaged_now: bool = False  # the policy should start from its initial state


@dataclass(frozen=True)
class Request:
    """An operator request: ``kind`` engage or abort."""

    kind: str
    source: str = "socket"


def engage_refusal(health: Health, limits: Limits) -> str | None:
    """Why an engage must be refused now (None: it may go ahead)."""
    if health.t - health.telemetry_t > limits.telemetry_timeout_s:
        return "no fresh telemetry"
    if health.link_overloaded:
        return "link overloaded (inbound MAVLink lost or shed)"
    if limits.engage_modes and health.flight_mode not in limits.engage_modes:
        # one rule for every engage (MAVLink, the socket, the RC switch): daemon.safety.engage_modes
        allowed = ", ".join(limits.engage_modes)
        return f"vehicle in {health.flight_mode or 'an unknown mode'}: engages are taken only from {allowed}"
    if not health.armed:
        return "vehicle not armed (touchdownd never arms)"
    if not health.in_air:
        return "vehicle not in the air (touchdownd never takes off)"
    if not health.worker_alive:
        return "detection worker not running"
    if health.t - health.camera_frame_t > limits.camera_timeout_s:
        return "no camera frames"
    if math.isfinite(health.battery_pct) and health.battery_pct < limits.min_battery_pct:
        return f"battery {health.battery_pct:.0f}% below {limits.min_battery_pct:.0f}%"
    return None


def _fault(state: SupervisorState, health: Health, now: float, limits: Limits) -> str | None:
    if now - health.telemetry_t > limits.telemetry_timeout_s:
        return f"stale telemetry ({now - health.telemetry_t:.1f} s)"
    if health.link_overloaded:
        return "link overloaded: inbound MAVLink lost or shed (an abort may have been among it)"
    if health.tick_gap_s > limits.max_tick_gap_s:
        return f"control loop stalled ({health.tick_gap_s:.2f} s between ticks, limit {limits.max_tick_gap_s:g} s)"
    if not health.worker_alive:
        return "detection worker died"
    if now - health.camera_frame_t > limits.camera_timeout_s:
        return f"camera lost ({now - health.camera_frame_t:.1f} s without frames)"
    if now - state.engaged_t > limits.max_duration_s:
        return f"engaged longer than {limits.max_duration_s:g} s"
    on, oe = state.origin_ne
    if math.isfinite(on) and math.isfinite(health.north_m):
        d = math.hypot(health.north_m - on, health.east_m - oe)
        if d > limits.max_distance_m:
            return f"{d:.0f} m from the engage point (limit {limits.max_distance_m:g} m)"
    if math.isfinite(health.altitude_m):
        if health.altitude_m > limits.max_altitude_m:
            return f"altitude {health.altitude_m:.1f} m above {limits.max_altitude_m:g} m"
        if health.altitude_m < limits.min_altitude_m and not state.committed:
            return f"altitude {health.altitude_m:.1f} m below {limits.min_altitude_m:g} m"
    if math.isfinite(health.battery_pct) and health.battery_pct < limits.min_battery_pct:
        return f"battery {health.battery_pct:.0f}% below {limits.min_battery_pct:.0f}%"
    return None


def supervise(
    state: SupervisorState,
    health: Health,
    now: float,
    limits: Limits,
    request: Request | None = None,
) -> tuple[SupervisorState, Decision]:
    """One supervisor tick (call it before the policy, every control period)."""
    e = state.engagement
    fresh = now - health.telemetry_t <= limits.telemetry_timeout_s
    # the flight mode is as fresh as the heartbeat, whatever the attitude stream does
    hb_t = health.telemetry_t if health.heartbeat_t is None else health.heartbeat_t
    mode_fresh = now - hb_t <= limits.telemetry_timeout_s
    kind = request.kind if request is not None else None
    if kind not in (None, "engage", "abort"):
        return state, Decision(Action.STOP if e is Engagement.IDLE else Action.ZERO, answer=(False, "unknown request"))

    if e is Engagement.IDLE:
        if kind == "abort":
            return state, Decision(Action.STOP, answer=(False, "not engaged"))
        if kind == "engage":
            why = engage_refusal(health, limits)
            if why is not None:
                return state, Decision(Action.STOP, answer=(False, why), events=(f"engage refused: {why}",))
            new = _taken(Engagement.ENGAGING, now, health, limits.handover_mode)
            if health.flight_mode == limits.handover_mode:
                new = replace(new, engagement=Engagement.ENGAGED)
                return new, Decision(Action.POLICY, answer=(True, "engaged"), events=("engaged",), engaged_now=True)
            new = replace(
                new, request=ModeRequest(limits.handover_mode, "mode", now, now, from_mode=health.flight_mode)
            )
            return new, Decision(
                _engaging_action(limits),
                set_mode=limits.handover_mode,
                answer=(True, f"switching to {limits.handover_mode}"),
                events=(f"engaging: asking for {limits.handover_mode}",),
            )
        if state.pilot_modes and now <= state.pilot_until and mode_fresh and health.flight_mode in state.pilot_modes:
            # the autopilot reports the mode we were flying in again: the "pilot" mode came from
            # a heartbeat the autopilot contradicts (forged, or another vehicle's). The vehicle is
            # in a mode of ours and nobody flies it: hand it to the fallback, once, and say why
            why = (
                f"takeover unconfirmed: the autopilot reports {health.flight_mode} again "
                f"{now - state.since:.1f} s after a heartbeat in another mode (forged, or not the autopilot's?)"
            )
            back = replace(state, pilot_modes=(), pilot_until=-math.inf, reason="aborted: pilot (unconfirmed)")
            if not limits.fallback_mode:
                return back, Decision(Action.STOP, events=(f"{why}; no fallback mode configured",))
            return back, Decision(
                Action.STOP, set_mode=limits.fallback_mode, events=(f"{why}; asking for {limits.fallback_mode} once",)
            )
        if state.late_mode and mode_fresh and health.flight_mode == state.late_mode and now <= state.late_until:
            # our hand-over request took effect after the engage had failed: the
            # vehicle is in a mode we asked for and nobody flies it
            why = f"{state.late_mode} arrived after the engage had failed"
            held = _taken(Engagement.HOLDING, now, health, state.late_mode, why)
            return held, Decision(Action.ZERO, events=(f"fault: {why}; holding",))
        return state, Decision(Action.STOP)

    # from here on touchdownd owns (or is taking) the vehicle
    if mode_fresh and health.flight_mode and health.flight_mode not in state.modes and e is not Engagement.ENGAGING:
        pilot = replace(
            _idle(now, "aborted: pilot"),
            pilot_modes=state.modes,
            pilot_until=now + PILOT_CONFIRM_S,
        )
        words = f"aborted: pilot (mode {health.flight_mode})"
        return pilot, Decision(Action.STOP, release_gimbal=True, events=(words,))

    if e is Engagement.ENGAGING:
        if kind == "abort":
            return _idle(now, "aborted: operator"), Decision(
                Action.STOP, answer=(True, "aborted"), events=("aborted: operator (while engaging)",)
            )
        if fresh and health.flight_mode == limits.handover_mode:
            new = replace(state, engagement=Engagement.ENGAGED, since=now, engaged_t=now, request=None)
            return new, Decision(Action.POLICY, events=("engaged",), engaged_now=True)
        req = state.request
        why = None
        if req is not None and mode_fresh and health.flight_mode not in (req.from_mode, limits.handover_mode):
            # the pilot chose another mode while we waited: theirs, not ours to override
            why = f"engage failed: the mode changed to {health.flight_mode} while asking for {req.mode}"
        elif req is not None and _refused(req, health):
            why = f"engage failed: the autopilot refused {req.mode} ({health.refusal or 'refused'})"
        elif now - state.since > limits.engage_timeout_s:
            why = f"engage failed: still in {health.flight_mode or 'unknown mode'} after {limits.engage_timeout_s:g} s"
        if why is not None:
            failed = replace(
                _idle(now, why),
                mode_failure=why,
                late_mode=limits.handover_mode,
                late_until=now + limits.engage_timeout_s,
            )
            return failed, Decision(Action.STOP, events=(why,))
        state, resend = _resend(state, health, now, limits, mode_fresh)
        answer = (True, "engaging") if kind == "engage" else None
        return state, Decision(_engaging_action(limits), set_mode=resend, answer=answer)

    if e is Engagement.ENGAGED:
        if kind == "engage":
            return state, Decision(Action.POLICY, answer=(True, "already engaged"))
        if kind == "abort":
            return _hold(state, now, "aborted: operator"), Decision(
                Action.ZERO, answer=(True, "aborted"), events=("aborted: operator",)
            )
        if state.committed and mode_fresh and (not health.armed or not health.in_air):
            return _idle(now, "landed"), Decision(Action.STOP, release_gimbal=True, events=("landed",))
        why = _fault(state, health, now, limits)
        if why is None and state.request is not None:
            req = state.request
            if mode_fresh and health.flight_mode == req.mode:
                state = replace(state, request=None)  # LAND confirmed: the autopilot lands
            elif _refused(req, health):
                why = f"the autopilot refused {req.mode} ({health.refusal or 'refused'})"
            elif now - req.first_t > limits.mode_confirm_s:
                why = f"{req.mode} not confirmed within {limits.mode_confirm_s:g} s"
            else:
                # committed, LAND not yet seen: hold still (the vehicle is still in
                # GUIDED) and ask again
                state, resend = _resend(state, health, now, limits, mode_fresh)
                return state, Decision(Action.ZERO, land=resend is not None)
        if why is not None:
            held = replace(_hold(state, now, why), request=None)
            if state.request is not None:
                held = replace(held, mode_failure=why)
            return held, Decision(Action.ZERO, events=(f"fault: {why}; holding",))
        return state, Decision(Action.POLICY)

    # HOLDING: zero velocity for hold_s, then the fallback mode, until it is confirmed
    if kind == "engage":
        return state, Decision(Action.ZERO, answer=(False, f"holding after: {state.reason}"))
    ans: tuple[bool, str] | None = (True, "already stopping") if kind == "abort" else None
    if now - state.since < limits.hold_s:
        return state, Decision(Action.ZERO, answer=ans)
    if not limits.fallback_mode:
        return _released(now, state), Decision(Action.STOP, release_gimbal=True, answer=ans, events=("released",))
    if not state.fallback_sent:
        new = replace(
            state,
            fallback_sent=True,
            modes=(*state.modes, limits.fallback_mode),
            request=ModeRequest(
                limits.fallback_mode, "mode", now, now, from_mode=health.flight_mode if mode_fresh else ""
            ),
        )
        return new, Decision(
            Action.ZERO, set_mode=limits.fallback_mode, answer=ans, events=(f"fallback: {limits.fallback_mode}",)
        )
    if mode_fresh and health.flight_mode == limits.fallback_mode:
        done = f"released ({limits.fallback_mode} confirmed)"
        released = _released(now, state)
        if state.request is not None and state.request.failed:
            released = replace(released, mode_failure="")  # it was reported failed, and has shown after all
            done = f"released ({limits.fallback_mode} confirmed after {now - state.request.first_t:.1f} s)"
        return released, Decision(Action.STOP, release_gimbal=True, answer=ans, events=(done,))
    events: tuple[str, ...] = ()
    req = state.request
    if req is not None and not req.failed and (_refused(req, health) or now - req.first_t > limits.mode_confirm_s):
        words = f"refused ({health.refusal or 'refused'})" if _refused(req, health) else "not confirmed"
        why = (
            f"fallback {req.mode} {words} after {now - req.first_t:.1f} s; vehicle in "
            f"{health.flight_mode or 'unknown mode'}: holding still, asking again"
        )
        state = replace(state, request=replace(req, failed=True), mode_failure=why)
        events = (why,)
    state, resend = _resend(state, health, now, limits, mode_fresh)
    return state, Decision(Action.ZERO, set_mode=resend, answer=ans, events=events)


def _taken(e: Engagement, now: float, health: Health, mode: str, reason: str = "") -> SupervisorState:
    """The vehicle becomes ours (in ``mode``) at ``now``: limits count from here."""
    return SupervisorState(
        engagement=e, since=now, engaged_t=now, origin_ne=(health.north_m, health.east_m), modes=(mode,), reason=reason
    )


def _refused(req: ModeRequest, health: Health) -> bool:
    """The autopilot answered a request sent at or after ``req.first_t`` with a refusal."""
    t = health.land_refused_t if req.via == "land" else health.mode_refused_t
    return t >= req.first_t


def _resend(
    state: SupervisorState, health: Health, now: float, limits: Limits, mode_fresh: bool
) -> tuple[SupervisorState, str | None]:
    """Send the pending mode request again once ``mode_retry_s`` has passed (None: not now).

    Never blind: only while a fresh heartbeat shows the vehicle still where it
    was asked from, or in a mode touchdownd owns (a pilot's choice is never
    overridden, also not one made while telemetry was stale).
    """
    req = state.request
    if req is None or now - req.sent_t < limits.mode_retry_s:
        return state, None
    if not mode_fresh or health.flight_mode not in (req.from_mode, *state.modes):
        return state, None
    return replace(state, request=replace(req, sent_t=now)), req.mode


def _released(now: float, state: SupervisorState) -> SupervisorState:
    return replace(_idle(now, state.reason), mode_failure=state.mode_failure)


def _engaging_action(limits: Limits) -> Action:
    """While the hand-over mode is requested: PX4 accepts OFFBOARD only while
    setpoints already stream (> 2 Hz), so stream zeros; ArduPilot's GUIDED
    needs nothing before, so send nothing."""
    return Action.ZERO if limits.handover_mode == "OFFBOARD" else Action.STOP


def mark_committed(state: SupervisorState, limits: Limits, now: float, mode: str = "") -> SupervisorState:
    """Call when sending the autopilot's LAND at commit: that mode is then ours
    too, and it must show in the heartbeat within ``mode_confirm_s``. ``mode``:
    another landing mode asked for by DO_SET_MODE instead of LAND by NAV_LAND
    (PX4's PRECLAND, ``daemon.commit: precland``)."""
    if state.committed or state.engagement is not Engagement.ENGAGED:
        return state
    mode = mode or limits.land_mode
    req = ModeRequest(mode, "land" if mode == limits.land_mode else "mode", now, now)
    return replace(state, committed=True, modes=(*state.modes, mode), request=req)


def mark_gave_up(state: SupervisorState, now: float, reason: str) -> SupervisorState:
    """Call when the unmarked-ground policy gives up: hold still, then the fallback mode, as after
    a fault (never a landing). Only while engaged and not yet committed."""
    if state.committed or state.engagement is not Engagement.ENGAGED:
        return state
    return _hold(state, now, f"gave up: {reason}")


def mark_fault(state: SupervisorState, now: float, reason: str) -> SupervisorState:
    """Call when the daemon itself failed (an exception in its tick): an owned vehicle is held,
    then handed to the fallback mode, as after any fault. Idle: nothing changes."""
    if state.engagement is Engagement.IDLE or state.engagement is Engagement.HOLDING:
        return state
    if state.committed and state.request is None:
        return state  # LAND confirmed: the autopilot lands, nothing of ours is needed
    return _hold(replace(state, request=None), now, reason)  # engaging or engaged


def _idle(now: float, reason: str) -> SupervisorState:
    return SupervisorState(engagement=Engagement.IDLE, since=now, reason=reason)


def _hold(state: SupervisorState, now: float, reason: str) -> SupervisorState:
    return replace(state, engagement=Engagement.HOLDING, since=now, reason=reason)
