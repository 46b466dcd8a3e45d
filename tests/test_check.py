"""``touchdownd check``: the configuration and every device it names; one line per problem, or ok."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from touchdownd import check as ck
from touchdownd.cli import main
from touchdownd.faults.rig import free_udp_port


@pytest.fixture
def video(tmp_path: Path) -> Path:
    """A 5-frame MJPEG AVI: a camera source that delivers frames."""
    p = tmp_path / "cam.avi"
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for k in range(5):
        w.write(np.full((48, 64, 3), 40 * k, np.uint8))
    w.release()
    return p


@pytest.fixture
def good(tmp_path: Path, video: Path) -> dict:
    """The ``daemon`` section of a configuration whose every device works here."""
    return {
        "connection": f"udpin://127.0.0.1:{free_udp_port()}",
        "camera": {"source": str(video)},
        "status_socket": str(tmp_path / "run" / "status.sock"),
        "recorder": {"dir": str(tmp_path / "flights")},
    }


def _write(tmp_path: Path, daemon: dict, extra: str = "") -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"daemon": daemon}) + extra)
    return p


def _check(capsys, path: Path | str, *more: str) -> tuple[int, list[str]]:
    rc = main(["--config", str(path), "check", "--timeout", "3", *more])
    out = capsys.readouterr()
    assert "Traceback" not in out.out + out.err
    return rc, out.out.splitlines()


def test_all_devices_working_prints_ok_and_exits_0(tmp_path, good, capsys):
    assert _check(capsys, _write(tmp_path, good)) == (0, ["ok"])


def test_a_missing_camera_device_is_one_line_naming_the_key(tmp_path, good, capsys):
    good["camera"] = {"source": "/dev/video-touchdownd-missing"}
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1
    assert lines == [
        "daemon.camera.source = '/dev/video-touchdownd-missing': no such device "
        "(/dev/video-touchdownd-missing: is the camera plugged in? v4l2-ctl --list-devices)"
    ]


def test_a_v4l2_index_is_its_device(tmp_path, good, capsys):
    n = next(i for i in range(900, 999) if not Path(f"/dev/video{i}").exists())
    good["camera"] = {"source": str(n)}
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and lines[0].startswith(f"daemon.camera.source = '{n}': no such device (/dev/video{n}:")


def test_a_source_that_is_not_a_video_cannot_be_opened(tmp_path, good, capsys):
    junk = tmp_path / "junk.avi"
    junk.write_text("not a video\n")
    good["camera"] = {"source": str(junk)}
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and len(lines) == 1 and lines[0].startswith(f"daemon.camera.source = '{junk}': ")
    assert "cannot be opened" in lines[0] or "no frame within 3 s" in lines[0]


def test_a_missing_camera_file_and_a_missing_bridge_socket(tmp_path, good, capsys):
    good["camera"] = {"source": str(tmp_path / "nope.mp4")}
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and lines == [
        f"daemon.camera.source = '{tmp_path / 'nope.mp4'}': no such file (expected a device, URL, file or pipeline)"
    ]
    good["camera"] = {"source": f"psdk://{tmp_path / 'v.sock'}"}
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and lines[0].endswith("does not exist (is the PSDK bridge (touchdownd-psdk) running?)")


@pytest.mark.skipif(ck._gstreamer_available(), reason="this OpenCV has GStreamer")
def test_a_gstreamer_pipeline_without_gstreamer_in_opencv(tmp_path, good, capsys):
    good["camera"] = {"source": "videotestsrc ! appsink"}
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and lines == [
        "daemon.camera.source = 'videotestsrc ! appsink': a GStreamer pipeline, but this OpenCV was built "
        "without GStreamer"
    ]


def test_the_geometric_source_is_tried_only_when_enabled(tmp_path, good, capsys):
    good["geometric"] = {"enabled": False, "source": "/dev/video-touchdownd-missing"}
    assert _check(capsys, _write(tmp_path, good)) == (0, ["ok"])
    good["geometric"]["enabled"] = True
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and [ln.split(" = ")[0] for ln in lines] == ["daemon.geometric.source"]


def test_bad_yaml_a_wrong_type_and_a_missing_file_are_one_line_each(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("daemon: [\n")
    rc, lines = _check(capsys, bad)
    assert rc == 1 and len(lines) == 1 and lines[0].startswith(f"{bad}: not valid YAML (line 2, column 1: ")
    bad.write_text("daemon:\n  camera: {retry_s: fast}\n")
    rc, lines = _check(capsys, bad)
    assert (rc, lines) == (1, [f"{bad}: daemon.camera.retry_s = 'fast': expected a finite number"])
    bad.write_text("daemon:\n  cammera: {source: /dev/video0}\n")
    rc, lines = _check(capsys, bad)
    assert rc == 1 and len(lines) == 1 and "daemon.cammera" in lines[0]
    rc, lines = _check(capsys, tmp_path / "missing.yaml")
    assert (rc, lines) == (1, [f"{tmp_path / 'missing.yaml'}: cannot read config file (No such file or directory)"])


def test_a_udp_port_another_program_holds(tmp_path, good, capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        good["connection"] = f"udpin://127.0.0.1:{port}"
        rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and len(lines) == 1
    assert lines[0].startswith(f"daemon.connection = 'udpin://127.0.0.1:{port}': cannot listen on 127.0.0.1:{port}")
    assert "another touchdownd" in lines[0]


def test_a_listen_address_of_another_machine(tmp_path, good, capsys):
    good["connection"] = "udpin://192.0.2.1:14540"  # TEST-NET-1: no interface has it
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and "not an address of this machine" in lines[0]


def test_tcpout_to_nothing_listening(tmp_path, good, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound, never listening: refused
        good["connection"] = f"tcpout://127.0.0.1:{port}"
        rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and lines[0].startswith(f"daemon.connection = 'tcpout://127.0.0.1:{port}': nothing accepts")


def test_a_serial_port_present_missing_and_at_a_rate_the_system_lacks(tmp_path, good, capsys):
    master, slave = os.openpty()
    try:
        dev = os.ttyname(slave)
        good["connection"] = f"serial://{dev}:921600"
        assert _check(capsys, _write(tmp_path, good)) == (0, ["ok"])
        good["connection"] = f"serial://{dev}:92160"
        rc, lines = _check(capsys, _write(tmp_path, good))
        assert rc == 1 and lines == [
            f"daemon.connection = 'serial://{dev}:92160': 92160 baud is not a rate this system's serial driver "
            "takes (e.g. 921600)"
        ]
    finally:
        os.close(master)
        os.close(slave)
    good["connection"] = "serial:///dev/ttyTOUCHDOWND9:921600"
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and lines == [
        "daemon.connection = 'serial:///dev/ttyTOUCHDOWND9:921600': serial device /dev/ttyTOUCHDOWND9 does not exist"
    ]
    good["connection"] = "serial:///dev/null:921600"  # a character device, not a terminal
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and lines[0].endswith("/dev/null is not a serial port (not a terminal)")


def test_a_url_mavsdk_would_not_take(tmp_path, good, capsys):
    good["connection"] = "udp:127.0.0.1:14540"
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and lines[0].startswith("daemon.connection = 'udp:127.0.0.1:14540': expected udpin://HOST:PORT")


def test_the_status_socket_path_a_file_there_and_a_daemon_on_it(tmp_path, good, capsys):
    sock = Path(good["status_socket"])
    sock.parent.mkdir()
    sock.write_text("")
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and len(lines) == 1 and lines[0].startswith(f"daemon.status_socket = '{sock}': a regular file")
    sock.unlink()
    with socket.socket(socket.AF_UNIX) as live:
        live.bind(str(sock))
        live.listen(1)
        rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and lines == [
        f"daemon.status_socket = '{sock}': another touchdownd is running on it (it accepts connections); stop it first"
    ]


def test_a_recorder_dir_that_is_a_file(tmp_path, good, capsys):
    f = tmp_path / "flights"
    f.write_text("")
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert (rc, lines) == (1, [f"daemon.recorder.dir = '{f}': '{f}' is not a directory"])


def test_a_signing_key_that_is_missing_or_readable_by_others(tmp_path, good, capsys):
    good["signing"] = {"key_file": str(tmp_path / "no.key")}
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert (rc, lines) == (
        1,
        [
            f"daemon.signing.key_file = '{tmp_path / 'no.key'}': signing key file {tmp_path / 'no.key'}: "
            "No such file or directory"
        ],
    )
    key = tmp_path / "k.key"
    key.write_text("ab" * 32 + "\n")
    key.chmod(0o644)
    good["signing"] = {"key_file": str(key)}
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and len(lines) == 1 and "has mode 0644 and is accessible to group or others" in lines[0]
    key.chmod(0o600)
    assert _check(capsys, _write(tmp_path, good)) == (0, ["ok"])


def test_the_classifier_model_is_loaded_only_when_enabled(tmp_path, good, capsys):
    junk = tmp_path / "junk.tflite"
    junk.write_bytes(b"not a flatbuffer" * 8)
    good["classifier"] = {"enabled": False, "model": str(junk)}
    assert _check(capsys, _write(tmp_path, good)) == (0, ["ok"])
    good["classifier"]["enabled"] = True
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1 and len(lines) == 1
    assert lines[0].startswith(f"daemon.classifier.model = '{junk}': terrain classifier model {junk}: not a model")
    good["classifier"] = {"enabled": True, "model": ""}  # the shipped model: loads
    assert _check(capsys, _write(tmp_path, good)) == (0, ["ok"])


def test_every_problem_is_its_own_line_and_the_rest_are_still_tried(tmp_path, good, capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        good["connection"] = f"udpin://127.0.0.1:{held.getsockname()[1]}"
        good["camera"] = {"source": "/dev/video-touchdownd-missing"}
        (tmp_path / "flights").write_text("")
        good["signing"] = {"key_file": str(tmp_path / "no.key")}
        rc, lines = _check(capsys, _write(tmp_path, good))
    assert rc == 1
    assert [ln.split(" = ")[0] for ln in lines] == [
        "daemon.connection",
        "daemon.camera.source",
        "daemon.recorder.dir",
        "daemon.signing.key_file",
    ]


def test_a_probe_that_fails_unforeseen_is_still_one_line(monkeypatch):
    from touchdownd.config import load_config

    def broken(*a, **k):
        raise RuntimeError("driver exploded")

    monkeypatch.setattr(ck, "camera_problem", broken)
    lines = list(ck.device_problems(load_config()))
    assert "daemon.camera.source: could not be checked (RuntimeError: driver exploded)" in lines


def test_the_timeout_is_bounded(tmp_path, good, capsys):
    assert main(["--config", str(_write(tmp_path, good)), "check", "--timeout", "0"]) == 2
    assert capsys.readouterr().err.splitlines() == ["touchdownd: error: --timeout 0: expected 0-120 s"]


def test_a_dji_vehicle_needs_its_bridge_listening(tmp_path, good, capsys):
    bridge = tmp_path / "psdk.sock"
    good.update(
        vehicle="psdk",
        connection=f"psdk://{bridge}",
        safety={"handover_mode": "SDK", "fallback_mode": "P_GPS", "land_mode": "LAND"},
    )
    rc, lines = _check(capsys, _write(tmp_path, good))
    assert (rc, lines) == (
        1,
        [
            f"daemon.connection = 'psdk://{bridge}': {bridge} does not exist "
            "(is the PSDK bridge (touchdownd-psdk) running?)"
        ],
    )
    with socket.socket(socket.AF_UNIX) as live:
        live.bind(str(bridge))
        live.listen(1)
        assert _check(capsys, _write(tmp_path, good)) == (0, ["ok"])
