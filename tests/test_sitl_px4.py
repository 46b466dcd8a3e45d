"""Real PX4 SITL (SIH quadrotor, ``sitl/run-px4.sh``), where the binary exists: a landing from 15 m out,
facing away, through PX4's precision landing; a pilot takeover; the ground station's abort; the daemon
killed mid-flight. Each flight takes about 2 minutes.

``PX4_SITL``: the build directory (build/px4_sitl_default) or its bin/px4; else ``px4`` on PATH.
Skipped, saying so, without one (PX4 is on no registry: ``make px4_sitl sihsim_quadx`` builds it).
The landing is judged by SIH's ground truth (``touchdownd.sitl.truth``), not PX4's estimate.
"""

from __future__ import annotations

import pytest
from sitlrun import NEEDS_PX4, PX4_SCRIPT, SITL, fly

PARAMS = SITL / "px4-touchdownd.params"

pytestmark = [pytest.mark.slow, NEEDS_PX4]


def _run(*args: str) -> dict:
    return fly(PX4_SCRIPT, *args)


def _param(name: str) -> float:
    for line in PARAMS.read_text().splitlines():
        parts = line.split("#")[0].split()
        if len(parts) >= 2 and parts[0] == name:
            return float(parts[1])
    raise KeyError(name)


def test_px4_sitl_precland_landing_from_15_m_facing_away_within_0_3_m():
    """Seed 1: PX4 faces north at home, the pad 15 m south (behind it); touchdownd takes OFFBOARD, flies
    there and commits to PX4's PRECLAND on its landing_target_estimator's estimate of the pad, which
    sets down within 0.3 m of the pad's centre (SIH's truth)."""
    s = _run("--seed", "1", "--pad-north", "-15", "--commit", "precland")
    assert s["landed"] and s["committed"] and s["error_m"] <= 0.3, s
    assert s["mode_sequence"][-2:] == ["commit", "landed"], s
    p = s["precland"]
    assert p["used"] and p["estimates_echoed"] > 0 and p["landing_targets_sent"] > 0, s
    assert any("commit: PRECLAND" in t for t in p["touchdownd_texts"]), s


def test_px4_sitl_pilot_takeover_stops_setpoints_within_half_a_second():
    s = _run("--seed", "2", "--pad-north", "-15", "--pilot-takeover-s", "20")
    t = s["pilot_takeover"]
    assert t["ok"] and t["setpoints_after_takeover_s"] <= 0.5 and t["log_reason"] == "aborted: pilot", s
    assert t["mode_after"] == "HOLD", s


def test_px4_sitl_abort_from_the_ground_station_ends_in_hold_confirmed_by_px4():
    s = _run("--seed", "3", "--pad-north", "-15", "--abort-s", "20")
    a = s["abort"]
    assert a["ok"] and a["mode_after"] == "HOLD", s  # PX4's own mode, as its heartbeat says
    assert any("released (HOLD confirmed)" in t for t in a["statustext"]), s


def test_px4_sitl_daemon_killed_mid_approach_px4_holds_within_offboard_loss_time_plus_1_s():
    s = _run("--seed", "4", "--pad-north", "-15", "--kill-daemon-s", "20")
    k = s["daemon_killed"]
    assert k["ok"] and k["fallback_after_s"] is not None, s
    assert k["fallback_after_s"] <= _param("COM_OF_LOSS_T") + 1.0, s
