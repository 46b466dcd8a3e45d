"""The shipped unit file: systemd-analyze verify, and the settings the daemon relies on."""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).parents[1] / "systemd" / "touchdownd.service"


def _unit() -> configparser.ConfigParser:
    p = configparser.ConfigParser(strict=False, interpolation=None)
    p.optionxform = str  # type: ignore[assignment,method-assign]
    p.read(UNIT)
    return p


def test_unit_declares_notify_watchdog_restart_user_and_hardening():
    s = _unit()["Service"]
    assert s["Type"] == "notify" and s["WatchdogSec"] and s["Restart"] == "on-failure"
    assert s["User"] == "touchdownd" and "video" in s["SupplementaryGroups"] and "dialout" in s["SupplementaryGroups"]
    assert s["ProtectSystem"] == "strict" and s["NoNewPrivileges"] == "yes" and s["KillMode"] == "mixed"
    assert "--config /etc/touchdownd/" in s["ExecStart"] and s["ExecStart"].endswith(" run")


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify_passes(tmp_path):
    # verify checks that ExecStart exists: point it at this environment's touchdownd
    exe = Path(sys.executable).parent / "touchdownd"
    if not exe.exists():
        pytest.skip(f"{exe} not installed")
    text = UNIT.read_text().replace("/opt/touchdownd/venv/bin/touchdownd", str(exe))
    unit = tmp_path / "touchdownd.service"
    unit.write_text(text)
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    problems = [ln for ln in (r.stdout + r.stderr).splitlines() if "touchdownd.service" in ln]
    assert r.returncode == 0 and not problems, r.stdout + r.stderr


def test_unit_limits_the_network_to_localhost_and_sets_the_descriptor_limit():
    s = _unit()["Service"]
    assert s["IPAddressDeny"] == "any"
    assert s["IPAddressAllow"].split() == ["localhost"]
    assert int(s["LimitNOFILE"]) >= 256
    text = UNIT.read_text()
    # the user is told how to let a UDP radio link's peers in
    assert "IPAddressAllow=192.168." in text


PSDK_UNIT = Path(__file__).parents[1] / "psdk" / "touchdownd-psdk.service"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_the_psdk_bridge_unit_verifies_and_grants_only_the_network_capability(tmp_path):
    p = configparser.ConfigParser(strict=False, interpolation=None)
    p.optionxform = str  # type: ignore[assignment,method-assign]
    p.read(PSDK_UNIT)
    s = p["Service"]
    assert s["CapabilityBoundingSet"] == "CAP_NET_ADMIN" and s["AmbientCapabilities"] == "CAP_NET_ADMIN"
    assert s["User"] == "touchdownd" and s["NoNewPrivileges"] == "yes" and p["Unit"]["Before"] == "touchdownd.service"
    exe = tmp_path / "touchdownd-psdk"  # verify checks that ExecStart exists
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    unit = tmp_path / "touchdownd-psdk.service"
    unit.write_text(PSDK_UNIT.read_text().replace("/opt/touchdownd/psdk/touchdownd-psdk", str(exe)))
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    problems = [ln for ln in (r.stdout + r.stderr).splitlines() if "touchdownd-psdk.service" in ln]
    assert r.returncode == 0 and not problems, r.stdout + r.stderr
