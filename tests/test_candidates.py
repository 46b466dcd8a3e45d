"""Landing-site candidates from a safe mask, by angles alone (touchdownd.perception.candidates)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from touchdownd.config import load_config
from touchdownd.geometry import fov_deg
from touchdownd.perception.candidates import CandidateRule, find_candidates

FRAME = (1920, 1440)
RULE = CandidateRule()


@pytest.fixture(scope="module")
def wide():
    return load_config().cameras["h20t-wide"]


def _mask(*boxes: tuple[int, int, int, int]) -> np.ndarray:
    m = np.zeros((512, 512), bool)
    for r0, r1, c0, c1 in boxes:
        m[r0:r1, c0:c1] = True
    return m


def test_a_large_region_is_a_candidate_a_small_one_is_not(wide):
    """A 150 x 200 px safe block of a 512 x 512 mask, seen 45 deg down, holds a disc of about 75
    mask rows' radius: about that many rows of the vertical field of view, and at 80 m a ground
    radius far above the 2 m needed; a 10 px square (~0.6 deg, 0.8 m at 80 m) is dropped."""
    m = _mask((300, 450, 150, 350), (100, 110, 400, 410))
    found = find_candidates(m, FRAME, wide, 1.0, 0.0, -45.0, RULE)
    assert len(found) == 1
    c = found[0]
    u0, u1, v0, v1 = 150 * FRAME[0] / 512, 350 * FRAME[0] / 512, 300 * FRAME[1] / 512, 450 * FRAME[1] / 512
    assert u0 < c.u < u1 and v0 < c.v < v1
    vfov = fov_deg(wide, 1.0)[1]
    assert c.rho_deg == pytest.approx(75 * vfov / 512, rel=0.15)
    assert c.radius_bound_m == pytest.approx(RULE.max_range_m * math.tan(math.radians(c.rho_deg)))
    assert c.tilt_deg < -45.0  # the block lies below the image centre
    assert c.area_share == pytest.approx(150 * 200 / 512**2, rel=0.02)


def test_near_is_preferred_and_excluded_directions_are_skipped(wide):
    """Two equal blocks, one low in the image (steeper, so nearer on level ground): it comes
    first; excluding its direction leaves the other."""
    m = _mask((60, 180, 100, 220), (360, 480, 300, 420))
    found = find_candidates(m, FRAME, wide, 1.0, 0.0, -30.0, RULE)
    assert len(found) == 2 and found[0].v > found[1].v and found[0].score > found[1].score
    again = find_candidates(m, FRAME, wide, 1.0, 0.0, -30.0, RULE, exclude=[np.array(found[0].direction)])
    assert [c.v for c in again] == [found[1].v]


def test_ground_near_the_horizon_and_sky_are_not_candidates(wide):
    """With the camera level, a safe block in the upper half looks at or above the horizon."""
    m = _mask((20, 200, 100, 400))
    assert find_candidates(m, FRAME, wide, 1.0, 0.0, 0.0, RULE) == []
    assert find_candidates(np.zeros((512, 512), bool), FRAME, wide, 1.0, 0.0, -60.0, RULE) == []


@pytest.mark.parametrize(
    ("mask", "kwargs", "message"),
    [
        (np.full((512, 512), 0.5, np.float32), {}, "values other than 0 and 1"),
        (np.zeros((512, 512, 3), bool), {}, "expected a 2-D safe mask"),
        (np.zeros((512, 512), bool), {"tilt": math.nan}, "must be finite"),
        (np.zeros((512, 512), bool), {"frame": (0, 1440)}, "frame size"),
    ],
)
def test_bad_input_is_refused_by_name(wide, mask, kwargs, message):
    with pytest.raises(ValueError, match=message):
        find_candidates(mask, kwargs.get("frame", FRAME), wide, 1.0, 0.0, kwargs.get("tilt", -45.0), RULE)


def test_on_a_rendered_view_the_candidate_ground_holds_the_disc_it_claims(wide):
    """The box world (flat, one 6 x 6 x 5 m box, labels unsafe around it) seen from 30 m at 40 deg
    down with the label mask as the classifier: every candidate's pixel is safe ground, its
    direction is the ray to that ground point, and the ground disc of D tan(rho) (D the true
    range) around it is label-safe (one cell of slack for the grid)."""
    from test_terrain import box_world

    from touchdownd.terrain.dataset import look_at
    from touchdownd.terrain.render import TerrainRenderer

    model = box_world(80.0)
    renderer = TerrainRenderer(model)
    size = (640, 480)
    pose = look_at((30.0, -36.0, 100.0), 20.0, 40.0, 30.0)
    view = renderer.render(wide, 1.0, pose, size, np.random.default_rng(0))
    found = find_candidates(view.safe & view.ground, size, wide, 1.0, 0.0, pose.tilt_deg, RULE)
    assert found, "no candidate in a mostly safe view"
    res = model.resolution_m
    a = math.radians(pose.yaw_deg)
    for c in found:
        iy, ix = int(c.v), int(c.u)
        assert view.ground[iy, ix] and view.safe[iy, ix]
        e, n = float(view.east_m[iy, ix]), float(view.north_m[iy, ix])
        rel = np.array([e - pose.x, n - pose.y, model.height_m[int(round(-n / res)), int(round(e / res))] - pose.z])
        heading = np.array(  # east, north, up -> forward (along the yaw), right, down
            [
                rel[0] * math.sin(a) + rel[1] * math.cos(a),
                rel[0] * math.cos(a) - rel[1] * math.sin(a),
                -rel[2],
            ]
        )
        assert np.degrees(math.acos(float(heading @ np.array(c.direction)) / np.linalg.norm(heading))) < 0.5
        radius = float(view.depth_m[iy, ix]) * math.tan(math.radians(c.rho_deg)) - res
        rr, cc = np.mgrid[: model.shape[0], : model.shape[1]]
        disc = np.hypot(cc * res - e, -rr * res - n) <= radius
        assert model.safe[disc].all(), (c, radius)


def test_a_safe_disc_seen_obliquely_measures_as_its_foreshortened_width(wide):
    """Level ground, unsafe but for a label-safe disc of 8 m radius, seen 45 deg down from 30 m:
    the image ellipse's smaller semi-axis is R sin(45 deg) / D, so D tan(rho) comes out at
    8 x 0.707 = 5.66 m (within 10 %: pixels and perspective), never more than the disc's 8 m."""
    from test_terrain import RES, grid

    from touchdownd.terrain.dataset import look_at
    from touchdownd.terrain.model import TerrainModel
    from touchdownd.terrain.render import TerrainRenderer

    east, north = grid(80.0)
    height = np.full(east.shape, 100.0, np.float32)
    grey = (0.3 + 0.4 * ((np.floor(east) + np.floor(north)) % 2)).astype(np.float32)
    safety = (np.hypot(east - 40.0, north + 40.0) <= 8.0).astype(np.float32)
    ones = np.ones(east.shape, bool)
    model = TerrainModel(height, grey, ones, ~ones, safety, RES, (0.0, 0.0), 1.0)
    pose = look_at((40.0, -40.0, 100.0), 0.0, 45.0, 30.0)
    size = (960, 720)
    view = TerrainRenderer(model).render(wide, 1.0, pose, size, np.random.default_rng(0))
    found = find_candidates(view.safe & view.ground, size, wide, 1.0, 0.0, pose.tilt_deg, RULE)
    assert len(found) == 1
    c = found[0]
    d = float(view.depth_m[int(c.v), int(c.u)])
    across = d * math.tan(math.radians(c.rho_deg))
    assert across == pytest.approx(8.0 * math.sin(math.radians(45.0)), rel=0.10)
    assert across <= 8.0


def test_a_site_the_tracker_cannot_follow_is_no_candidate(wide):
    """The same safe block over textured ground and over a featureless grey (a sky past the
    horizon, still water): the tracker could begin on the first only, so only the first is
    offered (``SiteTracker.classified``), and the other is counted as untrackable."""
    from touchdownd.perception.site import SiteTracker
    from touchdownd.perception.track import CameraView

    m = _mask((300, 450, 150, 350))
    rng = np.random.default_rng(1)
    size = (640, 480)
    flat = np.clip(128 + rng.normal(0, 1.0, (size[1], size[0])), 0, 255).astype(np.uint8)
    textured = np.clip(128 + 40 * rng.standard_normal((size[1] // 8, size[0] // 8)), 0, 255).astype(np.uint8)
    textured = np.clip(np.kron(textured, np.ones((8, 8))) + rng.normal(0, 1.0, flat.shape), 0, 255).astype(np.uint8)
    view = CameraView(1.0, 0.0, -45.0, 0.0)
    site = SiteTracker(wide, RULE)
    assert len(find_candidates(m, size, wide, 1.0, 0.0, -45.0, RULE)) == 1
    assert len(site.classified(1, textured, m, view)) == 1 and site.untrackable == 0
    assert site.classified(2, flat, m, view) == [] and site.untrackable == 1
