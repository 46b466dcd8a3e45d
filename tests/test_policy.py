"""Every transition of Fig. 38, the per-mode commands of Table 4, clamps and holds."""

from __future__ import annotations

import dataclasses
import math

import pytest

from touchdownd.policy.machine import Cameras, Context, PolicyState, clamp, step, zoom_auto
from touchdownd.records import Command, GimbalControl, Mode, Observation, Telemetry

NAN = float("nan")


@pytest.fixture(scope="module")
def ctx(cfg) -> Context:
    return Context(cfg.policy, Cameras.from_config(cfg))


def seen(t: float, **kw) -> Observation:
    """A fresh detection at ``t`` (defaults: pad centred, ahead-and-below, mid-size)."""
    base = dict(
        t=t,
        detected=True,
        detection_t=t,
        age_s=0.0,
        pad_pan_deg=0.0,
        pad_tilt_deg=-45.0,
        nadir_forward_deg=45.0,
        nadir_right_deg=0.0,
        offset_u_deg=0.0,
        offset_v_deg=0.0,
        pixel_size=0.4,
        relative_yaw_deg=0.0,
        gimbal_pan_deg=0.0,
        gimbal_tilt_deg=-45.0,
        zoom=1.0,
        source="h20t-zoom",
        landed=False,
    )
    base.update(kw)
    return Observation(**base)


def unseen(t: float, last: float = -100.0, **kw) -> Observation:
    """No usable detection at ``t`` (the last one at ``last``), as the pipeline builds it."""
    tel = Telemetry(
        t=t,
        gimbal_pan_deg=kw.pop("gimbal_pan_deg", 0.0),
        gimbal_tilt_deg=kw.pop("gimbal_tilt_deg", -45.0),
        zoom=kw.pop("zoom", 1.0),
        source=kw.pop("source", "h20t-zoom"),
        heading_deg=kw.pop("heading_deg", 0.0),
        landed=kw.pop("landed", False),
    )
    assert not kw, f"unexpected fields {sorted(kw)}"
    return Observation.nothing(t, tel, last)


def state(mode: Mode, since: float = 0.0, last_seen: float = 0.0, **kw) -> PolicyState:
    return PolicyState(mode=mode, mode_since=since, source=kw.pop("source", "h20t-zoom"), last_seen_t=last_seen, **kw)


DOWN = dict(gimbal_tilt_deg=-90.0, pad_tilt_deg=-90.0)

# (from, state kwargs, observation, now, to)
TRANSITIONS = [
    (Mode.STATIC_SEARCH, {}, unseen(5.1), 5.1, Mode.SEARCH_DOWN),  # 2 s hold + 3 s pan scan
    (Mode.STATIC_SEARCH, {}, seen(0.5), 0.5, Mode.AIM_CAMERA),
    (Mode.SEARCH_DOWN, {}, unseen(3.5), 3.5, Mode.SEARCH_UP),
    (Mode.SEARCH_DOWN, {}, seen(3.0), 3.0, Mode.AIM_CAMERA),
    (Mode.SEARCH_UP, {}, unseen(3.3), 3.3, Mode.SEARCH_DOWN),
    (Mode.SEARCH_UP, {}, seen(3.0), 3.0, Mode.AIM_CAMERA),
    (Mode.AIM_CAMERA, {}, seen(1.0, offset_u_deg=2.0, offset_v_deg=-2.0), 1.0, Mode.AIM_DRONE),
    (Mode.AIM_CAMERA, {}, unseen(3.2, last=0.1), 3.2, Mode.ZOOM_OUT_1),  # memory_s
    (Mode.AIM_CAMERA, {}, seen(1.0, gimbal_pan_deg=90.0, offset_u_deg=40.0, offset_v_deg=1.0), 1.0, Mode.AIM_DRONE),
    (Mode.AIM_DRONE, {}, seen(1.0, pad_pan_deg=2.0, offset_u_deg=1.0), 1.0, Mode.APPROACH),
    (Mode.AIM_DRONE, {}, unseen(3.2, last=0.1), 3.2, Mode.ZOOM_OUT_1),  # memory_s
    (Mode.APPROACH, {}, seen(1.0, nadir_forward_deg=2.0, nadir_right_deg=1.0), 1.0, Mode.YAW_ALIGNMENT),
    (Mode.APPROACH, {}, unseen(3.2, last=0.1), 3.2, Mode.ZOOM_OUT_1),  # memory_s
    (
        Mode.YAW_ALIGNMENT,
        {},
        seen(1.0, relative_yaw_deg=0.5, nadir_forward_deg=1, **DOWN),
        1.0,
        Mode.HORIZONTAL_ALIGNMENT,
    ),
    (Mode.YAW_ALIGNMENT, {}, unseen(1.2, last=0.1), 1.2, Mode.ZOOM_OUT_1),
    (
        Mode.HORIZONTAL_ALIGNMENT,
        {},
        seen(1.0, nadir_forward_deg=1.5, nadir_right_deg=-1.5, **DOWN),
        1.0,
        Mode.DESCENT,
    ),
    (Mode.HORIZONTAL_ALIGNMENT, {}, unseen(1.2, last=0.1), 1.2, Mode.ZOOM_OUT_1),
    (Mode.DESCENT, {}, seen(1.0, nadir_forward_deg=3.5, nadir_right_deg=0, **DOWN), 1.0, Mode.HORIZONTAL_ALIGNMENT),
    (Mode.DESCENT, {}, seen(1.0, nadir_forward_deg=0.5, zoom=1.5, pixel_size=0.35, **DOWN), 1.0, Mode.COMMIT),
    (Mode.DESCENT, {}, unseen(1.2, last=0.1), 1.2, Mode.ZOOM_OUT_2),
    (Mode.COMMIT, {}, unseen(30.0, landed=True), 30.0, Mode.LANDED),
    (Mode.ZOOM_OUT_1, {"previous": Mode.APPROACH}, seen(2.5), 2.5, Mode.APPROACH),
    (Mode.ZOOM_OUT_1, {"previous": Mode.APPROACH}, seen(4.0), 4.0, Mode.AIM_CAMERA),
    (Mode.ZOOM_OUT_1, {"previous": Mode.APPROACH}, unseen(5.1), 5.1, Mode.STATIC_SEARCH),
    (Mode.ZOOM_OUT_2, {}, seen(2.0, **DOWN), 2.0, Mode.HORIZONTAL_ALIGNMENT),
    (Mode.ZOOM_OUT_2, {}, unseen(5.1), 5.1, Mode.ASCENT),
    (Mode.ASCENT, {}, seen(2.0, **DOWN), 2.0, Mode.HORIZONTAL_ALIGNMENT),
    (Mode.ASCENT, {}, unseen(5.1), 5.1, Mode.STATIC_SEARCH),
]


@pytest.mark.parametrize(
    "src,kw,obs,now,dst", TRANSITIONS, ids=[f"{a.value}->{e.value}" for a, _, _, _, e in TRANSITIONS]
)
def test_transition(ctx, src, kw, obs, now, dst):
    s, cmd, change = step(state(src, **kw), obs, now, ctx)
    assert s.mode is dst
    assert change is not None and change.previous is src and change.mode is dst and change.reason
    assert cmd.mode is dst


def test_every_mode_has_a_tested_transition_out():
    from touchdownd.policy.unmarked import OWN_MODES  # the unmarked landing's own: tested there

    sources = {a for a, *_ in TRANSITIONS}
    assert sources == set(Mode) - {Mode.LANDED} - set(OWN_MODES)


@pytest.mark.parametrize(
    "mode,obs,now",
    [
        (Mode.STATIC_SEARCH, unseen(1.5), 1.5),
        (Mode.AIM_CAMERA, seen(1.0, offset_u_deg=5.0), 1.0),
        (Mode.AIM_DRONE, seen(1.0, pad_pan_deg=10.0), 1.0),
        (Mode.APPROACH, seen(1.0, nadir_forward_deg=20.0), 1.0),
        (Mode.YAW_ALIGNMENT, seen(1.0, relative_yaw_deg=5.0, **DOWN), 1.0),
        (Mode.YAW_ALIGNMENT, seen(1.0, relative_yaw_deg=0.1, gimbal_tilt_deg=-60.0), 1.0),  # not yet looking down
        (Mode.HORIZONTAL_ALIGNMENT, seen(1.0, nadir_forward_deg=2.5, **DOWN), 1.0),
        (Mode.DESCENT, seen(1.0, nadir_forward_deg=2.5, zoom=3.0, pixel_size=0.5, **DOWN), 1.0),  # zoom too high
        (Mode.DESCENT, seen(1.0, zoom=1.0, pixel_size=0.2, nadir_forward_deg=0, **DOWN), 1.0),  # pad too small
        (Mode.DESCENT, seen(1.0, zoom=1.0, pixel_size=0.5, nadir_forward_deg=2.5, **DOWN), 1.0),  # not aligned
        (Mode.COMMIT, unseen(5.0), 5.0),  # commit needs no detection
        (Mode.LANDED, seen(1.0), 1.0),
        (Mode.APPROACH, unseen(0.9, last=0.1), 0.9),  # not lost yet (< 1 s)
    ],
)
def test_stays(ctx, mode, obs, now):
    s, _, change = step(state(mode), obs, now, ctx)
    assert change is None and s.mode is mode


def test_search_commands_spin_and_sweep(ctx):
    sr = ctx.policy.search
    _, cmd, _ = step(state(Mode.SEARCH_DOWN), unseen(1.0), 1.0, ctx)
    assert cmd.yaw_rate_deg_s == pytest.approx(sr.yaw_rate_deg_s, rel=0.01) and cmd.yaw_rate_deg_s > 0
    assert cmd.tilt.control is GimbalControl.RATE and cmd.tilt.value == pytest.approx(-sr.tilt_rate_deg_s, rel=0.01)
    _, cmd, _ = step(state(Mode.SEARCH_UP), unseen(1.0), 1.0, ctx)
    assert cmd.tilt.value == pytest.approx(sr.tilt_rate_deg_s, rel=0.01) and (
        cmd.forward_m_s,
        cmd.right_m_s,
        cmd.up_m_s,
    ) == (0, 0, 0)
    _, cmd, _ = step(state(Mode.STATIC_SEARCH), unseen(1.0), 1.0, ctx)
    assert cmd.tilt.control is GimbalControl.ANGLE and cmd.tilt.value == -45.0 and cmd.pan.value == 0.0


@pytest.mark.parametrize("zoom", [1.0, 2.0, 4.0])
def test_search_sweeps_slow_down_with_a_narrower_view(ctx, zoom):
    """Rates / k and timers * k, k = reference FOV / FOV now: the same pixel speed at any zoom."""
    from touchdownd.geometry import fov_deg

    sr = dataclasses.replace(ctx.policy.search, stare_period_s=0.0)  # smooth sweeps
    ctx = Context(dataclasses.replace(ctx.policy, search=sr), ctx.cameras)
    k = max(1.0, sr.rate_reference_fov_deg / fov_deg(ctx.cameras.by_name["h20t-zoom"], zoom)[0])
    assert (k > 1.8) == (zoom > 1.5)
    _, cmd, _ = step(state(Mode.SEARCH_DOWN), unseen(1.0, zoom=zoom), 1.0, ctx)
    assert cmd.yaw_rate_deg_s == pytest.approx(sr.yaw_rate_deg_s / k)
    assert cmd.tilt.value == pytest.approx(-sr.tilt_rate_deg_s / k)
    for mode, timer, nxt in (
        (Mode.SEARCH_DOWN, sr.down_max_s, Mode.SEARCH_UP),
        (Mode.SEARCH_UP, sr.up_max_s, Mode.SEARCH_DOWN),
    ):
        s, _, _ = step(state(mode), unseen(timer * k - 0.05, zoom=zoom), timer * k - 0.05, ctx)
        assert s.mode is mode
        s, _, _ = step(state(mode), unseen(timer * k + 0.05, zoom=zoom), timer * k + 0.05, ctx)
        assert s.mode is nxt
    fixed = Context(
        dataclasses.replace(ctx.policy, search=dataclasses.replace(sr, rate_reference_fov_deg=0.0)), ctx.cameras
    )
    _, cmd, _ = step(state(Mode.SEARCH_DOWN), unseen(1.0, zoom=zoom), 1.0, fixed)
    assert (
        cmd.yaw_rate_deg_s == sr.yaw_rate_deg_s and cmd.tilt.value == -sr.tilt_rate_deg_s
    )  # 0: the source's fixed rates


@pytest.mark.parametrize("zoom", [1.0, 1.5, 4.0])
@pytest.mark.parametrize("mode", [Mode.SEARCH_DOWN, Mode.SEARCH_UP])
def test_slowed_sweeps_tilt_in_steps_with_the_same_average_speed(ctx, zoom, mode):
    """stare_period_s: full tilt rate for 1/k of each period, then still; the spin goes on."""
    from touchdownd.geometry import fov_deg

    sr = ctx.policy.search
    assert sr.stare_period_s > 0.0  # on in the shipped config
    k = max(1.0, sr.rate_reference_fov_deg / fov_deg(ctx.cameras.by_name["h20t-zoom"], zoom)[0])
    sign = -1.0 if mode is Mode.SEARCH_DOWN else 1.0
    dt = 0.001
    ts = [10.0 + i * dt for i in range(round(2 * sr.stare_period_s / dt))]  # two periods into the sweep
    cmds = [step(state(mode, since=10.0), unseen(t, zoom=zoom), t, ctx)[1] for t in ts]
    rates = [c.tilt.value for c in cmds]
    assert all(c.tilt.control is GimbalControl.RATE for c in cmds)
    assert sum(rates) * dt == pytest.approx(sign * 2 * sr.stare_period_s * sr.tilt_rate_deg_s / k, rel=0.01)
    assert all(c.yaw_rate_deg_s == pytest.approx(sr.yaw_rate_deg_s / k) for c in cmds)
    if zoom == 1.0:
        assert set(rates) == {sign * sr.tilt_rate_deg_s}  # nothing to spare at zoom 1: smooth
    else:
        assert set(rates) == {sign * sr.tilt_rate_deg_s, 0.0}
        still = rates.count(0.0) * dt / 2
        assert still == pytest.approx(sr.stare_period_s * (1 - 1 / k), abs=2 * dt)


@pytest.mark.parametrize("zoom", [1.0, 4.0])
@pytest.mark.parametrize("spin", [10.0, -10.0])
def test_static_search_ends_with_a_pan_scan_against_the_spin_the_vehicle_still(ctx, zoom, spin):
    from touchdownd.geometry import fov_deg

    sr = dataclasses.replace(ctx.policy.search, yaw_rate_deg_s=spin)
    c = Context(dataclasses.replace(ctx.policy, search=sr), ctx.cameras)
    k = max(1.0, sr.rate_reference_fov_deg / fov_deg(ctx.cameras.by_name["h20t-zoom"], zoom)[0])
    r = sr.pan_scan_rate_deg_s / k
    P = sr.pan_scan_deg
    side = -1.0 if spin > 0 else 1.0  # a clockwise spin comes to the left side last: look there first
    hold = sr.static_duration_s
    st = PolicyState.initial(0.0, "h20t-zoom")
    _, cmd, _ = step(st, unseen(hold - 0.1, zoom=zoom), hold - 0.1, c)
    assert cmd.pan is None and cmd.tilt is None  # the operator's aim is held first
    for t, pan in ((P / r / 2, side * P / 2), (P / r - 0.01, side * (P - 0.01 * r))):
        s, cmd, change = step(st, unseen(hold + t, zoom=zoom), hold + t, c)
        assert s.mode is Mode.STATIC_SEARCH and change is None
        assert cmd.pan.control is GimbalControl.ANGLE and cmd.pan.value == pytest.approx(pan, abs=1e-6)
        # zoomed, the view is raised so its top edge stays where the zoom-1 view's was
        cam = ctx.cameras.by_name["h20t-zoom"]
        raised = (fov_deg(cam, 1.0)[1] - fov_deg(cam, zoom)[1]) / 2.0
        assert cmd.tilt.value == pytest.approx(sr.static_tilt_deg + raised)
        assert (raised > 10.0) == (zoom > 2.0)
        assert (cmd.yaw_rate_deg_s, cmd.forward_m_s, cmd.right_m_s, cmd.up_m_s) == (0, 0, 0, 0)
    s, _, change = step(st, unseen(hold + P / r + 0.01, zoom=zoom), hold + P / r + 0.01, c)
    assert s.mode is Mode.SEARCH_DOWN and change is not None
    off = Context(dataclasses.replace(c.policy, search=dataclasses.replace(sr, pan_scan_deg=0.0)), ctx.cameras)
    s, _, _ = step(st, unseen(hold + 0.01, zoom=zoom), hold + 0.01, off)
    assert s.mode is Mode.SEARCH_DOWN  # pan_scan_deg 0: the source's 2 s static search


def test_aim_camera_steps_the_angle_by_gain_once_per_interval(ctx):
    obs = seen(1.0, offset_u_deg=10.0, offset_v_deg=-5.0, gimbal_pan_deg=20.0, gimbal_tilt_deg=-30.0)
    s, cmd, _ = step(state(Mode.AIM_CAMERA), obs, 1.0, ctx)
    assert cmd.pan.control is GimbalControl.ANGLE
    assert cmd.pan.value == pytest.approx(20.0 + 12.0) and cmd.tilt.value == pytest.approx(-30.0 - 6.0)
    _, cmd2, _ = step(s, dataclasses.replace(obs, t=1.5, detection_t=1.5), 1.5, ctx)
    assert cmd2.pan is None and cmd2.tilt is None  # at most once per second
    _, cmd3, _ = step(s, dataclasses.replace(obs, t=2.01, detection_t=2.01), 2.01, ctx)
    assert cmd3.pan is not None


def test_aim_drone_turns_toward_the_pad_and_tracks(ctx):
    _, cmd, _ = step(state(Mode.AIM_DRONE), seen(1.0, pad_pan_deg=8.0, offset_u_deg=1.0, offset_v_deg=-1.0), 1.0, ctx)
    assert cmd.yaw_rate_deg_s == pytest.approx(8.0)
    assert cmd.pan.control is GimbalControl.RATE and cmd.pan.value == pytest.approx(5.0)
    assert cmd.tilt.value == pytest.approx(-5.0)
    _, cmd, _ = step(state(Mode.AIM_DRONE), seen(1.0, pad_pan_deg=-50.0, offset_u_deg=4), 1.0, ctx)
    assert cmd.yaw_rate_deg_s == -10.0  # Table 4 clamp


def test_approach_speed_falls_to_zero_above_the_pad(ctx):
    _, far, _ = step(state(Mode.APPROACH), seen(1.0, pad_tilt_deg=-45.0, nadir_forward_deg=45.0), 1.0, ctx)
    assert far.forward_m_s == pytest.approx(2.82 * math.cos(math.radians(45)))
    _, near, _ = step(state(Mode.APPROACH), seen(1.0, pad_tilt_deg=-85.0, nadir_forward_deg=5.0), 1.0, ctx)
    assert near.forward_m_s == pytest.approx(2.82 * math.cos(math.radians(85)))
    _, side, _ = step(state(Mode.APPROACH), seen(1.0, pad_pan_deg=30.0, nadir_forward_deg=40.0), 1.0, ctx)
    assert side.right_m_s == pytest.approx(1.41 * 0.5)
    _, horizon, _ = step(state(Mode.APPROACH), seen(1.0, pad_tilt_deg=-5.0, nadir_forward_deg=85.0), 1.0, ctx)
    assert horizon.forward_m_s == 2.0  # clamped


def test_approach_descends_only_inside_the_cone_over_a_small_looking_pad(ctx):
    # zoom 1: the narrower FOV is 2 atan(5.56 / 13.66) = 44.3 deg, so S_p 0.1 = 4.4 deg (< 7)
    def up(**kw) -> float:
        obs = seen(1.0, **{"pad_tilt_deg": -82.0, "nadir_forward_deg": 8.0, "pixel_size": 0.1, **kw})
        _, cmd, _ = step(state(Mode.APPROACH), obs, 1.0, ctx)
        return cmd.up_m_s

    assert up() == -1.0  # descent.fast_up_m_s: the pad spans < fast_max_pad_deg
    stale = seen(0.5, pad_tilt_deg=-82.0, nadir_forward_deg=8.0, pixel_size=0.1)
    _, cmd, _ = step(state(Mode.APPROACH), dataclasses.replace(stale, t=0.9, age_s=0.4), 0.9, ctx)
    assert cmd.up_m_s == 0.0  # the same view, 0.4 s old: stale data is no data, no descent
    assert up(nadir_forward_deg=7.0, nadir_right_deg=8.0) == 0.0  # 10.6 deg off the nadir: outside the cone
    assert up(pad_tilt_deg=-45.0, nadir_forward_deg=45.0) == 0.0  # far: level, as in the source
    assert up(pixel_size=0.2) == 0.0  # 8.9 deg: big enough, stop descending
    assert up(pixel_size=0.2, zoom=2.0) == -1.0  # the same S_p at zoom 2 is half the angle
    assert up(pixel_size=NAN) == 0.0
    assert up(source="no-such-camera") == 0.0
    off = dataclasses.replace(ctx.policy, approach=dataclasses.replace(ctx.policy.approach, descend_within_deg=0.0))
    obs = seen(1.0, nadir_forward_deg=1.0, pixel_size=0.01)
    _, cmd, _ = step(state(Mode.APPROACH), obs, 1.0, Context(off, ctx.cameras))
    assert cmd.up_m_s == 0.0  # 0 disables it


@pytest.mark.parametrize("mode,gain", [(Mode.HORIZONTAL_ALIGNMENT, 0.10), (Mode.DESCENT, 0.10)])
def test_alignment_moves_toward_the_pad(ctx, mode, gain):
    # offsets above "aligned" (2 deg) and below "drifted off" (3 deg): both modes stay
    obs = seen(1.0, nadir_forward_deg=2.5, nadir_right_deg=-2.8, zoom=3.0, **DOWN)
    s, cmd, change = step(state(mode), obs, 1.0, ctx)
    assert change is None
    assert cmd.forward_m_s == pytest.approx(gain * 2.5)  # pad ahead: forward
    assert cmd.right_m_s == pytest.approx(gain * -2.8)  # pad to the left: left
    assert cmd.pan.value == 0.0 and cmd.tilt.value == -90.0 and cmd.tilt.control is GimbalControl.ANGLE
    # zoom 3: S_p 0.4 spans 0.4 x 15.1 deg = 6.0 deg (< fast_max_pad_deg 7): the fast descent
    assert cmd.up_m_s == (-1.0 if mode is Mode.DESCENT else 0.0)
    big = dataclasses.replace(obs, pixel_size=0.5)  # 7.5 deg: the slow descent
    assert step(state(mode), big, 1.0, ctx)[1].up_m_s == (-0.5 if mode is Mode.DESCENT else 0.0)


def test_yaw_alignment_turns_by_psi_only_when_looking_down(ctx):
    _, cmd, _ = step(state(Mode.YAW_ALIGNMENT), seen(1.0, relative_yaw_deg=6.0, **DOWN), 1.0, ctx)
    assert cmd.yaw_rate_deg_s == pytest.approx(6.0)
    _, cmd, _ = step(state(Mode.YAW_ALIGNMENT), seen(1.0, relative_yaw_deg=6.0, gimbal_tilt_deg=-70), 1.0, ctx)
    assert cmd.yaw_rate_deg_s == 0.0


@pytest.mark.parametrize(
    ("modulo", "psi", "turn"),
    [(360.0, 170.0, 10.0), (360.0, -100.0, -10.0), (90.0, 170.0, -10.0), (90.0, -100.0, -10.0), (90.0, 44.0, 10.0)],
)
def test_yaw_alignment_turns_to_the_nearest_allowed_heading(cfg, modulo, psi, turn):
    """heading_modulo_deg 90: a square pad is aligned along its nearest side (clamped to +-10 deg/s)."""
    pol = dataclasses.replace(cfg.policy, align=dataclasses.replace(cfg.policy.align, heading_modulo_deg=modulo))
    c = Context(pol, Cameras.from_config(cfg))
    _, cmd, _ = step(state(Mode.YAW_ALIGNMENT), seen(1.0, relative_yaw_deg=psi, **DOWN), 1.0, c)
    assert cmd.yaw_rate_deg_s == pytest.approx(turn)
    near = psi - modulo * round(psi / modulo) if modulo < 360 else psi
    aligned = seen(1.0, relative_yaw_deg=psi - near + 0.5, **DOWN)  # 0.5 deg from an allowed heading
    s, _, change = step(state(Mode.YAW_ALIGNMENT), aligned, 1.0, c)
    assert s.mode is Mode.HORIZONTAL_ALIGNMENT and change is not None
    if modulo < 360:
        s, _, _ = step(state(Mode.YAW_ALIGNMENT), seen(1.0, relative_yaw_deg=45.0, **DOWN), 1.0, c)
        assert s.mode is Mode.YAW_ALIGNMENT  # half-way between two sides is not aligned


def test_commit_hands_to_autopilot_land(ctx):
    _, cmd, _ = step(state(Mode.COMMIT), unseen(3.0), 3.0, ctx)
    assert cmd.land and cmd.up_m_s == -0.5 and cmd.forward_m_s == 0 and cmd.right_m_s == 0


@pytest.mark.parametrize("mode", [Mode.YAW_ALIGNMENT, Mode.HORIZONTAL_ALIGNMENT, Mode.DESCENT])
def test_stale_detection_holds_still(ctx, mode):
    """Looking down, a detection older than detection_hold_s does not steer: zero velocity, no descent."""
    obs = seen(0.5, nadir_forward_deg=2.5, pad_pan_deg=8.0, offset_u_deg=2.0, **DOWN)
    stale = dataclasses.replace(obs, t=0.9, age_s=0.4)
    _, cmd, change = step(state(mode), stale, 0.9, ctx)
    assert change is None
    assert (cmd.forward_m_s, cmd.right_m_s, cmd.up_m_s, cmd.yaw_rate_deg_s) == (0, 0, 0, 0)
    if cmd.pan is not None and cmd.pan.control is GimbalControl.RATE:
        assert cmd.pan.value == 0.0


def test_zoom_out_1_remembers_and_returns_to_previous_mode(ctx):
    s, _, ch = step(state(Mode.HORIZONTAL_ALIGNMENT), unseen(1.2, last=0.1, zoom=4.0), 1.2, ctx)
    assert s.mode is Mode.ZOOM_OUT_1 and s.previous is Mode.HORIZONTAL_ALIGNMENT
    s, cmd, _ = step(s, unseen(1.3, last=0.1, zoom=4.0), 1.3, ctx)
    assert cmd.zoom == pytest.approx(4.0 * 0.7)  # zooming out
    s, _, ch = step(s, seen(2.0, **DOWN), 2.0, ctx)
    assert s.mode is Mode.HORIZONTAL_ALIGNMENT


def test_zoom_out_at_the_zoom_lower_bound_switches_to_wide(ctx):
    _, cmd, _ = step(state(Mode.ZOOM_OUT_1, previous=Mode.APPROACH), unseen(1.3, zoom=1.0), 1.3, ctx)
    assert cmd.source == "h20t-wide"


def test_zoom_auto_keeps_pixel_size_in_band_with_few_changes(ctx):
    s = state(Mode.APPROACH)
    assert zoom_auto(seen(1.0, pixel_size=0.5, zoom=4.0), s, ctx) == (None, None)  # in band: no change
    z, src = zoom_auto(seen(1.0, pixel_size=0.1, zoom=2.0), s, ctx)
    assert src is None and z == pytest.approx(8.0)  # aim at 0.4
    z, src = zoom_auto(seen(1.0, pixel_size=0.9, zoom=4.0), s, ctx)
    assert z == pytest.approx(4.0 * 0.4 / 0.9)
    z, src = zoom_auto(seen(1.0, pixel_size=0.9, zoom=1.0), s, ctx)
    assert src == "h20t-wide" and z == 1.0  # below the zoom camera's range
    z, src = zoom_auto(seen(1.0, pixel_size=0.1, zoom=17.56), s, ctx)
    assert (z, src) == (None, None)  # at the lens limit: nothing to change
    wide = state(Mode.APPROACH, source="h20t-wide")
    z, src = zoom_auto(seen(1.0, pixel_size=0.1, source="h20t-wide"), wide, ctx)
    assert src == "h20t-zoom" and z > 1.0
    ir = state(Mode.APPROACH, source="h20t-ir")
    assert zoom_auto(seen(1.0, pixel_size=0.05, source="h20t-ir"), ir, ctx) == (None, None)  # no zoom on IR


def test_clamps_apply_table_4_then_outer_and_ir_limits(ctx):
    wild = Command(t=0, mode=Mode.APPROACH, forward_m_s=9, right_m_s=-9, up_m_s=9, yaw_rate_deg_s=99)
    c = clamp(wild, ctx, ir=False)
    assert (c.forward_m_s, c.right_m_s, c.up_m_s, c.yaw_rate_deg_s) == (2.0, -1.0, 1.0, 10.0)
    c = clamp(wild, ctx, ir=True)
    assert (c.forward_m_s, c.right_m_s, c.up_m_s) == (1.0, -1.0, 1.0)
    down = clamp(dataclasses.replace(wild, forward_m_s=-9, up_m_s=-9), ctx, ir=False)
    # Table 4's -0.5, widened for the fast descents (the marked one's -1.0, the unmarked site descent's -1.5)
    assert (down.forward_m_s, down.up_m_s) == (-0.5, -1.5)


def test_policy_is_pure_and_deterministic(ctx):
    s0 = state(Mode.APPROACH)
    obs = seen(1.0, pad_pan_deg=3.3, nadir_forward_deg=30.0)
    assert step(s0, obs, 1.0, ctx) == step(s0, obs, 1.0, ctx)
    assert s0.mode is Mode.APPROACH  # input state untouched


def test_stale_detection_from_before_the_mode_does_not_count_as_seen(ctx):
    # zoom out 1 entered at t=5: a detection from t=3 must not bring the old mode back
    s = state(Mode.ZOOM_OUT_1, since=5.0, last_seen=3.0, previous=Mode.APPROACH)
    obs = dataclasses.replace(seen(3.0), t=5.2, age_s=2.2)
    s2, _, change = step(s, obs, 5.2, ctx)
    assert change is None and s2.mode is Mode.ZOOM_OUT_1


def test_static_search_restores_the_handed_over_camera_and_zoom(ctx):
    s = PolicyState.initial(0.0, "h20t-zoom", 3.0)
    s = dataclasses.replace(s, mode=Mode.ZOOM_OUT_1, source="h20t-wide", previous=Mode.APPROACH)
    s2, cmd, change = step(s, unseen(5.1), 5.1, ctx)
    assert change is not None and change.mode is Mode.STATIC_SEARCH
    assert cmd.source == "h20t-zoom" and cmd.zoom == 3.0 and s2.source == "h20t-zoom"


def test_first_static_search_holds_the_operators_aim_later_ones_look_forward_down(ctx):
    s = PolicyState.initial(0.0, "h20t-zoom", 8.0)
    _, cmd, _ = step(s, unseen(0.5), 0.5, ctx)
    assert cmd.pan is None and cmd.tilt is None
    later = dataclasses.replace(s, engaged_search=False)
    _, cmd, _ = step(later, unseen(0.5), 0.5, ctx)
    assert cmd.tilt.value == -45.0 and cmd.pan.value == 0.0


def test_tracking_pan_cancels_the_reported_yaw_rate(ctx):
    # the pan is body-relative: turning right at 10 deg/s, a P-only loop would
    # sit 2 deg off the pad (outside a fully zoomed view); feed-forward removes it
    obs = seen(1.0, pad_pan_deg=8.0, offset_u_deg=0.0, yaw_rate_deg_s=10.0)
    _, cmd, _ = step(state(Mode.AIM_DRONE), obs, 1.0, ctx)
    assert cmd.pan.value == pytest.approx(-10.0)
    _, cmd, _ = step(state(Mode.APPROACH), dataclasses.replace(obs, offset_u_deg=1.0), 1.0, ctx)
    assert cmd.pan.value == pytest.approx(5.0 - 10.0)
    _, cmd, _ = step(state(Mode.AIM_DRONE), dataclasses.replace(obs, yaw_rate_deg_s=NAN), 1.0, ctx)
    assert cmd.pan.value == pytest.approx(0.0)  # not reported: no feed-forward


def _half_fov_deg(cam, zoom: float) -> tuple[float, float]:
    f = zoom * cam.focal_length_mm
    return (
        math.degrees(math.atan(cam.sensor_width_mm / (2 * f))),
        math.degrees(math.atan(cam.sensor_height_mm / (2 * f))),
    )


def test_approach_ends_only_when_the_pad_will_be_in_the_zoomed_downward_view(ctx):
    # 2.9 deg off the nadir is "below" (close_deg 3) at zoom 2, but at zoom
    # 17.56 the downward view is only +-1.3 deg: keep approaching
    obs = seen(1.0, pad_tilt_deg=-87.1, nadir_forward_deg=2.9, gimbal_tilt_deg=-87.1)
    s, _, change = step(state(Mode.APPROACH), dataclasses.replace(obs, zoom=2.0), 1.0, ctx)
    assert s.mode is Mode.YAW_ALIGNMENT
    s, _, change = step(state(Mode.APPROACH), dataclasses.replace(obs, zoom=17.56), 1.0, ctx)
    assert s.mode is Mode.APPROACH and change is None
    near = dataclasses.replace(obs, zoom=17.56, nadir_forward_deg=0.8, pad_tilt_deg=-89.2)
    s, _, _ = step(state(Mode.APPROACH), near, 1.0, ctx)
    assert s.mode is Mode.YAW_ALIGNMENT


@pytest.mark.parametrize("mode", [Mode.YAW_ALIGNMENT, Mode.HORIZONTAL_ALIGNMENT, Mode.DESCENT])
def test_looking_down_the_zoom_is_capped_so_the_pad_stays_in_view(ctx, mode):
    cam = ctx.cameras.by_name["h20t-zoom"]
    obs = seen(1.0, nadir_forward_deg=2.5, nadir_right_deg=-1.0, zoom=17.56, pixel_size=0.3, **DOWN)
    _, cmd, _ = step(state(mode), obs, 1.0, ctx)
    assert cmd.zoom is not None and cmd.zoom < 17.56
    half_h, half_v = _half_fov_deg(cam, cmd.zoom)
    # the pad's offset is at half of the half-FOV on its tighter axis (fill 0.5)
    assert math.tan(math.radians(2.5)) == pytest.approx(0.5 * math.tan(math.radians(half_v)))
    assert math.tan(math.radians(1.0)) < 0.5 * math.tan(math.radians(half_h))
    # inside the hysteresis band (fill 0.5 .. 0.7): no change
    _, cmd2, _ = step(state(mode), dataclasses.replace(obs, zoom=cmd.zoom * 1.2), 1.0, ctx)
    assert cmd2.zoom is None
    # auto zoom wanting to zoom in is held to the cap as well
    small = dataclasses.replace(obs, zoom=cmd.zoom, pixel_size=0.05)
    _, cmd3, _ = step(state(mode), small, 1.0, ctx)
    assert cmd3.zoom is None or cmd3.zoom <= cmd.zoom + 1e-9


def test_zoom_out_starts_from_the_lens_zoom_now_not_the_old_frames(ctx):
    # the last detection's frame was at zoom 17.56, the lens has since moved to 4
    obs = dataclasses.replace(unseen(1.3, last=0.1, zoom=4.0), zoom=17.56, zoom_now=4.0)
    _, cmd, _ = step(state(Mode.ZOOM_OUT_1, since=1.2, previous=Mode.APPROACH), obs, 1.3, ctx)
    assert cmd.zoom == pytest.approx(4.0 * 0.7)


def test_search_after_a_loss_looks_at_the_last_fix_first(ctx):
    # seen at heading 40, pad 20 deg right and 30 deg down, zoom 9
    s = PolicyState.initial(0.0, "h20t-zoom", 3.0)
    s = dataclasses.replace(s, mode=Mode.AIM_DRONE, engaged_search=False)
    fix = seen(1.0, pad_pan_deg=20.0, pad_tilt_deg=-30.0, zoom=9.0, heading_deg=40.0)
    s, _, _ = step(s, fix, 1.0, ctx)
    assert s.fix_bearing_deg == pytest.approx(60.0) and s.fix_zoom == 9.0
    # later the vehicle faces 10 deg (it yawed left): the pad is 50 deg right
    s = dataclasses.replace(s, mode=Mode.STATIC_SEARCH, mode_since=8.0, source="h20t-wide")
    lost = dataclasses.replace(unseen(8.5, last=1.0), heading_deg=10.0)
    s2, cmd, change = step(s, lost, 8.5, ctx)
    assert change is None
    assert cmd.pan.value == pytest.approx(50.0) and cmd.tilt.value == pytest.approx(-30.0)
    # the wider of the fix's zoom (9) and the hand-over zoom (3): the pad may have moved
    assert cmd.zoom == 3.0 and cmd.source == "h20t-zoom" and s2.source == "h20t-zoom"
    assert cmd.yaw_rate_deg_s == 0.0
    # behind the vehicle (beyond the +-90 deg pan): pan at the limit and turn toward it
    behind = dataclasses.replace(lost, heading_deg=200.0)  # pad at 60 - 200 = -140 deg
    _, cmd, _ = step(s, behind, 8.5, ctx)
    assert cmd.pan.value == -90.0 and cmd.yaw_rate_deg_s == -10.0  # clamped toward the left
    # with the option off, the source's forward-and-down look
    off = dataclasses.replace(
        ctx,
        policy=dataclasses.replace(ctx.policy, search=dataclasses.replace(ctx.policy.search, last_bearing_first=False)),
    )
    _, cmd, _ = step(s, lost, 8.5, off)
    assert cmd.pan.value == 0.0 and cmd.tilt.value == -45.0 and cmd.zoom == 3.0


@pytest.mark.parametrize("mode", [Mode.AIM_DRONE, Mode.APPROACH])
def test_far_away_a_remembered_bearing_steers_for_memory_s_then_the_pad_is_lost(ctx, mode):
    """A pad that decoded 2 s ago still steers aim drone / approach (no zoom, no
    descent); 3 s after it the pad is lost and the vehicle stops."""
    obs = seen(0.0, pad_pan_deg=8.0, offset_u_deg=2.0, pad_tilt_deg=-30.0, nadir_forward_deg=5.0, pixel_size=0.05)
    old = dataclasses.replace(obs, t=2.0, age_s=2.0)
    _, cmd, change = step(state(mode), old, 2.0, ctx)
    assert change is None
    assert cmd.yaw_rate_deg_s > 0 or cmd.forward_m_s > 0
    assert cmd.up_m_s == 0.0 and cmd.zoom is None
    if mode is Mode.APPROACH:
        assert cmd.forward_m_s > 0
    gone = dataclasses.replace(obs, t=3.1, age_s=3.1)
    nxt, cmd, change = step(state(mode), gone, 3.1, ctx)
    assert change is not None and change.mode is Mode.ZOOM_OUT_1 and "3 s" in change.reason
    assert (cmd.forward_m_s, cmd.right_m_s, cmd.up_m_s, cmd.yaw_rate_deg_s) == (0, 0, 0, 0)


def _fly(ctx, st, observations, t_end, dt=0.05):
    """Step the policy at 20 Hz; ``observations(t)`` gives each step's observation.
    Returns (final state, horizontal distance flown in m, modes visited)."""
    t, dist, modes = 0.0, 0.0, [st.mode]
    while t < t_end:
        st, cmd, change = step(st, observations(t), t, ctx)
        dist += math.hypot(cmd.forward_m_s, cmd.right_m_s) * dt
        if change is not None:
            modes.append(change.mode)
        t += dt
    return st, dist, modes


def test_a_single_false_detection_in_search_never_moves_the_vehicle(ctx):
    """One detection (a false one: it never comes again), carried forward as the
    pipeline carries it: the camera looks, nothing flies, and the policy is back
    to searching within memory_s + zoom_out_max_s."""
    r = ctx.policy.recovery
    false = seen(1.0, pad_pan_deg=60.0, offset_u_deg=60.0, offset_v_deg=10.0, pixel_size=0.02)

    def obs(t):
        if t < 1.0:
            return unseen(t)
        return dataclasses.replace(false, t=t, age_s=t - 1.0)

    st, dist, modes = _fly(ctx, state(Mode.STATIC_SEARCH), obs, 1.0 + r.memory_s + r.zoom_out_max_s + 0.2)
    assert dist == 0.0
    assert modes[:3] == [Mode.STATIC_SEARCH, Mode.AIM_CAMERA, Mode.ZOOM_OUT_1]
    assert st.mode is Mode.STATIC_SEARCH


def test_a_single_false_detection_in_approach_moves_the_vehicle_at_most_the_bound(ctx):
    """Approaching, one detection at a wrong bearing then nothing: the vehicle
    goes on at most memory_s at the largest horizontal speed the clamps allow
    (2 m/s forward and 1 m/s right: 6.7 m), then stops (lost)."""
    r, c = ctx.policy.recovery, ctx.policy.clamps
    false = seen(
        0.0, pad_pan_deg=-40.0, offset_u_deg=-40.0, pad_tilt_deg=-20.0, nadir_forward_deg=70.0, pixel_size=0.02
    )

    def obs(t):
        return dataclasses.replace(false, t=t, age_s=t)

    st, dist, modes = _fly(ctx, state(Mode.APPROACH), obs, 20.0)
    vmax = math.hypot(min(c.forward_m_s[1], c.max_speed_m_s), min(c.right_m_s[1], c.max_speed_m_s))
    assert 0.0 < dist <= (r.memory_s + 0.05) * vmax
    assert Mode.ZOOM_OUT_1 in modes and st.mode in (Mode.ZOOM_OUT_1, Mode.STATIC_SEARCH, Mode.SEARCH_DOWN)
    _, cmd, _ = step(st, obs(20.0), 20.0, ctx)
    assert (cmd.forward_m_s, cmd.right_m_s) == (0, 0)


def test_a_detection_that_cannot_aim_stops_the_search_and_holds_the_camera_still(ctx):
    """Observation.glimpse_t (a detection whose frame may straddle a gimbal move):
    the sweep stops and aim camera holds the camera still (zero rates, no angle
    step) until a detection it can aim by; it steers nothing else."""
    obs = dataclasses.replace(unseen(3.0), glimpse_t=2.9)
    st, cmd, change = step(state(Mode.SEARCH_DOWN, since=1.0), obs, 3.0, ctx)
    assert change is not None and change.mode is Mode.AIM_CAMERA and "not used to aim" in change.reason
    assert cmd.pan.control is GimbalControl.RATE and cmd.pan.value == 0.0 and cmd.tilt.value == 0.0
    assert (cmd.forward_m_s, cmd.right_m_s, cmd.yaw_rate_deg_s) == (0, 0, 0)
    # more glimpses keep it there (the pad is not lost) without a step
    st, cmd, change = step(st, dataclasses.replace(unseen(4.5), glimpse_t=4.45), 4.5, ctx)
    assert change is None and cmd.pan.control is GimbalControl.RATE and cmd.pan.value == 0.0
    # an old glimpse neither stops a search nor keeps a track
    _, _, change = step(state(Mode.SEARCH_DOWN, since=1.0), dataclasses.replace(unseen(3.0), glimpse_t=2.0), 3.0, ctx)
    assert change is None
    # a usable detection then aims as usual
    st, cmd, change = step(st, seen(5.0, offset_u_deg=10.0, offset_v_deg=-5.0, gimbal_tilt_deg=-40.0), 5.0, ctx)
    assert cmd.pan.control is GimbalControl.ANGLE and cmd.pan.value == pytest.approx(12.0)


def test_sweeps_slow_and_step_after_a_whole_turn_without_the_pad(ctx):
    """At zoom 1 the sweeps spin at 10 deg/s and tilt smoothly; one turn (36 s of
    sweeping) later they spin at 10 / 1.5 deg/s and tilt in steps with still frames."""
    s = ctx.policy.search
    st = state(Mode.STATIC_SEARCH)
    t = 0.0
    rates = []
    while t < 60.0:
        st, cmd, _ = step(st, unseen(t), t, ctx)
        if st.mode in (Mode.SEARCH_DOWN, Mode.SEARCH_UP):
            rates.append((t - st.search_since, cmd.yaw_rate_deg_s, cmd.tilt.value))
        t += 0.05
    early = [r for r in rates if r[0] < 35.0]
    late = [r for r in rates if r[0] > 37.0]
    assert early and late
    # (the zoom camera at 1x is 56.96 deg wide against the 57 deg reference: k = 1.0008)
    assert all(y == pytest.approx(s.yaw_rate_deg_s, rel=1e-3) for _, y, _ in early)
    assert sum(tr == 0.0 for _, _, tr in early) <= 0.02 * len(early)  # smooth: tilting (almost) all along
    assert all(y == pytest.approx(s.yaw_rate_deg_s / s.slow_min_k, rel=1e-3) for _, y, _ in late)
    assert sum(tr == 0.0 for _, _, tr in late) >= 0.25 * len(late)  # stepped: a third of the frames still
    # a new search (after a detection) starts fast again
    st, _, change = step(st, seen(t), t, ctx)
    assert change.mode is Mode.AIM_CAMERA and math.isnan(st.search_since)
