"""The ground map (issue 28, item 1): classifier votes and depth heights fused in a local grid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from touchdownd.camera_model import CameraModel
from touchdownd.geometry import pad_direction
from touchdownd.groundmap.grid import GroundMap, MapConfig, MapPose

CAM = CameraModel("test-wide", "wide", 6.29, 4.71, 4.5, resolution=(1920, 1440))
SIZE = (1920, 1440)


def down_pose(t: float, north: float = 0.0, east: float = 0.0, height: float = 20.0, **kw) -> MapPose:
    return MapPose(t, north, east, -height, 0.0, pan_deg=0.0, tilt_deg=-90.0, ground_down_m=0.0, **kw)


def halves(g: int = 16) -> np.ndarray:
    """Image left half safe, right half unsafe."""
    s = np.zeros((g, g))
    s[:, : g // 2] = 1.0
    return s


def test_votes_converge_on_each_side_and_stay_bounded():
    m = GroundMap.around(0.0, 0.0)
    for k in range(40):
        assert m.add_classified(halves(), CAM, 1.0, SIZE, down_pose(0.1 * k), 0.1 * k) is None
    p = m.p_safe()
    west, east = m.cell_of(0.0, -4.0), m.cell_of(0.0, 4.0)  # looking down, heading north: image left is west
    assert p[west] > 0.99 and p[east] < 0.01
    assert np.abs(m.logodds).max() <= m.cfg.max_logodds + 1e-6
    far = m.cell_of(40.0, 40.0)  # outside the view: unknown
    assert p[far] == pytest.approx(0.5)
    assert m.summary(4.0)["frames"] == 40


def test_evidence_decays_toward_unknown():
    cfg = MapConfig(decay_s=10.0)
    m = GroundMap.around(0.0, 0.0, cfg)
    for k in range(10):
        m.add_classified(halves(), CAM, 1.0, SIZE, down_pose(0.1 * k), 0.1 * k)
    west = m.cell_of(0.0, -4.0)
    before = m.logodds[west]
    assert m.p_safe(0.9 + 10.0)[west] == pytest.approx(1 / (1 + math.exp(-before * math.exp(-1.0))), rel=1e-4)
    assert abs(m.p_safe(0.9 + 100.0)[west] - 0.5) < 1e-3
    m.decay(0.9 + 10.0)  # stored
    assert m.logodds[west] == pytest.approx(before * math.exp(-1.0), rel=1e-4)


@pytest.mark.parametrize(
    "pose,why",
    [
        (down_pose(9.0), "stale pose"),
        (down_pose(10.0, roll_deg=50.0), "attitude out of bounds"),
        (down_pose(10.0, pitch_deg=-40.0), "attitude out of bounds"),
        (MapPose(10.0, math.nan, 0.0, -20.0, 0.0), "pose not finite"),
        (down_pose(10.5), "pose from the future"),
    ],
)
def test_a_stale_or_untrusted_pose_never_touches_the_map(pose, why):
    m = GroundMap.around(0.0, 0.0)
    before = (m.logodds.copy(), m.count.copy(), m.looked.copy())
    assert m.add_classified(halves(), CAM, 1.0, SIZE, pose, 10.0) == why
    assert m.add_depth(np.array([[0.0, 0.0, 0.0]]), np.array([[-5, -5], [-5, 5], [5, 5], [5, -5]]), pose, 10.0) == why
    assert np.array_equal(m.logodds, before[0]) and np.array_equal(m.count, before[1])
    assert np.array_equal(m.looked, before[2]) and m.frames == 0 and m.rejected.counts == {why: 2}


def test_an_oblique_view_votes_where_the_camera_model_says_the_pixels_are():
    """One confident classifier cell: the map cell the camera model puts its centre on gets the vote."""
    g = 16
    share = np.full((g, g), 0.5)
    gi, gj = 11, 4
    share[gi, gj] = 0.95
    pose = MapPose(5.0, 10.0, -3.0, -25.0, 30.0, pan_deg=20.0, tilt_deg=-40.0, ground_down_m=0.0)
    m = GroundMap.around(10.0, -3.0)
    assert m.add_classified(share, CAM, 2.0, SIZE, pose, 5.0) is None
    u, v = (gj + 0.5) * SIZE[0] / g, (gi + 0.5) * SIZE[1] / g
    d = pad_direction(u, v, SIZE, CAM, 2.0, pose.pan_deg, pose.tilt_deg)  # heading frame
    s = (pose.ground_down_m - pose.down_m) / d[2]
    h = math.radians(pose.heading_deg)
    north = pose.north_m + s * (d[0] * math.cos(h) - d[1] * math.sin(h))
    east = pose.east_m + s * (d[0] * math.sin(h) + d[1] * math.cos(h))
    assert m.logodds[m.cell_of(north, east)] > 0.1
    assert np.count_nonzero(m.logodds > 0.1) < 0.02 * m.logodds.size  # only around there
    assert abs(float(m.logodds[m.cell_of(10.0, -3.0)])) < 1e-6  # below the vehicle: out of view


def test_recentring_keeps_what_is_where():
    m = GroundMap.around(0.0, 0.0, MapConfig(size=64, cell_m=0.5))
    m.add_classified(halves(), CAM, 1.0, SIZE, down_pose(0.0), 0.0)
    west = m.cell_of(0.0, -4.0)
    lo = float(m.logodds[west])
    assert m.recentre(0.0, 12.0)  # 24 cells east: more than a quarter of 64
    assert float(m.logodds[m.cell_of(0.0, -4.0)]) == pytest.approx(lo)
    assert not m.recentre(0.0, 12.5)


def test_depth_heights_fuse_count_mean_spread_and_max_across_frames():
    rng = np.random.default_rng(1)
    m = GroundMap.around(0.0, 0.0)
    cell = m.cell_of(1.1, 2.2)
    all_up = []
    for k in range(5):
        up = 1.0 + rng.normal(0.0, 0.05, 40)
        pts = np.column_stack([np.full(40, 1.1), np.full(40, 2.2), -up])
        pts[0] = [math.nan, 0, 0]  # dropped
        all_up.append(-pts[1:, 2])
        assert m.add_depth(pts, None, down_pose(0.1 * k, height=5.0), 0.1 * k) is None
    ref = np.concatenate(all_up)
    assert m.count[cell] == len(ref)
    assert m.height()[cell] == pytest.approx(ref.mean(), abs=1e-5)
    assert m.spread()[cell] == pytest.approx(ref.std(ddof=1), abs=1e-5)
    assert m.hmax[cell] == pytest.approx(ref.max(), abs=1e-6)
    assert math.isnan(m.height()[m.cell_of(-5.0, -5.0)])
    med, k = m.ground_up_near(1.1, 2.2, 1.0)
    assert k == 1 and med == pytest.approx(ref.mean(), abs=1e-5)


def test_a_depth_footprint_without_returns_is_looked_at_not_seen():
    m = GroundMap.around(0.0, 0.0)
    poly = np.array([[-2.0, -2.0], [-2.0, 2.0], [2.0, 2.0], [2.0, -2.0]])
    pts = np.array([[-1.2, -1.2, 0.0]])  # one return in a 4 m square (water, mostly)
    m.add_depth(pts, poly, down_pose(0.0, height=5.0), 0.0)
    inside = m.looked > 0
    assert inside.sum() == 64  # the 8 x 8 cells of 0.5 m whose centres lie in the 4 x 4 m square
    assert m.count.sum() == 1 and m.looked[m.cell_of(-1.2, -1.2)] == 1 and m.looked[m.cell_of(5.0, 5.0)] == 0


# ------------------------------------------------------------------ candidates from the map (item 2)
from touchdownd.groundmap.candidates import DiscRule, candidates  # noqa: E402


def safe_patch(m: GroundMap, n0: float, e0: float, half_m: float, lo: float = 5.0) -> np.ndarray:
    """Classifier evidence: a square of safe cells (log-odds ``lo``) centred on (n0, e0)."""
    cn, ce = m.centres()
    sq = (np.abs(cn - n0) <= half_m) & (np.abs(ce - e0) <= half_m)
    m.logodds[sq] = lo
    return sq


def heights(m: GroundMap, where: np.ndarray, up: float, spread: float = 0.0, k: int = 10) -> None:
    """Depth: ``k`` returns per cell at height ``up`` with the given spread (set directly)."""
    m.count[where] = k
    m.mean[where] = up
    m.m2[where] = spread**2 * (k - 1)
    m.hmax[where] = up + 2 * spread
    m.looked[where] = np.maximum(m.looked[where], 1)


def test_a_safe_flat_patch_is_a_candidate_and_the_nearer_of_two_comes_first():
    m = GroundMap.around(0.0, 0.0)
    safe_patch(m, 10.0, 0.0, 3.0)
    safe_patch(m, -25.0, 5.0, 3.0)
    cands, rej = candidates(m, 0.0, (0.0, 0.0))
    assert not rej and cands
    near = [c for c in cands if abs(c.north_m - 10.0) <= 3.0]
    far = [c for c in cands if abs(c.north_m + 25.0) <= 3.0]
    assert near and far and len(near) + len(far) == len(cands)
    assert max(cands.index(c) for c in near) < min(cands.index(c) for c in far)  # the nearer site first
    assert all(c.radius_m >= DiscRule().need_radius_m and c.confidence > 0.99 for c in cands)
    assert cands[0].depth_share == 0.0  # depth has not seen it: the classifier alone


def test_a_patch_too_small_for_the_footprint_is_no_candidate():
    m = GroundMap.around(0.0, 0.0)
    safe_patch(m, 5.0, 5.0, 0.75)  # 1.5 m square; the disc needs 2.4 m across
    assert candidates(m, 0.0, (0.0, 0.0)) == ([], [])


def test_a_roof_edge_is_rejected_before_any_descent():
    m = GroundMap.around(0.0, 0.0)
    top = safe_patch(m, 8.0, 8.0, 3.0)  # a flat roof the classifier calls safe
    cn, ce = m.centres()
    around = (np.hypot(cn - 8.0, ce - 8.0) <= 8.0) & ~top
    heights(m, top, 3.0, 0.01)
    heights(m, around, 0.0, 0.01)
    cands, rej = candidates(m, 0.0, (0.0, 0.0))
    assert not cands and rej and all(r.reason.startswith("roof") and "3.00 m above" in r.reason for r in rej)
    # the middle of a large roof: its ring is roof too, the ground around is not
    m3 = GroundMap.around(0.0, 0.0)
    big = safe_patch(m3, 10.0, 10.0, 6.0)
    heights(m3, big, 3.0, 0.01)
    heights(m3, (np.hypot(cn - 10.0, ce - 10.0) <= 14.0) & ~big, 0.0, 0.01)
    cands, rej = candidates(m3, 0.0, (10.0, 10.0))
    assert not cands and rej and all(r.reason.startswith("roof") for r in rej)
    assert any("above the ground around" in r.reason for r in rej)
    # on the ground beside the building, the wall is the obstacle
    m2 = GroundMap.around(0.0, 0.0)
    yard = safe_patch(m2, 8.0, 8.0, 3.0)
    heights(m2, yard, 0.0, 0.01)
    heights(m2, (np.hypot(cn - 8.0, ce - 8.0) <= 8.0) & ~yard, 4.0, 0.01)
    cands, rej = candidates(m2, 0.0, (0.0, 0.0))
    assert not cands and all(r.reason.startswith("obstacle") for r in rej)


def test_a_canopy_and_its_gaps_are_rejected():
    m = GroundMap.around(0.0, 0.0)
    crown = safe_patch(m, -8.0, 0.0, 3.0)
    heights(m, crown, 12.0, 0.8)  # leaves: heights spread 0.8 m
    cands, rej = candidates(m, 0.0, (0.0, 0.0))
    assert not cands and rej[0].reason.startswith("canopy: heights spread")
    m2 = GroundMap.around(0.0, 0.0)
    crown = safe_patch(m2, -8.0, 0.0, 3.0)
    m2.looked[crown] = 3
    gaps = crown & (np.indices(crown.shape).sum(axis=0) % 2 == 0)
    heights(m2, gaps, 0.0, 0.01)  # returns from half of it
    cands, rej = candidates(m2, 0.0, (0.0, 0.0))
    assert not cands and rej[0].reason.startswith("canopy: depth returned from only")


def test_water_is_rejected_where_depth_looked_and_got_nothing():
    m = GroundMap.around(0.0, 0.0)
    river = safe_patch(m, 0.0, 12.0, 3.0, lo=2.5)  # the classifier half-fooled by calm water
    m.looked[river] = 4  # depth covered it four times, no return
    cands, rej = candidates(m, 0.0, (0.0, 0.0))
    assert not cands and rej[0].reason.startswith("water")


def test_a_flat_disc_seen_by_depth_passes_and_a_sloped_one_does_not():
    m = GroundMap.around(0.0, 0.0)
    pad = safe_patch(m, 6.0, -6.0, 3.0)
    cn, ce = m.centres()
    heights(m, pad | (np.hypot(cn - 6, ce + 6) < 8), 0.0, 0.01)
    cands, rej = candidates(m, 0.0, (0.0, 0.0))
    assert cands and not rej and cands[0].depth_share == 1.0
    m.mean[:] = (cn * math.tan(math.radians(20.0))).astype(np.float32)  # a 20 deg slope everywhere
    cands, rej = candidates(m, 0.0, (0.0, 0.0))
    assert not cands and rej[0].reason.startswith(("steep", "roof"))


def test_the_bench_reports_each_update_cost():
    from touchdownd.groundmap.bench import bench_groundmap

    out = bench_groundmap(frames=20, seed=3, grid=8, points=200)
    for key in ("classifier_frame_ms", "depth_frame_ms", "candidates_ms"):
        assert set(out[key]) == {"p50", "p95", "max"} and all(v > 0 for v in out[key].values())
    assert out["map_summary"]["frames"] == 40 and out["map_summary"]["with_depth"] > 0


def test_a_snapshot_is_small_json_and_says_what_the_map_holds():
    import json

    from touchdownd.groundmap.grid import snapshot

    m = GroundMap.around(0.0, 0.0)
    safe_patch(m, 8.0, 8.0, 4.0)
    heights(m, safe_patch(m, 8.0, 8.0, 4.0), 1.5)
    snap = snapshot(m, 0.0)
    text = json.dumps(snap)
    assert len(text) < 30_000 and snap["side"] == 48 and snap["block_m"] == 2.0
    i, j = (np.array(m.cell_of(8.0, 8.0)) // 4).tolist()
    assert snap["p_safe_pct"][i * 48 + j] > 95 and snap["height_cm"][i * 48 + j] == 150
    assert snap["p_safe_pct"][0] == 50 and snap["height_cm"][0] is None


def test_the_functional_altitude_is_always_there_best_source_first():
    from touchdownd.groundmap.altitude import height_above_ground

    m = GroundMap.around(0.0, 0.0)
    # nothing seen: the home altitude, uncertain
    g = height_above_ground(m, 0.0, 0.0, -20.0)
    assert g.source == "home" and g.altitude_m == 20.0 and g.sigma_m == pytest.approx(5.0)
    # a rangefinder beats home
    g = height_above_ground(m, 0.0, 0.0, -20.0, rangefinder_m=18.0)
    assert g.source == "rangefinder" and g.altitude_m == 18.0
    # ground seen 15 m away (a terrace 2 m up): the map's estimate, no rangefinder
    cn, ce = m.centres()
    heights(m, np.hypot(cn - 15.0, ce) <= 3.0, 2.0, 0.02)
    g = height_above_ground(m, 0.0, 0.0, -20.0)
    assert g.source == "map" and g.altitude_m == pytest.approx(18.0, abs=1e-5) and 1.0 <= g.sigma_m < 1.2
    # depth below wins over everything (here: a 4 m mound below)
    heights(m, np.hypot(cn, ce) <= 2.0, 4.0, 0.03)
    g = height_above_ground(m, 0.0, 0.0, -20.0, rangefinder_m=10.0)
    assert g.source == "depth" and g.altitude_m == pytest.approx(16.0, abs=1e-5) and g.sigma_m < 0.3
    # a rangefinder reading out of its range is not used
    m2 = GroundMap.around(0.0, 0.0)
    assert height_above_ground(m2, 0.0, 0.0, -20.0, rangefinder_m=0.0).source == "home"


def test_the_policy_descends_by_the_depth_camera_else_the_map_erring_low():
    from touchdownd.groundmap.altitude import CONSERVATIVE_SIGMAS, functional_altitude, height_above_ground

    m = GroundMap.around(0.0, 0.0)
    # the depth camera's own reading wins
    g = functional_altitude(m, 9.5, 0.0, 0.0, -20.0)
    assert g is not None and g.source == "depth camera" and g.altitude_m == 9.5
    # none (too high for its disparity, or water below): the map's home estimate, lowered
    g = functional_altitude(m, math.nan, 0.0, 0.0, -30.0)
    raw = height_above_ground(m, 0.0, 0.0, -30.0)
    assert g is not None and g.source == "home"
    assert g.altitude_m == pytest.approx(30.0 - CONSERVATIVE_SIGMAS * raw.sigma_m)
    assert g.altitude_m < raw.altitude_m
    # fused depth below: its small sigma lowers it little
    cn, ce = m.centres()
    heights(m, np.hypot(cn, ce) <= 2.0, 1.0, 0.02)
    g = functional_altitude(m, math.nan, 0.0, 0.0, -20.0)
    assert g is not None and g.source == "depth" and 18.0 < g.altitude_m < 19.0
    # no map, no position, or an estimate that leaves no height: none (the policy holds)
    assert functional_altitude(None, math.nan, 0.0, 0.0, -20.0) is None
    assert functional_altitude(m, math.nan, math.nan, 0.0, -20.0) is None
    assert functional_altitude(GroundMap.around(0.0, 0.0), math.nan, 0.0, 0.0, -4.0) is None


# ------------------------------------------------------------------ the site shift's level discs (item 5)
from touchdownd.groundmap.candidates import LevelRule, level_discs  # noqa: E402
from touchdownd.groundmap.depth import FUSE_BELOW_M, DepthGround, depth_ground, fuse, ground_problem  # noqa: E402
from touchdownd.perception.geometric import Intrinsics, drop_map  # noqa: E402


def test_level_discs_lie_on_level_ground_beside_a_step_nearest_first():
    """Ground at 0 m west of east=1 m and a 0.4 m step up east of it, a 2 m boulder at (0, -3):
    the discs are on one side of the step, clear of the boulder by their radius, within reach,
    nearest first; none where depth has not seen, none the classifier calls unsafe."""
    m = GroundMap.around(0.0, 0.0)
    cn, ce = m.centres()
    near = np.hypot(cn, ce) <= 8.0
    heights(m, near & (ce < 1.0), 0.0)
    heights(m, near & (ce >= 1.0), 0.4)
    heights(m, near & (np.hypot(cn, ce + 3.0) <= 0.6), 2.0)
    rule = LevelRule()
    got = level_discs(m, 0.0, (0.0, 0.0), 5.0, rule, min_m=1.0)
    assert got, "no level disc"
    dists = [math.hypot(*v) for v in got]
    assert dists == sorted(dists) and 1.0 <= dists[0] and dists[-1] <= 5.0
    for vn, ve in got:
        # the disc (radius need_radius_m) does not straddle the step and keeps off the boulder
        assert ve + rule.need_radius_m < 1.0 or ve - rule.need_radius_m >= 0.75, (vn, ve)
        assert math.hypot(vn, ve + 3.0) > rule.need_radius_m + 0.5, (vn, ve)
    # nothing where depth never returned; the classifier's confident "unsafe" vetoes
    assert level_discs(GroundMap.around(0.0, 0.0), 0.0, (0.0, 0.0), 5.0) == []
    m.logodds[near] = -5.0
    assert level_discs(m, 0.0, (0.0, 0.0), 5.0) == []


def test_a_roof_is_no_level_disc():
    """A flat 10 x 10 m roof 3 m above level ground around it: discs on the ground only."""
    m = GroundMap.around(0.0, 0.0)
    cn, ce = m.centres()
    heights(m, np.hypot(cn, ce) <= 12.0, 0.0)
    roof = (np.abs(cn) <= 5.0) & (np.abs(ce) <= 5.0)
    heights(m, roof, 3.0)
    got = level_discs(m, 0.0, (0.0, 0.0), 9.0)
    assert got and all(max(abs(vn), abs(ve)) > 5.0 for vn, ve in got), got


def test_a_depth_frame_lands_in_the_map_where_the_geometry_puts_it():
    """A camera 5 m above level ground at 2 m up (NED down -7 m), its image's top edge to the east:
    a depth frame through the one path (drop map -> depth_ground -> fuse) puts heights of 2 m in
    the cells under the footprint, whose long side (the 848 px across the image) runs north-south;
    the top rows without depth are the east edge, looked at with no returns."""
    k = Intrinsics.centred(424.0, 424.0, (848, 480))
    z = np.full((480, 848), 5.0, np.float32)
    z[:40, :] = np.nan  # the top rows without depth
    drop = drop_map(z, k, np.array([0.0, 0.0, 1.0]))
    g = depth_ground(drop, k, np.array([0.0, 0.0, 1.0]), 5.0)
    assert g is not None and ground_problem(g) is None and len(g.points) > 1000
    assert depth_ground(drop, k, np.array([0.0, 0.0, 1.0]), FUSE_BELOW_M + 0.5) is None
    m = GroundMap.around(10.0, 20.0)
    pose = MapPose(3.0, 10.0, 20.0, -7.0, 90.0)
    assert fuse(m, g, pose, 90.0, 3.0) is None
    seen = m.count > 0
    cn, ce = m.centres()
    assert np.allclose(m.height()[seen], 2.0, atol=1e-4)
    # half-widths: 424 / 424 * 5 = 5 m across (north-south), 240 / 424 * 5 = 2.8 m along (east-west)
    assert np.ptp(cn[seen]) == pytest.approx(10.0, abs=0.6) and np.ptp(ce[seen]) < 5.7
    # the rows without depth were the image's top: the east edge, looked at but no returns
    dropped = (m.looked > 0) & ~seen
    assert dropped.any() and ce[dropped].min() > ce[seen].mean()
    # the map refuses a stale or unplaceable pose
    assert fuse(m, g, MapPose(2.0, 10.0, 20.0, -7.0, 90.0), 90.0, 3.0) == "stale pose"
    assert fuse(m, g, pose, math.nan, 3.0) == "pose not finite"
    assert ground_problem(DepthGround(np.zeros((3, 2)), np.zeros((4, 2)))) is not None


def test_a_frames_candidates_are_dropped_where_the_map_says_unsafe_or_too_far():
    """Camera 20 m above level ground (NED down -20, ground 0), heading north. Ground the fused
    votes call unsafe under a candidate straight ahead-down: dropped; unknown ground: kept; a
    candidate whose ray meets the ground 150 m off (beyond max_range_m 80): dropped, whatever
    the map says (the frame's size judgement assumes it lies within that range)."""
    from touchdownd.groundmap.votes import vetted
    from touchdownd.perception.candidates import Candidate

    def cand(tilt_deg: float) -> Candidate:
        t = math.radians(tilt_deg)
        return Candidate(0.0, 0.0, (math.cos(t), 0.0, -math.sin(t)), 0.0, tilt_deg, 1.0, 5.0, 0.1, 1.0)

    m = GroundMap.around(0.0, 0.0)
    near, far = cand(-45.0), cand(-math.degrees(math.atan2(20.0, 150.0)))
    cam = (0.0, 0.0, -20.0)
    assert vetted(m, 0.0, cam, 0.0, 0.0, [near, far], 0.5, 80.0) == (near,)
    cn, ce = m.centres()
    m.logodds[np.hypot(cn - 20.0, ce) <= 3.0] = -4.0  # unsafe 20 m north, where `near` meets the ground
    assert vetted(m, 0.0, cam, 0.0, 0.0, [near], 0.5, 80.0) == ()
    assert vetted(m, 0.0, cam, 0.0, 0.0, [near], 0.0, 80.0) == (near,)  # no veto by votes when p_min is 0

    # depth looked at that ground and nothing returned (water): dropped, whatever the votes say
    w = GroundMap.around(0.0, 0.0)
    ring = np.hypot(cn - 20.0, ce) <= 3.0
    w.logodds[ring] = 4.0
    w.looked[ring] = 2
    assert vetted(w, 0.0, cam, 0.0, 0.0, [near], 0.5, 80.0) == ()
    w.count[ring] = 5  # ... but it returned: kept
    assert vetted(w, 0.0, cam, 0.0, 0.0, [near], 0.5, 80.0) == (near,)


def test_a_frame_with_no_return_marks_water_when_the_ground_is_within_reach():
    """A depth frame over water: nothing returns, so the camera measures no altitude. Laid at the
    map's estimate (lowered by its uncertainty) when even its upper bound is within the camera's
    reach, its cells are looked at with no return, and the map's candidates call them water; an
    estimate that may be beyond reach (home, high up), a measured estimate, or no estimate: not."""
    from touchdownd.groundmap.altitude import GroundHeight
    from touchdownd.groundmap.depth import footprint_altitude

    k = Intrinsics.centred(424.0, 424.0, (848, 480))
    drop = np.full((480, 848), np.nan, np.float32)
    g = depth_ground(drop, k, np.array([0.0, 0.0, 1.0]), math.nan)
    assert g is not None and ground_problem(g) is None and len(g.points) == 0 and math.isnan(g.altitude_m)
    near = GroundHeight(5.0, 1.2, "map", 0.0)  # lowered 5 m, sigma 1.2: the estimate 7.4 m
    assert footprint_altitude(g, near, 20.0) == 5.0
    assert footprint_altitude(g, near, 7.0) is None  # the estimate is past the reach
    assert footprint_altitude(g, GroundHeight(5.0, 8.0, "home", 0.0), 20.0) is None
    assert footprint_altitude(g, GroundHeight(5.0, 0.1, "depth camera", 0.0), 20.0) is None
    assert footprint_altitude(g, None, 20.0) is None
    m = GroundMap.around(0.0, 0.0)
    # fuse takes the map's own estimate: 30 m up over an empty map, home only (lowered to 18 m)
    assert fuse(m, g, MapPose(1.0, 0.0, 0.0, -30.0, 0.0), 0.0, 1.0, 20.0) is not None
    assert not m.looked.any() and not m.rejected.counts  # a frame from too high is no evidence, and no fault
    # 7 m up with level banks seen 12-20 m around (ground 0, sigma 1 m): lowered to 5 m, as `near`
    cn, ce = m.centres()
    bank = (np.hypot(cn, ce) > 12.0) & (np.hypot(cn, ce) < 20.0)
    m.count[bank], m.mean[bank] = 5, 0.0
    pose = MapPose(1.0, 0.0, 0.0, -7.0, 0.0)
    assert fuse(m, g, pose, 0.0, 1.0, 20.0) is None
    dropped = (m.looked > 0) & (m.count == 0)
    # the footprint at 5 m: 5 m either side across (east), 2.8 m along (north)
    assert dropped.sum() > 100 and np.ptp(ce[dropped]) == pytest.approx(10.0, abs=0.6)
    # the classifier calls it safe; the map's candidates turn it down as water
    m.logodds[np.hypot(cn, ce) <= 6.0] = 4.0
    from touchdownd.groundmap.candidates import candidates

    got, rejected = candidates(m, 1.0, (0.0, 0.0))
    assert not any(math.hypot(c.north_m, c.east_m) < 1.5 for c in got)
    assert rejected and all(r.reason.startswith("water") for r in rejected if math.hypot(r.north_m, r.east_m) < 1.5)
    # a frame with returns keeps them up to FUSE_BELOW_M when it measured no altitude
    part = np.full((480, 848), np.nan, np.float32)
    part[200:280, 380:460] = 6.0
    part[0:40, 0:40] = FUSE_BELOW_M + 3.0
    gp = depth_ground(part, k, np.array([0.0, 0.0, 1.0]), math.nan)
    assert gp is not None and len(gp.points) > 0 and float(gp.points[:, 2].max()) <= FUSE_BELOW_M


from touchdownd.groundmap.explore import ExploreRule, bearing_deg, explore_target  # noqa: E402


def test_the_search_explores_toward_promising_ground_then_the_unknown_and_never_the_unsafe():
    m = GroundMap.around(0.0, 0.0)
    rule = ExploreRule(radius_m=40.0)
    # unsafe all round the vehicle, but unknown beyond: go see the unknown (the nearest)
    cn, ce = m.centres()
    m.logodds[np.hypot(cn, ce) <= 25.0] = -4.0
    t = explore_target(m, 0.0, (0.0, 0.0), (0.0, 0.0), rule)
    assert t is not None and t.why == "unknown" and 20.0 <= math.hypot(t.north_m, t.east_m) <= 27.0
    # a promising patch 30 m east: go there, not to the nearer unknown
    safe_patch(m, 0.0, 30.0, 4.0, lo=3.0)
    t = explore_target(m, 0.0, (0.0, 0.0), (0.0, 0.0), rule)
    assert t is not None and t.why == "promising" and t.promise > rule.min_promise
    assert abs(t.north_m) <= 4.0 and 26.0 <= t.east_m <= 34.0 and abs(bearing_deg(t) - 90.0) < 10.0
    # the same patch beyond the area handed over (40 m from where it began) is not a target
    m2 = GroundMap.around(0.0, 0.0)
    m2.logodds[:] = -4.0
    safe_patch(m2, 0.0, 45.0, 4.0, lo=3.0)
    assert explore_target(m2, 0.0, (0.0, 0.0), (0.0, 0.0), rule) is None
    # nothing but unsafe ground: nowhere to go (the search stays and gives up on its own time)
    m3 = GroundMap.around(0.0, 0.0)
    m3.logodds[:] = -4.0
    assert explore_target(m3, 0.0, (0.0, 0.0), (0.0, 0.0), rule) is None
    # all known, none promising: the window that leans safe the most (doubtful, not unsafe)
    m4 = GroundMap.around(0.0, 0.0)
    m4.logodds[:] = -4.0
    # 30 m west, every other cell voted safe (P 0.65), the rest unknown: half-known, promise ~0.07
    patch = (np.abs(cn) <= 6.0) & (np.abs(ce + 30.0) <= 6.0)
    ii, jj = np.indices(m4.logodds.shape)
    m4.logodds[patch] = np.where((ii + jj)[patch] % 2 == 0, 0.6, 0.0)
    t4 = explore_target(m4, 0.0, (0.0, 0.0), (0.0, 0.0), rule)
    assert t4 is not None and t4.why == "leaning" and 0.0 < t4.promise < rule.min_promise
    assert abs(t4.north_m) <= 4.0 and -34.0 <= t4.east_m <= -26.0
    # a geofence (``allowed``): the promising patch east is outside it, so the search goes to the
    # nearest unknown inside instead; nothing allowed: nowhere
    west = explore_target(m, 0.0, (0.0, 0.0), (0.0, 0.0), rule, lambda n, e: e < 10.0)
    assert west is not None and west.why == "unknown" and west.east_m < 10.0
    assert explore_target(m, 0.0, (0.0, 0.0), (0.0, 0.0), rule, lambda n, e: np.zeros(n.shape, bool)) is None
    # a target is a vector from the vehicle wherever it is now
    t2 = explore_target(m, 0.0, (5.0, -5.0), (0.0, 0.0), rule)
    assert t2 is not None and t2.why == "promising" and abs(t2.north_m + 5.0) <= 4.0 and abs(t2.east_m - 35.0) <= 4.5


def test_the_simulator_explores_surveyed_ground_only():
    """``TerrainWorld.inside``: points on the survey at least the margin from its edge (the
    renderer draws no ground past it); local north is the world's y (negative south of the
    origin), east its x."""
    from touchdownd.sim.terrain_world import TerrainWorld, box_terrain

    world = TerrainWorld(box_terrain(size_m=60.0))
    ok = world.inside(10.0)
    north = np.array([-30.0, -30.0, -5.0, -30.0, 10.0])
    east = np.array([30.0, 5.0, 30.0, 55.0, 30.0])
    assert ok(north, east).tolist() == [True, False, False, False, False]
    assert world.inside(10.0) is not None and world._inside.keys() == {10.0}  # made once
