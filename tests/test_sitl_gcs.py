"""Real ArduPilot SITL (where the binary exists): the RC-switch engage, and the user's own ground
station through ``sitl/run-ardupilot.sh --gcs PORT`` with the MAVProxy module loaded into it."""

from __future__ import annotations

import json
import math
import os
import subprocess
import time
from pathlib import Path

import pytest
from gcsrig import MiniMavproxy, end_group, install_fake_mp_module
from mavpeer import poll
from sitlrun import ARDUPILOT_SCRIPT, NEEDS_ARDUPILOT, summary_of

from touchdownd.faults.rig import free_udp_port

SCRIPT = ARDUPILOT_SCRIPT

pytestmark = [pytest.mark.slow, NEEDS_ARDUPILOT]


def _summary(stdout: str) -> dict:
    summary = summary_of(stdout)
    print(json.dumps({k: summary.get(k) for k in ("landed", "committed", "error_m", "time_s", "engage")}))
    return summary


def test_sitl_rc_switch_is_refused_from_alt_hold_then_engages_from_loiter_and_lands():
    """``--engage rc --rc-refused-from ALT_HOLD``: the switch (RC override on channel 8, as ArduPilot
    reports it in RC_CHANNELS) moved idle -> land in ALT_HOLD is refused (engage_modes: LOITER) and
    nothing is asked of the autopilot; the pilot picks LOITER (the switch still in land: no engage
    without an edge), moves it to idle and to land: touchdownd engages and lands on the pad."""
    r = subprocess.run(
        [str(SCRIPT), "--engage", "rc", "--rc-refused-from", "ALT_HOLD"], capture_output=True, text=True, timeout=900
    )
    s = _summary(r.stdout)
    e = s.get("engage") or {}
    assert e.get("refused") and "ALT_HOLD" in (e.get("refusal") or ""), s
    assert e["mode_after_refusal"] == 2 and not e["engaged_without_an_edge"], s  # stayed in ALT_HOLD (2)
    assert s["landed"] and s["committed"] and s["error_m"] <= 0.5, s
    assert s["mode_sequence"][-2:] == ["commit", "landed"], s


def test_sitl_gcs_port_carries_the_users_ground_station_which_engages_through_the_mavproxy_module(
    tmp_path, monkeypatch
):
    """``--gcs PORT``: SITL's heartbeat reaches UDP 127.0.0.1:PORT outside the private namespace, the
    ground station's answers reach SITL (the autopilot's COMMAND_ACK), and the MAVProxy module
    loaded into it engages touchdownd (COMMAND_LONG to 1/191 through ArduPilot's routing), shows
    its answers and texts, and the vehicle lands."""
    install_fake_mp_module(monkeypatch)
    port = free_udp_port()
    mav = MiniMavproxy(f"udpin:127.0.0.1:{port}")
    err = (tmp_path / "stderr.txt").open("w")
    proc = subprocess.Popen(
        [str(SCRIPT), "--gcs", str(port), "--gcs-wait-s", "300"],
        stdout=subprocess.PIPE,
        stderr=err,
        text=True,
        start_new_session=True,
    )
    try:
        assert poll(lambda: mav.settings.target_system == 1, 60.0), "no autopilot heartbeat on the --gcs port"
        # the way back: the autopilot answers this station's own request
        t = time.monotonic()
        mav.conn.mav.command_long_send(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)  # REQUEST_MESSAGE AUTOPILOT_VERSION
        assert poll(lambda: mav.conn.messages.get("AUTOPILOT_VERSION") is not None, 10.0), "no answer from SITL"
        mod = mav.load_module("touchdownd")
        ready = poll(lambda: "touchdownd is ready" in (tmp_path / "stderr.txt").read_text(), 400.0)
        assert ready, (tmp_path / "stderr.txt").read_text()[-3000:]
        assert poll(lambda: math.isfinite(mod.heard.heartbeat_t), 10.0), "the daemon's heartbeat not routed here"
        t = time.monotonic()
        mav.command("touchdownd land")
        mav.console.wait("land: ACCEPTED", 15.0, t)
        mav.console.wait("touchdownd: engaged", 15.0, t)
        out, _ = proc.communicate(timeout=600)
        s = _summary(out)
        assert s["engage"]["by"] == "gcs", s
        assert s["landed"] and s["committed"] and s["error_m"] <= 0.5, s
        assert any("touchdownd: landed" in line for line in mav.console.since(t)), mav.console.since(t)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 15)
            proc.wait(30)
        err.close()
        mav.stop()


MAVPROXY = os.environ.get("TOUCHDOWND_MAVPROXY", "")


@pytest.mark.skipif(
    not MAVPROXY or not os.access(MAVPROXY, os.X_OK),
    reason="set TOUCHDOWND_MAVPROXY to a mavproxy.py of MAVProxy's own install (it is no dependency of touchdownd)",
)
def test_sitl_the_real_mavproxy_on_the_gcs_port_engages_with_module_load_touchdownd_and_lands(tmp_path):
    """What the docs tell a user to do: ``run-ardupilot.sh --gcs PORT``, ``mavproxy.py --master
    udpin:127.0.0.1:PORT``, ``module load touchdownd``, ``touchdownd land``."""
    port = free_udp_port()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}  # as after pip install --no-deps
    log = tmp_path / "mavproxy.out"
    out = log.open("w")
    mav = subprocess.Popen(
        [MAVPROXY, f"--master=udpin:127.0.0.1:{port}", f"--state-basedir={tmp_path}", "--nowait"],
        stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT, text=True, env=env, cwd=tmp_path,
        start_new_session=True,
    )  # fmt: skip
    err = (tmp_path / "stderr.txt").open("w")
    proc = subprocess.Popen(
        [str(SCRIPT), "--gcs", str(port), "--gcs-wait-s", "300"], stdout=subprocess.PIPE, stderr=err, text=True,
        start_new_session=True,
    )  # fmt: skip

    def typed(line: str) -> None:
        mav.stdin.write(line + "\n")
        mav.stdin.flush()

    try:
        assert poll(lambda: "Detected vehicle 1:1" in log.read_text(), 60.0), log.read_text()[-2000:]
        typed("module load touchdownd")
        assert poll(lambda: "Loaded module touchdownd" in log.read_text(), 20.0), log.read_text()[-2000:]
        assert poll(lambda: "touchdownd is ready" in (tmp_path / "stderr.txt").read_text(), 400.0)
        typed("touchdownd land")
        assert poll(lambda: "touchdownd: engaged" in log.read_text(), 20.0), log.read_text()[-2000:]
        stdout, _ = proc.communicate(timeout=600)
        s = _summary(stdout)
        assert s["engage"]["by"] == "gcs" and s["landed"] and s["committed"] and s["error_m"] <= 0.5, s
        assert poll(lambda: "touchdownd: landed" in log.read_text(), 10.0), log.read_text()[-2000:]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 15)
            proc.wait(30)
        end_group(mav)
        out.close()
        err.close()
