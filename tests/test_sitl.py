"""Real ArduPilot SITL (where the binary exists): a landing, and a pilot takeover."""

from __future__ import annotations

from pathlib import Path

import pytest
from sitlrun import ARDUPILOT_SCRIPT, NEEDS_ARDUPILOT, fly

pytestmark = [pytest.mark.slow, NEEDS_ARDUPILOT]


def _run(*args: str) -> dict:
    return fly(ARDUPILOT_SCRIPT, *args)


def test_sitl_landing_within_0_3_m():
    s = _run()
    assert s["landed"] and s["committed"] and s["error_m"] <= 0.3, s
    assert s["mode_sequence"][-2:] == ["commit", "landed"], s


def test_sitl_pilot_takeover_stops_setpoints_within_half_a_second():
    s = _run("--pilot-takeover-s", "15")
    t = s["pilot_takeover"]
    assert t["ok"] and t["setpoints_after_takeover_s"] <= 0.5 and t["log_reason"] == "aborted: pilot", s


def test_sitl_precland_landing_within_0_3_m_through_ardupilot_precision_landing():
    """``--commit precland``: LAND steered by LANDING_TARGET. That ArduPilot used them shows in its
    STATUSTEXT ("PrecLand: Target Found" / "Init Complete") and in its dataflash log (PL records with
    the target acquired during the final LAND)."""
    s = _run("--commit", "precland")
    assert s["landed"] and s["committed"] and s["error_m"] <= 0.3, s
    assert s["mode_sequence"][-2:] == ["commit", "landed"], s
    p = s["precland"]
    assert any("precision landing" in t for t in p["touchdownd_texts"]), s  # not the plain-LAND fallback
    assert p["landing_targets_sent"] > 0 and p["used"], s
    assert p["pl_log"]["acquired_fraction"] >= 0.5, s
    assert not any("Frame not supported" in t for t in p["autopilot_texts"]), s


def test_sitl_fixed_62_deg_camera_from_30_m_facing_away_lands_within_0_3_m():
    """Issue 9's flight: a fixed 62 deg 1080p camera (no zoom) streamed at full resolution,
    the pad 30 m behind the vehicle at 15 m up, the camera not aimed before the hand-over."""
    s = _run("--camera", "fixed-62-1080p", "--zoom", "1", "--pad-north", "-30", "--no-aim")
    assert s["landed"] and s["committed"] and s["error_m"] <= 0.3, s
    assert s["mode_sequence"][-2:] == ["commit", "landed"], s
    assert s["mjpeg_latency_ms"]["count"] > 0, s


SURVEY = Path(__file__).parents[1].parent / "shared" / "terrain"
# a parking lot between rows of trees in the Autzen survey: SITL's flat ground there is the
# survey's within +0.7/-0.5 m over 60 m around home, nothing within it above 10 m (sitl/README.md)
HOME_CRS = "635975.2,851841.1"


@pytest.mark.skipif(not (SURVEY / "autzen-2010-train.laz").is_file(), reason=f"no survey at {SURVEY}")
def test_sitl_unmarked_landing_on_ground_labelled_safe():
    """``--terrain``: the bridge renders the Autzen survey from SITL's pose; touchdownd, engaged
    with NAV_LAND param3 -1 20 m up and 30 m from home, searches, checks and commits; SITL sets
    down on ground the survey labels safe."""
    s = _run(*TERRAIN_ARGS)
    assert s["landed"] and s["committed"], s
    assert s["touchdown"]["label_safe"], s
    assert s["mode_sequence"][-2:] == ["commit", "landed"], s
    assert s["candidates_picked"] >= 1, s


TERRAIN_ARGS = (
    "--terrain",
    "--survey",
    str(SURVEY / "autzen-2010-train.laz"),
    "--ortho",
    str(SURVEY / "autzen-2010-ortho-train.jpg"),
    "--ortho-world",
    str(SURVEY / "autzen-2010-ortho-train.wld"),
    "--water",
    str(Path(__file__).parents[1] / "data" / "autzen-2010-water.geojson"),
    "--home-crs",
    HOME_CRS,
    "--alt",
    "20",
    "--start-north",
    "-20",
    "--start-east",
    "22",
    "--timeout",
    "600",
)
