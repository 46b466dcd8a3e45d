"""The unmarked-ground landing in closed loop (touchdownd.sim.unmarked) on synthetic terrain:
candidates, the tracked point, the angle-only approach, the site descent by the depth camera's
functional altitude, the geometric check, commit or rejection. The rendered labels stand in for
the classifier (the oracle), so these test the loop, not the model."""

from __future__ import annotations

import dataclasses
import json
import math

import cv2
import numpy as np
import pytest
from test_terrain import RES, grid
from test_terrain_world import _textured

from touchdownd.config import load_config
from touchdownd.plot import plot_log, plot_map
from touchdownd.records import Mode
from touchdownd.sim.terrain_world import TerrainWorld, box_terrain
from touchdownd.sim.unmarked import UnmarkedStart, run_unmarked
from touchdownd.terrain.model import TerrainModel


@pytest.mark.slow
def test_it_finds_approaches_checks_and_lands_on_safe_ground(tmp_path):
    """From 35 m away and 20 m up over the box world (a 5 m box, labels unsafe around it): one
    candidate, the approach by angles, the check passes, commit; it sets down on ground safe by
    the labels and by the vehicle's rule, slowly and vertically. The run folder holds the flight
    log (plottable), the frame strip and the track."""
    cfg = load_config()
    world = TerrainWorld(box_terrain(120.0))
    heard = []
    res = run_unmarked(
        world,
        cfg,
        UnmarkedStart(60.0, -90.0, 120.0, 0.0, -40.0),
        seed=0,
        time_limit_s=150.0,
        out_dir=tmp_path,
        on_mode=heard.append,
    )
    assert res.outcome == "landed" and res.reason == "autopilot reports landed", res.changes
    td = res.touchdown
    assert td is not None and td.label_safe and td.vehicle_safe
    assert td.horizontal_m_s < 0.2 and td.vertical_m_s < 1.0
    order = [Mode.APPROACH, Mode.HORIZONTAL_ALIGNMENT, Mode.SITE_DESCENT, Mode.SITE_CHECK, Mode.COMMIT, Mode.LANDED]
    seq = [m for m in res.modes if m in {o.value for o in order}]
    assert seq == [o.value for o in order], res.changes
    assert res.rejections == 0 and res.candidates_picked == 1
    assert [c.mode.value for c in heard] == res.modes[1:]
    assert len(res.checks) == 1 and res.checks[0]["verdict"] == "commit" and res.checks[0]["label_safe"]
    records = [json.loads(line) for line in (tmp_path / "flight.jsonl").read_text().splitlines()]
    kinds = {r["type"] for r in records}
    assert {"meta", "command", "telemetry", "mode_change", "detection", "vehicle"} <= kinds, kinds
    assert "geometric_estimate" in kinds, kinds
    plot_log(tmp_path / "flight.jsonl", tmp_path / "plot.png")
    assert "ground_map" in kinds, kinds  # the map's snapshots, as the daemon logs them
    assert plot_map(tmp_path / "flight.jsonl", tmp_path / "map.png") == tmp_path / "map.png"
    for name in ("frames.png", "track.png", "plot.png", "map.png"):
        img = cv2.imread(str(tmp_path / name))
        assert img is not None and img.size > 0, name


def _rock_field() -> TerrainModel:
    """Level ground strewn with 0.4 m rocks (about one per m²), which the labels (wrongly) call safe: a
    classifier that is wrong about the ground."""
    import cv2

    east, north = grid(120.0)
    rng = np.random.default_rng(11)
    rocks = np.zeros(east.shape, np.float32)
    pts = rng.integers(0, east.shape[0], (14000, 2))
    for r, c in pts:
        cv2.circle(rocks, (int(c), int(r)), 2, 0.4, -1)
    height = (100.0 + rocks).astype(np.float32)
    ones = np.ones(east.shape, bool)
    grey = np.full(east.shape, 0.5, np.float32)
    return _textured(TerrainModel(height, grey, ones, ~ones, ones.astype(np.float32), RES, (0.0, 0.0), 1.0))


@pytest.mark.slow
def test_a_wrong_classifier_is_overruled_by_the_geometry_and_it_gives_up_without_landing():
    """The labels call a rock field safe: the candidate is approached and descended to, the check
    rejects it, the vehicle climbs away; with one rejection allowed (and no site shift) it gives
    up, holding in the air. It never touches down."""
    cfg = load_config()
    pol = cfg.policy
    u = dataclasses.replace(pol.unmarked, max_rejections=1, shift_max_m=0.0)
    cfg = dataclasses.replace(cfg, policy=dataclasses.replace(pol, unmarked=u))
    world = TerrainWorld(_rock_field())
    res = run_unmarked(world, cfg, UnmarkedStart(60.0, -60.0, 118.0, 0.0, -50.0), seed=1, time_limit_s=150.0)
    assert res.outcome == "gave_up" and res.touchdown is None, res.changes
    assert res.rejections == 1
    seq = [m for m in res.modes if m in ("site_check", "site_shift", "site_rejected", "gave_up")]
    assert seq == ["site_check", "site_rejected", "gave_up"], res.changes
    assert any("site rejected" in c and "site safety" in c for c in res.changes), res.changes


@pytest.mark.slow
def test_the_depth_camera_moves_a_rejected_spot_to_level_ground_and_lands_there():
    """Issue 28, item 5: the same rock field with the site shift on. The first spot fails the
    check; the ground map's fused depth holds a level disc within shift_max_m (where rocks merge
    into a flat shelf); the vehicle moves there by its displacement, checks it, commits and sets
    down on ground the vehicle's truth calls safe, without a second search."""
    cfg = load_config()
    pol = cfg.policy
    cfg = dataclasses.replace(
        cfg, policy=dataclasses.replace(pol, unmarked=dataclasses.replace(pol.unmarked, max_rejections=1))
    )
    world = TerrainWorld(_rock_field())
    res = run_unmarked(world, cfg, UnmarkedStart(60.0, -60.0, 118.0, 0.0, -50.0), seed=1, time_limit_s=150.0)
    assert res.outcome == "landed" and res.reason == "autopilot reports landed", res.changes
    assert res.touchdown is not None and res.touchdown.vehicle_safe, res.touchdown
    assert res.shifts >= 1 and res.candidates_picked == 1 and res.rejections == 0, res.changes
    seq = [m for m in res.modes if m in ("site_check", "site_shift", "commit")]
    assert seq[0] == "site_check" and seq[-1] == "commit" and "site_shift" in seq, res.changes
    # the touchdown lies within the bound of where the first check was made
    first = res.checks[0]
    assert math.hypot(res.touchdown.x - first["x_m"], res.touchdown.y - first["y_m"]) <= (
        cfg.policy.unmarked.shift_max_m * cfg.policy.unmarked.max_shifts + 0.5
    )


@pytest.mark.slow
def test_with_the_ground_map_it_lands_on_safe_ground_too():
    """Issue 28 (in progress): the same landing as the first test with the candidates taken from the
    ground map fused over the classifier frames (``ground_map=True``) instead of one frame."""
    cfg = load_config()
    world = TerrainWorld(box_terrain(120.0))
    res = run_unmarked(world, cfg, UnmarkedStart(60.0, -90.0, 120.0, 0.0, -40.0), seed=0, time_limit_s=150.0,
                       ground_map=True)  # fmt: skip
    assert res.outcome == "landed" and res.reason == "autopilot reports landed", res.changes
    td = res.touchdown
    assert td is not None and td.label_safe and td.vehicle_safe, res.changes
    assert res.candidates_picked >= 1 and all(p["label_safe"] for p in res.picks), res.picks
