"""``touchdownd bench landing --scenario unmarked``: where runs begin, how they are counted, and the
command line's errors. The closed loop itself is tested in test_sim_unmarked."""

from __future__ import annotations

import numpy as np
import pytest
from test_terrain import RES, grid

from touchdownd import bench_unmarked as bu
from touchdownd.cli import main
from touchdownd.sim.terrain_world import TerrainWorld
from touchdownd.terrain.model import TerrainModel


def _forest(size_m: float = 120.0) -> TerrainModel:
    """Level ground at 100 m; a safe 10 x 10 m clearing in the south-west corner; everything else
    unsafe, with a 20 m canopy (and a 10 m hole in it) north of y = -60."""
    east, north = grid(size_m)
    clearing = (east < 10.0) & (north < -(size_m - 10.0))
    canopy = north > -60.0
    hole = (np.abs(east - 60.0) < 5.0) & (np.abs(north + 40.0) < 5.0)
    height = (100.0 + np.where(canopy & ~hole, 20.0, 0.0)).astype(np.float32)
    ones = np.ones(east.shape, bool)
    safety = clearing.astype(np.float32)
    grey = np.full(east.shape, 0.5, np.float32)
    return TerrainModel(height, grey, ones, ~ones, safety, RES, (0.0, 0.0), 1.0)


def test_runs_begin_20_to_60_m_from_the_nearest_safe_site_high_enough_above_everything_near():
    model = _forest()
    world = TerrainWorld(model)
    dist = bu.nearest_safe_distance(model)
    cells = bu.start_cells(model, np.ones(model.shape, bool), dist)
    assert cells.any() and not cells.all()
    starts = bu.draw_starts(world, cells, 40, seed=3)
    headings = []
    for s in starts:
        r, c = int(round(-s.y / RES)), int(round(s.x / RES))
        assert 20.0 - RES <= dist[r, c] <= 60.0 + RES
        below = world.ground_m(s.x, s.y)
        assert s.z - below >= 15.0 - 1e-6
        near = bu._highest_near(model, r, c, bu.SCENARIO.clear_radius_m)
        assert s.z >= near + bu.SCENARIO.clearance_m - 1e-6
        headings.append(s.heading_deg)
    assert max(headings) - min(headings) > 180.0  # any heading
    # seeded: the same starts again, others for another seed
    assert bu.draw_starts(world, cells, 40, seed=3) == starts
    assert bu.draw_starts(world, cells, 40, seed=4) != starts


def test_a_start_in_the_canopys_hole_is_lifted_above_the_canopy():
    model = _forest()
    world = TerrainWorld(model)
    cells = np.zeros(model.shape, bool)
    cells[int(40.0 / RES), int(60.0 / RES)] = True  # the hole's centre: ground at 100 m, canopy 120 m
    for s in bu.draw_starts(world, cells, 10, seed=0):
        assert s.z >= 120.0 + bu.SCENARIO.clearance_m


def test_no_start_cell_is_a_clear_error():
    model = _forest()
    with pytest.raises(ValueError, match="20-60 m from the nearest safe site"):
        bu.draw_starts(TerrainWorld(model), np.zeros(model.shape, bool), 3, seed=0)


def _run(outcome: str, reason: str, label_safe: bool | None = None, t: float = 100.0) -> dict:
    td = None if label_safe is None else {"label_safe": label_safe, "vehicle_safe": label_safe}
    return {"run": 0, "outcome": outcome, "reason": reason, "time_s": t, "touchdown": td, "rejections": 1}


def test_the_summary_counts_a_touch_outside_a_commit_as_unsafe_whatever_the_ground():
    runs = [
        _run("landed", "autopilot reports landed", True, 90.0),
        _run("landed", "autopilot reports landed", True, 130.0),
        _run("landed", "autopilot reports landed", False),  # committed onto label-unsafe ground
        _run("landed", "touched the ground in approach (not a commit)", True),
        _run("gave_up", "3 sites rejected (max 3)"),
        _run("timeout", "no landing within 320 s"),
    ]
    s = bu.summarise(runs, 6, 0, 2, 10.0)
    assert s["safe_landings"] == s["successes"] == 2
    assert s["unsafe_landings"] == 2
    assert s["gave_up"] == {"count": 1, "reasons": ["3 sites rejected (max 3)"]}
    assert s["timeouts"] == 1 and s["candidates_rejected"] == 6
    assert s["time_s"] == {"median": 110.0, "max": 130.0}
    assert len(s["failures"]) == 4


def test_the_command_line_names_what_is_missing_or_misplaced(capsys):
    assert main(["bench", "landing", "--scenario", "unmarked", "--runs", "1"]) == 2
    assert "needs --survey" in capsys.readouterr().err
    assert main(["bench", "landing", "--scenario", "nominal", "--survey", "x.laz", "--runs", "1"]) == 2
    assert "--survey is for --scenario unmarked only" in capsys.readouterr().err
    assert main(["demo", "--scenario", "unmarked"]) == 2
    assert "needs --survey" in capsys.readouterr().err
    assert main(["bench", "landing", "--scenario", "unmarked", "--survey", "missing.laz", "--runs", "1"]) == 2
    assert "missing.laz" in capsys.readouterr().err
