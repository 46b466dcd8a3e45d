"""Closed-loop landings in the simulator, one or two seeds per scenario (marked slow).

The full benchmark numbers come from ``touchdownd bench landing``; these
runs check that each scenario still lands end to end, through the same
worker subprocess, policy and vehicle model, and that the run folder of the
demo is complete.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from touchdownd.config import CONFIG_DIR
from touchdownd.flightlog import read_log
from touchdownd.sim.runner import run
from touchdownd.sim.scenarios import get_scenario

pytestmark = pytest.mark.slow

ANTAGONISTIC_SEED = 0


@pytest.mark.parametrize(
    "scenario,seed,max_error_m",
    [
        ("nominal", 16, 0.10),
        ("windy", 16, 0.5),
        ("ir-active", 0, 0.5),
        ("ir-passive", 0, 0.5),
        ("fixed-lens", 0, 0.1),  # the 62 deg 1080p rig, 21 m away
        ("fixed-lens", 3, 0.1),  # the 81 deg rig, 40 m away, 25 m up: the pad ~26 px wide at the start
    ],
)
def test_scenario_lands(cfg, scenario, seed, max_error_m):
    res = run(get_scenario(scenario), seed, cfg)
    assert res.success, res.reason
    assert res.error_m is not None and res.error_m <= max_error_m
    seq = res.mode_sequence
    assert seq[0] == "static_search" and seq[-2:] == ["commit", "landed"]
    for required in ("approach", "yaw_alignment", "horizontal_alignment", "descent"):
        assert required in seq


def test_pan_scan_finds_a_pad_on_the_left_and_the_vehicle_turns_the_short_way(cfg):
    """close seed 26: the pad is off the left of the nose; the source's clockwise spin found it after 24 s."""
    res = run(get_scenario("close"), 26, cfg)
    assert res.success, res.reason
    seq = res.mode_sequence
    assert seq[:3] == ["static_search", "aim_camera", "aim_drone"]  # found in the pan scan, before any sweep
    assert "search_down" not in seq and res.time_s < 50.0


def test_stepped_sweeps_find_a_small_pad_under_a_long_exposure(cfg):
    """windy seed 39: 27 m away, 1/125 s. At zoom 1.86 (800x600) smoothly swept, its pad was inside 166
    frames and decoded in none (timeout after 600 s); at zoom 1 (full resolution) the 30 deg/s tilt
    smears its 53 px pad by 7 px (485 frames in view, none decoded). The stepped sweeps (slowed after a
    turn without the pad) have still frames, and decode it."""
    res = run(get_scenario("windy"), 39, cfg)
    assert res.success, res.reason
    swept = [res.in_view.get(m, [0, 0]) for m in ("search_down", "search_up")]
    assert sum(hits for _, hits in swept) > 0  # found by a sweep, not by luck in the static search
    assert res.mode_sequence[-2:] == ["commit", "landed"]


def test_antagonistic_recovers_through_loss_modes(cfg):
    res = run(get_scenario("antagonistic"), ANTAGONISTIC_SEED, cfg)
    assert res.success, res.reason
    assert res.error_m is not None and res.error_m <= 0.5
    assert any(m in res.mode_sequence for m in ("zoom_out_1", "zoom_out_2", "ascent"))


def test_bad_frames_are_dropped_counted_and_the_landing_goes_on(cfg, caplog):
    res = run(get_scenario("bad-frames"), 4, cfg)
    assert res.success, res.reason
    assert res.frames_dropped > 10
    assert any("dropped frame" in r.getMessage() for r in caplog.records)


def test_runs_are_repeatable(cfg):
    a = run(get_scenario("ir-active"), 5, cfg)
    b = run(get_scenario("ir-active"), 5, cfg)
    assert (a.error_m, a.time_s, a.mode_sequence) == (b.error_m, b.time_s, b.mode_sequence)


def test_demo_cli_writes_a_complete_run_folder(tmp_path: Path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "touchdownd.cli", "demo", "--out", str(out), "--no-video"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[-1] == str(out.resolve())  # the last line is the run folder
    assert any("-> aim_camera" in ln for ln in lines)  # live progress per mode change
    summary = json.loads((out / "summary.json").read_text())
    assert summary["landed"] is True and summary["error_m"] <= 0.5
    assert summary["mode_sequence"][-1] == "landed" and summary["time_s"] > 0
    assert (out / "plot.png").stat().st_size > 10_000
    assert (out / "frames.png").stat().st_size > 10_000
    kinds = {r["type"] for r in read_log(out / "flight.jsonl")}
    assert {"meta", "telemetry", "detection", "observation", "command", "mode_change"} <= kinds
    # replay: the recorded observations through the policy reproduce every command
    rp = subprocess.run(
        [sys.executable, "-m", "touchdownd.cli", "replay", str(out / "flight.jsonl")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert rp.returncode == 0, rp.stdout + rp.stderr
    rs = json.loads(rp.stdout)
    assert rs["identical"] and rs["commands"] > 1000 and rs["differing"] == 0
    # ... and a changed gain is reported, command by command
    cfg2 = tmp_path / "changed.yaml"
    default = CONFIG_DIR / "default.yaml"
    cfg2.write_text(f"include: [{default}]\npolicy: {{approach: {{forward_gain: 1.0}}}}\n")
    rp = subprocess.run(
        [sys.executable, "-m", "touchdownd.cli", "--config", str(cfg2), "replay", str(out / "flight.jsonl")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    rs = json.loads(rp.stdout)
    assert rp.returncode == 1 and not rs["identical"] and rs["differing"] > 0
    first = rs["first_differences"][0]
    assert first["mode"] == "approach" and "forward_m_s" in first["differences"]
