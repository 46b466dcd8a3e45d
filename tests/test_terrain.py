"""Terrain model and the safety-labelling rule, on synthetic surfaces with known answers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from touchdownd.terrain.labels import LabelRule, label_grid, surface_variation, verticality
from touchdownd.terrain.model import BuildParams, TerrainModel, build_terrain, fill_holes
from touchdownd.terrain.survey import (
    US_SURVEY_FOOT_M,
    SurveyError,
    SurveyPoints,
    read_points,
    read_water,
    unit_from_wkt,
)

RES = 0.25
SHARED = Path(__file__).resolve().parents[2] / "shared" / "terrain"


def grid(size_m: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """East and north coordinates (m) of a square grid's cells, row 0 north."""
    n = int(size_m / RES)
    c, r = np.meshgrid(np.arange(n), np.arange(n))
    return c * RES, -r * RES


def interior(a: np.ndarray, margin_m: float = 2.5) -> np.ndarray:
    m = int(margin_m / RES)
    return a[m:-m, m:-m]


def labels_of(height: np.ndarray):
    return label_grid(height.astype(np.float32), np.ones(height.shape, bool), RES)


@pytest.mark.parametrize(("tilt_deg", "safe"), [(0.0, True), (5.0, True), (12.0, False), (30.0, False)])
def test_a_tilted_plane_is_safe_up_to_about_8_degrees(tilt_deg, safe):
    east, north = grid()
    # tilted along a diagonal: the rule must not depend on the grid's axes
    d = (east + north) / math.sqrt(2)
    lab = labels_of(d * math.tan(math.radians(tilt_deg)))
    vert = interior(lab.verticality)
    assert vert == pytest.approx(1 - math.cos(math.radians(tilt_deg)), abs=2e-4)
    assert float(interior(lab.surface_variation).max()) < 1e-6  # a plane is not rough, however tilted
    assert bool(interior(lab.safe).all()) is safe
    assert bool(interior(lab.unsafe).any()) is not safe


def test_a_step_is_unsafe_beside_it_and_safe_3_m_away():
    east, north = grid()
    step_e = 15.0
    lab = labels_of(np.where(east >= step_e, 0.3, 0.0))
    dist = np.abs(east - step_e + RES / 2)  # from the step's edge, between two columns
    band = np.abs(north + 15.0) < 12.0  # away from the grid's north and south edges
    near = (dist < 0.5) & band
    far = (dist > 3.0) & (np.abs(north + 15.0) < 12.0) & (east > 2.5) & (east < 27.5)
    assert lab.unsafe[near].all() and (~lab.safe[near]).all()
    assert lab.safe[far].all()
    # the unsafe band reaches no farther than the variation disc (2 m) and the smoothing
    row = lab.unsafe[60]
    unsafe_cols = np.flatnonzero(row[10:-10]) + 10
    assert unsafe_cols.size and (np.abs(east[60, unsafe_cols] - step_e) <= 2.25).all()


def test_a_2_m_wide_ditch_is_unsafe_and_the_field_beside_it_safe():
    east, north = grid()
    ditch = np.abs(east - 15.0) < 1.0
    lab = labels_of(np.where(ditch, -0.5, 0.0))
    rows = slice(20, -20)
    assert lab.unsafe[rows][ditch[rows]].all()
    assert lab.safe[rows][(np.abs(east - 15.0) > 4.0)[rows] & (east > 2.5)[rows] & (east < 27.5)[rows]].all()


def test_water_and_unknown_ground_are_unsafe_whatever_their_shape():
    east, north = grid(20.0)
    flat = np.zeros(east.shape, np.float32)
    water = (east > 8) & (east < 12) & (north < -5) & (north > -15)
    valid = ~((east > 2) & (east < 5) & (north < -14) & (north > -17))
    lab = label_grid(flat, valid, RES, water)
    assert lab.unsafe[water].all() and lab.unsafe[~valid].all()
    assert not lab.safe[water].any()
    far = (np.abs(east - 10) > 3) & ((east - 3.5) ** 2 + (north + 15.5) ** 2 > 16) & (east > 2.5) & (east < 17.5)
    far &= (north < -2.5) & (north > -17.5)
    assert lab.safe[far].all()


def test_verticality_and_variation_need_their_radius():
    """A kerb-high step 1.2 m away: inside the 2 m variation disc, outside the 0.5 m normal disc."""
    east, north = grid(12.0)
    h = np.where(east >= 6.0, 0.15, 0.0).astype(np.float32)
    ones = np.ones(h.shape, bool)
    col = int(round((6.0 - 1.2) / RES))
    assert verticality(h, ones, RES, 0.5)[24, col] < 1e-9
    assert surface_variation(h, ones, RES, 2.0)[24, col] > 0.0005
    assert surface_variation(h, ones, RES, 0.5)[24, col] < 1e-9


def test_fill_holes_keeps_data_and_fills_from_neighbours():
    g = np.full((9, 9), np.nan)
    g[:, :4] = 1.0
    g[:, 5:] = 3.0
    f = fill_holes(g)
    assert np.all(np.isfinite(f)) and f[0, 0] == 1.0 and f[0, 8] == 3.0
    assert 1.0 <= f[4, 4] <= 3.0
    with pytest.raises(SurveyError):
        fill_holes(np.full((3, 3), np.nan))


def points_in_feet(rng: np.random.Generator) -> SurveyPoints:
    """A 40 x 40 m field, in US survey feet, with a 6 x 6 m, 5 m high building and a gap."""
    n = 40 * 40 * 7
    e, nn = rng.uniform(0, 40, n), rng.uniform(0, 40, n)
    keep = ~((e > 30) & (e < 36) & (nn > 2) & (nn < 8))  # no returns there (a hole)
    e, nn = e[keep], nn[keep]
    z = 100.0 + rng.normal(0, 0.005, e.size) + np.where((e > 10) & (e < 16) & (nn > 20) & (nn < 26), 5.0, 0.0)
    f = 1.0 / US_SURVEY_FOOT_M
    grey = np.where(e < 20, 0.2, 0.8).astype(np.float32)
    return SurveyPoints(
        x=1000 + e * f, y=5000 + nn * f, z=z * f, grey=grey, unit="us-ft", unit_source="test", crs_wkt=None, path="t"
    )


def test_build_converts_feet_grids_fills_labels_and_round_trips(tmp_path):
    pts = points_in_feet(np.random.default_rng(0))
    water_poly = [
        np.array(
            [[1000 + 2 / US_SURVEY_FOOT_M * k, 5000 + 30 / US_SURVEY_FOOT_M] for k in (0, 4)]
            + [[1000 + 8 / US_SURVEY_FOOT_M, 5000 + 36 / US_SURVEY_FOOT_M]]
        )
    ]
    m = build_terrain(pts, water=[water_poly], params=BuildParams())
    h, w = m.shape
    assert abs(w * RES - 40) <= 1.0 and abs(h * RES - 40) <= 1.0  # metres, not feet
    # the building stands 5 m above the field, in metres
    c, r = m.cell_of(1000 + 13 / US_SURVEY_FOOT_M, 5000 + 23 / US_SURVEY_FOOT_M)
    assert m.height_m[int(r), int(c)] == pytest.approx(105.0, abs=0.05)
    c, r = m.cell_of(1000 + 5 / US_SURVEY_FOOT_M, 5000 + 10 / US_SURVEY_FOOT_M)
    assert m.height_m[int(r), int(c)] == pytest.approx(100.0, abs=0.05)
    assert m.safe[int(r), int(c)]
    # the building's edges are unsafe, its roof middle is a flat 6 x 6 m: safe
    c, r = m.cell_of(1000 + 10 / US_SURVEY_FOOT_M, 5000 + 23 / US_SURVEY_FOOT_M)
    assert not m.safe[int(r), int(c)]
    # the 6 x 6 m gap is filled but not valid in its middle, and unsafe
    c, r = m.cell_of(1000 + 33 / US_SURVEY_FOOT_M, 5000 + 5 / US_SURVEY_FOOT_M)
    assert not m.valid[int(r), int(c)] and not m.safe[int(r), int(c)]
    assert np.isfinite(m.height_m).all()
    # grey from the points: dark west, bright east
    assert m.grey[h // 2, w // 8] == pytest.approx(0.2, abs=0.02) and m.grey[h // 2, 7 * w // 8] == pytest.approx(
        0.8, abs=0.02
    )
    # the water triangle
    c, r = m.cell_of(1000 + 4 / US_SURVEY_FOOT_M, 5000 + 31 / US_SURVEY_FOOT_M)
    assert m.water[int(r), int(c)] and not m.safe[int(r), int(c)]
    assert m.meta["points_per_m2"] == pytest.approx(7.0, rel=0.1)
    m.save(tmp_path)
    m.write_previews(tmp_path)
    assert {p.name for p in tmp_path.iterdir()} >= {
        "terrain.npz",
        "terrain.json",
        "height.png",
        "grey.png",
        "labels.png",
    }
    back = TerrainModel.load(tmp_path)
    assert np.abs(back.height_m - m.height_m).max() <= 0.006
    assert np.array_equal(back.valid, m.valid) and np.array_equal(back.water, m.water)
    assert np.array_equal(back.safe, m.safety >= 0.5 - 1 / 510) or np.mean(back.safe != m.safe) < 1e-3
    assert back.origin == m.origin and back.unit_m == m.unit_m
    assert json.loads((tmp_path / "terrain.json").read_text())["unit"] == "us-ft"


def test_units_are_read_never_guessed(tmp_path):
    laspy = pytest.importorskip("laspy")
    las = laspy.create(point_format=3, file_version="1.2")
    las.x, las.y, las.z = np.array([0.0, 10.0, 0.0]), np.array([0.0, 0.0, 10.0]), np.array([1.0, 1.0, 1.0])
    p = tmp_path / "bare.las"
    las.write(str(p))
    with pytest.raises(SurveyError, match="names no linear unit"):
        read_points(p)
    assert read_points(p, unit="m").unit_m == 1.0
    wkt = tmp_path / "crs.wkt"
    wkt.write_text(
        'PROJCS["x",GEOGCS["y",UNIT["degree",0.0174532925199433]],UNIT["US survey foot",0.3048006096012192]]'
    )
    assert read_points(p, crs_wkt=wkt).unit == "us-ft"
    with pytest.raises(SurveyError, match="unit 'yards'"):
        read_points(p, unit="yards")
    with pytest.raises(SurveyError, match="no such survey file"):
        read_points(tmp_path / "missing.laz")
    (tmp_path / "junk.laz").write_bytes(b"not a las file")
    with pytest.raises(SurveyError, match="not a readable LAS/LAZ"):
        read_points(tmp_path / "junk.laz")


def test_the_autzen_wkt_says_feet():
    wkt = SHARED / "autzen-2010.srs.wkt"
    if not wkt.is_file():
        pytest.skip(f"{wkt} not present")
    # its UNIT is "foot", 0.3048 (EPSG 9002: the international foot, 2 ppm from the US survey foot)
    assert unit_from_wkt(wkt.read_text()) == "ft"


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ("[]", "FeatureCollection"),
        (
            '{"type": "FeatureCollection", "features": [{"geometry": {"type": "Point", "coordinates": [1, 2]}}]}',
            "Point",
        ),
        (
            '{"type": "FeatureCollection", "features": '
            '[{"geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, 1]]]}}]}',
            "at least 3",
        ),
        ("{not json", "not a readable GeoJSON"),
    ],
)
def test_bad_water_files_are_named(tmp_path, doc, match):
    p = tmp_path / "water.geojson"
    p.write_text(doc)
    with pytest.raises(SurveyError, match=match):
        read_water(p)


def test_rule_thresholds_are_the_sources():
    r = LabelRule()
    assert (r.verticality_max, r.surface_variation_max, r.normal_radius_m, r.variation_radius_m) == (
        0.01,
        0.002,
        0.5,
        2.0,
    )


# -- rendering -----------------------------------------------------------------


def box_world(size_m: float = 60.0) -> TerrainModel:
    """Flat ground at 100 m with a 6 x 6 m, 5 m tall box at (30, -30) and a checker texture."""
    from touchdownd.terrain.model import TerrainModel as TM

    east, north = grid(size_m)
    box = (np.abs(east - 30) < 3) & (np.abs(north + 30) < 3)
    height = np.where(box, 105.0, 100.0).astype(np.float32)
    grey = (0.3 + 0.4 * ((np.floor(east) + np.floor(north)) % 2)).astype(np.float32)
    lab = label_grid(height, np.ones(height.shape, bool), RES)
    return TM(
        height_m=height,
        grey=grey,
        valid=np.ones(height.shape, bool),
        water=np.zeros(height.shape, bool),
        safety=lab.safety,
        resolution_m=RES,
        origin=(0.0, 0.0),
        unit_m=1.0,
    )


def rough_world(rng: np.random.Generator, relief_m: float, n: int = 240) -> TerrainModel:
    """Smooth random relief (``relief_m`` per unit of a sigma-3-cell blur of white noise, around
    50 m) with posts and trees 2-12 m tall on 0.2 % of the cells; grey 0.5, all valid and safe."""
    import cv2

    h = cv2.GaussianBlur(rng.normal(0, 1, (n, n)).astype(np.float32), (0, 0), 3) * relief_m + 50
    h += (rng.random((n, n)) < 0.002) * rng.uniform(2, 12, (n, n)).astype(np.float32)  # posts and trees
    ones = np.ones(h.shape, bool)
    return TerrainModel(h, ones * 0.5, ones, ~ones, ones.astype(np.float32), RES, (0.0, 0.0), 1.0)


def brute_depth(model: TerrainModel, pose, rays: np.ndarray, step: float = 0.004, t_max: float = 120.0) -> np.ndarray:
    """First crossing of each ray with the bilinear height, by a dense march (slow, exact to ``step``)."""
    h, w = model.shape
    out = np.full(rays.shape[0], np.inf)
    t = np.zeros(rays.shape[0])
    alive = np.ones(rays.shape[0], bool)
    hm = model.height_m.astype(np.float64)
    while alive.any() and t.min() < t_max:
        a = np.flatnonzero(alive)
        t[a] += step
        e, n, z = pose.x + t[a] * rays[a, 0], pose.y + t[a] * rays[a, 1], pose.z + t[a] * rays[a, 2]
        c, r = e / model.resolution_m, -n / model.resolution_m
        inside = (c >= 0) & (c <= w - 1) & (r >= 0) & (r <= h - 1)
        alive[a[~inside]] = False
        a, c, r, z = a[inside], c[inside], r[inside], z[inside]
        c0, r0 = np.minimum(c.astype(int), w - 2), np.minimum(r.astype(int), h - 2)
        fc, fr = c - c0, r - r0
        hb = (
            hm[r0, c0] * (1 - fc) * (1 - fr)
            + hm[r0, c0 + 1] * fc * (1 - fr)
            + hm[r0 + 1, c0] * (1 - fc) * fr
            + hm[r0 + 1, c0 + 1] * fc * fr
        )
        hit = z <= hb
        out[a[hit]] = t[a[hit]]
        alive[a[hit]] = False
    return out


@pytest.mark.parametrize(
    "pose_args",
    [(30.0, -30.0, 120.0, 0.0, -90.0), (30.0, -52.0, 112.0, 0.0, -45.0), (8.0, -8.0, 108.0, 135.0, -20.0)],
)
def test_rays_stop_at_the_first_surface_they_meet(cfg, pose_args):
    """Depth from the stepped ray cast equals a dense march's, the box hiding what is behind it."""
    from touchdownd.sim.render import CameraPose
    from touchdownd.terrain.render import TerrainRenderer, view_intrinsics

    model = box_world()
    pose = CameraPose(*pose_args)
    r = TerrainRenderer(model)
    size = (64, 48)
    K = view_intrinsics(cfg.cameras["h20t-wide"], 1.0, size)
    dist, rays = r.cast(pose, K, size)
    want = brute_depth(model, pose, rays.reshape(-1, 3).astype(np.float64)).reshape(dist.shape)
    both = np.isfinite(want) & np.isfinite(dist)
    # the same rays see ground (but for a ray meeting it right at the grid's far edge)
    assert np.mean(np.isfinite(want) != np.isfinite(dist)) <= 0.001
    err = np.abs(dist[both] - want[both])
    # within the dense march's step on (nearly) every ray; a ray grazing the box's edge may differ
    assert np.mean(err <= 0.02) >= 0.99 and both.sum() > 0.5 * dist.size
    box_hits = np.isfinite(dist) & (pose.z + dist * rays[..., 2] > 102.5)
    assert box_hits.any()  # the box is in view, and occludes: those rays end on it


def test_render_gives_grey_mask_and_depth_from_one_projection(cfg):
    from touchdownd.sim.render import CameraPose
    from touchdownd.terrain.render import TerrainRenderer

    model = box_world()
    view = TerrainRenderer(model).render(
        cfg.cameras["h20t-wide"], 1.0, CameraPose(30.0, -30.0, 120.0, 0.0, -90.0), (128, 96), np.random.default_rng(0)
    )
    assert view.grey.dtype == np.uint8 and view.grey.shape == (96, 128)
    assert view.ground.all()
    # straight down: the centre sees the box's roof 15 m below; the roof's middle is safe, its edge not
    assert view.depth_m[48, 64] == pytest.approx(15.0, abs=0.02)
    assert view.safe[48, 64]
    col = np.flatnonzero(~view.safe[48])
    assert col.size > 0  # the roof's edges
    # the checker: bright and dark ground both present
    assert view.grey.min() < 90 < 130 < view.grey.max()
    # sky above the horizon
    up = TerrainRenderer(model).render(
        cfg.cameras["h20t-wide"], 1.0, CameraPose(30.0, -50.0, 102.0, 0.0, 0.0), (64, 48)
    )
    assert not up.ground[:10].any() and up.ground[-5:].all() and (up.safety[:10] == 0).all()


def test_training_views_are_split_by_space(cfg, tmp_path):
    """Every rendered view's ground lies (98 %) in its own split's blocks; masks follow the labels."""
    from touchdownd.terrain.dataset import make_split, render_dataset
    from touchdownd.terrain.model import TerrainModel as TM

    east, north = grid(240.0)
    rng = np.random.default_rng(2)
    height = (100.0 + 0.4 * np.sin(east / 7.0) + np.where((east % 40 < 6) & (north % 40 > -6), 3.0, 0.0)).astype(
        np.float32
    )
    lab = label_grid(height, np.ones(height.shape, bool), RES)
    model = TM(
        height_m=height,
        grey=rng.random(height.shape).astype(np.float32) * 0.5 + 0.25,
        valid=np.ones(height.shape, bool),
        water=np.zeros(height.shape, bool),
        safety=lab.safety,
        resolution_m=RES,
        origin=(0.0, 0.0),
        unit_m=1.0,
    )
    model.save(tmp_path / "terrain")
    split = make_split(model, 60.0, 0.25, seed=0)
    assert 0 < split.val.sum() < split.val.size
    summary = render_dataset(tmp_path / "terrain", tmp_path / "data", 6, 0, cfg.cameras["h20t-wide"], 60.0, 0.25)
    assert summary["train"] + summary["val"] == 6
    index = json.loads((tmp_path / "data" / "index.json").read_text())
    assert {v["kind"] for v in index} == {"survey", "landing"}
    from touchdownd.sim.render import CameraPose
    from touchdownd.terrain.render import TerrainRenderer

    renderer = TerrainRenderer(model)
    for v in index:
        img = (tmp_path / "data" / v["split"] / f"{v['name']}.png").is_file()
        assert img and (tmp_path / "data" / v["split"] / f"{v['name']}_mask.png").is_file()
        p = v["pose"]
        tgt = v["target_local_m"]
        dist = math.dist((p["x"], p["y"], p["z"]), tgt)
        if v["kind"] == "landing":
            assert 5.0 - 1e-3 <= dist <= 20.0 + 1e-3 and -90.0 <= p["tilt_deg"] <= -45.0
        else:
            assert 15.0 - 1e-3 <= p["z"] - tgt[2] <= 45.0 + 1e-3 and p["tilt_deg"] <= -45.0
        tc, tr = np.array([tgt[0] / RES]), np.array([-tgt[1] / RES])
        assert bool(split.is_val(model, tc, tr)[0]) == (v["split"] == "val")
        view = renderer.render(cfg.cameras["h20t-wide"], 1.0, CameraPose(**p), (128, 128))
        g = view.ground
        other = split.is_val(model, view.east_m[g] / RES, -view.north_m[g] / RES) != (v["split"] == "val")
        assert other.mean() <= 0.03  # 2 % at the render's 1-in-8 sampling, here every pixel of a smaller one
    import cv2

    m = cv2.imread(str(tmp_path / "data" / index[0]["split"] / f"{index[0]['name']}_mask.png"), cv2.IMREAD_GRAYSCALE)
    assert set(np.unique(m)) <= {0, 255} and 0 < (m == 255).mean() < 1
    # the same set whatever the number of processes
    render_dataset(tmp_path / "terrain", tmp_path / "data2", 6, 0, cfg.cameras["h20t-wide"], 60.0, 0.25, jobs=2)
    assert json.loads((tmp_path / "data2" / "index.json").read_text()) == index


def test_bench_sites_are_discs_wholly_safe_or_not_and_areas_are_checked():
    from touchdownd.bench_terrain import _parse_area, site_masks

    model = box_world()
    safe, unsafe = site_masks(model, 1.0)
    assert not (safe & unsafe).any()
    # a cell 0.5 m from the box's edge: its 1 m disc reaches the unsafe edge
    c, r = int(round(26.5 / RES)), int(round(30.0 / RES))
    assert unsafe[r, c] and not safe[r, c]
    c, r = int(round(15.0 / RES)), int(round(15.0 / RES))
    assert safe[r, c]
    inside = _parse_area("10,-20,20,-10", model)
    cols = np.flatnonzero(inside.any(axis=0))
    assert cols.min() * RES == pytest.approx(10.0, abs=RES) and cols.max() * RES == pytest.approx(20.0, abs=RES)
    for bad, match in (("1,2,3", "xmin,ymin"), ("5,5,1,1", "xmin < xmax"), ("1000,1000,2000,2000", "no part")):
        with pytest.raises(ValueError, match=match):
            _parse_area(bad, model)


def test_banded_features_equal_the_whole_grid_ones():
    from touchdownd.terrain.labels import _banded, disc_covariance
    from touchdownd.terrain.labels import _eig_features as eig

    rng = np.random.default_rng(4)
    h = (rng.normal(0, 0.2, (90, 70)).cumsum(axis=0) * 0.1).astype(np.float32)
    valid = rng.random(h.shape) > 0.1
    cov, sup = disc_covariance(h, valid, RES, 2.0)
    v, s = eig(cov)
    bv, bs, bsup = _banded(h, valid, RES, 2.0, band_rows=16)
    np.testing.assert_allclose(bv, v, atol=1e-6)
    np.testing.assert_allclose(bs, s, atol=1e-7)
    np.testing.assert_allclose(bsup, sup, atol=1e-12)


def test_the_coarse_pass_never_starts_a_ray_past_its_first_surface(cfg):
    """Conservative by construction: on rough random relief with posts, every pixel's block start
    lies before its first hit (by a 1 cm dense march)."""

    from touchdownd.sim.render import CameraPose
    from touchdownd.terrain.render import TerrainRenderer, view_intrinsics

    rng = np.random.default_rng(7)
    model = rough_world(rng, 25.0)
    h = model.height_m
    r = TerrainRenderer(model)
    cam = cfg.cameras["h20t-wide"]
    size = (64, 48)
    K = view_intrinsics(cam, 1.0, size)
    for _ in range(6):
        pose = CameraPose(
            float(rng.uniform(15, 45)),
            float(rng.uniform(-45, -15)),
            float(h.max() + rng.uniform(2, 20)),
            float(rng.uniform(0, 360)),
            float(rng.uniform(-90, -15)),
        )
        start = r._block_starts(pose, K, size).reshape(size[1], size[0])
        dist, rays = r.cast(pose, K, size)
        want = brute_depth(model, pose, rays.reshape(-1, 3).astype(np.float64), step=0.01).reshape(dist.shape)
        seen = np.isfinite(want)
        assert (start[seen] <= want[seen] + 0.011).all()
        # the fine march samples the surface once a step: a ray grazing a one-cell post's tip
        # can pass between two samples (2.4 % of rays here, on this deliberately spiky relief)
        both = seen & np.isfinite(dist)
        assert np.mean(np.abs(dist[both] - want[both]) <= 0.03) >= 0.95


def test_a_crs_file_beside_the_survey_gives_its_unit(tmp_path):
    laspy = pytest.importorskip("laspy")
    from touchdownd.terrain.survey import sidecar_wkt

    las = laspy.create(point_format=3, file_version="1.2")
    las.x, las.y, las.z = np.array([0.0, 10.0, 0.0]), np.array([0.0, 0.0, 10.0]), np.array([1.0, 1.0, 1.0])
    p = tmp_path / "site-2010-test.las"
    las.write(str(p))
    (tmp_path / "other.srs.wkt").write_text('PROJCS["x",UNIT["metre",1]]')
    assert sidecar_wkt(p) is None
    (tmp_path / "site-2010.srs.wkt").write_text('PROJCS["x",GEOGCS["y",UNIT["degree",0.01745]],UNIT["foot",0.3048]]')
    pts = read_points(p)
    assert pts.unit == "ft" and pts.unit_source.endswith("site-2010.srs.wkt")


def test_ground_the_orthophoto_does_not_show_is_not_valid():
    from touchdownd.terrain.survey import Orthophoto

    pts = points_in_feet(np.random.default_rng(1))
    f = 1.0 / US_SURVEY_FOOT_M
    # a 1 ft/px photo of the west 30 m of the field, its south-west 10 x 10 m blacked out
    img = np.full((int(40 * f), int(30 * f)), 0.5, np.float32)
    img[-int(10 * f) :, : int(10 * f)] = 0.0
    ortho = Orthophoto(img, 1.0, 0.0, 1000.0 + 0.5, 0.0, -1.0, 5000 + 40 * f - 0.5)
    m = build_terrain(pts, ortho, params=BuildParams())
    for e_m, n_m, shown in ((15, 20, True), (35, 20, False), (5, 5, False), (15, 5, True)):
        c, r = m.cell_of(1000 + e_m * f, 5000 + n_m * f)
        assert m.valid[int(r), int(c)] is np.bool_(shown), (e_m, n_m)
    assert m.meta["grey_source"] == "orthophoto"


def test_the_half_resolution_cast_matches_the_full_one_and_keeps_edges_exact(cfg):
    """A view cast at half resolution first agrees with the full cast: depth within 5 cm on
    >= 99 % of the pixels, the same pixels see ground, and on the box's edges (where the
    depth jumps) it is as right as the full cast."""

    from touchdownd.sim.render import CameraPose
    from touchdownd.terrain.render import TerrainRenderer, view_intrinsics

    worlds = [box_world(), rough_world(np.random.default_rng(3), 10.0)]
    size = (256, 192)
    K = view_intrinsics(cfg.cameras["h20t-wide"], 1.0, size)
    for model, pose in [
        (worlds[0], CameraPose(30.0, -52.0, 112.0, 0.0, -45.0)),
        (worlds[0], CameraPose(30.0, -30.0, 125.0, 30.0, -90.0)),
        (worlds[1], CameraPose(30.0, -30.0, 85.0, 60.0, -75.0)),
    ]:
        r = TerrainRenderer(model)
        fast, rays = r.cast(pose, K, size)
        full, _ = r.cast(pose, K, size, exact=True)
        assert (np.isfinite(fast) == np.isfinite(full)).mean() >= 0.999
        both = np.isfinite(fast) & np.isfinite(full)
        assert both.mean() > 0.5
        # (on Autzen views: 99.9 %; this rough relief with posts is harsher)
        assert np.mean(np.abs(fast[both] - full[both]) <= 0.05) >= 0.99
        # where the depth jumps by > 1 m between neighbours (a roof's edge), the fast cast is as
        # close to a 4 mm dense march as the full one (both can step past a grazed corner)
        jump = np.zeros(full.shape, bool)
        fz = np.where(np.isfinite(full), full, 1e6)
        jump[:, 1:] |= np.abs(np.diff(fz, axis=1)) > 1.0
        jump[1:] |= np.abs(np.diff(fz, axis=0)) > 1.0
        edge = np.flatnonzero((jump & both).ravel())
        if model is worlds[0]:
            assert edge.size > 20
            want = brute_depth(model, pose, rays.reshape(-1, 3)[edge].astype(np.float64))
            near_fast = np.mean(np.abs(fast.ravel()[edge] - want) <= 0.02)
            near_full = np.mean(np.abs(full.ravel()[edge] - want) <= 0.02)
            assert near_fast >= min(near_full, 0.98) - 0.02


@pytest.mark.slow
def test_the_bench_with_the_labels_as_classifier_gets_every_site_right(monkeypatch):
    """bench terrain end to end on the box world, the rendered labels standing in for the model
    (--oracle): the clips, the post-processing and the site rule call every site right, and the
    JSON has the fields the issue names."""
    import touchdownd.bench_terrain as bt

    model = box_world(80.0)
    monkeypatch.setattr(bt, "cached_terrain", lambda *a, **k: model)
    out = bt.bench_terrain("box.laz", 4, 0, oracle=True, area="0,-80,80,0")
    assert out["sites"] == 4 and out["safe_sites"] == 2
    assert out["appearance"] == {"accuracy": 1.0, "false_safe": 0, "false_unsafe": 0}
    assert out["pixel"]["accuracy"] > 0.9 and out["failures"] == []
    assert out["model"].startswith("oracle") and out["classifier_hz"] > 0
    assert all(s["frames"] == 50 for s in out["per_site"])


@pytest.mark.slow
def test_the_bench_geometric_method_on_the_box_world(monkeypatch):
    """bench terrain --method geometric end to end on the box world: stereo descents (SGBM on
    rendered pairs) call every site right by the vehicle's truth: each spot they accept is
    landable, and every landable site is accepted. The site on the box's roof 0.5 m from its edge
    is rejected: the circle stays where the vehicle lands (no shift by default) and the edge is
    inside its contact circle. The labels' 2 m surface-variation halo around the box reaches
    farther than the check looks: a site 1.75 m from its wall is label-unsafe and called safe
    (measured: ``vs_labels`` 1 false safe). The JSON has the geometric block."""
    import touchdownd.bench_terrain as bt

    model = box_world(80.0)
    monkeypatch.setattr(bt, "cached_terrain", lambda *a, **k: model)
    out = bt.bench_terrain("box.laz", 4, 0, area="0,-80,80,0", method="geometric")
    g = out["geometric"]
    assert out["sites"] == 4 and "appearance" not in out
    assert {"accuracy", "false_safe", "false_unsafe", "geometric_hz", "depth_resolution", "vs_labels"} <= set(g)
    assert g["truth"] == "vehicle" and g["false_safe"] == 0 and g["false_unsafe"] == 0 and g["geometric_hz"] > 0
    assert g["vs_labels"]["false_safe"] == 1 and out["failures"] == []
    edge = [s for s in out["per_site"] if not s["vehicle_safe"]]
    assert len(edge) == 1 and edge[0]["relief_m"]["contact_max_abs"] > 1.0 and not edge[0]["geometric_safe"]
    # three of the four sampled sites accepted; weighted by the strata, most of the ground
    assert g["accepted_fraction"] == 0.75 and 0.5 < g["accepted_share_of_ground"] < 1.0
    for s in out["per_site"]:
        assert s["geometric_frames"] > 0
        if s["geometric_safe"]:
            assert s["landing_point_safe"] and s["landing_shift_m"] <= 0.45, s  # camera drift only
    with pytest.raises(ValueError, match="--method"):
        bt.bench_terrain("box.laz", 4, 0, method="sonar")


def test_relief_grey_shades_slopes_toward_the_light_brighter():
    """The relief grey of a survey without colour: level ground one grey, a slope facing the
    north-west light brighter than one facing away, all in [0, 1]."""
    from touchdownd.terrain.model import relief_grey

    east, north = grid(40.0)
    level = relief_grey(np.zeros_like(east, dtype=np.float32) + 100.0, RES)
    assert np.ptp(level) < 1e-6
    facing = relief_grey((100.0 + 0.3 * (east - north)).astype(np.float32), RES)  # lower toward the NW: faces it
    away = relief_grey((100.0 - 0.3 * (east - north)).astype(np.float32), RES)
    mid = (slice(20, -20), slice(20, -20))
    assert 0.0 <= min(facing.min(), away.min()) and max(facing.max(), away.max()) <= 1.0
    assert float(np.median(facing[mid])) > float(np.median(away[mid])) + 0.2


def test_vehicle_truth_is_the_two_radii_rule_on_the_true_surface():
    """The bench's vehicle truth with known answers (contact 0.55 m, propellers 0.8 m, 10 cm):
    level ground is landable; a drop 0.7 m off (outside the contact circle, inside the
    propellers) is too (the G4S ledge), a rise there is not; a drop 0.4 m off is not; nor is
    water, unsurveyed ground or a 12 cm rise under the propellers; 8 cm is within tolerance."""
    from touchdownd.terrain.truth import vehicle_truth

    n = 41
    yy, xx = (np.mgrid[:n, :n] - 20) * RES  # metres from the centre cell (20, 20)

    def truth(height: np.ndarray, valid: np.ndarray | None = None, water: np.ndarray | None = None) -> bool:
        ones = np.ones((n, n), bool)
        m = TerrainModel(
            height.astype(np.float32),
            ones * 0.5,
            ones if valid is None else valid,
            ~ones if water is None else water,
            ones.astype(np.float32),
            RES,
            (0.0, 0.0),
            1.0,
        )
        return vehicle_truth(m, 20, 20)

    flat = np.full((n, n), 50.0)
    assert truth(flat)
    assert truth(np.where(xx >= 0.7, 49.0, 50.0))  # a ledge's drop outside the skids
    assert not truth(np.where(xx >= 0.7, 51.0, 50.0))  # a wall under the propellers
    assert not truth(np.where(xx >= 0.4, 49.0, 50.0))  # the drop under the skids
    assert not truth(flat, water=np.hypot(xx, yy) > 0.7)
    assert not truth(flat, valid=~((xx > 0.6) & (yy > 0.2)))
    assert not truth(np.where(np.hypot(xx - 0.75, yy) < 0.1, 50.12, 50.0))
    assert truth(np.where(np.hypot(xx - 0.75, yy) < 0.1, 50.08, 50.0))
    assert truth(np.where(xx >= 1.0, 52.0, 50.0))  # beyond the propeller disc: not the check's


def test_the_vehicles_truth_is_the_benchs_not_the_config_under_test():
    """The truth takes no config: it reads BENCH_TRUTH, so a config that shrinks its radii cannot
    make its own landings safe. A 0.3 m rise 0.65 m from the centre is under the bench's 0.8 m
    propellers (unsafe), outside a 0.5 m one's."""
    import inspect

    from touchdownd.sim.terrain_world import TerrainWorld
    from touchdownd.terrain.truth import BENCH_TRUTH, TruthRadii, vehicle_truth

    assert "cfg" not in inspect.signature(vehicle_truth).parameters
    assert "cfg" not in inspect.signature(TerrainWorld.touchdown).parameters
    n = 41
    yy, xx = (np.mgrid[:n, :n] - 20) * RES
    height = np.where(np.hypot(yy, xx) >= 0.65, 50.3, 50.0).astype(np.float32)  # a rise 0.65 m out
    ones = np.ones((n, n), bool)
    m = TerrainModel(height, ones * 0.5, ones, ~ones, ones.astype(np.float32), RES, (0.0, 0.0), 1.0)
    assert not vehicle_truth(m, 20, 20)  # under the bench's 0.8 m propellers
    assert vehicle_truth(m, 20, 20, TruthRadii(propeller_radius_m=0.5))  # only a smaller vehicle's
    assert BENCH_TRUTH.propeller_radius_m == 0.8


def test_a_colour_orthophoto_gives_the_model_colour_and_the_renderer_colour_views(cfg, tmp_path):
    """A colour orthophoto keeps its colour (the grey read as before); the model saves and loads it;
    a colour view is the grey view's colour (the same views, the same exposure, the generator left
    as a grey view leaves it), and a model without colour refuses one."""
    import cv2

    from touchdownd.sim.render import CameraPose
    from touchdownd.terrain.model import TerrainModel as TM
    from touchdownd.terrain.render import TerrainRenderer
    from touchdownd.terrain.survey import read_orthophoto

    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "o.png"), bgr)
    cv2.imwrite(str(tmp_path / "g.png"), bgr[..., 1])
    (tmp_path / "o.wld").write_text("1\n0\n0\n-1\n0\n0\n")
    o = read_orthophoto(tmp_path / "o.png", tmp_path / "o.wld")
    assert o.colour is not None and np.array_equal(o.colour, bgr)
    assert np.array_equal(np.round(o.grey * 255).astype(np.uint8), cv2.imread(str(tmp_path / "o.png"), 0))
    assert read_orthophoto(tmp_path / "g.png", tmp_path / "o.wld").colour is None

    grey_model = box_world()
    h, w = grey_model.shape
    col = np.zeros((h, w, 3), np.uint8)
    g8 = np.round(grey_model.grey * 255).astype(np.uint8)
    col[..., 0], col[..., 1], col[..., 2] = g8 // 2, g8, np.minimum(255, g8.astype(int) * 3 // 2)
    model = TM(**{**grey_model.__dict__, "colour": col})
    model.save(tmp_path / "t")
    back = TM.load(tmp_path / "t")
    assert back.colour is not None and np.array_equal(back.colour, col)
    assert TM.load(tmp_path / "t").colour is not None
    grey_model.save(tmp_path / "t0")
    assert TM.load(tmp_path / "t0").colour is None

    pose = CameraPose(30.0, -30.0, 120.0, 0.0, -90.0)
    cam = cfg.cameras["h20t-wide"]
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    plain = TerrainRenderer(back).render(cam, 1.0, pose, (128, 96), r1, detail=0.2, blur_px=0.7)
    both = TerrainRenderer(back).render(cam, 1.0, pose, (128, 96), r2, detail=0.2, blur_px=0.7, colour=True)
    assert plain.colour is None and np.array_equal(plain.grey, both.grey)
    assert r1.integers(1 << 30) == r2.integers(1 << 30)  # the generator left the same
    assert both.colour is not None and both.colour.shape == (96, 128, 3) and both.colour.dtype == np.uint8
    # the green channel is the grey texture: the same exposure, noise of its own (2 DN)
    diff = both.colour[..., 1].astype(int) - both.grey.astype(int)
    assert abs(diff.mean()) < 1.0 and diff.std() < 5.0 and np.any(diff != 0)
    # blue is half, red one and a half times the grey (where neither clips)
    ok = both.colour[..., 2] < 250
    assert both.colour[..., 0].mean() < both.grey.mean() < both.colour[..., 2][ok].mean()
    with pytest.raises(ValueError, match="without colour"):
        TerrainRenderer(grey_model).render(cam, 1.0, pose, (64, 48), colour=True)


@pytest.mark.slow
def test_the_bench_shows_a_colour_model_the_colour_view_and_refuses_a_survey_without_colour(monkeypatch):
    """A colour model (``channels`` 3) in bench terrain sees the renderer's colour view: on the box
    world painted green where safe and red where not, a model that reads only the chroma calls
    every site right; on the same world without colour the bench stops, naming the colour model."""
    import touchdownd.bench_terrain as bt

    class ChromaModel:
        channels, input_size, path = 3, (512, 512), "chroma"

        def predict(self, frame: np.ndarray) -> np.ndarray:
            assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
            return (frame[..., 1].astype(np.float32) > frame[..., 2]).astype(np.float32)

    model = box_world(80.0)
    safe = model.safety >= 0.5
    model.colour = np.where(safe[..., None], np.uint8([40, 160, 40]), np.uint8([40, 40, 160])).astype(np.uint8)
    monkeypatch.setattr(bt, "cached_terrain", lambda *a, **k: model)
    monkeypatch.setattr(bt, "TerrainClassifier", lambda *a, **k: ChromaModel())
    out = bt.bench_terrain("box.laz", 4, 0, area="0,-80,80,0", model_path="chroma")
    assert out["appearance"]["accuracy"] == 1.0 and out["pixel"]["accuracy"] > 0.9, out["pixel"]
    model.colour = None
    with pytest.raises(ValueError, match="a colour model"):
        bt.bench_terrain("box.laz", 4, 0, area="0,-80,80,0", model_path="chroma")
