"""The SITL tests' one way to find a SITL binary and fly ``sitl/run-*.sh``: the skip marks (a binary
through ``ARDUPILOT_SITL`` / ``PX4_SITL`` or PATH; neither is on any registry) and one flight's JSON
summary (``fly``)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

SITL = Path(__file__).parents[1] / "sitl"
ARDUPILOT_SCRIPT = SITL / "run-ardupilot.sh"
PX4_SCRIPT = SITL / "run-px4.sh"


def _executable(path: str | None) -> str | None:
    return path if path and os.access(path, os.X_OK) else None


def ardupilot_binary() -> str | None:
    """``ARDUPILOT_SITL``, else ``arducopter`` on PATH, if executable."""
    return _executable(os.environ.get("ARDUPILOT_SITL") or shutil.which("arducopter"))


def px4_binary() -> str | None:
    """``PX4_SITL`` (the build directory build/px4_sitl_default or its bin/px4), else ``px4`` on PATH."""
    b = os.environ.get("PX4_SITL") or shutil.which("px4")
    if b and os.path.isdir(b):
        b = os.path.join(b, "bin", "px4")
    return _executable(b)


NEEDS_ARDUPILOT = pytest.mark.skipif(
    ardupilot_binary() is None,
    reason="no ArduPilot SITL binary: set ARDUPILOT_SITL or put arducopter on PATH (not on any registry)",
)
NEEDS_PX4 = pytest.mark.skipif(
    px4_binary() is None,
    reason="no PX4 SITL binary: set PX4_SITL to build/px4_sitl_default (make px4_sitl sihsim_quadx) "
    "or put px4 on PATH (not on any registry)",
)


def summary_of(stdout: str, stderr: str = "") -> dict:
    """The JSON summary a ``run-*.sh`` flight printed (from its first "{"); the end of ``stderr`` when none."""
    out = stdout[stdout.find("{") :]
    assert out, stderr[-3000:] or "no JSON summary"
    return json.loads(out)


def fly(script: Path, *args: str) -> dict:
    """One flight's JSON summary with its ``returncode``; with ``TOUCHDOWND_SITL_RECORDS`` set (a
    folder), also kept there as ``<test name>.json`` (docs/records/px4-2026-12-25/ came so)."""
    r = subprocess.run([str(script), *args], capture_output=True, text=True, timeout=900)
    summary = summary_of(r.stdout, r.stderr)
    summary["returncode"] = r.returncode
    keep = os.environ.get("TOUCHDOWND_SITL_RECORDS")
    if keep:
        name = os.environ.get("PYTEST_CURRENT_TEST", "run").split("::")[-1].split(" ")[0]
        Path(keep).mkdir(parents=True, exist_ok=True)
        (Path(keep) / f"{name}.json").write_text(json.dumps({"args": list(args), **summary}, indent=2) + "\n")
    return summary
