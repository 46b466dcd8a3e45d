"""``touchdownd bench landing --scenario unmarked``: closed-loop landings on ground never seen, on a real survey.

It builds the survey's terrain model (cached, as ``bench terrain``), and
flies ``runs`` seeded landings of the unmarked-ground policy
(``touchdownd.sim.unmarked``) over it with the shipped (or ``--model``)
classifier, the D455 depth camera and the geometric check, wind, latency
and gimbal jitter (``SCENARIO``).

**Starts.** A cell is drawn (uniformly) among those inside ``--area`` (and
the ``--val-of`` data set's validation blocks) that hold survey data and
whose nearest *safe site* (a cell whose whole 1 m disc is label-safe,
anywhere in the survey) is 20-60 m away, horizontally: the vehicle begins
over ground it cannot land on (in Autzen's validation blocks: trees,
roofs, the river's edge), 15-40 m above the surface below it (trees and
roofs included) and at least 5 m above the highest surface within 20 m (not
inside a gap in a canopy), at any heading, the camera 45 deg down.

**Truth at touchdown** (the bench's own constants, ``terrain.truth.BENCH_TRUTH``, never the
config under test). ``vehicle_safe``: the two-radii rule on the survey's
heights (``terrain.truth.vehicle_truth``: nothing more than 10 cm off level
inside the skids' 0.55 m, nothing rising inside the propellers' 0.8 m, all
surveyed and dry): what the vehicle touches and sweeps, the headline
(issue 28). ``label_safe``: every cell of the 1 m footprint disc around the
touchdown point is safe by the labels (what the classifier learns), reported
beside it. A vehicle that touches the ground outside a commit is an unsafe
landing whatever the ground.

JSON: the marked bench's fields (``runs``, ``seed``, ``jobs``,
``successes`` = safe landings by the vehicle's truth, ``time_s`` {median,
max} of the safe landings, ``sim_speedup``, ``wall_s``, ``failures``,
``per_run``) and ``safe_landings``, ``unsafe_landings``,
``label_safe_landings``, ``gave_up`` {count, reasons}, ``timeouts``,
``candidates_picked``, ``candidates_rejected`` (sums over the runs),
``time_all_s`` (median over every run); where the time went
(``where_time_goes``: ``time_per_mode_s``, ``rejections_by_reason``,
``shifts_by_reason``, ``shifts``, ``picks_label_safe``, ``map_at_pick``);
and per run the start, the nearest safe site's distance, the touchdown
point (local m and survey CRS) with both truths and its speeds, the modes,
the time in each, the shifts, the map's summary at the end, the mode
changes and, with ``--pictures DIR``, a failed run's track picture
(``DIR/run-NN.png``).
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import math
import multiprocessing as mp
import os
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from touchdownd.bench_terrain import _parse_area, cached_terrain, site_masks
from touchdownd.config import Config, load_config
from touchdownd.sim.terrain_world import TerrainWorld
from touchdownd.sim.unmarked import UnmarkedResult, UnmarkedStart, run_unmarked
from touchdownd.sim.vehicle import WindParams
from touchdownd.terrain.dataset import val_blocks
from touchdownd.terrain.model import TerrainModel


@dataclass(frozen=True)
class UnmarkedScenario:
    """The unmarked bench's conditions (m, s, deg, m/s)."""

    nearest_safe_m: tuple[float, float] = (20.0, 60.0)
    height_m: tuple[float, float] = (15.0, 40.0)
    gimbal_tilt_deg: float = -45.0
    wind: WindParams = WindParams(steady_m_s=2.0, gust_m_s=1.0, gust_rate_per_s=0.1)
    latency_s: float = 0.1
    gimbal_jitter_deg: float = 0.05
    # and at least clearance_m above the highest surface within clear_radius_m: never inside a
    # gap in a canopy
    clear_radius_m: float = 20.0
    clearance_m: float = 5.0
    # the policy gives up at its max_time_s (300 s): the simulation runs a little past it
    time_margin_s: float = 20.0


SCENARIO = UnmarkedScenario()


@dataclass(frozen=True)
class SurveyArea:
    """Which survey the runs fly over and where they may start: the terrain build's inputs
    (``bench terrain``'s), ``area`` (xmin,ymin,xmax,ymax in the survey's CRS units) and ``val_of``
    (a data set directory: its validation blocks only)."""

    survey: str
    ortho: str | None = None
    ortho_world: str | None = None
    water: str | None = None
    area: str | None = None
    val_of: str | None = None
    units: str | None = None

    @staticmethod
    def from_args(args: Any) -> SurveyArea:
        """From the command line's ``--survey``... options."""
        if args.survey is None:
            raise ValueError(
                "--scenario unmarked needs --survey SURVEY.laz (e.g. ../shared/terrain/autzen-2010-train.laz)"
            )
        return SurveyArea(args.survey, args.ortho, args.ortho_world, args.water, args.area, args.val_of, args.units)


# a forked worker's world and classifier (set before the pool forks, or on first use)
_world: TerrainWorld | None = None
_cfg: Config | None = None
_clf: Any = None
_ground_map = False  # candidates from the ground map (bench_unmarked sets it before the workers fork)
_pictures: Path | None = None  # a failed run's track picture goes here (bench_unmarked's ``pictures``)


def start_cells(model: TerrainModel, inside: np.ndarray, d: np.ndarray, sc: UnmarkedScenario = SCENARIO) -> np.ndarray:
    """bool grid: where a run may begin (module docstring), ``d`` the ``nearest_safe_distance``."""
    lo, hi = sc.nearest_safe_m
    return inside & model.valid & (d >= lo) & (d <= hi)


def nearest_safe_distance(model: TerrainModel) -> np.ndarray:
    """Per cell, the horizontal distance (m) to the nearest safe site (1 m disc all label-safe)."""
    safe, _ = site_masks(model)
    return cv2.distanceTransform((~safe).astype(np.uint8), cv2.DIST_L2, 5) * model.resolution_m


def draw_starts(
    world: TerrainWorld, cells: np.ndarray, runs: int, seed: int, sc: UnmarkedScenario = SCENARIO
) -> list[UnmarkedStart]:
    """``runs`` seeded starts among ``cells`` (simulator metres: x east, y north, z up)."""
    rr, cc = np.nonzero(cells)
    if rr.size == 0:
        lo, hi = sc.nearest_safe_m
        raise ValueError(
            f"no start: no surveyed cell in the area is {lo:g}-{hi:g} m from the nearest safe site "
            "(try a larger --area)"
        )
    res = world.model.resolution_m
    out = []
    for i in range(runs):
        rng = np.random.default_rng([seed, i])
        k = int(rng.integers(rr.size))
        x = (cc[k] + float(rng.uniform(-0.5, 0.5))) * res
        y = -(rr[k] + float(rng.uniform(-0.5, 0.5))) * res
        z = max(
            world.ground_m(x, y) + float(rng.uniform(*sc.height_m)),
            _highest_near(world.model, int(rr[k]), int(cc[k]), sc.clear_radius_m) + sc.clearance_m,
        )
        out.append(UnmarkedStart(x, y, z, float(rng.uniform(0.0, 360.0)), sc.gimbal_tilt_deg))
    return out


def _highest_near(model: TerrainModel, row: int, col: int, radius_m: float) -> float:
    """The highest surveyed surface (m) in the square of half-side ``radius_m`` around a cell."""
    k = int(math.ceil(radius_m / model.resolution_m))
    h, w = model.shape
    win = (slice(max(0, row - k), min(h, row + k + 1)), slice(max(0, col - k), min(w, col + k + 1)))
    heights = model.height_m[win][model.valid[win]]
    return float(heights.max()) if heights.size else float(model.height_m[row, col])


def _run_one(i: int, start: UnmarkedStart, seed: int, model_path: str | None) -> dict[str, Any]:
    global _clf
    assert _world is not None and _cfg is not None
    if _clf is None:
        from touchdownd.perception.classifier import TerrainClassifier

        _clf = TerrainClassifier(model_path, threads=1)
    try:
        res = _fly(_world, _cfg, start, seed, _clf, ground_map=_ground_map)
    except Exception as e:  # a crashed run is a failure with a reason, not a crashed bench
        return {"run": i, "seed": seed, "outcome": "error", "reason": f"{type(e).__name__}: {e}", "time_s": 0.0}
    out = _summary(i, seed, start, res, _world)
    if _pictures is not None and not _safe(out) and res.path:
        from touchdownd.sim.unmarked import track_image

        _pictures.mkdir(parents=True, exist_ok=True)
        pic = _pictures / f"run-{i:02d}.png"
        cv2.imwrite(str(pic), track_image(_world, res.path, res.checks, res.touchdown))
        out["picture"] = str(pic)
    return out


def _summary(i: int, seed: int, start: UnmarkedStart, res: UnmarkedResult, world: TerrainWorld) -> dict[str, Any]:
    model = world.model
    td = res.touchdown
    touchdown = None
    if td is not None:
        col, row = td.x / model.resolution_m, -td.y / model.resolution_m
        ex, ny = model.crs_of(col, row)
        touchdown = {
            "x_m": round(td.x, 3),
            "y_m": round(td.y, 3),
            "crs": [round(float(ex), 3), round(float(ny), 3)],
            "label_safe": td.label_safe,
            "vehicle_safe": td.vehicle_safe,
            "horizontal_m_s": round(td.horizontal_m_s, 3),
            "vertical_m_s": round(td.vertical_m_s, 3),
        }
    return {
        "run": i,
        "seed": seed,
        "outcome": res.outcome,
        "reason": res.reason,
        "time_s": res.time_s,
        "wall_s": round(res.wall_s, 1),
        "start": {
            "x_m": round(start.x, 2),
            "y_m": round(start.y, 2),
            "height_m": round(start.z - world.ground_m(start.x, start.y), 2),
            "heading_deg": round(start.heading_deg, 1),
        },
        "touchdown": touchdown,
        "candidates_picked": res.candidates_picked,
        "rejections": res.rejections,
        "checks": res.checks,
        "picks": res.picks,
        "track_start_failures": res.track_start_failures,
        "untrackable": res.untrackable,
        "explored_s": res.explored_s,
        "altitude_from_map": res.altitude_from_map,
        "track_losses": res.track_losses,
        "shifts": res.shifts,
        "mode_time_s": res.mode_time_s,
        "ground_map": res.ground_map,
        "modes": res.modes,
        "changes": res.changes,
    }


def prepare(where: SurveyArea) -> tuple[TerrainWorld, np.ndarray, np.ndarray, np.ndarray]:
    """(world, the area's cells, the nearest safe site's distance per cell (m), the start cells)."""
    model = cached_terrain(where.survey, where.ortho, where.ortho_world, where.water, where.units)
    inside = _parse_area(where.area, model)
    if where.val_of is not None:
        inside &= val_blocks(where.val_of, model)
    dist = nearest_safe_distance(model)
    return TerrainWorld(model), inside, dist, start_cells(model, inside, dist)


def _fly(world: TerrainWorld, cfg: Config, start: UnmarkedStart, seed: int, clf: Any, **kw: Any) -> UnmarkedResult:
    """One run of the scenario (``SCENARIO``'s latency, wind, jitter) with the classifier ``clf``."""
    sc = SCENARIO
    return run_unmarked(
        world,
        cfg,
        start,
        seed,
        oracle=False,
        time_limit_s=cfg.policy.unmarked.max_time_s + sc.time_margin_s,
        latency_s=sc.latency_s,
        wind=sc.wind,
        gimbal_jitter_deg=sc.gimbal_jitter_deg,
        classifier=clf,
        **kw,
    )


def demo_unmarked(
    where: SurveyArea,
    seed: int,
    out: Path,
    model_path: str | None = None,
    config_path: str | None = None,
    video: bool = True,
    on_mode: Any = None,
    ground_map: bool = False,
) -> dict[str, Any]:
    """One landing of the bench (its start for ``seed``, run 0) with a run folder: ``flight.jsonl``,
    ``plot.png`` (the control signals by mode; a note instead without the ``plot`` extra),
    ``frames.png``, ``track.png``, ``summary.json``."""
    from touchdownd.perception.classifier import TerrainClassifier
    from touchdownd.plot import plot_run

    cfg = load_config(config_path)
    world, inside, dist, cells = prepare(where)
    start = draw_starts(world, cells, 1, seed)[0]
    clf = TerrainClassifier(model_path, threads=1)
    res = _fly(world, cfg, start, seed * 1000, clf, out_dir=out, video=video, on_mode=on_mode, ground_map=ground_map)
    plot_run(out)  # plot.png; without the plot extra, a note instead
    summary = _annotate(_summary(0, seed * 1000, start, res, world), start, world, inside, dist)
    summary["safe_landing"] = _safe(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def bench_unmarked(
    where: SurveyArea,
    runs: int,
    seed: int,
    model_path: str | None = None,
    jobs: int | None = None,
    config_path: str | None = None,
    ground_map: bool = False,
    pictures: Path | None = None,
) -> dict[str, Any]:
    """Run the bench and return the JSON summary (module docstring); ``ground_map``: candidates are
    the map's own discs (``run_unmarked``'s, experimental); ``pictures``: a
    directory for each failed run's track over the terrain (``run-NN.png``)."""
    global _world, _cfg, _clf, _ground_map, _pictures
    if runs < 1:
        raise ValueError(f"--runs {runs}: expected at least 1")
    cfg = load_config(config_path)
    world, inside, dist, cells = prepare(where)
    starts = draw_starts(world, cells, runs, seed)
    seeds = [seed * 1000 + i for i in range(runs)]
    _world, _cfg, _clf, _ground_map, _pictures = world, cfg, None, ground_map, pictures
    jobs = max(1, min(jobs or os.cpu_count() or 1, runs))
    wall0 = time.perf_counter()
    results: list[dict[str, Any]] = [{}] * runs
    if jobs == 1:
        for i, (s, sd) in enumerate(zip(starts, seeds, strict=True)):
            results[i] = _progress(_run_one(i, s, sd, model_path), i + 1, runs)
    else:
        # fork: the workers share the terrain model (hundreds of MB) copy-on-write
        with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("fork")) as ex:
            futs = [
                ex.submit(_run_one, i, s, sd, model_path) for i, (s, sd) in enumerate(zip(starts, seeds, strict=True))
            ]
            for k, f in enumerate(cf.as_completed(futs)):
                r = _progress(f.result(), k + 1, runs)
                results[r["run"]] = r
    wall = time.perf_counter() - wall0
    for r, s in zip(results, starts, strict=True):
        _annotate(r, s, world, inside, dist)
    out = summarise(results, runs, seed, jobs, wall)
    out["candidates_from"] = "the ground map's discs" if ground_map else "each frame's, vetted by the ground map"
    return out


def _annotate(
    r: dict[str, Any], start: UnmarkedStart, world: TerrainWorld, inside: np.ndarray, dist: np.ndarray
) -> dict[str, Any]:
    """Adds to a run's summary what only the bench's grids know: ``nearest_safe_m`` (the start's
    nearest safe site, m) and ``touchdown.in_area`` (it set down inside the area's cells)."""
    rr, cc = world.cell_index(start.x, start.y)
    r["nearest_safe_m"] = round(float(dist[rr, cc]), 2)
    td = r.get("touchdown")
    if td is not None:
        tr, tc = world.cell_index(td["x_m"], td["y_m"])
        td["in_area"] = bool(inside[min(max(tr, 0), inside.shape[0] - 1), min(max(tc, 0), inside.shape[1] - 1)])
    return r


def _progress(r: dict[str, Any], done: int, runs: int) -> dict[str, Any]:
    """One line on stderr per finished run (a bench takes minutes per run)."""
    td = r.get("touchdown") or {}
    print(
        f"bench unmarked: run {r['run']} ({done}/{runs}): {r['outcome']} at {r['time_s']:.0f} s, "
        f"vehicle_safe={td.get('vehicle_safe')} label_safe={td.get('label_safe')}: {r['reason']}",
        file=sys.stderr,
        flush=True,
    )
    return r


def _safe(r: dict[str, Any], truth: str = "vehicle_safe") -> bool:
    """A safe landing: a commit that set down where ``truth`` (the vehicle's, or ``label_safe``) says
    the ground holds the vehicle."""
    td = r.get("touchdown")
    return r["outcome"] == "landed" and td is not None and bool(td[truth]) and r["reason"] == "autopilot reports landed"


REJECTION_KINDS = (  # (what a rejection's reason says, its key in rejections_by_reason)
    ("site safety", "check: site safety"),
    ("above the ground below is under the airframe", "check: obstacle under the airframe"),
    ("frames in the window", "check: too few frames"),
    ("candidate lost", "lost while low"),
    ("no fresh functional altitude", "no functional altitude"),
    ("no fresh geometric verdict", "no geometric verdict"),
    ("shift not arrived", "shift not arrived"),
    ("within the depth camera's reach): water", "no depth return within reach (water)"),
)


def _rejection_kind(change: str) -> str:
    for said, key in REJECTION_KINDS:
        if said in change:
            return key
    return "other"


def where_time_goes(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Issue 28's diagnostics over the runs: simulated time per mode (total s and the median per
    run, 0 where a run never entered it), rejections and shifts by reason, and how much the map
    knew at each pick (cells of 0.5 m with classifier evidence, and with depth)."""
    modes = sorted({m for r in results for m in r.get("mode_time_s", {})})
    per_mode = {
        m: {
            "total_s": round(sum(r.get("mode_time_s", {}).get(m, 0.0) for r in results), 1),
            "median_per_run_s": round(statistics.median(r.get("mode_time_s", {}).get(m, 0.0) for r in results), 1),
        }
        for m in modes
    }
    rejected: dict[str, int] = {}
    shifted: dict[str, int] = {}
    for r in results:
        for c in r.get("changes", []):
            if "-> site_rejected" in c:
                k = _rejection_kind(c)
                rejected[k] = rejected.get(k, 0) + 1
            elif "-> site_shift" in c:
                k = _rejection_kind(c)
                shifted[k] = shifted.get(k, 0) + 1
    picks = [p for r in results for p in r.get("picks", [])]
    known = [p["map_known"] for p in picks if "map_known" in p]
    depth = [p["map_with_depth"] for p in picks if "map_with_depth" in p]
    return {
        "time_per_mode_s": per_mode,
        "rejections_by_reason": dict(sorted(rejected.items())),
        "shifts_by_reason": dict(sorted(shifted.items())),
        "shifts": sum(r.get("shifts", 0) for r in results),
        "picks_label_safe": sum(1 for p in picks if p.get("label_safe")),
        "map_at_pick": {
            "known_cells_median": statistics.median(known) if known else None,
            "with_depth_cells_median": statistics.median(depth) if depth else None,
        },
    }


def summarise(results: list[dict[str, Any]], runs: int, seed: int, jobs: int, wall: float) -> dict[str, Any]:
    """The JSON summary of the runs (module docstring)."""
    safe = [r for r in results if _safe(r)]
    unsafe = [r for r in results if r["outcome"] == "landed" and not _safe(r)]
    label_safe = [r for r in results if _safe(r, "label_safe")]
    gave_up = [r for r in results if r["outcome"] == "gave_up"]
    other = [r for r in results if r["outcome"] not in ("landed", "gave_up")]
    times = [r["time_s"] for r in safe]
    all_times = [r["time_s"] for r in results]
    sim_total = sum(all_times)
    return {
        "scenario": "unmarked",
        "runs": runs,
        "seed": seed,
        "jobs": jobs,
        "successes": len(safe),
        "safe_landings": len(safe),
        "unsafe_landings": len(unsafe),
        "truth": "vehicle_safe (the bench's own radii, touchdownd.terrain.truth.BENCH_TRUTH)",
        "label_safe_landings": len(label_safe),
        "gave_up": {"count": len(gave_up), "reasons": [r["reason"] for r in gave_up]},
        "timeouts": len([r for r in other if r["outcome"] == "timeout"]),
        "errors": len([r for r in other if r["outcome"] == "error"]),
        "candidates_picked": sum(r.get("candidates_picked", 0) for r in results),
        "candidates_rejected": sum(r.get("rejections", 0) for r in results),
        "time_s": {
            "median": round(statistics.median(times), 2) if times else None,
            "max": round(max(times), 2) if times else None,
        },
        "time_all_s": {"median": round(statistics.median(all_times), 2) if all_times else None},
        "sim_speedup": round(sim_total / wall, 2) if wall > 0 else None,
        "wall_s": round(wall, 1),
        "scenario_params": {
            "nearest_safe_m": list(SCENARIO.nearest_safe_m),
            "height_m": list(SCENARIO.height_m),
            "wind_steady_m_s": SCENARIO.wind.steady_m_s,
            "wind_gust_m_s": SCENARIO.wind.gust_m_s,
            "latency_s": SCENARIO.latency_s,
            "gimbal_jitter_deg": SCENARIO.gimbal_jitter_deg,
        },
        **where_time_goes(results),
        "failures": [
            {"run": r["run"], "outcome": r["outcome"], "reason": r["reason"]} for r in results if not _safe(r)
        ],
        "per_run": results,
    }
