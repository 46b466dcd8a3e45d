"""Rendered stereo pairs through the real depth path, and the G4S fix on a rendered G4S-like site."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from touchdownd.config import GeometricConfig, load_config
from touchdownd.perception.geometric import GeometricDecider, Intrinsics, SiteWindow, drop_map
from touchdownd.perception.stereo import StereoMatcher
from touchdownd.sim.render import CameraPose, world_to_camera
from touchdownd.terrain.model import TerrainModel
from touchdownd.terrain.render import TerrainRenderer

RES = 0.05  # m per cell: fine enough for a ledge's edge and a 25 cm rock
SIZE = (848, 480)  # a D455 depth mode


def site_world(kind: str, n: int = 400) -> TerrainModel:
    """A 20 x 20 m world around (10, -10): ``flat`` ground; ``ledge``, a 1.4 m-wide flat top with
    the ground 1 m lower all round (G4S-like: drop-offs 0.7 m from the centre); ``ledge+rock``, the
    same with a 25 cm rock 0.42 m from the centre, under the propeller disc."""
    cc, rr = np.meshgrid(np.arange(n), np.arange(n))
    x, y = cc * RES - 10.0, -rr * RES + 10.0
    h = np.full((n, n), 100.0, np.float32)
    if kind.startswith("ledge"):
        h = np.where((np.abs(x) <= 0.7) & (np.abs(y) <= 0.7), 100.0, 99.0).astype(np.float32)
    if kind.endswith("rock"):
        h = np.where((x - 0.3) ** 2 + (y - 0.3) ** 2 <= 0.12**2, h + 0.25, h).astype(np.float32)
    ones = np.ones(h.shape, bool)
    return TerrainModel(h, ones * 0.5, ones, ~ones, ones.astype(np.float32), RES, (0.0, 0.0), 1.0)


def _descend(model: TerrainModel, cfg: GeometricConfig, alts: list[float]) -> list:
    """The D455's descent straight down over the world's centre: a verdict per altitude."""
    full = load_config()
    stereo = full.stereo_cameras["d455"]
    imager = full.cameras[stereo.imager]
    renderer = TerrainRenderer(model)
    rng = np.random.default_rng(0)
    matcher = StereoMatcher(stereo, imager, size=SIZE, near_m=2.4)
    decider = None
    out = []
    for alt in alts:
        pose = CameraPose(10.0, -10.0, 100.0 + alt, 0.0, -90.0)
        pair = renderer.render_pair(stereo, imager, pose, SIZE, rng)
        K = pair.intrinsics
        k = Intrinsics(K[0, 0], K[1, 1], K[0, 2] - 0.5, K[1, 2] - 0.5)
        decider = decider or GeometricDecider(cfg, k.fx)
        g = world_to_camera(pose) @ np.array([0.0, 0.0, -1.0])
        z = matcher.depth(pair.first.grey, pair.second)
        out.append((decider(drop_map(z, k, g))[0], z, pair))
    return out


@pytest.mark.slow
def test_rendered_pair_depth_against_the_truth():
    """Level ground 4.5 m below the D455: SGBM on the rendered pair (never the true depth) covers
    most of the view and its depth lies near the truth."""
    ((_, z, pair),) = _descend(site_world("flat"), GeometricConfig(), [4.5])
    ok = np.isfinite(pair.z_m)
    covered = np.isfinite(z) & ok
    assert covered.sum() / ok.sum() > 0.9
    err = np.abs(z - pair.z_m)[covered]
    assert np.median(err) < 0.12  # disparities lock to whole pixels: +-0.5 px is +-0.2 m here
    assert np.median(pair.z_m[ok]) == pytest.approx(4.5, rel=0.01)


@pytest.mark.slow
def test_rendered_g4s_ledge_source_rejects_two_radii_accepts_rock_rejected():
    """The G4S fix on rendered stereo: a descent through the evaluation window (5.5-3.5 m) over a
    1.4 m ledge, judged as the site check does (the share of safe frames in the window). The
    source's rule (the 1 m circle) calls it unsafe; the two-radii rule (drop-offs allowed outside
    the 0.55 m contact circle) safe; with a 25 cm rock under the propeller disc, unsafe again (the rock
    shows in the frames as a protrusion)."""
    alts = [5.4 - 0.2 * i for i in range(10)]
    base = GeometricConfig()

    def site(kind: str, cfg: GeometricConfig) -> tuple[SiteWindow, list]:
        window = SiteWindow(cfg)
        verdicts = [v for v, _, _ in _descend(site_world(kind), cfg, alts)]
        for v in verdicts:
            window.add(v)
        return window, verdicts

    src, _ = site("ledge", dataclasses.replace(base, rule="source"))
    two, _ = site("ledge", base)
    rock, rock_frames = site("ledge+rock", base)
    # the functional altitude averages the central region, which reaches past the ledge's edges to
    # the ground 1 m lower: the highest frames read above the window
    assert min(src.frames, two.frames, rock.frames) >= 6
    assert src.safety == 0.0 and not src.safe
    assert two.safety >= 0.8 and two.safe
    assert rock.safety <= 0.3 and not rock.safe
    # measured: safety 0.0, 1.0 and 0.25 over 8 counted frames; the rock flagged in 6 of 10
    assert sum("propeller disc" in v.reason for v in rock_frames) >= 0.5 * len(alts)


@pytest.mark.slow
def test_the_geometric_worker_judges_rendered_pairs_and_logs_them():
    """The stereo check in its worker subprocess (the one mechanism of the marker and classifier
    workers): rendered pairs of level ground in, GeometricEstimate records out, the site window
    running across frames; bad input refused before it reaches the worker."""
    from touchdownd.flightlog import to_json
    from touchdownd.perception.worker import GeometricWorker

    cfg = load_config()
    stereo = cfg.stereo_cameras["d455"]
    imager = cfg.cameras[stereo.imager]
    renderer = TerrainRenderer(site_world("flat"))
    rng = np.random.default_rng(1)
    with GeometricWorker(cfg, "d455", SIZE) as worker:
        assert worker.info["kind"] == "geometric" and worker.info["size"] == list(SIZE)
        ests = []
        for i, alt in enumerate([5.3, 5.0, 4.7, 4.4]):
            pose = CameraPose(10.0, -10.0, 100.0 + alt, 0.0, -90.0)
            pair = renderer.render_pair(stereo, imager, pose, SIZE, rng)
            g = world_to_camera(pose) @ np.array([0.0, 0.0, -1.0])
            worker.submit_pair(float(i) / 15, i, "d455", pair.first.grey, pair.second, g)
            res = worker.result(30.0)
            assert res is not None and res.error is None, res
            ests.append(res.geometric)
        assert all(e.verdict.safe for e in ests), [e.verdict.reason for e in ests]
        assert ests[-1].site_frames == 4 and ests[-1].site_safety == 1.0
        assert ests[0].verdict.altitude_m == pytest.approx(5.3, abs=0.15)
        rec = to_json(ests[-1])
        assert rec["type"] == "geometric_estimate" and rec["rule"] == "two-radii"
        with pytest.raises(ValueError, match="first image"):
            worker.submit_pair(1.0, 9, "d455", np.zeros((10, 10), np.uint8), pair.second, g)
        with pytest.raises(ValueError, match="gravity"):
            worker.submit_pair(1.0, 9, "d455", pair.first.grey, pair.second, np.array([0.0, 0.0, np.nan]))
        worker.reset()
        worker.submit_pair(2.0, 10, "d455", pair.first.grey, pair.second, g)
        res = worker.result(30.0)
        assert res.geometric.site_frames == 1  # a new site


@pytest.mark.slow
def test_classify_stereo_draws_the_geometric_overlay(tmp_path):
    """touchdownd classify-stereo: rendered pairs of a descent over the G4S ledge in a folder, the
    overlay (appearance | mask and circles | height map) per pair and the site verdict out."""
    import cv2

    from touchdownd.cli import main
    from touchdownd.perception.overlay import classify_pairs

    cfg = load_config()
    stereo = cfg.stereo_cameras["d455"]
    imager = cfg.cameras[stereo.imager]
    renderer = TerrainRenderer(site_world("ledge"))
    rng = np.random.default_rng(2)
    pairs = tmp_path / "pairs"
    pairs.mkdir()
    for i, alt in enumerate([5.2, 4.8, 4.4, 4.0]):
        pair = renderer.render_pair(stereo, imager, CameraPose(10.0, -10.0, 100.0 + alt, 0.0, -90.0), SIZE, rng)
        cv2.imwrite(str(pairs / f"{i:03d}_first.png"), pair.first.grey)
        cv2.imwrite(str(pairs / f"{i:03d}_second.png"), pair.second)
    out = classify_pairs(str(pairs), "d455", str(tmp_path / "out"))
    assert out["pairs"] == 4 and out["site_frames_in_window"] >= 3 and out["site_safe"]
    img = cv2.imread(str(tmp_path / "out" / "000.png"))
    assert img.shape[1] == 3 * SIZE[0] and img.shape[0] == SIZE[1]
    # the height-map panel: the ground 1 m below the ledge at the colour map's low end (dark red,
    # clipped at +0.3 m), the ledge's level top around the middle of it (not red)
    panel = img[:, 2 * SIZE[0] :].astype(int)
    low = cv2.applyColorMap(np.array([[255]], np.uint8), cv2.COLORMAP_JET)[0, 0].astype(int)
    is_low = np.abs(panel - low).sum(axis=-1) < 30
    assert is_low.mean() > 0.5
    middle = is_low[SIZE[1] // 2 - 20 : SIZE[1] // 2 + 20, SIZE[0] // 2 - 20 : SIZE[0] // 2 + 20]
    assert middle.mean() < 0.2
    with pytest.raises(ValueError, match="no NAME_first.png"):
        classify_pairs(str(tmp_path), "d455")
    assert main(["classify-stereo", str(pairs), "--out", str(tmp_path / "cli")]) == 0
    assert len(list((tmp_path / "cli").glob("*.png"))) == 4
