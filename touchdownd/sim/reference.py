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
pass through every mode of the policy. Logs are gzipped (level 9, no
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

RUNS: tuple[tuple[str, int], ...] = (("demo", 1), ("antagonistic", 3), ("ir-passive", 2))
DIR = Path(__file__).resolve().parents[2] / "tests" / "reference"


def path_of(scenario: str, seed: int, directory: Path = DIR) -> Path:
    return directory / f"{scenario}-seed{seed}.jsonl.gz"


def regenerate(directory: Path = DIR) -> list[dict[str, Any]]:
    """Fly every reference run again and replace its log; returns what each did."""
    directory.mkdir(parents=True, exist_ok=True)
    out = []
    for scenario, seed in RUNS:
        with tempfile.TemporaryDirectory() as tmp:
            res = run(get_scenario(scenario), seed, load_config(), out_dir=Path(tmp))
            dest = path_of(scenario, seed, directory)
            with (Path(tmp) / "flight.jsonl").open("rb") as src, dest.open("wb") as raw:
                with gzip.GzipFile(filename="", mode="wb", fileobj=raw, compresslevel=9, mtime=0) as gz:
                    shutil.copyfileobj(src, gz)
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


def check(directory: Path = DIR) -> list[dict[str, Any]]:
    """Replay every reference log with the current code and configuration."""
    out = []
    for scenario, seed in RUNS:
        p = path_of(scenario, seed, directory)
        if not p.exists():
            raise FileNotFoundError(f"{p}: missing reference log (make reference-logs)")
        summary = replay(p, scenario_config(load_config(), get_scenario(scenario)))
        out.append({**summary, "log": p.name})
    return out
