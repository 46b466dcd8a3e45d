"""Real PX4 SITL (SIH quadrotor), where the binary exists: a landing from 15 m out, facing away.

``PX4_SITL``: the build directory (build/px4_sitl_default) or its bin/px4; else ``px4`` on PATH.
Skipped, saying so, without one (PX4 is on no registry: ``make px4_sitl sihsim_quadx`` builds it).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[1] / "sitl" / "run-px4.sh"


def _binary() -> str | None:
    b = os.environ.get("PX4_SITL") or shutil.which("px4")
    if b and os.path.isdir(b):
        b = os.path.join(b, "bin", "px4")
    return b if b and os.access(b, os.X_OK) else None


pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        _binary() is None,
        reason="no PX4 SITL binary: set PX4_SITL to build/px4_sitl_default (make px4_sitl sihsim_quadx) "
        "or put px4 on PATH (not on any registry)",
    ),
]


def _run(*args: str) -> dict:
    r = subprocess.run([str(SCRIPT), *args], capture_output=True, text=True, timeout=900)
    out = r.stdout[r.stdout.find("{") :]
    assert out, r.stderr[-3000:]
    summary = json.loads(out)
    summary["returncode"] = r.returncode
    return summary


def test_px4_sitl_landing_from_15_m_facing_away_within_0_3_m():
    """Seed 1: PX4 faces north at home, the pad 15 m south (behind it); touchdownd takes OFFBOARD,
    flies there and commits to PX4's LAND, which sets down within 0.3 m of the pad's centre."""
    s = _run("--seed", "1", "--pad-north", "-15")
    assert s["landed"] and s["committed"] and s["error_m"] <= 0.3, s
    assert s["mode_sequence"][-2:] == ["commit", "landed"], s
