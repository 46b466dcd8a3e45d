"""Every transition of the unmarked-ground policy (touchdownd.policy.unmarked), its commands,
the rejected-ground memory and the give-ups."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from test_policy import DOWN, seen, unseen

from touchdownd.perception.candidates import Candidate
from touchdownd.policy.machine import Cameras, Context
from touchdownd.policy.unmarked import (
    OWN_MODES,
    Rejected,
    TerrainInputs,
    UnmarkedContext,
    UnmarkedState,
    excluded,
    step,
)
from touchdownd.records import GeometricEstimate, GeometricVerdict, Mode

NAN = float("nan")


@pytest.fixture(scope="module")
def uctx(cfg) -> UnmarkedContext:
    return UnmarkedContext(Context(cfg.policy, Cameras.from_config(cfg)), cfg.policy.unmarked, cfg.geometric)


def cand(pan: float = 10.0, tilt: float = -30.0) -> Candidate:
    p, t = math.radians(pan), math.radians(tilt)
    d = (math.cos(t) * math.cos(p), math.cos(t) * math.sin(p), -math.sin(t))
    return Candidate(320.0, 300.0, d, pan, tilt, 3.0, 4.2, 0.1, 0.5)


def estimate(t: float, safety: float, frames: int = 20) -> GeometricEstimate:
    v = GeometricVerdict(safety > 0.5, 4.0, (240.0, 320.0), 30.0, 45.0, 0.95, 0.0, "")
    return GeometricEstimate(t, 1, "m350-down", (480, 640), "two-radii", v, safety, frames)


def at(mode: Mode, since: float = 0.0, last_seen: float | None = None, **kw) -> UnmarkedState:
    """A state in ``mode`` since ``since``, the point last seen at ``last_seen`` (default: then)."""
    s = UnmarkedState.initial(0.0, "h20t-zoom", 1.0)
    pad = dataclasses.replace(s.pad, mode=mode, mode_since=since, last_seen_t=since if last_seen is None else last_seen)
    s = dataclasses.replace(s, mode=mode, mode_since=since, pad=pad)
    return dataclasses.replace(s, **kw)


AIMED = {"gimbal_tilt_deg": -45.0}
BELOW = {"pad_tilt_deg": -89.0, "nadir_forward_deg": 1.0, "nadir_right_deg": 0.0, **DOWN}
CHECKING = {"check_t": 10.0, "last_data_t": 10.0}

# (source mode, state fields, observation, inputs, now, destination)
TRANSITIONS = [
    (Mode.STATIC_SEARCH, {}, unseen(1.0), TerrainInputs((cand(),), 0.9), 1.0, Mode.AIM_CAMERA),
    (Mode.SEARCH_DOWN, {}, unseen(1.0), TerrainInputs((cand(),), 0.9), 1.0, Mode.AIM_CAMERA),
    (Mode.SEARCH_UP, {}, unseen(1.0), TerrainInputs((cand(),), 0.9), 1.0, Mode.AIM_CAMERA),
    (Mode.STATIC_SEARCH, {}, unseen(30.0), TerrainInputs(), 30.0, Mode.SEARCH_DOWN),  # the marked sweeps
    (Mode.AIM_CAMERA, {}, seen(1.0, **AIMED), TerrainInputs(), 1.0, Mode.AIM_DRONE),
    (Mode.AIM_DRONE, {}, seen(1.0, **AIMED), TerrainInputs(), 1.0, Mode.APPROACH),
    (Mode.AIM_CAMERA, {}, unseen(5.0, last=0.5), TerrainInputs(), 5.0, Mode.STATIC_SEARCH),
    (Mode.APPROACH, {}, seen(1.0, **BELOW), TerrainInputs(), 1.0, Mode.HORIZONTAL_ALIGNMENT),
    (Mode.HORIZONTAL_ALIGNMENT, {}, seen(1.0, **BELOW), TerrainInputs(), 1.0, Mode.SITE_DESCENT),
    (Mode.HORIZONTAL_ALIGNMENT, {}, unseen(1.2, last=0.1), TerrainInputs(), 1.2, Mode.STATIC_SEARCH),
    (Mode.SITE_DESCENT, {}, seen(1.0, **BELOW), TerrainInputs(altitude_m=5.4, altitude_t=1.0), 1.0, Mode.SITE_CHECK),
    (
        Mode.SITE_DESCENT,
        {},
        seen(1.0, **{**BELOW, "nadir_forward_deg": 4.0}),
        TerrainInputs(altitude_m=9.0, altitude_t=1.0),
        1.0,
        Mode.HORIZONTAL_ALIGNMENT,
    ),
    (
        Mode.SITE_DESCENT,
        {},
        unseen(1.2, last=0.1),
        TerrainInputs(altitude_m=9.0, altitude_t=1.2),
        1.2,
        Mode.SITE_REJECTED,
    ),
    (Mode.SITE_DESCENT, {"last_data_t": 1.0}, seen(4.5, **BELOW), TerrainInputs(), 4.5, Mode.SITE_REJECTED),
    (
        Mode.SITE_CHECK,
        {"since": 10.0, **CHECKING},
        seen(15.0, **BELOW),
        TerrainInputs(geometric=estimate(14.9, 0.8), altitude_m=3.4, altitude_t=15.0),
        15.0,
        Mode.COMMIT,
    ),
    (
        Mode.SITE_CHECK,
        {"since": 10.0, **CHECKING},
        seen(15.0, **BELOW),
        TerrainInputs(geometric=estimate(14.9, 0.3), altitude_m=3.4, altitude_t=15.0),
        15.0,
        Mode.SITE_REJECTED,
    ),
    (Mode.SITE_REJECTED, {"since": 10.0, "rejections": 1}, unseen(18.5), TerrainInputs(), 18.5, Mode.STATIC_SEARCH),
    (
        Mode.SITE_CHECK,
        {"since": 10.0, **CHECKING},
        seen(11.0, **BELOW),
        TerrainInputs(altitude_m=5.0, clearance_m=3.0, altitude_t=11.0),  # 2 m under the airframe
        11.0,
        Mode.SITE_REJECTED,
    ),
    (Mode.SITE_REJECTED, {"since": 10.0, "rejections": 3}, unseen(18.5), TerrainInputs(), 18.5, Mode.GAVE_UP),
    (
        Mode.SITE_CHECK,
        {"since": 10.0, **CHECKING},
        seen(15.0, **BELOW),
        TerrainInputs(
            geometric=estimate(14.9, 0.3), altitude_m=3.4, altitude_t=15.0, shifts_ne_m=((2.0, 0.0),), shifts_t=14.9
        ),
        15.0,
        Mode.SITE_SHIFT,
    ),
    (
        Mode.SITE_SHIFT,
        {"since": 10.0, "hold_ne": (2.0, 0.1), "last_data_t": 11.0},
        unseen(11.0),
        TerrainInputs(altitude_m=5.6, altitude_t=11.0, displacement_ned_m=(2.1, 0.0, -5.0)),
        11.0,
        Mode.SITE_DESCENT,
    ),
    (
        Mode.SITE_SHIFT,
        {"since": 10.0, "hold_ne": (2.0, 0.1), "last_data_t": 31.0},
        unseen(31.0),
        TerrainInputs(altitude_m=5.6, altitude_t=31.0),
        31.0,
        Mode.SITE_REJECTED,
    ),
    (Mode.COMMIT, {}, unseen(30.0, landed=True), TerrainInputs(), 30.0, Mode.LANDED),
    (Mode.APPROACH, {}, seen(301.0), TerrainInputs(), 301.0, Mode.GAVE_UP),
]


def _run(uctx, src, kw, obs, inputs, now):
    kw = dict(kw)
    since = kw.pop("since", 0.0)
    return step(at(src, since, **kw), obs, inputs, now, uctx)


@pytest.mark.parametrize(
    "src,kw,obs,inputs,now,dst", TRANSITIONS, ids=[f"{a.value}->{e.value}" for a, _, _, _, _, e in TRANSITIONS]
)
def test_transition(uctx, src, kw, obs, inputs, now, dst):
    s, cmd, change = _run(uctx, src, kw, obs, inputs, now)
    assert s.mode is dst, change
    assert change is not None and change.previous is src and change.mode is dst and change.reason
    assert cmd.mode is dst


def test_every_mode_it_enters_has_a_tested_transition_out():
    """The marked machine's yaw alignment, descent, zoom outs and ascent are never entered."""
    never = {Mode.YAW_ALIGNMENT, Mode.DESCENT, Mode.ZOOM_OUT_1, Mode.ZOOM_OUT_2, Mode.ASCENT}
    sources = {a for a, *_ in TRANSITIONS}
    assert sources == set(Mode) - {Mode.LANDED, Mode.GAVE_UP} - never
    dests = {e for *_, e in TRANSITIONS}
    assert not (dests & never)


@pytest.mark.parametrize(
    ("inputs", "now", "last_data", "why"),
    [
        (TerrainInputs(geometric=estimate(14.9, 0.8, 4), altitude_m=3.4, altitude_t=15.0), 15.0, 14.9, "only 4 frames"),
        (TerrainInputs(geometric=estimate(9.0, 0.9), altitude_m=3.4, altitude_t=15.0), 15.0, 14.9, "verdict since"),
        (TerrainInputs(geometric=estimate(14.0, 0.9), altitude_m=3.4, altitude_t=15.0), 15.0, 14.9, "1.0 s old"),
        (TerrainInputs(altitude_m=4.5, altitude_t=13.5), 13.5, 10.0, "no fresh geometric verdict for 3.5 s"),
        (
            TerrainInputs(geometric=estimate(13.5, 0.9), altitude_m=4.5, altitude_t=9.0),
            13.5,
            10.0,
            "functional altitude",
        ),
    ],
)
def test_the_check_rejects_what_it_cannot_vouch_for(uctx, inputs, now, last_data, why):
    kw = {"since": 10.0, "check_t": 10.0, "last_data_t": last_data}
    s, _, change = _run(uctx, Mode.SITE_CHECK, kw, seen(now, **BELOW), inputs, now)
    assert s.mode is Mode.SITE_REJECTED and why in change.reason
    assert s.rejections == 1 and len(s.rejected) == 1


def test_an_obstacle_under_the_airframe_rejects_at_once_and_a_lower_one_does_not(uctx):
    u = uctx.unmarked
    high = TerrainInputs(altitude_m=5.0, clearance_m=5.0 - u.obstacle_m - 0.1, altitude_t=11.0)
    s, _, change = step(at(Mode.SITE_CHECK, 10.0, **CHECKING), seen(11.0, **BELOW), high, 11.0, uctx)
    assert s.mode is Mode.SITE_REJECTED and "under the airframe" in change.reason
    low = TerrainInputs(altitude_m=5.0, clearance_m=5.0 - u.obstacle_m + 0.1, altitude_t=11.0)
    s, _, change = step(at(Mode.SITE_CHECK, 10.0, **CHECKING), seen(11.0, **BELOW), low, 11.0, uctx)
    assert s.mode is Mode.SITE_CHECK and change is None
    # above the window the depth is too coarse to judge it: the descent goes on
    far = TerrainInputs(altitude_m=9.0, clearance_m=9.0 - u.obstacle_m - 2.0, altitude_t=11.0)
    s, _, change = step(at(Mode.SITE_DESCENT, 10.0), seen(11.0, **BELOW), far, 11.0, uctx)
    assert s.mode is Mode.SITE_DESCENT and change is None


def test_the_commit_needs_the_unmarked_site_safety_too(uctx):
    u = uctx.unmarked
    assert u.commit_min_safety > uctx.geometric.site_safe_fraction
    between = (uctx.geometric.site_safe_fraction + u.commit_min_safety) / 2
    inputs = TerrainInputs(geometric=estimate(14.9, between), altitude_m=3.4, altitude_t=15.0)
    s, _, change = step(at(Mode.SITE_CHECK, 10.0, **CHECKING), seen(15.0, **BELOW), inputs, 15.0, uctx)
    assert s.mode is Mode.SITE_REJECTED and f"<= {u.commit_min_safety:g}" in change.reason


def test_a_rejection_climbs_back_to_the_search_height(uctx):
    """Picked at displacement down 0; rejected 20 m lower. After reject_climb_s it is still
    12 m below that: it climbs on; back up, it searches; at reject_climb_max_s it searches anyway."""
    u = uctx.unmarked
    kw = {"rejections": 1, "search_d_m": 0.0}
    t = 10.0 + u.reject_climb_s + 0.5
    below = TerrainInputs(displacement_ned_m=(0.0, 0.0, 12.0))
    s, cmd, change = step(at(Mode.SITE_REJECTED, 10.0, **kw), unseen(t), below, t, uctx)
    assert s.mode is Mode.SITE_REJECTED and change is None and cmd.up_m_s == pytest.approx(u.reject_climb_m_s)
    back = TerrainInputs(displacement_ned_m=(0.0, 0.0, -0.1))
    s, _, change = step(at(Mode.SITE_REJECTED, 10.0, **kw), unseen(t), back, t, uctx)
    assert s.mode is Mode.STATIC_SEARCH
    late = 10.0 + u.reject_climb_max_s + 0.5
    s, _, change = step(at(Mode.SITE_REJECTED, 10.0, **kw), unseen(late), below, late, uctx)
    assert s.mode is Mode.STATIC_SEARCH


def test_a_pick_remembers_the_search_height(uctx):
    here = TerrainInputs((cand(),), 0.9, displacement_ned_m=(1.0, 2.0, -7.0))
    s, _, _ = step(at(Mode.STATIC_SEARCH, search_d_m=3.0), unseen(1.0), here, 1.0, uctx)
    assert s.mode is Mode.AIM_CAMERA and s.search_d_m == -7.0
    s2, _, _ = step(at(Mode.HORIZONTAL_ALIGNMENT, search_d_m=-7.0), seen(2.0, **BELOW), TerrainInputs(), 2.0, uctx)
    assert s2.mode is Mode.SITE_DESCENT and s2.search_d_m == -7.0


def test_commands_of_its_own_modes(uctx):
    u = uctx.unmarked
    fresh = TerrainInputs(altitude_m=9.0, altitude_t=1.0)
    _, cmd, _ = step(at(Mode.SITE_DESCENT), seen(1.0, **BELOW), fresh, 1.0, uctx)
    assert cmd.up_m_s == pytest.approx(u.descent_m_s) and cmd.tilt.value == -90.0 and not cmd.land
    assert cmd.forward_m_s == pytest.approx(uctx.pad.policy.descent.horizontal_gain * 1.0)
    high = TerrainInputs(altitude_m=u.fast_above_m + 0.1, altitude_t=1.0)  # fast while high above the window
    _, cmd, _ = step(at(Mode.SITE_DESCENT), seen(1.0, **BELOW), high, 1.0, uctx)
    assert cmd.up_m_s == pytest.approx(u.descent_fast_m_s) and u.descent_fast_m_s < u.descent_m_s
    stale = TerrainInputs(altitude_m=9.0, altitude_t=0.0)  # 1 s old: hold the height
    _, cmd, _ = step(at(Mode.SITE_DESCENT), seen(1.0, **BELOW), stale, 1.0, uctx)
    assert cmd.up_m_s == 0.0
    # no fresh point (0.2 s since it was last tracked, not yet lost): hold still
    _, cmd, _ = step(at(Mode.SITE_DESCENT, last_seen=0.3), unseen(0.5, last=0.3), fresh, 0.5, uctx)
    assert cmd.up_m_s == 0.0 and cmd.forward_m_s == 0.0 and cmd.right_m_s == 0.0
    chk = TerrainInputs(geometric=estimate(11.0, 0.9), altitude_m=5.0, altitude_t=11.0)
    _, cmd, _ = step(at(Mode.SITE_CHECK, 10.0, **CHECKING), seen(11.0, **BELOW), chk, 11.0, uctx)
    assert cmd.up_m_s == pytest.approx(u.check_m_s)
    _, cmd, _ = step(at(Mode.SITE_REJECTED, 10.0), unseen(11.0), TerrainInputs(), 11.0, uctx)
    assert cmd.up_m_s == pytest.approx(u.reject_climb_m_s) and not cmd.land
    _, cmd, _ = step(at(Mode.GAVE_UP, 10.0), unseen(11.0), TerrainInputs(), 11.0, uctx)
    assert (cmd.forward_m_s, cmd.right_m_s, cmd.up_m_s, cmd.yaw_rate_deg_s) == (0.0, 0.0, 0.0, 0.0) and not cmd.land


def test_only_a_pick_leaves_the_search(uctx):
    """A tracked point still on its way after a rejection (the rejected site's) is no find: with no
    candidate the search goes on."""
    for mode in (Mode.STATIC_SEARCH, Mode.SEARCH_DOWN, Mode.SEARCH_UP):
        s, _, change = step(at(mode, 10.0), seen(10.5, **BELOW), TerrainInputs(), 10.5, uctx)
        assert s.mode is mode and change is None


def test_a_pick_counts_and_a_check_counts(uctx):
    s, cmd, _ = step(at(Mode.STATIC_SEARCH), unseen(1.0), TerrainInputs((cand(),), 0.9), 1.0, uctx)
    assert s.candidate_id == 1 and s.candidate == cand() and cmd.forward_m_s == 0.0
    # the tracked point is not there yet a step later: it holds, it has not lost the candidate
    s1, cmd1, change1 = step(s, unseen(1.05), TerrainInputs(), 1.05, uctx)
    assert s1.mode is Mode.AIM_CAMERA and change1 is None and cmd1.forward_m_s == 0.0
    s2, _, _ = step(at(Mode.SITE_DESCENT), seen(1.0, **BELOW), TerrainInputs(altitude_m=5.0, altitude_t=1.0), 1.0, uctx)
    assert s2.check_id == 1 and s2.check_t == 1.0
    # a stale classifier frame picks nothing
    s3, _, change = step(at(Mode.STATIC_SEARCH), unseen(2.0), TerrainInputs((cand(),), 1.0), 2.0, uctx)
    assert s3.mode is Mode.STATIC_SEARCH and change is None


def test_rejected_ground_is_not_picked_again_until_the_vehicle_has_moved_off_it(uctx):
    """Rejected at 4 m straight down: still above it, every candidate is excluded (within
    reject_radius_m); 30 m further north, a candidate pointing back at it is excluded and one the
    other way is not; with no heading, none is trusted."""
    u = uctx.unmarked
    s = at(Mode.STATIC_SEARCH, rejected=(Rejected((0.0, 0.0, 4.0), (0.0, 0.0, 0.0)),), rejections=1)
    here = TerrainInputs(displacement_ned_m=(0.0, 0.0, -20.0))
    assert excluded(cand(0.0, -80.0), s, here, 0.0, u)
    moved = TerrainInputs(displacement_ned_m=(30.0, 0.0, -20.0))  # 30 m north, 20 m higher
    back = math.degrees(math.atan2(24.0, 30.0))  # 24 m below, 30 m behind (heading north)
    assert excluded(cand(180.0, -back), s, moved, 0.0, u)
    assert not excluded(cand(0.0, -back), s, moved, 0.0, u)
    assert excluded(cand(0.0, -back), s, moved, NAN, u)
    # facing south the same ground lies ahead
    assert excluded(cand(0.0, -back), s, moved, 180.0, u)
    s2, _, change = step(
        s, unseen(1.0), dataclasses.replace(here, candidates=(cand(0.0, -80.0),), candidates_t=1.0), 1.0, uctx
    )
    assert s2.mode is Mode.STATIC_SEARCH and change is None


def test_its_own_modes_are_the_new_ones():
    assert set(OWN_MODES) == {Mode.SITE_DESCENT, Mode.SITE_CHECK, Mode.SITE_SHIFT, Mode.SITE_REJECTED, Mode.GAVE_UP}
    assert np.isfinite(UnmarkedState.initial(0.0, "h20t-wide").engaged_t)


def test_verdicts_that_stop_arriving_in_the_check_reject_the_site(uctx):
    """Stepped at the control rate with a fresh altitude but the geometric estimates frozen at
    10.5 s (the worker stalled): once the newest is older than verdict_max_age_s it no longer
    counts as data, and no_data_timeout_s later the site is rejected, high in the window."""
    u = uctx.unmarked
    s = at(Mode.SITE_CHECK, 10.0, check_t=10.0, last_data_t=10.0)
    frozen = estimate(10.5, 0.9)
    t = 10.5
    while s.mode is Mode.SITE_CHECK and t < 20.0:
        s, _, change = step(s, seen(t, **BELOW), TerrainInputs(geometric=frozen, altitude_m=5.2, altitude_t=t), t, uctx)
        t = round(t + 0.05, 2)
    assert s.mode is Mode.SITE_REJECTED and "no fresh geometric verdict" in change.reason
    assert t == pytest.approx(10.5 + u.verdict_max_age_s + u.no_data_timeout_s, abs=0.15)


def test_a_candidate_lost_before_the_descent_is_not_picked_again_for_a_while(uctx):
    """The tracker could not hold it: for lost_memory_s nothing near its direction (in the world,
    whatever the vehicle's heading since) is picked; then it may be tried again."""
    u = uctx.unmarked
    s = at(Mode.AIM_CAMERA, 0.0, candidate=cand(10.0, -30.0), candidate_id=1)
    s, _, change = step(s, unseen(5.0, last=0.5), TerrainInputs(), 5.0, uctx)
    assert s.mode is Mode.STATIC_SEARCH and "candidate lost" in change.reason and len(s.lost) == 1
    both = (cand(10.0, -30.0), cand(40.0, -30.0))
    s1, _, _ = step(s, unseen(6.0), TerrainInputs(both, 5.9), 6.0, uctx)
    assert s1.mode is Mode.AIM_CAMERA and s1.candidate.pan_deg == 40.0
    later = 5.0 + u.lost_memory_s + 1.0
    s2, _, _ = step(s, unseen(later), TerrainInputs(both, later - 0.1), later, uctx)
    assert s2.candidate.pan_deg == 10.0
    # the vehicle turned 30 deg right: the lost ground now lies at pan -20
    turned = dataclasses.replace(unseen(6.0), heading_deg=30.0)
    s3, _, _ = step(s, turned, TerrainInputs((cand(-20.0, -30.0), cand(10.0, -30.0)), 5.9), 6.0, uctx)
    assert s3.candidate.pan_deg == 10.0


def test_while_tracking_the_gimbal_slews_to_an_aim_step_instead_of_jumping(uctx):
    """The marked aim steps the camera (an angle 60 deg away) once a second: each period moves it
    at most gimbal_slew_deg_s / control rate from where it is, the rest follows on the periods
    in between (when the marked machine asks nothing), and it gets there; outside tracking
    nothing is limited."""
    per = uctx.unmarked.gimbal_slew_deg_s / uctx.pad.policy.control_rate_hz
    s = at(Mode.AIM_CAMERA, 0.0)
    pan, t, steps = 0.0, 0.0, []
    while t < 4.0 and s.mode is Mode.AIM_CAMERA:
        t += 0.05
        # the point is 60 deg right of the heading; the gimbal goes where it is told
        s, cmd, _ = step(
            s, seen(t, offset_u_deg=60.0 - pan, pad_pan_deg=60.0, gimbal_pan_deg=pan), TerrainInputs(), t, uctx
        )
        if cmd.pan is not None and cmd.pan.control.value == "angle":
            steps.append(cmd.pan.value - pan)
            pan = cmd.pan.value
    assert steps and max(abs(d) for d in steps) <= per + 1e-9
    assert len(steps) >= (60.0 - uctx.pad.policy.aim.aimed_deg) / per  # the periods a slew needs, not one jump
    assert abs(pan - 60.0) < uctx.pad.policy.aim.aimed_deg  # and it got there (aimed)
    # no candidate tracked (the search): no limit, no target kept
    s3 = dataclasses.replace(at(Mode.STATIC_SEARCH, 0.0), aim_target=(40.0, -60.0))
    s3, _, _ = step(s3, unseen(0.1), TerrainInputs(), 0.1, uctx)
    assert s3.aim_target == (None, None)


def test_a_failed_check_shifts_to_level_ground_a_bounded_way_then_checks_there(uctx):
    """The check fails at the window's bottom with the map holding level discs 0.5 m (too near the
    spot just checked), 9 m (beyond shift_max_m) and 2.5 m east: it shifts to the 2.5 m one, flies
    there by the displacement (east, heading north: to the right, at most shift_speed_m_s) while
    climbing back above the window, descends and checks again holding over it with the tracked
    point gone; a second failure there with only the first spot on offer rejects the site. A stale
    set of discs, or none within reach, rejects at once."""
    u = uctx.unmarked
    lo, hi = uctx.geometric.eval_altitude_m
    bad = estimate(14.9, 0.3)
    offer = ((0.5, 0.0), (9.0, 0.0), (0.0, 2.5))
    fail = TerrainInputs(geometric=bad, altitude_m=lo - 0.1, altitude_t=15.0, shifts_ne_m=offer, shifts_t=14.9)
    s, _, change = _run(uctx, Mode.SITE_CHECK, {"since": 10.0, **CHECKING}, seen(15.0, **BELOW), fail, 15.0)
    assert s.mode is Mode.SITE_SHIFT and "shifting 2.5 m" in change.reason, change
    assert s.hold_ne == (0.0, 2.5) and s.shifts == 1 and s.tried_ne == ((0.0, 0.0),) and s.rejections == 0
    # flying there: to the right (east, heading north), bounded, climbing back above the window
    s, cmd, change = step(s, unseen(15.05), dataclasses.replace(fail, altitude_t=15.05), 15.05, uctx)
    assert change is None and s.mode is Mode.SITE_SHIFT
    assert cmd.right_m_s == pytest.approx(u.shift_speed_m_s) and abs(cmd.forward_m_s) < 1e-9 and cmd.up_m_s > 0
    # arrived, above the window: descent again, then the check, held by the displacement
    there = TerrainInputs(altitude_m=hi + 0.2, altitude_t=18.0, displacement_ned_m=(0.05, 2.45, -10.0))
    s, _, change = step(s, unseen(18.0), there, 18.0, uctx)
    assert s.mode is Mode.SITE_DESCENT, change
    s, cmd, change = step(s, unseen(18.5), dataclasses.replace(there, altitude_m=hi - 0.1, altitude_t=18.5), 18.5, uctx)
    assert s.mode is Mode.SITE_CHECK and s.check_id == 1, change
    assert cmd.forward_m_s == pytest.approx(-0.04) and cmd.right_m_s == pytest.approx(0.04)
    # the check over the new spot fails too; only the spot already tried is on offer: rejected
    again = TerrainInputs(geometric=estimate(24.9, 0.3), altitude_m=lo - 0.1, altitude_t=25.0,
                          displacement_ned_m=(0.0, 2.5, -6.0), shifts_ne_m=((0.0, -2.5),), shifts_t=24.9)  # fmt: skip
    s2, _, change = step(dataclasses.replace(s, check_t=18.5, last_data_t=24.9), unseen(25.0), again, 25.0, uctx)
    assert s2.mode is Mode.SITE_REJECTED and s2.rejections == 1 and s2.hold_ne is None, change
    # stale discs, or none within reach: rejected at once
    for inputs in (dataclasses.replace(fail, shifts_t=13.0), dataclasses.replace(fail, shifts_ne_m=((9.0, 0.0),))):
        s3, _, _ = _run(uctx, Mode.SITE_CHECK, {"since": 10.0, **CHECKING}, seen(15.0, **BELOW), inputs, 15.0)
        assert s3.mode is Mode.SITE_REJECTED


def test_shifts_are_bounded_per_site(uctx):
    """After max_shifts a failed check rejects the site whatever the map offers."""
    u = uctx.unmarked
    fail = TerrainInputs(geometric=estimate(14.9, 0.3), altitude_m=3.4, altitude_t=15.0,
                         shifts_ne_m=((0.0, 3.0),), shifts_t=14.9)  # fmt: skip
    kw = {"since": 10.0, **CHECKING, "shifts": u.max_shifts, "hold_ne": (0.0, 0.0)}
    s, _, change = _run(uctx, Mode.SITE_CHECK, kw, seen(15.0, **BELOW), fail, 15.0)
    assert s.mode is Mode.SITE_REJECTED, change


def test_its_own_modes_descend_and_climb_by_its_own_bounds_not_table_4s(uctx):
    """High above the ground the site descent goes down at descent_fast_m_s, bounded by
    max_descent_m_s (not Table 4's, the pad's), a rejection climbs at reject_climb_m_s
    bounded by max_climb_m_s, and nothing passes the outer max_speed_m_s; the marked machine's
    own modes keep Table 4's clamps."""
    u, c = uctx.unmarked, uctx.pad.policy.clamps
    high = TerrainInputs(altitude_m=30.0, altitude_t=1.0)
    _, cmd, _ = step(at(Mode.SITE_DESCENT), seen(1.0, **BELOW), high, 1.0, uctx)
    assert cmd.up_m_s == pytest.approx(max(u.descent_fast_m_s, -u.max_descent_m_s, -c.max_speed_m_s))
    _, cmd, _ = step(at(Mode.SITE_REJECTED, 1.0), unseen(1.5), TerrainInputs(), 1.5, uctx)
    assert cmd.up_m_s == pytest.approx(min(u.reject_climb_m_s, u.max_climb_m_s, c.max_speed_m_s))
    assert cmd.up_m_s > c.up_m_s[1]  # faster than Table 4 lets the pad's ascent go
    fast = dataclasses.replace(uctx, unmarked=dataclasses.replace(u, descent_fast_m_s=-3.0, max_descent_m_s=5.0))
    _, cmd, _ = step(at(Mode.SITE_DESCENT), seen(1.0, **BELOW), high, 1.0, fast)
    assert cmd.up_m_s == pytest.approx(-c.max_speed_m_s)


def test_a_search_without_a_pick_explores_along_the_map_vector_bounded_and_only_fresh(uctx):
    u = uctx.unmarked
    go = TerrainInputs(explore_ne_m=(0.0, 30.0), explore_t=29.9)  # 30 m east
    heading = {"heading_deg": 90.0}  # facing east: the vector is straight ahead
    for mode in (Mode.STATIC_SEARCH, Mode.SEARCH_DOWN, Mode.SEARCH_UP):
        # not yet: the search began less than explore_after_s ago
        s = at(mode, 25.0, search_t0=30.0 - u.explore_after_s + 1.0)
        _, cmd, _ = step(s, unseen(30.0, **heading), go, 30.0, uctx)
        assert cmd.forward_m_s == 0.0 and cmd.right_m_s == 0.0
        # searched long enough: forward at the explore speed, the spin and sweep go on
        s = at(mode, 25.0, search_t0=0.0)
        s1, cmd, change = step(s, unseen(30.0, **heading), go, 30.0, uctx)
        assert change is None or change.mode in (Mode.SEARCH_DOWN, Mode.SEARCH_UP)
        assert cmd.forward_m_s == pytest.approx(u.explore_speed_m_s) and abs(cmd.right_m_s) < 1e-9
        assert cmd.up_m_s == 0.0 and s1.candidate is None
        # a stale vector, none, or no heading: no exploring
        for inputs, obs in (
            (dataclasses.replace(go, explore_t=20.0), unseen(30.0, **heading)),
            (TerrainInputs(), unseen(30.0, **heading)),
            (go, unseen(30.0, heading_deg=NAN)),
        ):
            _, cmd, _ = step(s, obs, inputs, 30.0, uctx)
            assert cmd.forward_m_s == 0.0 and cmd.right_m_s == 0.0
    # facing north, the east vector is to the right; a near target slows down
    _, cmd, _ = step(at(Mode.SEARCH_DOWN, 25.0, search_t0=0.0), unseen(30.0, heading_deg=0.0),
                     TerrainInputs(explore_ne_m=(0.0, 1.0), explore_t=30.0), 30.0, uctx)  # fmt: skip
    assert abs(cmd.forward_m_s) < 1e-9 and 0.0 < cmd.right_m_s < u.explore_speed_m_s
    # a candidate still wins: the pick leaves the search
    s2, _, change = step(at(Mode.SEARCH_DOWN, 25.0, search_t0=0.0), unseen(30.0, **heading),
                         dataclasses.replace(go, candidates=(cand(),), candidates_t=29.9), 30.0, uctx)  # fmt: skip
    assert s2.mode is Mode.AIM_CAMERA


def test_the_search_clock_restarts_whenever_the_search_begins_again(uctx):
    s = UnmarkedState.initial(5.0, "h20t-zoom", 1.0)
    assert s.search_t0 == 5.0
    # a candidate lost in the aim goes back to the search: the clock restarts then
    s = at(Mode.AIM_CAMERA, 10.0, candidate=cand(), candidate_id=1, search_t0=0.0)
    s1, _, change = step(s, unseen(15.0, last=10.5), TerrainInputs(), 15.0, uctx)
    assert change is not None and s1.mode is Mode.STATIC_SEARCH and s1.search_t0 == 15.0
    # a sweep that follows a sweep keeps it
    s2 = at(Mode.SEARCH_DOWN, 20.0, search_t0=15.0)
    s3, _, change = step(s2, unseen(30.0), TerrainInputs(), 30.0, uctx)
    assert change is not None and s3.mode is Mode.SEARCH_UP and s3.search_t0 == 15.0


def test_the_maps_altitude_estimate_drives_the_descent_but_never_the_check(uctx):
    """Where the depth camera has no reading (too high for its disparity, water), the caller hands
    in the ground map's estimate, lowered by its uncertainty (``altitude_measured`` False): the
    descent goes on by it, but only a measured altitude starts the check and ends it."""
    lo, hi = uctx.geometric.eval_altitude_m
    s = at(Mode.SITE_DESCENT, 0.0, last_data_t=0.0)
    est = TerrainInputs(altitude_m=hi + 1.0, altitude_t=1.0, altitude_measured=False)
    s1, cmd, change = step(s, seen(1.0, **BELOW), est, 1.0, uctx)
    assert change is None and s1.mode is Mode.SITE_DESCENT and cmd.up_m_s < 0.0  # still going down
    assert math.isnan(s1.blind_t)
    # high up by the estimate: the fast descent
    s1, cmd, _ = step(s, seen(1.0, **BELOW), dataclasses.replace(est, altitude_m=30.0), 1.0, uctx)
    assert cmd.up_m_s == pytest.approx(uctx.unmarked.descent_fast_m_s)
    # the same height measured: the check begins
    s2, _, change = step(s, seen(1.0, **BELOW), dataclasses.replace(est, altitude_m=hi - 0.5, altitude_measured=True),
                         1.0, uctx)  # fmt: skip
    assert change is not None and s2.mode is Mode.SITE_CHECK
    # in the check an estimate is no data: neither a verdict at the bottom nor a descent
    c = at(Mode.SITE_CHECK, 10.0, **CHECKING)
    low = TerrainInputs(geometric=estimate(10.5, 0.99), altitude_m=lo - 0.5, altitude_t=10.5, altitude_measured=False)
    c1, cmd, change = step(c, seen(10.5, **BELOW), low, 10.5, uctx)
    assert change is None and c1.mode is Mode.SITE_CHECK and cmd.up_m_s == 0.0


def test_a_site_the_tracker_loses_low_is_held_by_the_displacement_and_the_check_still_decides(uctx):
    """The tracker loses ground close below (its scale changes fastest there): the site descent
    holds where the point was last seen, by the displacement, and goes on down; the check at the
    window's bottom still decides. Never seen in this descent, or last seen farther than
    ``lost_hold_m`` from below the vehicle, or holding off: rejected, as before."""
    u = uctx.unmarked
    lo, hi = uctx.geometric.eval_altitude_m
    s = at(Mode.SITE_DESCENT, 0.0, last_data_t=0.0)
    alt = hi + 4.0
    here = (10.0, -5.0, -20.0)
    # seen 2 deg forward from the nadir, heading east: the point lies alt*tan(2 deg) east of here
    view = seen(1.0, **{**BELOW, "nadir_forward_deg": 2.0, "heading_deg": 90.0})
    inp = TerrainInputs(altitude_m=alt, altitude_t=1.0, displacement_ned_m=here)
    s1, _, change = step(s, view, inp, 1.0, uctx)
    assert change is None and s1.site_ne is not None
    assert s1.site_ne == pytest.approx((10.0, -5.0 + alt * math.tan(math.radians(2.0))), abs=1e-6)
    # the track is lost: held there, still descending (mode unchanged, the change says why)
    gone = unseen(3.0, last=1.0, heading_deg=90.0)
    inp3 = dataclasses.replace(inp, altitude_t=3.0)
    s2, cmd, change = step(s1, gone, inp3, 3.0, uctx)
    assert s2.mode is Mode.SITE_DESCENT and s2.hold_ne == s1.site_ne
    assert change is not None and change.mode is Mode.SITE_DESCENT and "held by the displacement" in change.reason
    assert cmd.up_m_s < 0.0 and cmd.forward_m_s > 0.0  # toward the spot (east = forward at heading 90)
    assert math.hypot(cmd.forward_m_s, cmd.right_m_s) <= u.shift_speed_m_s + 1e-9
    # down to the window by the measured altitude, then the check over the held spot decides
    window = dataclasses.replace(inp, altitude_m=hi - 0.1, altitude_t=4.0)
    s3, _, change = step(s2, unseen(4.0, last=1.0, heading_deg=90.0), window, 4.0, uctx)
    assert s3.mode is Mode.SITE_CHECK
    bottom = TerrainInputs(geometric=estimate(9.9, 0.3), altitude_m=lo - 0.1, altitude_t=10.0, displacement_ned_m=here)
    s4, _, change = step(s3, unseen(10.0, last=1.0, heading_deg=90.0), bottom, 10.0, uctx)
    assert s4.mode is Mode.SITE_REJECTED, change
    # never seen in this descent: rejected
    s5, _, _ = step(s, gone, inp3, 3.0, uctx)
    assert s5.mode is Mode.SITE_REJECTED
    # last seen farther than lost_hold_m from below the vehicle: rejected
    far = dataclasses.replace(s1, site_ne=(10.0 + u.lost_hold_m + 0.5, -5.0))
    s6, _, _ = step(far, gone, inp3, 3.0, uctx)
    assert s6.mode is Mode.SITE_REJECTED
    # holding off
    off = dataclasses.replace(uctx, unmarked=dataclasses.replace(u, lost_hold_m=0.0))
    s7, _, _ = step(s1, gone, inp3, 3.0, off)
    assert s7.mode is Mode.SITE_REJECTED


def test_a_descent_blind_at_the_window_top_holds_then_rejects_the_site(uctx):
    """Over water the depth camera returns nothing: the map's (lowered) estimate reaches the check
    window's top with no measured altitude. The descent holds its height there (never on down by
    the estimate) and, with still no return ``no_data_timeout_s`` later, rejects the site as water;
    a measured altitude in time ends the wait (the check begins)."""
    lo, hi = uctx.geometric.eval_altitude_m
    wait = uctx.unmarked.no_data_timeout_s
    s = at(Mode.SITE_DESCENT, 0.0, last_data_t=0.0)

    def est(t: float, alt: float = hi - 0.5, measured: bool = False) -> TerrainInputs:
        return TerrainInputs(altitude_m=alt, altitude_t=t, altitude_measured=measured)

    s1, cmd, change = step(s, seen(1.0, **BELOW), est(1.0), 1.0, uctx)
    assert change is None and s1.mode is Mode.SITE_DESCENT and s1.blind_t == 1.0
    assert cmd.up_m_s == 0.0  # holds: no descent by the estimate below the window's top
    s2, cmd, change = step(s1, seen(1.0 + wait * 0.9, **BELOW), est(1.0 + wait * 0.9), 1.0 + wait * 0.9, uctx)
    assert change is None and s2.blind_t == 1.0 and cmd.up_m_s == 0.0
    t = 1.0 + wait + 0.2
    s3, cmd, change = step(s2, seen(t, **BELOW), est(t), t, uctx)
    assert change is not None and s3.mode is Mode.SITE_REJECTED and "water" in change.reason
    assert cmd.up_m_s > 0.0 and math.isnan(s3.blind_t)
    # a measured altitude before the wait is over: the check begins, nothing rejected
    t = 1.0 + wait * 0.5
    s4, _, change = step(s1, seen(t, **BELOW), est(t, hi - 0.2, True), t, uctx)
    assert change is not None and s4.mode is Mode.SITE_CHECK and math.isnan(s4.blind_t)
    # the estimate above the window's top again (a climb, a new height seen): no longer blind
    s5, cmd, change = step(s1, seen(2.0, **BELOW), est(2.0, hi + 2.0), 2.0, uctx)
    assert change is None and math.isnan(s5.blind_t) and cmd.up_m_s < 0.0
