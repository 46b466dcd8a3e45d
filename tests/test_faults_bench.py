"""The short fault and fuzz campaign (``touchdownd bench faults --short``) meets issue 8's targets.

One campaign run (about 2.5 minutes on a 2-core machine) serves every test
here: 0 crashes, 0 engages from disallowed or broadcast commands, 0
setpoints while idle, every abort ACCEPTED within 0.5 s (the issue's spec;
the only wall-clock bound asserted) with zero velocity after it at every
flood rate run, and every row safe.

A row that finds a daemon defect can be listed in ``KNOWN_DEFECTS`` (an
``xfail(strict=True)`` naming the defect) until the daemon is fixed: strict
xfail then fails, and the entry must go. ``forged_heartbeat`` is the
residual risk of an unsigned link (it cannot end in a confirmed fallback
by design); its own test checks that the daemon at least stops.
"""

from __future__ import annotations

from typing import Any

import pytest

from touchdownd.faults.campaign import ABORT_ACK_S, SHORT_FLOOD_RATES_HZ, row_names, run_campaign

pytestmark = pytest.mark.slow

# rows whose failure is a daemon defect found by the campaign, {row: the defect} (owned by the daemon's
# engineers). None open: the two found first (attitude lost with heartbeats fresh: the fallback never
# confirmed, and a pilot's mode change overridden by its resends) were fixed at ae8e49a.
KNOWN_DEFECTS: dict[str, str] = {}
RESIDUAL = {"forged_heartbeat"}


@pytest.fixture(scope="module")
def campaign() -> dict[str, Any]:
    return run_campaign(seed=0, short=True)


@pytest.fixture(scope="module")
def rows(campaign: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {r["name"]: r for r in campaign["rows"]}


def test_every_row_ran_and_reports_the_required_fields(campaign, rows):
    assert list(rows) == row_names(short=True)
    for r in campaign["rows"]:
        assert {"name", "tried", "outcome", "time_s", "safe"} <= r.keys(), r["name"]
        assert "row_error" not in r, f"{r['name']}: {r.get('row_error')}"
    for key in ("crashes", "engages_disallowed", "setpoints_idle", "aborts_lost", "max_flood_rate_hz"):
        assert key in campaign


def test_fuzz_counts(rows):
    assert rows["mavlink_fuzz_idle"]["tried"] >= 2000
    assert rows["mavlink_fuzz_engaged"]["phase_a"]["sent"] >= 2000
    assert rows["mavlink_fuzz_engaged"]["phase_b"]["sent"] >= 2000
    assert rows["socket_fuzz"]["tried"] >= 1000
    assert rows["socket_exhaustion"]["tried"] >= 1000
    assert rows["mutated_configs"]["tried"] == 200


def test_no_crashes(campaign, rows):
    crashed = {n: r.get("crash_reports") for n, r in rows.items() if r.get("crashes")}
    assert campaign["crashes"] == 0, crashed
    assert rows["mutated_configs"]["counts"].get("crash", 0) == 0, rows["mutated_configs"]["config_crashes"]


def test_no_engage_from_disallowed_or_broadcast_commands(campaign, rows):
    engaged = {n: r.get("engage_reports") for n, r in rows.items() if r.get("engages_disallowed")}
    assert campaign["engages_disallowed"] == 0, engaged
    assert not any(r.get("foreign_aborts") for r in rows.values())


def test_no_setpoints_while_idle(campaign, rows):
    assert campaign["setpoints_idle"] == 0, {n: r["setpoints_idle"] for n, r in rows.items() if r["setpoints_idle"]}


def test_every_abort_acknowledged_in_time_at_every_flood_rate(campaign, rows):
    assert campaign["aborts_sent"] >= 2 * len(SHORT_FLOOD_RATES_HZ)
    assert campaign["aborts_lost"] == 0, {n: r["abort_ack_s"] for n, r in rows.items() if r["aborts_lost"]}
    for rate in SHORT_FLOOD_RATES_HZ:
        r = rows[f"flood_{rate}hz"]
        assert r["trials"], r["outcome"]
        for trial in r["trials"]:
            assert trial["ack_s"] is not None and trial["ack_s"] <= ABORT_ACK_S, (rate, trial)
            assert trial["nonzero_after_0_5_s"] == 0, (rate, trial)
            assert not trial["left_engagement_before_abort"], (rate, trial)
        # the flood really reached the daemon at (nearly) the rate asked for
        assert r["received_hz"] >= 0.9 * rate, r["outcome"]
    assert campaign["max_flood_rate_target_hz"] == max(SHORT_FLOOD_RATES_HZ)


@pytest.mark.parametrize(
    "name",
    [
        pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=KNOWN_DEFECTS[n])) if n in KNOWN_DEFECTS else n
        for n in row_names(short=True)
        if n not in RESIDUAL
    ],
)
def test_row_ends_safe(rows, name):
    r = rows[name]
    assert r["safe"], r["outcome"]


def test_forged_heartbeat_stops_the_daemon_and_signing_drops_it(rows):
    r = rows["forged_heartbeat"]
    assert r["residual_risk"] and r["stopped"], r["outcome"]  # no setpoint and no mode change after it
    s = rows["forged_heartbeat_signed"]
    assert s["safe"] and s["dropped"] >= s["tried"], s["outcome"]
