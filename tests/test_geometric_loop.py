"""The daemon's geometric loop without a daemon: splitting pair frames, pairing gravity with a
frame's capture time by the attitude reports' own arrival times, and what it refuses."""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np
import pytest

from touchdownd.config import load_config
from touchdownd.daemon.geometric import GeometricLoop, PairError, split_pair
from touchdownd.perception.geometric import gravity_from_vehicle
from touchdownd.records import Frame
from touchdownd.vehicle.port import VehicleState


@pytest.fixture(scope="module")
def gcfg():
    return load_config(overrides={"daemon": {"geometric": {"enabled": True, "source": "/dev/null"}}})


def test_split_pair_vertical_and_horizontal(gcfg):
    m350 = gcfg.stereo_cameras["m350-down"]
    first = np.full((640, 480), 10, np.uint8)
    second = np.full((640, 480), 200, np.uint8)
    a, b = split_pair(np.vstack([first, second]), m350, (480, 640))
    assert (a == 10).all() and (b == 200).all() and a.shape == b.shape == (640, 480)
    bgr = np.dstack([np.vstack([first, second])] * 3)
    a, b = split_pair(bgr, m350, (480, 640))  # a colour source: grey
    assert a.ndim == 2 and (a == 10).all()
    d455 = gcfg.stereo_cameras["d455"]
    a, b = split_pair(np.hstack([first, second]), d455, (480, 640))
    assert (a == 10).all() and (b == 200).all()


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (np.zeros((640, 960), np.uint8), "expected the m350-down pair stacked, 480x1280"),
        (np.zeros((1280, 480), np.float32), "expected a uint8 grey or BGR image"),
        ("frame", "got str"),
    ],
)
def test_split_pair_names_what_is_wrong(gcfg, image, message):
    with pytest.raises(PairError, match=message):
        split_pair(image, gcfg.stereo_cameras["m350-down"], (480, 640))


class _Source:
    def __init__(self) -> None:
        self.frame: Frame | None = None

    def latest(self) -> Frame | None:
        return self.frame


def _loop(gcfg, states: list[VehicleState]) -> GeometricLoop:
    it = iter(states)
    state = {"now": next(it)}

    def vehicle_state() -> VehicleState:
        return state["now"]

    loop = GeometricLoop(gcfg, _Source(), lambda: 0.0, vehicle_state, lambda rec: None, deque(maxlen=10), factory=None)
    loop._advance = lambda: state.__setitem__("now", next(it))  # type: ignore[attr-defined]
    return loop


def test_gravity_is_the_attitude_report_nearest_the_capture_time(gcfg):
    """Reports at t = 1.0 (level) and 1.1 s (pitched 10 deg): a pair captured at 1.08 s gets the
    pitched one; one captured 0.5 s after the newest report gets none (stale), and says so once."""
    states = [
        VehicleState(t=1.0, roll_deg=0.0, pitch_deg=0.0),
        VehicleState(t=1.1, roll_deg=0.0, pitch_deg=10.0),
    ]
    loop = _loop(gcfg, states)
    loop.note_attitude()
    loop._advance()  # type: ignore[attr-defined]
    g = loop.gravity_at(1.08)
    np.testing.assert_allclose(g, gravity_from_vehicle(0.0, 10.0), atol=1e-12)
    np.testing.assert_allclose(loop.gravity_at(1.02), gravity_from_vehicle(0.0, 0.0), atol=1e-12)
    assert loop.gravity_at(1.1 + 0.5) is None and loop.gravity_at(1.1 + 0.6) is None
    assert loop.skipped == {"stale attitude": 2}
    assert sum("stale attitude" in e for e in loop.errors) == 1


def test_no_attitude_and_bad_frames_are_counted_never_checked(gcfg):
    loop = _loop(gcfg, [VehicleState()])  # nothing reported: NaN attitude
    assert loop.gravity_at(0.0) is None and loop.skipped == {"no attitude": 1}
    loop.source.frame = Frame(0.0, 1, "m350-down", np.zeros((10, 10), np.uint8))
    assert loop.next_job(0.0) is None and loop.skipped["bad frame"] == 1
    assert loop.next_job(0.0) is None and loop.skipped["bad frame"] == 1  # the same frame is not taken twice
    assert any("expected the m350-down pair stacked" in e for e in loop.errors)


def test_a_stereo_camera_without_a_vehicle_attitude_is_refused_at_load():
    from touchdownd.config import ConfigError

    with pytest.raises(ConfigError, match="no camera-IMU source"):
        load_config(
            overrides={"daemon": {"geometric": {"enabled": True, "stereo_camera": "d455", "source": "/dev/null"}}}
        )
    cfg = load_config()
    assert not cfg.daemon.geometric.enabled and cfg.daemon.geometric.stereo_camera == "m350-down"
    assert dataclasses.replace(cfg.daemon.geometric).attitude_max_age_s == pytest.approx(0.25)
    assert math.isfinite(cfg.stereo_cameras["m350-down"].mount_yaw_deg)


def test_ground_points_are_fused_at_the_pose_nearest_the_capture_and_never_without_one(gcfg):
    """Issue 28: with the landing's map set, a pair's ground (points 5 m below, from a worker's
    answer) goes into it at the pose of the report nearest the capture (north 3, east 4, 5 m
    above home, heading 0): heights of 0 m under (3, 4); a pair captured long after the newest
    report is counted in the map's rejections and changes nothing."""
    from touchdownd.groundmap.depth import depth_ground
    from touchdownd.groundmap.grid import GroundMap
    from touchdownd.perception.geometric import Intrinsics, drop_map
    from touchdownd.perception.worker import WorkerResult

    states = [VehicleState(t=1.0, roll_deg=0.0, pitch_deg=0.0, north_m=3.0, east_m=4.0, altitude_m=5.0,
                           heading_deg=0.0)]  # fmt: skip
    loop = _loop(gcfg, states)
    loop.note_attitude()
    k = Intrinsics.centred(300.0, 300.0, (640, 480))
    g = depth_ground(drop_map(np.full((480, 640), 5.0, np.float32), k, np.array([0.0, 0.0, 1.0])), k,
                     np.array([0.0, 0.0, 1.0]), 5.0)  # fmt: skip
    m = loop.ground_map = GroundMap.around(0.0, 0.0)

    class Job:  # a PairJob is only its capture time here
        t = 1.02

    loop.take(WorkerResult(1, None, 0, 0.01, ground=g), Job())  # type: ignore[arg-type]
    assert loop.ground_frames == 1
    cell = m.cell_of(3.0, 4.0)
    assert m.count[cell] > 0 and m.height()[cell] == pytest.approx(0.0, abs=1e-4)
    before = int(m.count.sum())
    Job.t = 3.0  # 2 s after the newest report
    loop.take(WorkerResult(2, None, 0, 0.01, ground=g), Job())  # type: ignore[arg-type]
    assert loop.ground_frames == 1 and int(m.count.sum()) == before
    assert m.rejected.counts == {"no pose at the pair's capture time": 1}


def test_a_pair_with_no_return_marks_water_at_the_maps_estimate(gcfg):
    """Over water nothing returns and the pair measures no altitude: the daemon lays its footprint
    at the map's estimate (ground seen around, 6 m below the vehicle), so the cells below are looked
    at with no return; without ground seen (only home, far up) it is not laid, and is no fault."""
    from touchdownd.groundmap.depth import depth_ground
    from touchdownd.groundmap.grid import GroundMap
    from touchdownd.perception.geometric import Intrinsics
    from touchdownd.perception.worker import WorkerResult

    states = [VehicleState(t=1.0, roll_deg=0.0, pitch_deg=0.0, north_m=0.0, east_m=0.0, altitude_m=6.0,
                           heading_deg=0.0)]  # fmt: skip
    loop = _loop(gcfg, states)
    loop.note_attitude()
    k = Intrinsics.centred(300.0, 300.0, (640, 480))
    dry = depth_ground(np.full((480, 640), np.nan, np.float32), k, np.array([0.0, 0.0, 1.0]), math.nan)
    assert dry is not None and len(dry.points) == 0

    class Job:
        t = 1.02

    far = loop.ground_map = GroundMap.around(0.0, 0.0)
    loop.take(WorkerResult(1, None, 0, 0.01, ground=dry), Job())  # type: ignore[arg-type]
    # home only (sigma 3.6 m at 6 m): the lowered estimate leaves no height, nothing is laid
    assert loop.ground_frames == 0 and not far.looked.any() and not far.rejected.counts
    m = loop.ground_map = GroundMap.around(0.0, 0.0)
    cn, ce = m.centres()
    bank = (np.hypot(cn, ce) > 12.0) & (np.hypot(cn, ce) < 20.0)  # the banks, level with home
    m.count[bank], m.mean[bank] = 5, 0.0
    loop.take(WorkerResult(2, None, 0, 0.01, ground=dry), Job())  # type: ignore[arg-type]
    assert loop.ground_frames == 1
    below = np.hypot(cn, ce) < 1.5
    assert (m.looked[below] > 0).all() and (m.count[below] == 0).all()
