"""Reference flight logs: a few simulated landings kept in the repo and replayed in CI.

openpilot's process replay, for the policy: each log's recorded observations
go through today's policy and configuration (``touchdownd.replay``), and any
command that differs from the recorded one fails the test
(``tests/test_reference_logs.py``). A change of behaviour is then never
silent: when it is intended, regenerate the logs with one command,
``make reference-logs`` (``touchdownd reference --regenerate``), and say so in
the commit.

The runs: the demo landing, an antagonistic one (pad hidden and moved, six
zoom outs) and a passive-IR one (camera switch, blind commit): together they
pass through every mode of the policy. And one of the unmarked-ground policy
(``UNMARKED_RUNS``): the synthetic box world (``box_terrain``), the rendered
labels as the classifier, one candidate approached, descended to, checked
and committed (the survey and the shipped model are not in the repo's tests). And one of the
pose-based baseline (``POSE_RUNS``: ``close`` seed 0 with ``policy="pose"``), whose ticks carry
the pose inputs it read. Logs are gzipped (level 9, no
timestamp in the header, so regenerating unchanged code gives the same
bytes).
"""

from __future__ import annotations

import gzip
import shutil
import tempfile
from pathlib import Path
from typing import Any

from touchdownd.config import load_config
from touchdownd.replay import replay
from touchdownd.sim.runner import run, scenario_config
from touchdownd.sim.scenarios import get_scenario

RUNS: tuple[tuple[str, int], ...] = (
    ("demo", 1),
    ("antagonistic", 3),
    ("ir-passive", 2),
    ("unmarked-box", 0),
    ("close-pose", 0),
)
UNMARKED_RUNS = {"unmarked-box"}
POSE_RUNS = {"close-pose": "close"}  # the pose-based baseline's reference run: its scenario
# the unmarked reference run: from 35 m away and 20 m up over the box world (as tests/test_sim_unmarked)
UNMARKED_START = (60.0, -90.0, 120.0, 0.0, -40.0)
DIR = Path(__file__).resolve().parents[2] / "tests" / "reference"


def path_of(scenario: str, seed: int, directory: Path = DIR) -> Path:
    return directory / f"{scenario}-seed{seed}.jsonl.gz"


def regenerate(directory: Path = DIR) -> list[dict[str, Any]]:
    """Fly every reference run again and replace its log; returns what each did."""
    directory.mkdir(parents=True, exist_ok=True)
    out = []
    for scenario, seed in RUNS:
        with tempfile.TemporaryDirectory() as tmp:
            dest = path_of(scenario, seed, directory)
            if scenario in UNMARKED_RUNS:
                u = _unmarked(seed, Path(tmp))
                _gzip(Path(tmp) / "flight.jsonl", dest)
                out.append({"log": dest.name, "outcome": u.outcome, "time_s": u.time_s, "bytes": dest.stat().st_size})
                continue
            if scenario in POSE_RUNS:
                res = run(get_scenario(POSE_RUNS[scenario]), seed, load_config(), out_dir=Path(tmp), policy="pose")
            else:
                res = run(get_scenario(scenario), seed, load_config(), out_dir=Path(tmp))
            _gzip(Path(tmp) / "flight.jsonl", dest)
        out.append(
            {
                "log": dest.name,
                "landed": res.landed,
                "error_m": res.error_m,
                "time_s": res.time_s,
                "bytes": dest.stat().st_size,
            }
        )
    return out


def _gzip(src_path: Path, dest: Path) -> None:
    with src_path.open("rb") as src, dest.open("wb") as raw:
        with gzip.GzipFile(filename="", mode="wb", fileobj=raw, compresslevel=9, mtime=0) as gz:
            shutil.copyfileobj(src, gz)


def _unmarked(seed: int, out_dir: Path) -> Any:
    from touchdownd.sim.terrain_world import TerrainWorld, box_terrain
    from touchdownd.sim.unmarked import UnmarkedStart, run_unmarked

    world = TerrainWorld(box_terrain(120.0))
    return run_unmarked(
        world, load_config(), UnmarkedStart(*UNMARKED_START), seed=seed, time_limit_s=150.0, out_dir=out_dir
    )


def check(directory: Path = DIR) -> list[dict[str, Any]]:
    """Replay every reference log with the current code and configuration."""
    out = []
    for scenario, seed in RUNS:
        p = path_of(scenario, seed, directory)
        if not p.exists():
            raise FileNotFoundError(f"{p}: missing reference log (make reference-logs)")
        if scenario in UNMARKED_RUNS:
            cfg = load_config()
        else:
            cfg = scenario_config(load_config(), get_scenario(POSE_RUNS.get(scenario, scenario)))
        summary = replay(p, cfg)
        out.append({**summary, "log": p.name})
    return out
