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


def test_the_px4_config_names_px4_modes_and_its_offboard_link(tmp_path):
    """``--autopilot px4``: touchdownd on PX4's offboard instance, OFFBOARD to fly, HOLD to fall back to."""
    from touchdownd.sitl.fly import AUTOPILOTS

    ap = AUTOPILOTS["px4"]
    a = argparse.Namespace(
        daemon_connection=ap.daemon,
        bridge_port=8554,
        camera="h20t-zoom",
        zoom=3.0,
        pad="visual-concentric",
        commit="touchdownd",
        handover_mode=ap.handover,
        fallback_mode=ap.fallback,
    )
    path = tmp_path / "px4.yaml"
    _config(path, a, tmp_path / "s.sock", tmp_path / "flights")
    d = load_config(path).daemon
    assert (d.safety.handover_mode, d.safety.fallback_mode, d.safety.land_mode) == ("OFFBOARD", "HOLD", "LAND")
    assert d.connection == "udpin://127.0.0.1:14540"


def test_the_px4_parameter_file_is_applied_at_boot_and_names_the_safety_parameters():
    """sitl/px4-touchdownd.params: NAME VALUE lines that run-px4.sh turns into PX4_PARAM_NAME=VALUE."""
    lines = [ln.split() for ln in (SITL / "px4-touchdownd.params").read_text().splitlines()]
    p = {w[0]: float(w[1]) for w in lines if w and not w[0].startswith("#")}
    assert p["MNT_MODE_IN"] == 4 and p["MNT_MODE_OUT"] == 2  # gimbal protocol v2 in and out
    assert p["COM_OBL_RC_ACT"] == 5 and 0 < p["COM_OF_LOSS_T"] <= 2  # offboard lost: Hold, soon
    assert "PX4_PARAM_$name=$value" in (SITL / "run-px4.sh").read_text()
    # precision landing: the sensor rotation the daemon's angles need, no climbing search on a lost target
    from touchdownd.precland import PX4_LTEST_SENS_ROT

    assert p["LTEST_SENS_ROT"] == PX4_LTEST_SENS_ROT and p["PLD_SRCH_TOUT"] == 0
    assert 'px4-landing_target_estimator" start' in (SITL / "run-px4.sh").read_text()
