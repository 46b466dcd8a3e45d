"""The simulator's world on a terrain model (touchdownd.sim.terrain_world): ground height,
touching down on it, the downward depth camera from the vehicle's pose, the truth at touchdown."""

from __future__ import annotations

import numpy as np
import pytest
from test_terrain import RES, box_world, grid

from touchdownd.config import load_config
from touchdownd.perception.geometric import GeometricCheck
from touchdownd.records import Command, Mode
from touchdownd.sim.terrain_world import TerrainWorld
from touchdownd.sim.vehicle import Vehicle, VehicleParams, Wind, WindParams
from touchdownd.terrain.model import TerrainModel


@pytest.fixture(scope="module")
def boxes() -> TerrainWorld:
    return TerrainWorld(box_world(80.0))


def test_ground_height_is_bilinear_so_a_plane_is_exact():
    east, north = grid(40.0)
    height = (50.0 + 0.1 * east - 0.05 * north).astype(np.float32)
    ones = np.ones(height.shape, bool)
    world = TerrainWorld(TerrainModel(height, ones * 0.5, ones, ~ones, ones.astype(np.float32), RES, (0.0, 0.0), 1.0))
    for x, y in ((3.1, -7.3), (20.0, -20.0), (0.0, 0.0), (39.6, -12.45)):
        assert world.ground_m(x, y) == pytest.approx(50.0 + 0.1 * x - 0.05 * y, abs=1e-4)
    assert world.ground_m(-5.0, 5.0) == pytest.approx(50.0)  # off the grid: the nearest edge


def _descend(ground, x: float, y: float, z: float) -> Vehicle:
    veh = Vehicle(VehicleParams(), Wind(WindParams(), np.random.default_rng(0)), x=x, y=y, z=z, ground_m=ground)
    veh.apply(Command(t=0.0, mode=Mode.COMMIT, up_m_s=-1.0))
    for _ in range(2000):
        veh.step(0.01, (1.0, 1.0), 1.0)
        if veh.landed:
            break
    return veh


def test_the_vehicle_sets_down_on_the_terrain_not_on_a_plane(boxes):
    """On the 5 m box's roof it stops at 105 m, beside it at 100 m, at the commanded 1 m/s; with no
    ground given it still lands on z = 0 (the marked-pad simulator's plane)."""
    roof = _descend(boxes.ground_m, 30.0, -30.0, 110.0)
    assert roof.landed and roof.z == pytest.approx(105.0, abs=0.02)
    assert roof.touchdown_velocity is not None and roof.touchdown_velocity[2] == pytest.approx(-1.0, abs=0.05)
    beside = _descend(boxes.ground_m, 10.0, -10.0, 110.0)
    assert beside.landed and beside.z == pytest.approx(100.0, abs=0.02)
    flat = _descend(None, 0.0, 0.0, 5.0)
    assert flat.landed and flat.z == 0.0


def _textured(model: TerrainModel) -> TerrainModel:
    """The same relief with a fine random grey (the box world's 1 m checker is no stereo texture:
    uniform squares a matcher cannot place)."""
    import cv2

    rng = np.random.default_rng(5)
    grey = cv2.GaussianBlur(rng.random(model.shape).astype(np.float32), (0, 0), 1.0)
    grey = ((grey - grey.min()) / (grey.max() - grey.min())).astype(np.float32)
    return TerrainModel(
        model.height_m, grey, model.valid, model.water, model.safety, model.resolution_m, model.origin, model.unit_m
    )


def test_the_depth_camera_from_the_vehicle_measures_its_height(boxes):
    """The D455 looking straight down, descending through the check window (5.4 -> 3.6 m in 10
    frames) over level ground and over the box's roof, pairs through SGBM and the check: the
    functional altitude is the true height within 0.15 m in every frame (the camera sees the roof,
    not the ground 5 m below it) and the window calls both safe (measured 0.7-1.0 at four spots).
    Measured, not asserted: hovering at one height straight down over level ground, SGBM's
    pixel-locking (every pixel at one disparity) leaves 1-26 % of the propeller disc 10 cm
    "above" the seed and level ground is rejected at 3 of 4 spots; the descent's changing
    disparity, which the 3-frame depth history averages, is what the check relies on."""
    cfg = load_config()
    stereo = cfg.stereo_cameras["d455"]
    imager = cfg.cameras[stereo.imager]
    size = (848, 480)
    world = TerrainWorld(_textured(boxes.model))
    rng = np.random.default_rng(3)
    for x, y in ((12.0, -12.0), (50.0, -50.0), (30.0, -30.0)):
        check = GeometricCheck(cfg.geometric, stereo, imager, size)
        for k in range(10):
            above = 5.4 - 0.2 * k
            pair = world.depth_pair(stereo, imager, x, y, world.ground_m(x, y) + above, 40.0, size, rng)
            verdict, _, _ = check(pair.first.grey, pair.second, np.array([0.0, 0.0, 1.0]))
            assert verdict.altitude_m == pytest.approx(above, abs=0.15), (x, y, k, verdict)
        assert check.window.frames == 10 and check.window.safe, (x, y, check.window.safety)


def test_the_depth_camera_finds_no_surface_on_water(boxes):
    """The same textured level ground, one half of it water (a calm surface reflects what is far
    away): over the dry half the check measures the height; over the wet half, which the height
    model holds as flat as the dry, it finds no depth at all and never calls it safe."""
    cfg = load_config()
    stereo = cfg.stereo_cameras["d455"]
    imager = cfg.cameras[stereo.imager]
    size = (848, 480)
    m = _textured(boxes.model)
    east, _ = grid(80.0)
    wet = TerrainModel(m.height_m, m.grey, m.valid, east < 25.0, m.safety, m.resolution_m, m.origin, m.unit_m)
    world = TerrainWorld(wet)
    rng = np.random.default_rng(3)
    for x, y, water in ((12.0, -12.0, True), (50.0, -50.0, False)):
        check = GeometricCheck(cfg.geometric, stereo, imager, size)
        heights = []
        for k in range(10):
            pair = world.depth_pair(stereo, imager, x, y, world.ground_m(x, y) + 5.4 - 0.2 * k, 40.0, size, rng)
            verdict, _, _ = check(pair.first.grey, pair.second, np.array([0.0, 0.0, 1.0]))
            heights.append(verdict.altitude_m)
            assert not (water and verdict.safe), (k, verdict)
        if water:
            assert not np.isfinite(heights).any() and not check.window.safe
        else:
            assert np.isfinite(heights).all() and check.window.safe


def test_the_truth_at_touchdown_labels_and_vehicle(boxes):
    """Far from the box both truths say safe; 1.5 m from its wall the vehicle's discs are clear
    (nothing within the propellers' 0.8 m) but the labels' 2 m halo is not; a fast horizontal
    contact is reported as such."""
    far = boxes.touchdown(10.0, -10.0, 100.0, (0.0, 0.0, -0.5))
    assert far.label_safe and far.vehicle_safe and far.vertical_m_s == pytest.approx(0.5)
    near = boxes.touchdown(25.5, -30.0, 100.0, (2.0, 0.0, -0.1))
    assert near.vehicle_safe and not near.label_safe and near.horizontal_m_s == pytest.approx(2.0)
    edge = boxes.touchdown(27.0, -30.0, 105.0, (0.0, 0.0, -0.5))
    assert not edge.vehicle_safe and not edge.label_safe
