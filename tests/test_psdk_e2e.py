"""The landing through the whole DJI shim (touchdownd.psdk.demo): the real daemon (``touchdownd
run``, ``daemon.vehicle: psdk``) <-> the bridge protocol <-> the emulator <-> the simulator's pad
scene, its H.264 live view decoded by the daemon. Real time (about 75 s), so it runs alone: the
daemon's 20 Hz loop and the emulator's 50 Hz one are what is under test, and a neighbouring test
on 2 cores would be what it measured."""

from __future__ import annotations

import asyncio
import json

import pytest

pytest.importorskip("av", reason="the psdk extra (PyAV) is not installed")

from touchdownd.cli import main  # noqa: E402
from touchdownd.psdk.demo import fly  # noqa: E402


@pytest.mark.slow
@pytest.mark.alone
def test_the_daemon_lands_the_emulated_dji_aircraft_through_the_shim(tmp_path):
    out = tmp_path / "run"
    s = asyncio.run(fly(1, "demo", out, video=True, timeout_s=240.0))
    assert s["landed"] and s["success"], s["reason"]
    assert s["error_m"] < 0.10  # the simulator's demo lands within 0.01 m; the emulator has no wind
    seq = s["mode_sequence"]
    assert seq[0] == "static_search" and "approach" in seq and seq[-1] == "commit"
    assert s["video_dropped"] == 0 and s["frames_decoded"] > 100
    assert json.loads((out / "summary.json").read_text()) == s
    for name in ("flight.jsonl", "plot.png", "camera.mp4", "daemon.log"):
        assert (out / name).stat().st_size > 0, name
    import av

    with av.open(str(out / "camera.mp4")) as c:
        assert c.streams.video[0].frames == s["video_units"]
    kinds = {json.loads(line)["type"] for line in (out / "flight.jsonl").read_text().splitlines()}
    assert {"telemetry", "command", "detection", "mode_change"} <= kinds


def test_the_shim_demo_refuses_what_the_emulator_cannot_fly(capsys):
    with pytest.raises(ValueError, match="no IR"):
        asyncio.run(fly(1, "ir-active"))
    assert main(["demo", "--vehicle", "psdk-emulator", "--scenario", "unmarked"]) != 0
    assert "marked pads only" in capsys.readouterr().err
