"""No tracebacks for users: a mistake in what they typed or pointed at is one line and exit code 2
(``touchdownd``; ``touchdownctl``), while a bug keeps its traceback, and nothing is caught once
``touchdownd run``'s daemon loop has the vehicle. Help texts say what the code does."""

from __future__ import annotations

import gzip
import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from touchdownd import cli, ctl
from touchdownd.faults.rig import free_udp_port

REFERENCE = Path(__file__).parent / "reference" / "demo-seed1.jsonl.gz"


def _one_line(capsys, argv: list[str], rc: int = 2) -> str:
    """Run ``touchdownd ARGV``: the exit code, and the one line it wrote on stderr."""
    assert cli.main(argv) == rc
    out = capsys.readouterr()
    lines = out.err.splitlines()
    assert len(lines) == 1 and "Traceback" not in out.err, out.err
    return lines[0]


# ------------------------------------------------------------------------ replay and plot
def test_replay_and_plot_on_a_directory(tmp_path, capsys):
    line = _one_line(capsys, ["replay", str(tmp_path)])
    assert line == f"touchdownd: error: {tmp_path}: a directory; expected a flight log file (.jsonl or .jsonl.gz)"
    (tmp_path / "flight.jsonl").write_text("")
    line = _one_line(capsys, ["plot", str(tmp_path)])
    assert line.endswith(f"(.jsonl or .jsonl.gz) ({tmp_path / 'flight.jsonl'} is one)")


def test_replay_on_a_truncated_gz(tmp_path, capsys):
    cut = tmp_path / "cut.jsonl.gz"
    cut.write_bytes(REFERENCE.read_bytes()[:4000])
    line = _one_line(capsys, ["replay", str(cut)])
    assert line.startswith(f"touchdownd: error: {cut}: cut short after line ")
    assert "a truncated or damaged .gz" in line


def test_replay_on_files_that_are_no_flight_log(tmp_path, capsys):
    png = tmp_path / "x.png"
    cv2.imwrite(str(png), np.zeros((8, 8), np.uint8))
    assert _one_line(capsys, ["replay", str(png)]) == (
        f"touchdownd: error: {png}: not a flight log (not text: a binary file?)"
    )
    fake = tmp_path / "x.jsonl.gz"
    fake.write_text("plain text\n")
    line = _one_line(capsys, ["replay", str(fake)])
    assert line.startswith(f"touchdownd: error: {fake}: not a flight log (Not a gzipped file")
    text = tmp_path / "notes.jsonl"
    text.write_text("hello\n")
    assert _one_line(capsys, ["replay", str(text)]) == f"touchdownd: error: {text}:1: not JSON (Expecting value)"
    other = tmp_path / "other.jsonl"
    other.write_text('{"type": "something"}\n')
    assert _one_line(capsys, ["replay", str(other)], 2) == (
        f"touchdownd: error: {other}: no policy_start record (a log from before replay existed?)"
    )
    with gzip.open(tmp_path / "z.jsonl.gz", "wt") as f:
        f.write("[1, 2]\n")
    assert _one_line(capsys, ["replay", str(tmp_path / "z.jsonl.gz")]).endswith(
        "z.jsonl.gz:1: expected an object with a 'type'"
    )


def test_replay_of_a_missing_log(tmp_path, capsys):
    missing = tmp_path / "missing.jsonl"
    assert _one_line(capsys, ["replay", str(missing)]) == f"touchdownd: error: {missing}: No such file or directory"


# ------------------------------------------------------------------------ bench and demo paths
def test_demo_and_bench_name_a_missing_survey_or_model_before_any_work(tmp_path, capsys):
    nope = tmp_path / "nope.laz"
    assert _one_line(capsys, ["demo", "--scenario", "unmarked", "--survey", str(nope)]) == (
        f"touchdownd: error: --survey {nope}: no such file or directory"
    )
    survey = tmp_path / "s.laz"
    survey.write_bytes(b"")  # present: the model is looked at before the survey is read
    model = tmp_path / "m.tflite"
    args = ["--scenario", "unmarked", "--survey", str(survey), "--model", str(model)]
    assert _one_line(capsys, ["demo", *args]) == f"touchdownd: error: --model {model}: no such file or directory"
    assert _one_line(capsys, ["bench", "landing", "--runs", "1", *args]) == (
        f"touchdownd: error: --model {model}: no such file or directory"
    )
    assert _one_line(capsys, ["bench", "pipeline", "--classifier", "--model", str(model), "--duration", "1"]) == (
        f"touchdownd: error: --model {model}: no such file or directory"
    )
    assert _one_line(capsys, ["bench", "terrain", "--survey", str(nope), "--sites", "1"]) == (
        f"touchdownd: error: --survey {nope}: no such file or directory"
    )
    assert _one_line(capsys, ["terrain", "build", str(nope), "--out", str(tmp_path / "t")]) == (
        f"touchdownd: error: {nope}: no such file or directory"
    )
    # a misplaced option is still named as such (before its file is looked for)
    assert _one_line(capsys, ["demo", "--model", str(model)]) == (
        "touchdownd: error: --model is for --scenario unmarked only"
    )


def test_an_output_path_under_a_file_is_one_line(tmp_path, capsys):
    f = tmp_path / "a-file"
    f.write_text("")
    line = _one_line(capsys, ["markers", "whycode", "--ids", "1", "--out", str(f / "markers")])
    assert line == f"touchdownd: error: {f / 'markers'}: Not a directory"


@pytest.mark.parametrize(
    "exc,said",
    [
        (
            PermissionError(13, "Permission denied", "/var/lib/touchdownd/flights"),
            "/var/lib/touchdownd/flights: Permission denied",
        ),
        (IsADirectoryError(21, "Is a directory", "/tmp"), "/tmp: Is a directory"),
        (FileNotFoundError(2, "No such file or directory", "a.txt"), "a.txt: No such file or directory"),
        (ValueError("--seconds must be 0.2-6"), "--seconds must be 0.2-6"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(monkeypatch, capsys, exc, said):
    def raising(args):
        raise exc

    monkeypatch.setattr(cli, "_plot", raising)
    assert _one_line(capsys, ["plot", "x.jsonl"]) == f"touchdownd: error: {said}"


@pytest.mark.parametrize("exc", [KeyError("bug"), RuntimeError("bug"), TypeError("bug"), OSError(5, "I/O error")])
def test_a_bug_keeps_its_traceback(monkeypatch, exc):
    def raising(args):
        raise exc

    monkeypatch.setattr(cli, "_plot", raising)
    with pytest.raises(type(exc)):
        cli.main(["plot", "x.jsonl"])


def test_a_reader_that_goes_away_is_no_traceback(tmp_path):
    """``touchdownd ... | head``: the output's reader closes; exit 1, nothing on stderr."""
    code = (
        "import sys, touchdownd.cli as c\n"
        "def flood(args):\n"
        "    for _ in range(100000): print('x' * 100)\n"
        "    return 0\n"
        "c._plot = flood\n"
        "sys.exit(c.main(['plot', 'x.jsonl']))\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert p.stdout is not None and p.stderr is not None
    p.stdout.read(10)
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(60) == 1 and err == "", err


# ------------------------------------------------------------------------ touchdownd run
def _daemon_config(tmp_path: Path) -> Path:
    video = tmp_path / "cam.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for _ in range(3):
        w.write(np.zeros((48, 64, 3), np.uint8))
    w.release()
    daemon = {
        "connection": f"udpin://127.0.0.1:{free_udp_port()}",
        "camera": {"source": str(video)},
        "status_socket": str(tmp_path / "s.sock"),
        "recorder": {"dir": str(tmp_path / "flights")},
    }
    p = tmp_path / "d.yaml"
    p.write_text(yaml.safe_dump({"daemon": daemon}))
    return p


@pytest.fixture
def no_autopilot(monkeypatch):
    """``touchdownd run`` up to the daemon's loop without a vehicle: connect and close do nothing."""
    from touchdownd.vehicle.mavsdk_vehicle import MavsdkVehicle

    async def nothing(self, *a, **k):
        return None

    monkeypatch.setattr(MavsdkVehicle, "connect", nothing)
    monkeypatch.setattr(MavsdkVehicle, "close", nothing)


def test_nothing_is_caught_once_the_daemon_loop_runs(tmp_path, monkeypatch, no_autopilot):
    from touchdownd.daemon.app import Daemon

    async def loop_bug(self):
        raise ValueError("a bug inside the control loop")

    monkeypatch.setattr(Daemon, "run", loop_bug)
    with pytest.raises(ValueError, match="a bug inside the control loop"):
        cli.main(["--config", str(_daemon_config(tmp_path)), "run"])


def test_before_the_loop_a_permission_error_is_one_line(tmp_path, monkeypatch, capsys, no_autopilot):
    """The flight recorder's directory cannot be made (the daemon would not start): said in one line."""
    from touchdownd.daemon import recorder

    def denied(self, directory, keep):
        raise PermissionError(13, "Permission denied", str(directory))

    monkeypatch.setattr(recorder.Recorder, "__init__", denied)
    line = _one_line(capsys, ["--config", str(_daemon_config(tmp_path)), "run"])
    assert line == f"touchdownd: error: {tmp_path / 'flights'}: Permission denied"


# ------------------------------------------------------------------------ help texts
def test_bench_pipeline_help_says_the_stream_it_renders(capsys):
    from touchdownd.bench_pipeline import STREAM

    with pytest.raises(SystemExit):
        cli.main(["bench", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"{STREAM[0]}x{STREAM[1]}" in text and "1920x1080" not in text


def test_config_help_names_the_layers(capsys):
    from touchdownd.config import SYSTEM_CONFIG

    with pytest.raises(SystemExit):
        cli.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert str(SYSTEM_CONFIG) in text and "packaged defaults" in text and "config/default.yaml" not in text
    assert "check" in text


# ------------------------------------------------------------------------ touchdownctl
def _ctl(capsys, argv: list[str]) -> tuple[int, str]:
    rc = ctl.main(argv)
    out = capsys.readouterr()
    lines = out.err.splitlines()
    assert len(lines) == 1 and "Traceback" not in out.err and out.out == "", out.err
    return rc, lines[0]


def test_touchdownctl_missing_socket_stale_socket_and_not_a_socket(tmp_path, capsys):
    sock = tmp_path / "s.sock"
    assert _ctl(capsys, ["--socket", str(sock), "status"]) == (
        2,
        f"touchdownctl: cannot reach touchdownd at {sock}: no such socket (is touchdownd running? "
        "systemctl status touchdownd; or give --socket)",
    )
    with socket.socket(socket.AF_UNIX) as s:
        s.bind(str(sock))  # bound, never listening: what a daemon that died leaves
    rc, line = _ctl(capsys, ["--socket", str(sock), "engage"])
    assert rc == 2 and line.endswith("connection refused (a stale socket: touchdownd is not running)")
    rc, line = _ctl(capsys, ["--socket", str(tmp_path), "abort"])
    assert rc == 2 and line.endswith(": not a socket (give the daemon's daemon.status_socket with --socket)")
    rc, line = _ctl(capsys, ["--socket", str(tmp_path / "file" / "s.sock"), "status"])
    assert rc == 2 and line.startswith("touchdownctl: cannot reach touchdownd at ")


def test_touchdownctl_permission_denied_says_which_group(tmp_path, monkeypatch, capsys):
    """As root the kernel lets every connect through, so the refusal is the request's own."""

    async def denied(path, req, timeout_s):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(ctl, "request", denied)
    rc, line = _ctl(capsys, ["status"])
    assert rc == 2 and line.startswith(f"touchdownctl: cannot reach touchdownd at {ctl.DEFAULT_SOCKET}: permission")
    assert "usermod -aG touchdownd" in line


@pytest.mark.skipif(os.geteuid() == 0, reason="root may connect to any socket")
def test_touchdownctl_permission_denied_for_real(tmp_path, capsys):
    sock = tmp_path / "s.sock"
    srv = socket.socket(socket.AF_UNIX)
    srv.bind(str(sock))
    srv.listen(1)
    sock.chmod(0o600)
    tmp_path.chmod(0o700)
    os.chmod(sock, 0)
    try:
        rc, line = _ctl(capsys, ["--socket", str(sock), "status"])
    finally:
        srv.close()
    assert rc == 2 and "permission denied" in line


def _serve_once(path: Path, answer: bytes | None) -> threading.Thread:
    """A Unix server taking one client: it answers ``answer`` (None: never, until the client goes;
    b"": it hangs up at once)."""
    srv = socket.socket(socket.AF_UNIX)
    srv.bind(str(path))
    srv.listen(1)

    def go() -> None:
        conn, _ = srv.accept()
        conn.recv(4096)
        if answer == b"":
            conn.close()
            srv.close()
            return
        if answer is not None:
            conn.sendall(answer)
        conn.settimeout(5.0)
        try:
            conn.recv(4096)  # until the client goes
        except OSError:
            pass
        conn.close()
        srv.close()

    t = threading.Thread(target=go, daemon=True)
    t.start()
    return t


def test_touchdownctl_no_answer_and_a_foreign_answer(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(ctl, "TIMEOUT_S", 0.3)
    silent = tmp_path / "silent.sock"
    t = _serve_once(silent, None)
    assert _ctl(capsys, ["--socket", str(silent), "status"]) == (
        2,
        f"touchdownctl: cannot reach touchdownd at {silent}: no answer within 0.3 s",
    )
    t.join(10)
    other = tmp_path / "other.sock"
    t = _serve_once(other, b"220 smtp.example ESMTP\n")
    rc, line = _ctl(capsys, ["--socket", str(other), "status"])
    assert rc == 2 and line.startswith(f"touchdownctl: {other}: the answer is not touchdownd's")
    t.join(10)
    closed = tmp_path / "closed.sock"
    t = _serve_once(closed, b"")
    assert _ctl(capsys, ["--socket", str(closed), "status"]) == (
        2,
        f"touchdownctl: cannot reach touchdownd at {closed}: daemon closed the connection",
    )
    t.join(10)
