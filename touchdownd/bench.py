"""Landing benchmark: N seeded closed-loop runs of a scenario -> JSON summary.

Runs go to ``jobs`` processes (default: the machine's cores), each with its
own detection worker reused across its runs. ``sim_speedup`` is simulated
seconds flown by all runs divided by the bench's wall-clock seconds, i.e.
the throughput of the whole machine; ``sim_speedup_per_run`` is the median
of each run's own simulated/wall ratio (one core's worth).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import statistics
import time
from typing import Any

import numpy as np

from touchdownd.config import Config, load_config
from touchdownd.perception.worker import DetectionWorker
from touchdownd.sim.runner import POLICIES, RunResult, run, scenario_config
from touchdownd.sim.scenarios import get_scenario, with_pad

_worker: DetectionWorker | None = None
_cfg: Config | None = None


def _run_one(
    scenario_name: str, seed: int, config_path: str | None, pad: str | None = None, policy: str = "angles"
) -> dict[str, Any]:
    global _worker, _cfg
    if _cfg is None:
        _cfg = load_config(config_path)
    scenario = with_pad(get_scenario(scenario_name), pad, _cfg)
    if _worker is None:
        cfg = scenario_config(_cfg, scenario)
        _worker = DetectionWorker(cfg.landing_pad, cfg.detector, dict(cfg.cameras))  # every rig's cameras
    try:
        res: RunResult = run(scenario, seed, _cfg, worker=_worker, policy=policy)
    except Exception as e:  # a crashed run is a failure with a reason, not a crashed bench
        if _worker is not None and not _worker.alive:
            _worker.close()
            _worker = None
        return {"seed": seed, "success": False, "landed": False, "reason": f"{type(e).__name__}: {e}", "time_s": 0.0}
    return res.summary()


def _pct(xs: list[float], q: float) -> float | None:
    return round(float(np.percentile(xs, q)), 4) if xs else None


def landing_stats(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Successes, error (m; of the landed runs), time (s; of the successes), failures and the
    per-run lines of landing runs (each a ``RunResult.summary()``-like dict)."""
    errors = [r["error_m"] for r in results if r.get("landed") and r.get("error_m") is not None]
    times = [r["time_s"] for r in results if r.get("success")]
    return {
        "successes": sum(1 for r in results if r.get("success")),
        "error_m": {
            "mean": round(statistics.fmean(errors), 4) if errors else None,
            "p50": _pct(errors, 50),
            "p95": _pct(errors, 95),
            "max": round(max(errors), 4) if errors else None,
        },
        "time_s": {
            "median": round(statistics.median(times), 2) if times else None,
            "max": round(max(times), 2) if times else None,
        },
        "failures": [{"seed": r["seed"], "reason": r["reason"]} for r in results if not r.get("success")],
        "steering": steering_stats(results),
        "per_run": [
            {
                "seed": r["seed"],
                "success": r.get("success"),
                "error_m": None if r.get("error_m") is None else round(r["error_m"], 4),
                "time_s": r.get("time_s"),
                "start": r.get("start"),
            }
            for r in results
        ],
    }


def steering_stats(results: list[dict[str, Any]]) -> dict[str, Any]:
    """What truth says of the steering over all runs (``RunResult``'s counters): control steps that
    moved, those that went the wrong way (more than 90 deg from the pad's true direction), those
    of them a wrong pose solution steered, the times the vehicle began going the wrong way (and
    those a wrong solution steered), the runs with any wrong-way step, and the poses'
    wrong-solution share (the pose policy only; None without poses)."""
    total = {k: sum(int(r.get(k, 0)) for r in results) for k in _COUNTS}
    return {
        **total,
        "runs_with_wrong_way": sum(1 for r in results if r.get("wrong_way_steps", 0) > 0),
        "runs_with_flip_wrong_way": sum(1 for r in results if r.get("wrong_way_from_flip", 0) > 0),
        "wrong_way_share": round(total["wrong_way_steps"] / total["moving_steps"], 4)
        if total["moving_steps"]
        else None,
        "wrong_solution_rate": round(total["pose_wrong"] / total["pose_frames"], 4) if total["pose_frames"] else None,
    }


_COUNTS = (
    "moving_steps",
    "wrong_way_steps",
    "wrong_way_from_flip",
    "wrong_way_episodes",
    "flip_episodes",
    "pose_frames",
    "pose_wrong",
)


def bench_landing(
    scenario_name: str,
    runs: int,
    seed: int,
    jobs: int | None = None,
    config_path: str | None = None,
    pad: str | None = None,
    policy: str = "angles",
) -> dict[str, Any]:
    """Run the bench and return the JSON summary (see module docstring). ``pad``: fly this pad
    of the config instead of the scenario's; ``policy``: ``angles`` or ``pose`` (the baseline)."""
    with_pad(get_scenario(scenario_name), pad, load_config(config_path))  # fail fast on a bad name or pad
    if policy not in POLICIES:
        raise ValueError(f"policy {policy!r}: expected one of {', '.join(POLICIES)}")
    jobs = max(1, min(jobs or os.cpu_count() or 1, runs))
    seeds = [seed + i for i in range(runs)]
    wall0 = time.perf_counter()
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as ex:
        results = list(
            ex.map(_run_one, [scenario_name] * runs, seeds, [config_path] * runs, [pad] * runs, [policy] * runs)
        )
    wall = time.perf_counter() - wall0
    sim_total = sum(r["time_s"] for r in results)
    per_run = [r["time_s"] / r["wall_s"] for r in results if r.get("wall_s")]
    stats = landing_stats(results)
    return {
        "scenario": scenario_name,
        "pad": pad or get_scenario(scenario_name).pad,
        "policy": policy,
        "runs": runs,
        "seed": seed,
        "jobs": jobs,
        "successes": stats.pop("successes"),
        "error_m": stats.pop("error_m"),
        "time_s": stats.pop("time_s"),
        "sim_speedup": round(sim_total / wall, 2) if wall > 0 else None,
        "sim_speedup_per_run": round(statistics.median(per_run), 2) if per_run else None,
        "wall_s": round(wall, 1),
        **stats,
    }
