"""Process replay in CI: the reference flight logs through today's policy.

A failure here means the policy now commands something else on the same
observations. If that is intended, run ``make reference-logs`` and say so in
the commit; if not, it is a regression.
"""

from __future__ import annotations

import gzip
import json
import re
import shutil

import pytest

from touchdownd.sim import reference


@pytest.mark.parametrize("scenario,seed", reference.RUNS)
def test_a_reference_log_replays_to_the_same_commands(scenario, seed):
    p = reference.path_of(scenario, seed)
    assert p.exists(), f"{p} missing: run make reference-logs"
    (res,) = [r for r in reference.check() if r["log"] == p.name]
    assert res["commands"] > 500
    assert res["identical"], res["first_differences"] if "first_differences" in res else res


def test_a_changed_command_in_a_reference_log_is_caught(tmp_path):
    """The replay can fail: alter one recorded command and it is reported."""
    scenario, seed = reference.RUNS[0]
    with gzip.open(reference.path_of(scenario, seed), "rt") as f:
        lines = f.read().splitlines()
    k = next(i for i, line in enumerate(lines) if '"type":"command"' in line and '"mode":"approach"' in line)
    lines[k] = re.sub(r'"forward_m_s":[-0-9.e]+', '"forward_m_s":1.234', lines[k])
    for s2, n in reference.RUNS[1:]:
        shutil.copy(reference.path_of(s2, n), reference.path_of(s2, n, tmp_path))
    with gzip.open(reference.path_of(scenario, seed, tmp_path), "wt") as f:
        f.write("\n".join(lines) + "\n")
    results = {r["log"]: r for r in reference.check(tmp_path)}
    res = results[reference.path_of(scenario, seed).name]
    assert not res["identical"] and res["differing"] == 1


def _replay_altered(tmp_path, name: str, lines: list[str]) -> dict:
    """Replay reference log ``name`` (seed 0) altered to ``lines``, beside the others unaltered."""
    for s2, n in reference.RUNS:
        if s2 != name:
            shutil.copy(reference.path_of(s2, n), reference.path_of(s2, n, tmp_path))
    with gzip.open(reference.path_of(name, 0, tmp_path), "wt") as f:
        f.write("\n".join(lines) + "\n")
    return {r["log"]: r for r in reference.check(tmp_path)}[reference.path_of(name, 0).name]


def test_a_changed_verdict_in_the_unmarked_reference_log_is_caught(tmp_path):
    """The unmarked log's ticks carry what the policy read: lower the geometric check's site
    safety at the tick that committed and the replay does not commit: it shifts to the level
    ground the same tick says the map held (the site shift, issue 28)."""
    name = "unmarked-box"
    assert (name, 0) in reference.RUNS
    with gzip.open(reference.path_of(name, 0), "rt") as f:
        lines = f.read().splitlines()
    k = next(i for i, line in enumerate(lines) if '"type":"command"' in line and '"mode":"commit"' in line)
    j = max(i for i in range(k) if '"type":"terrain_inputs"' in lines[i])
    assert '"site_safety":' in lines[j]
    lines[j] = re.sub(r'"site_safety":[-0-9.e]+', '"site_safety":0.1', lines[j])
    res = _replay_altered(tmp_path, name, lines)
    assert not res["identical"]
    assert res["first_differences"][0]["mode"] == "commit"
    assert '"shifts_ne_m":[[' in lines[j]  # the map offered level ground at that tick
    assert res["first_differences"][0]["differences"]["mode"] == ("commit", "site_shift")


def test_a_flipped_pose_in_the_pose_baseline_log_is_caught(tmp_path):
    """The pose baseline's ticks carry the pose inputs it read: mirror one approach tick's pose
    (what a solution flip does) and the replay commands the other way."""
    name = "close-pose"
    assert (name, 0) in reference.RUNS
    with gzip.open(reference.path_of(name, 0), "rt") as f:
        lines = f.read().splitlines()
    k = next(
        i
        for i, line in enumerate(lines)
        if '"type":"command"' in line and '"mode":"approach"' in line and '"forward_m_s":0.0,' not in line
    )
    j = max(i for i in range(k) if '"type":"pose_inputs"' in lines[i])
    rec = json.loads(lines[j])
    rec["pose"]["forward_m"], rec["pose"]["right_m"] = -rec["pose"]["forward_m"], -rec["pose"]["right_m"]
    lines[j] = json.dumps(rec, separators=(",", ":"))
    res = _replay_altered(tmp_path, name, lines)
    assert not res["identical"] and res["differing"] >= 1
    first = res["first_differences"][0]
    assert first["mode"] == "approach" and "forward_m_s" in first["differences"]
