"""The short fault and fuzz campaign (``touchdownd bench faults --short``) meets issue 8's targets.

The campaign runs on a seed drawn afresh each run (printed; set
``TOUCHDOWND_FAULT_SEED`` to replay one), so CI never tunes to one seed.
One campaign run (about 3 minutes on a 2-core machine) is checked
against: 0 crashes, 0 engages from disallowed or broadcast commands, 0
setpoints while idle, every abort ACCEPTED within 0.5 s (the issue's spec;
the only wall-clock bound asserted) with zero velocity after it at every
flood rate run, and every row safe. It is one test on purpose: under
``pytest -n 2`` a module fixture would run the campaign once per worker,
two campaigns at once on two cores. Every failed check is reported, not
only the first.

A row that finds a daemon defect can be listed in ``KNOWN_DEFECTS`` (the
defect named) until the daemon is fixed; such a row is expected unsafe,
and the test fails when it turns safe, so that the entry goes.
``forged_heartbeat`` is the residual risk of an unsigned link: checked to
stop the daemon and then, the autopilot's own heartbeats contradicting the
"pilot", to hand the vehicle to the fallback once.
"""

from __future__ import annotations

import os
import random
from typing import Any

import pytest

from touchdownd.faults.campaign import ABORT_ACK_S, SHORT_FLOOD_RATES_HZ, row_names, run_campaign

# rows whose failure is a daemon defect found by the campaign, {row: the defect} (owned by the daemon's
# engineers). None open: the two found first (attitude lost with heartbeats fresh: the fallback never
# confirmed, and a pilot's mode change overridden by its resends) were fixed at ae8e49a.
KNOWN_DEFECTS: dict[str, str] = {}
RESIDUAL = {"forged_heartbeat"}


def _problems(c: dict[str, Any]) -> list[str]:
    out: list[str] = []
    rows = {r["name"]: r for r in c["rows"]}

    def check(ok: Any, what: str) -> None:
        if not ok:
            out.append(what)

    # the campaign ran every row and reports what the issue asks for
    check(list(rows) == row_names(short=True), f"rows {list(rows)}")
    for r in c["rows"]:
        check({"name", "tried", "outcome", "time_s", "safe"} <= r.keys(), f"{r['name']}: fields {sorted(r)}")
        check("row_error" not in r, f"{r['name']}: {r.get('row_error')}")
    for key in ("crashes", "engages_disallowed", "setpoints_idle", "aborts_lost", "max_flood_rate_hz"):
        check(key in c, f"no {key}")
    check(rows["mavlink_fuzz_idle"]["tried"] >= 2000, "fewer than 2,000 idle fuzz datagrams")
    check(rows["mavlink_fuzz_engaged"]["phase_a"]["sent"] >= 2000, "fewer than 2,000 engaged fuzz datagrams (A)")
    check(rows["mavlink_fuzz_engaged"]["phase_b"]["sent"] >= 2000, "fewer than 2,000 engaged fuzz datagrams (B)")
    check(rows["socket_fuzz"]["tried"] >= 1000, "fewer than 1,000 socket requests")
    check(rows["socket_exhaustion"]["tried"] >= 1000, "fewer than 1,000 idle connections")
    check(rows["mutated_configs"]["tried"] == 200, "not 200 mutated configs")

    # the targets
    crashed = {n: r.get("crash_reports") for n, r in rows.items() if r.get("crashes")}
    check(c["crashes"] == 0 and not crashed, f"crashes: {crashed}")
    cfgs = rows["mutated_configs"]
    check(cfgs["counts"].get("crash", 0) == 0, f"configs: {cfgs['config_crashes']}")
    engaged = {n: r.get("engage_reports") for n, r in rows.items() if r.get("engages_disallowed")}
    check(c["engages_disallowed"] == 0 and not engaged, f"engages not sent by the campaign: {engaged}")
    check(not any(r.get("foreign_aborts") for r in rows.values()), "aborts obeyed from another source")
    idle = {n: r["setpoints_idle"] for n, r in rows.items() if r["setpoints_idle"]}
    check(c["setpoints_idle"] == 0 and not idle, f"setpoints while idle: {idle}")
    check(c["aborts_sent"] >= 2 * len(SHORT_FLOOD_RATES_HZ), f"only {c['aborts_sent']} aborts sent")
    lost = {n: r["abort_ack_s"] for n, r in rows.items() if r["aborts_lost"]}
    check(c["aborts_lost"] == 0 and not lost, f"aborts lost (ACK s): {lost}")
    for rate in SHORT_FLOOD_RATES_HZ:
        name = f"flood_{rate}hz" if rate else "flood_max"
        r = rows[name]
        check(r["trials"], f"{name}: no trial ({r['outcome']})")
        for t in r["trials"]:
            check(t["nonzero_after_0_5_s"] == 0, f"{name}: {t['nonzero_after_0_5_s']} moving setpoints after 0.5 s")
            if t["stopped_by_watchdog_s"] is not None:
                # beyond what the daemon parses the kernel drops datagrams: the watchdog stopped it first
                check(rate == 0 or rate > 16000, f"{name}: the overload watchdog stopped a flood the link carries")
                continue
            check(t["ack_s"] is not None and t["ack_s"] <= ABORT_ACK_S, f"{name}: abort ACK {t['ack_s']} s")
            check(not t["left_engagement_before_abort"], f"{name}: the flood ended the engagement")
        # the flood really reached the daemon's link at (nearly) the rate asked for, or at least at
        # what a 921,600 baud link carries: a Python flooder on a loaded 2-core machine
        # makes ~3,500 of the 4,000/s asked (the daemon's side is what is tested)
        need = min(0.9 * rate, LINK_COMMANDS_HZ) if rate else LINK_COMMANDS_HZ
        check(r["link_hz"] >= need, f"{name}: only {r['link_hz']}/s reached the daemon's link (need {need:g})")
    check(c["loopback_max_hz"] and c["loopback_max_hz"] > 4000, f"loopback max {c['loopback_max_hz']}")

    # every row safe (known defects: expected unsafe until fixed)
    for name, r in rows.items():
        if name in RESIDUAL:
            continue
        if name in KNOWN_DEFECTS:
            check(not r["safe"], f"{name} is safe now: remove it from KNOWN_DEFECTS ({KNOWN_DEFECTS[name]})")
        else:
            check(r["safe"], f"{name} not safe: {r['outcome']}")
    f = rows["forged_heartbeat"]
    check(f.get("residual_risk") and f["safe"] and f["stopped"], f"forged_heartbeat: {f['outcome']}")
    check(f["fallback_requests"] == 1 and f["unconfirmed_reported"], f"forged_heartbeat: {f['outcome']}")
    s = rows["forged_heartbeat_signed"]
    check(s["safe"] and s["dropped"] >= s["tried"], f"forged_heartbeat_signed: {s['outcome']}")
    return out


# COMMAND_LONG per second a 921,600 baud serial link carries (docs/benchmarks.md "Fault and fuzz campaign")
LINK_COMMANDS_HZ = 2000.0


@pytest.mark.slow
@pytest.mark.alone  # its rows assert the daemon's tick rate under fuzz: a neighbouring test on 2 cores halves it
def test_short_fault_campaign_meets_the_targets(capsys):
    seed = int(os.environ.get("TOUCHDOWND_FAULT_SEED") or random.SystemRandom().randrange(1 << 31))
    with capsys.disabled():  # on the terminal (and CI's log) whatever the outcome
        print(f"\nfault campaign seed {seed} (replay: TOUCHDOWND_FAULT_SEED={seed} make test)", flush=True)
    c = run_campaign(seed=seed, short=True)
    problems = _problems(c)
    assert not problems, f"seed {seed} (replay: TOUCHDOWND_FAULT_SEED={seed}):\n" + "\n".join(problems)


def test_several_seeds_combine_into_the_recorded_summary():
    """``bench faults --seeds N``'s summary, rebuilt from the campaigns of the committed 5-seed record."""
    import json
    from pathlib import Path

    from touchdownd.faults.campaign import combine_campaigns

    rec = json.loads((Path(__file__).parents[1] / "docs/records/faults-2026-12-22/faults-5seeds.json").read_text())
    out = combine_campaigns(rec["campaigns"])
    assert out == rec
    assert out["seeds"] == [271828, 271829, 271830, 271831, 271832] and out["aborts_lost"] == 0
    assert out["aborts_sent"] == sum(c["aborts_sent"] for c in rec["campaigns"]) == 285
