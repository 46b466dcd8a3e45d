"""The pose-based baseline (touchdownd.policy.pose): its input from a pad pose, its phases, its
holds and bounds, the pad pose out of the detector, and the closed loop's truth counters."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from touchdownd.perception.markers import PadDetector
from touchdownd.policy import pose
from touchdownd.policy.machine import Cameras, Context, PolicyState
from touchdownd.records import Command, GimbalControl, Mode, Observation, PadPose, PoseSolution, Telemetry
from touchdownd.sim import runner
from touchdownd.sim.render import Appearance, CameraPose, Renderer, world_to_camera
from touchdownd.sim.vehicle import Vehicle, VehicleParams, Wind, WindParams
from touchdownd.sim.world import PadPlacement, make_pad_textures


@pytest.fixture(scope="module")
def ctx(cfg) -> Context:
    return Context(cfg.policy, Cameras.from_config(cfg))


def true_pose(cam: tuple[float, float, float], heading: float, pan: float, tilt: float, pad_heading: float) -> PadPose:
    """The exact pose of a pad at the origin (heading ``pad_heading``, deg) seen from ``cam`` (m,
    east-north-up) by a camera at ``heading + pan`` and ``tilt`` (deg)."""
    W2C = world_to_camera(CameraPose(*cam, heading + pan, tilt))
    p = math.radians(pad_heading)
    right, fwd, up = np.array([math.cos(p), -math.sin(p), 0.0]), np.array([math.sin(p), math.cos(p), 0.0]), np.eye(3)[2]
    R = W2C @ np.column_stack([right, fwd, up])
    d = np.asarray(cam, float)
    sol = PoseSolution(tuple(R.reshape(-1)), (float(d @ right), float(d @ fwd), float(d[2])))
    return PadPose(0.0, 1, "h20t-zoom", 1.0, "tagCustom48h12", 2, sol, None)


def tel(t: float, heading: float, pan: float, tilt: float) -> Telemetry:
    return Telemetry(t=t, gimbal_pan_deg=pan, gimbal_tilt_deg=tilt, zoom=1.0, source="h20t-zoom", heading_deg=heading)


def body_offset(cam: tuple[float, float, float], heading: float) -> tuple[float, float]:
    """Where the pad at the origin is from ``cam``, in the heading frame (forward, right), m."""
    h = math.radians(heading)
    dx, dy = -cam[0], -cam[1]
    return dx * math.sin(h) + dy * math.cos(h), dx * math.cos(h) - dy * math.sin(h)


@pytest.mark.parametrize(
    "cam,heading,pan,pad_heading",
    [
        ((3.0, -8.0, 10.0), 10.0, 5.0, 0.0),
        ((-6.0, 2.0, 4.0), 250.0, -20.0, 135.0),
        ((1.0, 1.0, 12.0), 45.0, 0.0, 300.0),
    ],
)
def test_the_true_pose_gives_the_pad_where_it_is_in_the_heading_frame(cam, heading, pan, pad_heading):
    d = math.hypot(cam[0], cam[1])
    tilt = -math.degrees(math.atan2(cam[2], d))
    got = pose.pose_inputs(
        true_pose(cam, heading, pan, tilt, pad_heading), tel(0.0, heading, pan, tilt), tel(0.1, heading, pan, tilt)
    )
    assert got is not None
    f, r = body_offset(cam, heading)
    assert got.forward_m == pytest.approx(f, abs=1e-6) and got.right_m == pytest.approx(r, abs=1e-6)
    assert got.height_m == pytest.approx(cam[2])
    assert got.yaw_deg == pytest.approx((pad_heading - heading + 180.0) % 360.0 - 180.0, abs=1e-6)
    assert got.capture_t == 0.0 and got.t == 0.1


def test_a_flipped_solution_puts_the_pad_behind_the_vehicle():
    """The mirrored camera position (a flip: SPEC.md §3) steers to the mirrored pad."""
    cam, heading, pan = (0.0, -10.0, 8.0), 0.0, 0.0
    tilt = -math.degrees(math.atan2(8.0, 10.0))
    truth = true_pose(cam, heading, pan, tilt, 0.0)
    r, f, u = truth.chosen.camera_m
    flipped = dataclasses.replace(truth, chosen=PoseSolution(truth.chosen.rotation, (-r, -f, u)))
    good = pose.pose_inputs(truth, tel(0.0, heading, pan, tilt), tel(0.0, heading, pan, tilt))
    bad = pose.pose_inputs(flipped, tel(0.0, heading, pan, tilt), tel(0.0, heading, pan, tilt))
    assert good is not None and bad is not None
    assert good.forward_m == pytest.approx(10.0) and bad.forward_m == pytest.approx(-10.0)


def test_the_yaw_since_capture_turns_the_offset():
    cam, pan, tilt = (0.0, -10.0, 8.0), 0.0, -38.66
    p = true_pose(cam, 0.0, pan, tilt, 0.0)
    got = pose.pose_inputs(p, tel(0.0, 0.0, pan, tilt), tel(0.2, 90.0, pan, tilt))
    assert got is not None
    # the pad is north; the vehicle now faces east: it is to the left
    assert got.forward_m == pytest.approx(0.0, abs=1e-6) and got.right_m == pytest.approx(-10.0)
    assert got.yaw_deg == pytest.approx(-90.0)


def test_no_heading_no_input():
    p = true_pose((0.0, -10.0, 8.0), 0.0, 0.0, -38.66, 0.0)
    nan = float("nan")
    assert pose.pose_inputs(p, tel(0.0, nan, 0.0, -38.66), tel(0.1, 0.0, 0.0, -38.66)) is None


def obs(t: float, **kw) -> Observation:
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
        pixel_size=0.2,
        relative_yaw_deg=0.0,
        gimbal_pan_deg=0.0,
        gimbal_tilt_deg=-45.0,
        zoom=1.0,
        source="h20t-zoom",
        landed=False,
        heading_deg=0.0,
    )
    base.update(kw)
    return Observation(**base)


def inputs(t: float, forward: float = 5.0, right: float = 0.0, height: float = 8.0, yaw: float = 0.0, age: float = 0.0):
    return pose.PoseInputs(t, t - age, 1, forward, right, height, yaw)


def state(mode: Mode, since: float = 0.0, last_pose: float | None = None) -> PolicyState:
    """In ``mode`` since ``since``, the last detection and pose then (or the pose at ``last_pose``)."""
    pose_t = since if last_pose is None else last_pose
    return PolicyState(mode=mode, mode_since=since, source="h20t-zoom", last_seen_t=since, last_pose_t=pose_t)


@pytest.mark.parametrize(
    "mode,pin,expect",
    [
        (Mode.SEARCH_DOWN, inputs(1.0), Mode.APPROACH),
        (Mode.STATIC_SEARCH, inputs(1.0), Mode.APPROACH),
        (Mode.APPROACH, inputs(1.0, forward=0.1, right=-0.1), Mode.YAW_ALIGNMENT),
        (Mode.APPROACH, inputs(1.0, forward=0.5), None),
        (Mode.YAW_ALIGNMENT, inputs(1.0, forward=0.1, yaw=3.0), Mode.DESCENT),
        (Mode.YAW_ALIGNMENT, inputs(1.0, forward=0.1, yaw=30.0), None),
        (Mode.DESCENT, inputs(1.0, forward=0.1, height=1.9), Mode.COMMIT),
        (Mode.DESCENT, inputs(1.0, forward=0.5, height=1.9), None),  # outside the dead zone: not yet
        (Mode.DESCENT, inputs(1.0, forward=0.1, height=3.0), None),
    ],
)
def test_phases(ctx, mode, pin, expect):
    _, _, change = pose.step(state(mode), obs(1.0), pin, 1.0, ctx)
    assert (None if change is None else change.mode) is expect


@pytest.mark.parametrize("mode", [Mode.APPROACH, Mode.YAW_ALIGNMENT, Mode.DESCENT])
def test_a_lost_pad_goes_back_to_search(ctx, mode):
    lost = Observation.nothing(2.5, tel(2.5, 0.0, 0.0, -45.0), 1.0)
    s, cmd, change = pose.step(state(mode, since=1.0), lost, inputs(1.0, age=0.0), 2.5, ctx)
    assert change is not None and change.mode is Mode.STATIC_SEARCH


@pytest.mark.parametrize("mode", [Mode.APPROACH, Mode.YAW_ALIGNMENT, Mode.DESCENT])
def test_a_stale_pose_holds_still(ctx, mode):
    """Older than detection_hold_s (0.3 s), not yet lost: zero velocity and yaw."""
    o = obs(1.5, detection_t=1.0, age_s=0.5)
    _, cmd, change = pose.step(state(mode, since=0.5), o, inputs(1.5, forward=5.0, age=0.5), 1.5, ctx)
    assert change is None
    assert (cmd.forward_m_s, cmd.right_m_s, cmd.up_m_s, cmd.yaw_rate_deg_s) == (0.0, 0.0, 0.0, 0.0)


def test_no_pose_at_all_holds_still(ctx):
    _, cmd, _ = pose.step(state(Mode.APPROACH), obs(1.0), None, 1.0, ctx)
    assert (cmd.forward_m_s, cmd.right_m_s) == (0.0, 0.0)


def test_detections_without_a_usable_pose_do_not_hover_for_ever(ctx):
    """Fresh detections but the last pose 1.5 s old (past detection_lost_s): search again."""
    s, cmd, change = pose.step(state(Mode.DESCENT, since=0.0), obs(2.0), inputs(2.0, 0.1, age=1.5), 2.0, ctx)
    assert change is not None and change.mode is Mode.STATIC_SEARCH
    _, _, change = pose.step(state(Mode.APPROACH, since=0.0), obs(2.0), None, 2.0, ctx)
    assert change is not None and change.mode is Mode.STATIC_SEARCH


def test_no_pose_for_a_moment_is_not_a_loss(ctx):
    """After a camera switch the old camera's pose is dropped: the last pose 0.4 s ago holds still,
    it is not lost (the landing's detection_lost_s, 1 s, as for a detection)."""
    s, cmd, change = pose.step(state(Mode.DESCENT, since=0.0, last_pose=1.6), obs(2.0), None, 2.0, ctx)
    assert change is None and s.mode is Mode.DESCENT
    assert (cmd.forward_m_s, cmd.right_m_s, cmd.up_m_s) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("forward,right", [(40.0, 30.0), (1.0, 0.5), (0.0, -100.0)])
def test_approach_is_p_control_bounded_by_the_speed_limit(ctx, forward, right):
    pc = ctx.policy.pose
    _, cmd, _ = pose.step(state(Mode.APPROACH), obs(1.0), inputs(1.0, forward, right), 1.0, ctx)
    speed = math.hypot(cmd.forward_m_s, cmd.right_m_s)
    want = min(pc.max_speed_m_s, pc.gain_per_s * math.hypot(forward, right))
    assert speed == pytest.approx(want)
    assert math.atan2(cmd.right_m_s, cmd.forward_m_s) == pytest.approx(math.atan2(right, forward))
    assert cmd.up_m_s == 0.0  # the approach holds its altitude


def test_backward_is_bounded_by_the_clamps_too(ctx):
    """The outer clamps hold for the baseline as for the landing: backward at most 0.5 m/s."""
    _, cmd, _ = pose.step(state(Mode.APPROACH), obs(1.0), inputs(1.0, -30.0, 5.0), 1.0, ctx)
    assert cmd.forward_m_s == ctx.policy.clamps.forward_m_s[0] and cmd.right_m_s > 0


def test_the_dead_zone_stops_planar_movement(ctx):
    _, cmd, _ = pose.step(state(Mode.YAW_ALIGNMENT), obs(1.0), inputs(1.0, 0.15, 0.1, yaw=8.0), 1.0, ctx)
    assert (cmd.forward_m_s, cmd.right_m_s) == (0.0, 0.0)
    assert cmd.yaw_rate_deg_s == pytest.approx(ctx.policy.align.yaw_gain * 8.0)


def test_descent_goes_down_looking_down_until_commit_height(ctx):
    _, cmd, _ = pose.step(state(Mode.DESCENT), obs(1.0), inputs(1.0, 1.0, 0.0, height=6.0), 1.0, ctx)
    assert cmd.up_m_s == ctx.policy.descent.up_m_s and cmd.forward_m_s > 0
    assert cmd.tilt is not None and cmd.tilt.control is GimbalControl.ANGLE and cmd.tilt.value == -90.0
    # below the commit height, outside the dead zone: hold the height, correct
    _, cmd, _ = pose.step(state(Mode.DESCENT), obs(1.0), inputs(1.0, 1.0, 0.0, height=1.5), 1.0, ctx)
    assert cmd.up_m_s == 0.0 and cmd.forward_m_s > 0


def test_commit_lands(ctx):
    _, cmd, _ = pose.step(state(Mode.COMMIT), obs(1.0), inputs(1.0, 0.0, 0.0, 1.0), 1.0, ctx)
    assert cmd.land
    _, _, change = pose.step(state(Mode.COMMIT), obs(2.0, landed=True), None, 2.0, ctx)
    assert change is not None and change.mode is Mode.LANDED


# --- the pad pose out of the detector, against the renderer's truth ---------------------------
@pytest.mark.parametrize("pad_name", ["visual-concentric", "whycode-single", "whycode-bundle"])
def test_the_detector_pose_of_a_rendered_pad_matches_the_truth(cfg, pad_name):
    """Position and heading, through the marker's place on the pad (the bundle's are off centre)."""
    pad = cfg.pads[pad_name]
    cam_name = cfg.camera_rig.zoom
    cam = cfg.cameras[cam_name]
    det = PadDetector(pad, cfg.detector)
    tex = make_pad_textures(pad)
    rng = np.random.default_rng(3)
    checked = 0
    for i in range(6):
        heading = float(rng.uniform(0, 360))
        d, z, a = float(rng.uniform(3, 6)), float(rng.uniform(3, 6)), float(rng.uniform(0, 2 * math.pi))
        cx, cy = d * math.sin(a), d * math.cos(a)
        view = CameraPose(cx, cy, z, math.degrees(math.atan2(-cx, -cy)), -math.degrees(math.atan2(z, d)))
        img = Renderer(pad, tex, "grass", np.random.default_rng(i), Appearance()).render(
            cam, 1.0, view, PadPlacement(0.0, 0.0, heading), (0.0, 0.0)
        )
        det.reset()
        for _ in range(4):  # WhyCode's threshold adapts from frame to frame (a sweep after a miss)
            found, markers = det.detect(img, cam, 0.0, i, cam_name, zoom=1.0)
            if found is not None:
                break
        else:
            continue
        got = det.pad_pose(markers, 0.0, i, cam_name, 1.0)
        assert got is not None and got.alternative is not None
        h = math.radians(heading)
        right, fwd = np.array([math.cos(h), -math.sin(h)]), np.array([math.sin(h), math.cos(h)])
        truth = np.array([np.array([cx, cy]) @ right, np.array([cx, cy]) @ fwd, z])
        best = min((got.chosen, got.alternative), key=lambda s: float(np.linalg.norm(np.asarray(s.camera_m) - truth)))
        assert np.linalg.norm(np.asarray(best.camera_m) - truth) < 0.12 * np.linalg.norm(truth)
        # the pad's forward axis, as the pose has it, against the world's (in the camera frame)
        true_fwd = world_to_camera(view) @ np.array([math.sin(h), math.cos(h), 0.0])
        assert math.degrees(math.acos(min(1.0, float(best.matrix()[:, 1] @ true_fwd)))) < 8.0
        checked += 1
    assert checked >= 4
    # without a zoom no pose is computed (the angle-only landing never asks)
    det.reset()
    _, markers = det.detect(img, cam, 0.0, 99, cam_name)
    assert det.pad_pose(markers, 0.0, 99, cam_name, 1.0) is None


def test_a_pose_at_a_bad_zoom_is_refused(cfg):
    det = PadDetector(cfg.pads["visual-concentric"], cfg.detector)
    cam = cfg.cameras[cfg.camera_rig.zoom]
    img = np.zeros((cam.resolution[1], cam.resolution[0]), np.uint8)
    for z in (0.0, float("nan"), -1.0):
        with pytest.raises(ValueError, match="zoom"):
            det.detect(img, cam, 0.0, 1, cam.name, zoom=z)


# --- what truth says of a command and a pose (the bench's counters) ----------------------------
def vehicle(heading: float) -> Vehicle:
    return Vehicle(
        VehicleParams(), Wind(WindParams(), np.random.default_rng(0)), x=0.0, y=-10.0, z=8.0, heading_deg=heading
    )


@pytest.mark.parametrize(
    "heading,forward,right,wrong",
    [
        (0.0, 1.0, 0.0, False),
        (0.0, -1.0, 0.0, True),
        (90.0, 0.0, -1.0, False),
        (90.0, 0.0, 1.0, True),
        (0.0, 0.05, 0.0, None),
    ],
)
def test_wrong_way_is_judged_against_the_true_direction(heading, forward, right, wrong):
    cmd = Command(t=0.0, mode=Mode.APPROACH, forward_m_s=forward, right_m_s=right)
    assert runner.wrong_way(cmd, vehicle(heading), PadPlacement(0.0, 0.0, 0.0)) is wrong


def test_wrong_way_episodes_start_where_a_moving_step_turns_wrong():
    flips = runner._Flips()
    veh, pad = vehicle(0.0), PadPlacement(0.0, 0.0, 0.0)

    def cmd(forward: float) -> Command:
        return Command(t=0.0, mode=Mode.APPROACH, forward_m_s=forward)

    # toward, away (flip), away, still (not counted), away, toward, away (no flip)
    for f, flip in [(1.0, False), (-1.0, True), (-1.0, True), (0.0, True), (-1.0, True), (1.0, False), (-1.0, False)]:
        flips.count(cmd(f), veh, pad, flip)
    assert (flips.moving, flips.wrong_way, flips.wrong_way_from_flip) == (6, 4, 3)
    assert (flips.episodes, flips.flip_episodes) == (2, 1)


def test_a_wrong_solution_is_told_by_its_normal():
    cam = (0.0, -10.0, 8.0)
    tilt = -math.degrees(math.atan2(8.0, 10.0))
    view = CameraPose(*cam, 0.0, tilt)
    good = true_pose(cam, 0.0, 0.0, tilt, 0.0)
    # the mirrored solution: the normal reflected about the line of sight
    R = good.chosen.matrix()
    ray = np.array([0.0, 0.0, 1.0])
    n = R[:, 2]
    mirrored = 2 * (n @ ray) * ray - n
    x = R[:, 0] - (R[:, 0] @ mirrored) * mirrored
    x /= np.linalg.norm(x)
    Rm = np.column_stack([x, np.cross(mirrored, x), mirrored])
    flip = PoseSolution(tuple(Rm.reshape(-1)), good.chosen.camera_m)
    assert not runner._wrong_solution(dataclasses.replace(good, alternative=flip), view)
    assert runner._wrong_solution(dataclasses.replace(good, chosen=flip, alternative=good.chosen), view)


@pytest.mark.slow
def test_the_pose_baseline_lands_in_the_closed_loop_and_counts_its_poses(cfg):
    from touchdownd.sim.scenarios import get_scenario

    res = runner.run(get_scenario("close"), 0, cfg, policy="pose")
    assert res.success, res.reason
    assert res.policy == "pose" and res.pose_frames > 50
    assert 0 <= res.pose_wrong <= res.pose_frames
    assert res.moving_steps > 0 and 0 <= res.wrong_way_from_flip <= res.wrong_way_steps <= res.moving_steps
    assert 0 <= res.flip_episodes <= res.wrong_way_episodes <= res.wrong_way_steps
    assert Mode.YAW_ALIGNMENT.value in res.mode_sequence and res.mode_sequence[-1] == Mode.LANDED.value


def test_an_unknown_policy_is_refused(cfg):
    from touchdownd.sim.scenarios import get_scenario

    with pytest.raises(ValueError, match="policy 'poses'"):
        runner.run(get_scenario("close"), 0, cfg, policy="poses")


def test_the_pose_baseline_is_the_simulators_only(capsys):
    from touchdownd.cli import main

    assert main(["demo", "--policy", "pose", "--vehicle", "psdk-emulator"]) == 2
    assert "--policy pose is the simulator's baseline" in capsys.readouterr().err
    assert main(["bench", "landing", "--policy", "pose", "--vehicle", "psdk-emulator", "--runs", "1"]) == 2
    assert "--policy pose is the simulator's baseline" in capsys.readouterr().err
    assert main(["demo", "--policy", "pose", "--scenario", "unmarked"]) == 2
    assert "--policy pose flies marked pads only" in capsys.readouterr().err


def test_the_bench_summary_sums_the_steering_counters():
    from touchdownd.bench import steering_stats

    runs = [
        {"moving_steps": 100, "wrong_way_steps": 10, "wrong_way_from_flip": 8, "pose_frames": 50, "pose_wrong": 5},
        {"moving_steps": 100, "wrong_way_steps": 0, "wrong_way_from_flip": 0, "pose_frames": 50, "pose_wrong": 0},
        {"seed": 3, "success": False, "reason": "RuntimeError: worker died"},  # a crashed run counts nothing
    ]
    s = steering_stats(runs)
    assert (s["moving_steps"], s["wrong_way_steps"], s["wrong_way_from_flip"]) == (200, 10, 8)
    assert (s["runs_with_wrong_way"], s["runs_with_flip_wrong_way"]) == (1, 1)
    assert s["wrong_way_share"] == 0.05 and s["wrong_solution_rate"] == 0.05
    assert steering_stats([{"moving_steps": 0}])["wrong_solution_rate"] is None


def test_a_pose_inputs_record_reads_back_and_a_bad_one_is_named():
    from touchdownd.flightlog import json_ready, pose_inputs_from_json

    pin = inputs(3.0, 1.5, -0.25, 7.0, 12.0, age=0.05)
    assert pose_inputs_from_json({"type": "pose_inputs", "t": 3.0, "pose": json_ready(pin)}) == pin
    assert pose_inputs_from_json({"type": "pose_inputs", "t": 3.0, "pose": None}) is None
    bad = json_ready(pin)
    del bad["height_m"]
    with pytest.raises(ValueError, match="pose_inputs at t=3.0: no 'height_m'"):
        pose_inputs_from_json({"type": "pose_inputs", "t": 3.0, "pose": bad})
    with pytest.raises(ValueError, match="pose_inputs at t=3.0"):
        pose_inputs_from_json({"type": "pose_inputs", "t": 3.0, "pose": {**json_ready(pin), "forward_m": None}})


def test_a_pad_detector_reset_resets_its_whycode_thresholds(cfg):
    det = PadDetector(cfg.pads["whycode-bundle"], cfg.detector)
    cam = cfg.cameras[cfg.camera_rig.zoom]
    blank = np.full((cam.resolution[1], cam.resolution[0]), 90, np.uint8)
    for k in range(3):
        det.detect(blank, cam, 0.1 * k, k, cam.name)
    (w,) = det._whycode.values()
    assert w._sweep > 0
    det.reset()
    assert w._sweep == 0 and w.threshold is None
