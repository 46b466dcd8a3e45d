"""The safety supervisor: ownership, pilot override, faults, hold and fallback."""

from __future__ import annotations

import dataclasses
import math

import pytest

from touchdownd.daemon.supervisor import (
    Action,
    Engagement,
    Health,
    Limits,
    Request,
    SupervisorState,
    mark_committed,
    supervise,
)

L = Limits()


def healthy(t: float, **kw) -> Health:
    base = dict(
        t=t,
        telemetry_t=t,
        flight_mode="GUIDED",
        armed=True,
        in_air=True,
        north_m=0.0,
        east_m=0.0,
        altitude_m=15.0,
        battery_pct=80.0,
        worker_alive=True,
        camera_frame_t=t,
    )
    base.update(kw)
    return Health(**base)


def engaged(t: float = 0.0) -> SupervisorState:
    s, d = supervise(SupervisorState(), healthy(t), t, L, Request("engage"))
    assert s.engagement is Engagement.ENGAGED and d.action is Action.POLICY and d.engaged_now
    return s


def test_idle_never_commands():
    s, d = supervise(SupervisorState(), healthy(1.0), 1.0, L)
    assert d.action is Action.STOP and d.set_mode is None and s.engagement is Engagement.IDLE


@pytest.mark.parametrize(
    "kw,why",
    [
        (dict(armed=False), "not armed"),
        (dict(in_air=False), "not in the air"),
        (dict(telemetry_t=-5.0), "no fresh telemetry"),
        (dict(worker_alive=False), "worker"),
        (dict(camera_frame_t=-9.0), "no camera frames"),
        (dict(battery_pct=10.0), "battery 10%"),
    ],
)
def test_engage_refused_with_the_reason(kw, why):
    s, d = supervise(SupervisorState(), healthy(1.0, **kw), 1.0, L, Request("engage"))
    assert s.engagement is Engagement.IDLE and d.action is Action.STOP
    assert d.answer is not None and not d.answer[0] and why in d.answer[1]


def test_engage_from_another_mode_asks_for_guided_then_waits_for_it():
    s, d = supervise(SupervisorState(), healthy(1.0, flight_mode="LOITER"), 1.0, L, Request("engage"))
    assert s.engagement is Engagement.ENGAGING and d.set_mode == "GUIDED" and d.action is Action.STOP
    assert d.answer == (True, "switching to GUIDED")
    s, d = supervise(s, healthy(1.5, flight_mode="LOITER"), 1.5, L)
    assert s.engagement is Engagement.ENGAGING and d.action is Action.STOP  # still not ours
    s, d = supervise(s, healthy(2.0), 2.0, L)
    assert s.engagement is Engagement.ENGAGED and d.action is Action.POLICY and d.engaged_now


def test_engage_times_out_if_the_mode_never_changes():
    s, _ = supervise(SupervisorState(), healthy(1.0, flight_mode="LOITER"), 1.0, L, Request("engage"))
    s, d = supervise(s, healthy(7.0, flight_mode="LOITER"), 7.0, L)
    assert s.engagement is Engagement.IDLE and "engage failed" in d.events[0] and d.action is Action.STOP


@pytest.mark.parametrize("mode", ["LOITER", "STABILIZE", "BRAKE", "RTL", "LAND"])
def test_pilot_mode_change_stops_at_once_and_says_so(mode):
    s = engaged()
    s, d = supervise(s, healthy(0.05, flight_mode=mode), 0.05, L)
    assert d.action is Action.STOP and d.set_mode is None and d.release_gimbal
    assert s.engagement is Engagement.IDLE and s.reason == "aborted: pilot"
    assert any(e.startswith("aborted: pilot") for e in d.events)
    # and it stays out: no setpoints, no mode changes afterwards
    s, d = supervise(s, healthy(0.1, flight_mode=mode), 0.1, L)
    assert d.action is Action.STOP and d.set_mode is None


def test_pilot_override_wins_over_every_fault_and_over_holding():
    s = engaged()
    s, d = supervise(s, healthy(0.5, flight_mode="LOITER", worker_alive=False, battery_pct=1.0), 0.5, L)
    assert d.action is Action.STOP and s.reason == "aborted: pilot"
    s = engaged()
    s, d = supervise(s, healthy(0.5, worker_alive=False), 0.5, L)
    assert s.engagement is Engagement.HOLDING
    s, d = supervise(s, healthy(0.6, flight_mode="POSHOLD"), 0.6, L)
    assert d.action is Action.STOP and d.set_mode is None and s.reason == "aborted: pilot"


@pytest.mark.parametrize(
    "kw,why",
    [
        (dict(telemetry_t=-1.5), "stale telemetry"),
        (dict(worker_alive=False), "detection worker died"),
        (dict(camera_frame_t=-2.5), "camera lost"),
        (dict(north_m=150.0, east_m=150.0), "from the engage point"),
        (dict(altitude_m=200.0), "above"),
        (dict(altitude_m=-3.0), "below"),
        (dict(battery_pct=19.0), "battery 19%"),
    ],
)
def test_faults_hold_still_then_fall_back_once(kw, why):
    s = engaged()
    s, d = supervise(s, healthy(0.5, **kw), 0.5, L)
    assert s.engagement is Engagement.HOLDING and d.action is Action.ZERO
    assert why in s.reason and any("fault" in e for e in d.events)
    s, d = supervise(s, healthy(1.5, **kw), 1.5, L)
    assert d.action is Action.ZERO and d.set_mode is None  # holding for hold_s
    s, d = supervise(s, healthy(2.6, **kw, flight_mode="GUIDED"), 2.6, L)
    assert d.action is Action.ZERO and d.set_mode == "LOITER"
    # (the hand-back is confirmed only by fresh telemetry: stale data says nothing)
    fresh = {k: v for k, v in kw.items() if k != "telemetry_t"}
    s, d = supervise(s, healthy(2.7, **fresh, flight_mode="LOITER"), 2.7, L)
    # LOITER was our own request: not mistaken for the pilot; released once it shows
    assert d.action is Action.STOP and d.release_gimbal and s.engagement is Engagement.IDLE
    assert why in s.reason and d.events == ("released (LOITER confirmed)",)


def test_stale_telemetry_holds_even_though_the_mode_cannot_be_checked():
    s = engaged()
    s, d = supervise(s, healthy(3.0, telemetry_t=0.0, flight_mode="LOITER"), 3.0, L)
    # the LOITER is 3 s old: not evidence of a pilot; treat as no data
    assert d.action is Action.ZERO and "stale telemetry" in s.reason


def test_max_duration():
    s = engaged()
    s, d = supervise(s, healthy(L.max_duration_s + 1), L.max_duration_s + 1, L)
    assert d.action is Action.ZERO and "longer than" in s.reason


def test_operator_abort_holds_then_falls_back():
    s = engaged()
    s, d = supervise(s, healthy(1.0), 1.0, L, Request("abort"))
    assert d.action is Action.ZERO and d.answer == (True, "aborted") and s.reason == "aborted: operator"
    s, d = supervise(s, healthy(3.1), 3.1, L)
    assert d.set_mode == "LOITER"


def test_abort_when_idle_is_refused_and_unknown_requests_are_errors():
    s, d = supervise(SupervisorState(), healthy(1.0), 1.0, L, Request("abort"))
    assert d.answer == (False, "not engaged") and d.action is Action.STOP
    s, d = supervise(engaged(), healthy(1.0), 1.0, L, Request("launch"))
    assert d.answer == (False, "unknown request") and d.action is Action.ZERO


def test_commit_makes_land_ours_and_touchdown_finishes():
    s = mark_committed(engaged(), L, 0.5)
    s, d = supervise(s, healthy(1.0, flight_mode="LAND", altitude_m=-0.5), 1.0, L)
    assert d.action is Action.POLICY and s.engagement is Engagement.ENGAGED  # LAND is ours now
    assert s.request is None  # and confirmed
    s, d = supervise(s, healthy(5.0, flight_mode="LAND", in_air=False), 5.0, L)
    assert s.engagement is Engagement.IDLE and s.reason == "landed" and d.action is Action.STOP
    # before commit LAND is the pilot's
    s, d = supervise(engaged(), healthy(1.0, flight_mode="LAND"), 1.0, L)
    assert s.reason == "aborted: pilot"


def test_no_fallback_mode_configured_just_stops_after_the_hold():
    lim = dataclasses.replace(L, fallback_mode="")
    s, _ = supervise(engaged(), healthy(0.5, worker_alive=False), 0.5, lim)
    s, d = supervise(s, healthy(3.0, worker_alive=False), 3.0, lim)
    assert d.set_mode is None and d.action is Action.STOP and s.engagement is Engagement.IDLE


def test_nan_position_and_battery_are_not_faults():
    s = engaged()
    h = healthy(1.0, north_m=math.nan, east_m=math.nan, battery_pct=math.nan, altitude_m=math.nan)
    s, d = supervise(s, h, 1.0, L)
    assert d.action is Action.POLICY


def test_px4_offboard_handover_streams_zero_setpoints_while_switching():
    px4 = dataclasses.replace(L, handover_mode="OFFBOARD", fallback_mode="HOLD")
    s, d = supervise(SupervisorState(), healthy(1.0, flight_mode="POSCTL"), 1.0, px4, Request("engage"))
    assert d.set_mode == "OFFBOARD" and d.action is Action.ZERO  # PX4 needs the stream first
    s, d = supervise(s, healthy(1.2, flight_mode="POSCTL"), 1.2, px4)
    assert d.action is Action.ZERO and s.engagement is Engagement.ENGAGING
    s, d = supervise(s, healthy(1.4, flight_mode="OFFBOARD"), 1.4, px4)
    assert d.action is Action.POLICY
    # ArduPilot: nothing is sent until GUIDED shows
    s, d = supervise(SupervisorState(), healthy(1.0, flight_mode="LOITER"), 1.0, L, Request("engage"))
    assert d.action is Action.STOP


# ------------------------------------------------------------------ mode changes are confirmed
def test_the_handover_request_is_sent_again_until_it_shows():
    s, d = supervise(SupervisorState(), healthy(1.0, flight_mode="LOITER"), 1.0, L, Request("engage"))
    assert d.set_mode == "GUIDED"
    s, d = supervise(s, healthy(1.2, flight_mode="LOITER"), 1.2, L)
    assert d.set_mode is None  # not yet due
    s, d = supervise(s, healthy(1.55, flight_mode="LOITER"), 1.55, L)
    assert d.set_mode == "GUIDED" and d.action is Action.STOP  # lost? ask again
    s, d = supervise(s, healthy(1.7, flight_mode="GUIDED"), 1.7, L)
    assert d.engaged_now and s.request is None


def test_a_refused_handover_fails_the_engage_at_once_with_the_reason():
    s, _ = supervise(SupervisorState(), healthy(1.0, flight_mode="LOITER"), 1.0, L, Request("engage"))
    h = healthy(1.1, flight_mode="LOITER", mode_refused_t=1.05, refusal="DENIED")
    s, d = supervise(s, h, 1.1, L)
    assert s.engagement is Engagement.IDLE and d.action is Action.STOP
    assert "refused GUIDED (DENIED)" in d.events[0] and "refused GUIDED" in s.mode_failure
    # a refusal of an earlier request does not count
    s, _ = supervise(SupervisorState(), healthy(1.0, flight_mode="LOITER"), 1.0, L, Request("engage"))
    s, d = supervise(s, healthy(1.1, flight_mode="LOITER", mode_refused_t=0.5), 1.1, L)
    assert s.engagement is Engagement.ENGAGING


def test_a_late_guided_after_a_failed_engage_is_held_and_handed_back():
    s, _ = supervise(SupervisorState(), healthy(1.0, flight_mode="LOITER"), 1.0, L, Request("engage"))
    s, d = supervise(s, healthy(6.5, flight_mode="LOITER"), 6.5, L)
    assert s.engagement is Engagement.IDLE and "engage failed" in d.events[0]
    s, d = supervise(s, healthy(7.0, flight_mode="GUIDED"), 7.0, L)  # the request took effect late
    assert s.engagement is Engagement.HOLDING and d.action is Action.ZERO and "arrived after" in s.reason
    s, d = supervise(s, healthy(9.1, flight_mode="GUIDED"), 9.1, L)
    assert d.set_mode == "LOITER"
    s, d = supervise(s, healthy(9.3, flight_mode="LOITER"), 9.3, L)
    assert s.engagement is Engagement.IDLE and d.action is Action.STOP
    # a GUIDED long after the failure is somebody else's
    s, _ = supervise(SupervisorState(), healthy(1.0, flight_mode="LOITER"), 1.0, L, Request("engage"))
    s, _ = supervise(s, healthy(6.5, flight_mode="LOITER"), 6.5, L)
    s, d = supervise(s, healthy(30.0, flight_mode="GUIDED"), 30.0, L)
    assert s.engagement is Engagement.IDLE and d.action is Action.STOP


def test_a_lost_land_is_sent_again_holding_still_then_is_a_fault():
    s = mark_committed(engaged(), L, 1.0)
    s, d = supervise(s, healthy(1.2), 1.2, L)
    assert d.action is Action.ZERO and not d.land  # still GUIDED: hold still
    s, d = supervise(s, healthy(1.6), 1.6, L)
    assert d.action is Action.ZERO and d.land  # asked again
    s, d = supervise(s, healthy(4.1), 4.1, L)
    assert s.engagement is Engagement.HOLDING and "LAND not confirmed within 3 s" in s.reason
    assert "LAND not confirmed" in s.mode_failure
    s, d = supervise(s, healthy(6.2), 6.2, L)
    assert d.set_mode == "LOITER"
    # a refused LAND is a fault at once
    s = mark_committed(engaged(), L, 1.0)
    s, d = supervise(s, healthy(1.1, land_refused_t=1.05, refusal="DENIED"), 1.1, L)
    assert s.engagement is Engagement.HOLDING and "refused LAND (DENIED)" in s.reason


def test_a_lost_fallback_keeps_the_vehicle_stopped_and_is_reported_not_released():
    s = _hold_to_fallback()
    sent = 0
    events: list[str] = []
    t = 2.6
    while t < 7.0:
        t += 0.05
        s, d = supervise(s, healthy(t), t, L)  # the vehicle stays in GUIDED
        assert d.action is Action.ZERO and s.engagement is Engagement.HOLDING
        sent += d.set_mode == "LOITER"
        events += d.events
    assert sent >= 7  # every 0.5 s
    assert not any("released" in e for e in events)
    assert sum("not confirmed" in e for e in events) == 1 and "holding still" in s.mode_failure
    s, d = supervise(s, healthy(7.1, flight_mode="LOITER"), 7.1, L)
    assert s.engagement is Engagement.IDLE and d.action is Action.STOP
    assert d.events == ("released (LOITER confirmed after 4.5 s)",) and s.mode_failure == ""  # resolved


def test_a_refused_fallback_is_reported_and_the_vehicle_stays_stopped():
    s = _hold_to_fallback()
    s, d = supervise(s, healthy(2.7, mode_refused_t=2.65, refusal="DENIED"), 2.7, L)
    assert d.action is Action.ZERO and "refused (DENIED)" in d.events[0]
    assert s.engagement is Engagement.HOLDING


def _hold_to_fallback() -> SupervisorState:
    s, _ = supervise(engaged(), healthy(0.5, worker_alive=False), 0.5, L)
    s, d = supervise(s, healthy(2.6), 2.6, L)
    assert d.set_mode == "LOITER"
    return s


# ------------------------------------------------------------------ the mode is as fresh as the heartbeat
def test_with_the_attitude_lost_but_heartbeats_fresh_the_fallback_is_confirmed():
    s, d = supervise(engaged(), healthy(0.5), 0.5, L)
    lost = dict(telemetry_t=0.4)  # attitude stopped at 0.4 s; heartbeats go on
    s, d = supervise(s, healthy(1.5, **lost, heartbeat_t=1.5), 1.5, L)
    assert s.engagement is Engagement.HOLDING and "stale telemetry" in s.reason
    s, d = supervise(s, healthy(3.6, **lost, heartbeat_t=3.6), 3.6, L)
    assert d.set_mode == "LOITER"
    s, d = supervise(s, healthy(3.8, **lost, heartbeat_t=3.8, flight_mode="LOITER"), 3.8, L)
    assert s.engagement is Engagement.IDLE and "LOITER confirmed" in d.events[0]


def test_with_the_attitude_lost_a_pilot_mode_change_is_seen_and_never_overridden():
    s, _ = supervise(engaged(), healthy(0.5), 0.5, L)
    lost = dict(telemetry_t=0.4)
    s, _ = supervise(s, healthy(1.5, **lost, heartbeat_t=1.5), 1.5, L)
    s, d = supervise(s, healthy(3.6, **lost, heartbeat_t=3.6), 3.6, L)
    assert d.set_mode == "LOITER"
    s, d = supervise(s, healthy(3.9, **lost, heartbeat_t=3.9, flight_mode="POSHOLD"), 3.9, L)
    assert s.reason == "aborted: pilot" and d.action is Action.STOP
    for t in (4.5, 5.0, 6.0):
        s, d = supervise(s, healthy(t, **lost, heartbeat_t=t, flight_mode="POSHOLD"), t, L)
        assert d.set_mode is None and d.action is Action.STOP


def test_a_mode_request_is_never_repeated_blind():
    s = _hold_to_fallback()
    # the whole link goes stale after the first request: no repeats while we cannot see the mode
    for t in (3.2, 3.8, 4.4, 6.0):
        s, d = supervise(s, healthy(t, telemetry_t=2.1, heartbeat_t=2.1), t, L)
        assert d.set_mode is None and d.action is Action.ZERO
    # seen again, still GUIDED (ours): asked again
    s, d = supervise(s, healthy(6.1), 6.1, L)
    assert d.set_mode == "LOITER"


def test_an_engage_stops_asking_when_the_pilot_picks_another_mode_meanwhile():
    s, _ = supervise(SupervisorState(), healthy(1.0, flight_mode="LOITER"), 1.0, L, Request("engage"))
    s, d = supervise(s, healthy(1.6, flight_mode="POSHOLD"), 1.6, L)
    assert s.engagement is Engagement.IDLE and d.set_mode is None and "changed to POSHOLD" in d.events[0]


# ------------------------------------------------------------------ issue 27: unsigned takeovers, overload, stalls
def pilot_abort(t: float = 1.0) -> SupervisorState:
    s, d = supervise(engaged(0.0), healthy(t, flight_mode="LOITER"), t, L)
    assert s.engagement is Engagement.IDLE and s.reason == "aborted: pilot" and d.set_mode is None
    return s


def test_a_takeover_the_autopilot_contradicts_is_unconfirmed_and_the_fallback_asked_once():
    s = pilot_abort(1.0)
    # the autopilot's own heartbeats go on reporting GUIDED: the "pilot" heartbeat was not its
    s, d = supervise(s, healthy(1.3, flight_mode="GUIDED"), 1.3, L)
    assert d.action is Action.STOP and d.set_mode == L.fallback_mode
    assert any("takeover unconfirmed" in e for e in d.events) and s.reason == "aborted: pilot (unconfirmed)"
    for k in range(1, 40):  # once: never again, whatever the heartbeats say
        t = 1.3 + 0.05 * k
        s, d = supervise(s, healthy(t, flight_mode="GUIDED" if k % 2 else "LOITER"), t, L)
        assert d.action is Action.STOP and d.set_mode is None


def test_a_takeover_the_heartbeats_confirm_is_final():
    s = pilot_abort(1.0)
    for k in range(1, 100):
        t = 1.0 + 0.05 * k
        s, d = supervise(s, healthy(t, flight_mode="LOITER"), t, L)
        assert d.action is Action.STOP and d.set_mode is None
    # after the window, a GUIDED chosen by someone else is theirs
    s, d = supervise(s, healthy(9.0, flight_mode="GUIDED"), 9.0, L)
    assert d.set_mode is None


def test_a_takeover_seen_only_on_a_stale_heartbeat_is_not_contradicted_by_it():
    s = pilot_abort(1.0)
    s, d = supervise(s, healthy(1.5, flight_mode="GUIDED", heartbeat_t=-10.0), 1.5, L)
    assert d.set_mode is None


def test_an_overloaded_link_holds_an_engagement_and_refuses_an_engage():
    s, d = supervise(engaged(0.0), healthy(1.0, link_overloaded=True), 1.0, L)
    assert s.engagement is Engagement.HOLDING and d.action is Action.ZERO and "link overloaded" in s.reason
    s, d = supervise(SupervisorState(), healthy(1.0, link_overloaded=True), 1.0, L, Request("engage"))
    assert s.engagement is Engagement.IDLE and d.answer is not None and "overloaded" in d.answer[1]


def test_a_stalled_control_loop_holds():
    s, d = supervise(engaged(0.0), healthy(1.0, tick_gap_s=L.max_tick_gap_s + 0.1), 1.0, L)
    assert s.engagement is Engagement.HOLDING and d.action is Action.ZERO and "stalled" in s.reason
    s, d = supervise(engaged(0.0), healthy(1.0, tick_gap_s=L.max_tick_gap_s - 0.1), 1.0, L)
    assert s.engagement is Engagement.ENGAGED


def test_mark_fault_holds_an_owned_vehicle_but_lets_a_confirmed_land_land():
    from touchdownd.daemon.supervisor import mark_fault

    s = mark_fault(engaged(0.0), 1.0, "internal error")
    assert s.engagement is Engagement.HOLDING and s.reason == "internal error"
    assert mark_fault(SupervisorState(), 1.0, "x").engagement is Engagement.IDLE
    landing = dataclasses.replace(mark_committed(engaged(0.0), L, 0.5), request=None)
    assert mark_fault(landing, 1.0, "x") == landing
