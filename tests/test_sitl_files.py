"""The SITL driver's files, without SITL: the precland parameter file and the generated daemon config."""

from __future__ import annotations

import argparse
from pathlib import Path

from touchdownd.config import load_config
from touchdownd.sitl.fly import _config

SITL = Path(__file__).parents[1] / "sitl"


def _parm(name: str) -> dict[str, float]:
    out = {}
    for line in (SITL / name).read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            k, v = line.split()
            out[k] = float(v)
    return out


def test_the_precland_parameters_enable_the_mavlink_backend_and_a_downward_rangefinder():
    p = _parm("copter-precland.parm")
    assert p["PLND_ENABLED"] == 1 and p["PLND_TYPE"] == 1  # MAVLink (companion) backend
    assert p["RNGFND1_TYPE"] == 100 and p["RNGFND1_ORIENT"] == 25  # SITL rangefinder, facing down
    assert 0.02 <= p["PLND_LAG"] <= 0.25 and p["PLND_STRICT"] == 0
    assert not set(p) & set(_parm("copter-touchdownd.parm"))  # on top of it, overriding nothing


def test_run_ardupilot_loads_the_precland_parameters_only_when_asked():
    text = (SITL / "run-ardupilot.sh").read_text()
    assert "copter-precland.parm" in text and '"$prev" == "--commit" && "$arg" == "precland"' in text


def test_the_generated_daemon_config_carries_the_commit(tmp_path):
    for commit in ("touchdownd", "precland"):
        a = argparse.Namespace(
            daemon_connection="tcpout://127.0.0.1:5763",
            bridge_port=8554,
            camera="h20t-zoom",
            zoom=3.0,
            pad="visual-concentric",
            commit=commit,
        )
        path = tmp_path / f"{commit}.yaml"
        _config(path, a, tmp_path / "s.sock", tmp_path / "flights")
        assert load_config(path).daemon.commit == commit
