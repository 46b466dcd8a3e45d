"""The vehicle install, as docs/install.md has it, into a temporary root (no network).

A wheel is built from a copy of the package (what an sdist holds: pyproject.toml, README.md,
touchdownd/), ``systemd/install.sh --root`` installs it into a fresh venv under that root (twice:
the second run is an upgrade over an edited settings file), and the installed commands run from
elsewhere: the packaged defaults are found, ``touchdownd --config bad.yaml check`` names a missing
camera in one line, ``touchdownd demo --no-video`` lands.

The fresh venv gets its dependencies (numpy, OpenCV, MAVSDK, ...) from this environment's
site-packages through a ``.pth`` line, added only after the last pip run in it: pip would
otherwise also see (and might reinstall over) this checkout's editable install.
"""

from __future__ import annotations

import configparser
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from touchdownd.config import CONFIG_DIR

pytestmark = pytest.mark.slow  # the demo flies about a minute of simulated flight

REPO = Path(__file__).parents[1]
INSTALL = REPO / "systemd" / "install.sh"
VENV = "/opt/touchdownd/venv"


def _run(cmd: list[str], cwd: Path, timeout: float = 300.0, **env: str) -> subprocess.CompletedProcess[str]:
    e = {**os.environ, "TOUCHDOWND_SYSTEM_CONFIG": "", **env}
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=e)


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    shutil.copytree(REPO / "touchdownd", src / "touchdownd", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for f in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / f, src / f)
    wheels = tmp / "wheels"
    r = _run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "--no-index"]
        + ["--wheel-dir", str(wheels), str(src)],
        tmp,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    (wheel,) = wheels.glob("touchdownd-*.whl")
    root = tmp / "root"
    common = ["--root", str(root), "--wheel", str(wheel), "--python", sys.executable]
    common += ["--pip-args", "--no-deps --no-index"]
    first = _run(["bash", str(INSTALL), *common, "--allow-ip", "192.168.144.0/24", "--allow-ip", "10.1.2.3"], tmp)
    assert first.returncode == 0, first.stdout + first.stderr
    settings = root / "etc/touchdownd/touchdownd.yaml"
    template = settings.read_text()
    settings.write_text(template + "daemon:\n  allowed_systems: [255, 254]\n")
    again = _run(["bash", str(INSTALL), *common], tmp)  # an upgrade: no --allow-ip this time
    assert again.returncode == 0, again.stdout + again.stderr
    venv = root / VENV.lstrip("/")
    purelib = _run(
        [str(venv / "bin/python"), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp
    ).stdout.strip()
    (Path(purelib) / "zz-test-dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    work = tmp / "elsewhere"  # neither the checkout nor the source copy: the installed package alone
    work.mkdir()
    return {"root": root, "venv": venv, "wheel": wheel, "work": work, "purelib": Path(purelib)}


def test_the_wheel_carries_every_default_config_file(installed):
    names = set(zipfile.ZipFile(installed["wheel"]).namelist())
    shipped = {f"touchdownd/defaults/{p.name}" for p in CONFIG_DIR.glob("*.yaml")}
    assert len(shipped) >= 6 and shipped <= names


def test_install_lays_down_the_venv_the_links_the_unit_and_the_settings(installed):
    root, venv = installed["root"], installed["venv"]
    # a venv and nothing else under /opt/touchdownd: no copied source folder
    assert sorted(p.name for p in (root / "opt/touchdownd").iterdir()) == ["venv"]
    pkg = installed["purelib"] / "touchdownd"
    assert (pkg / "cli.py").is_file() and (pkg / "defaults" / "default.yaml").is_file()
    direct = json.loads(next(installed["purelib"].glob("touchdownd-*.dist-info/direct_url.json")).read_text())
    assert "archive_info" in direct and not direct.get("dir_info", {}).get("editable")
    for exe in ("touchdownd", "touchdownctl"):
        link = root / "usr/local/bin" / exe
        assert link.is_symlink() and os.readlink(link) == f"{VENV}/bin/{exe}"
        assert (venv / "bin" / exe).is_file()
    unit = root / "etc/systemd/system/touchdownd.service"
    assert unit.read_text() == (REPO / "systemd/touchdownd.service").read_text()
    dropin = configparser.ConfigParser(strict=False, interpolation=None)
    dropin.optionxform = str  # type: ignore[assignment,method-assign]
    dropin.read(root / "etc/systemd/system/touchdownd.service.d/ip-allow.conf")
    assert dropin["Service"]["IPAddressAllow"].split() == ["192.168.144.0/24", "10.1.2.3"]  # kept on the rerun
    settings = (root / "etc/touchdownd/touchdownd.yaml").read_text()
    assert settings.startswith((REPO / "systemd/touchdownd.yaml").read_text())
    assert "allowed_systems: [255, 254]" in settings  # the operator's edit survived the rerun
    assert (root / "etc/touchdownd").stat().st_mode & 0o777 == 0o750
    assert (root / "etc/tmpfiles.d/touchdownd.conf").read_text().split() == [
        "d",
        "/run/touchdownd",
        "0750",
        "touchdownd",
        "touchdownd",
        "-",
    ]
    assert (root / "var/lib/touchdownd").is_dir()
    docs = root / "usr/local/share/doc/touchdownd"
    for page in ("install.md", "troubleshooting.md"):
        assert (docs / page).read_text() == (REPO / "docs" / page).read_text()
        assert f"file:///usr/local/share/doc/touchdownd/{page}" in unit.read_text()


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_the_installed_unit_and_its_allow_list_drop_in_verify(installed, tmp_path):
    root = installed["root"]
    unit = tmp_path / "touchdownd.service"  # verify reads UNIT.d/ beside the unit file
    exe = installed["venv"] / "bin/touchdownd"
    unit.write_text(
        (root / "etc/systemd/system/touchdownd.service").read_text().replace(f"{VENV}/bin/touchdownd", str(exe))
    )
    (tmp_path / "touchdownd.service.d").mkdir()
    shutil.copy(root / "etc/systemd/system/touchdownd.service.d/ip-allow.conf", tmp_path / "touchdownd.service.d")
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    problems = [ln for ln in (r.stdout + r.stderr).splitlines() if "touchdownd.service" in ln or "ip-allow" in ln]
    assert r.returncode == 0 and not problems, r.stdout + r.stderr


def test_the_installed_package_finds_its_packaged_config(installed):
    py = str(installed["venv"] / "bin/python")
    code = "import touchdownd.config as c; cfg = c.load_config(); print(c.CONFIG_DIR); print(cfg.daemon.connection)"
    r = _run([py, "-c", code], installed["work"])
    assert r.returncode == 0, r.stderr
    where, connection = r.stdout.split()
    assert Path(where) == installed["purelib"] / "touchdownd" / "defaults"
    assert connection == "udpin://127.0.0.1:14540"


def test_installed_check_names_a_missing_camera_in_one_line(installed):
    bad = installed["work"] / "bad.yaml"
    bad.write_text("daemon:\n  camera: {source: /dev/video-touchdownd-test-missing}\n")
    r = _run([str(installed["venv"] / "bin/touchdownd"), "--config", str(bad), "check"], installed["work"])
    lines = r.stdout.splitlines()
    assert r.returncode != 0 and "Traceback" not in r.stdout + r.stderr
    assert len(lines) >= 1 and "ok" not in lines
    camera = [ln for ln in lines if ln.startswith("daemon.camera.source")]
    assert camera == [
        "daemon.camera.source = '/dev/video-touchdownd-test-missing': no such device "
        "(/dev/video-touchdownd-test-missing: is the camera plugged in? v4l2-ctl --list-devices)"
    ]


def test_installed_touchdownctl_says_a_missing_socket_in_one_line(installed):
    sock = installed["work"] / "no.sock"
    r = _run([str(installed["venv"] / "bin/touchdownctl"), "--socket", str(sock), "status"], installed["work"])
    (line,) = r.stderr.splitlines()
    assert r.returncode == 2 and r.stdout == ""
    assert line.startswith(f"touchdownctl: cannot reach touchdownd at {sock}: no such socket")


def test_installed_demo_lands(installed):
    out = installed["work"] / "demo"
    r = _run(
        [str(installed["venv"] / "bin/touchdownd"), "demo", "--no-video", "--out", str(out)], installed["work"], 600
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "\nlanded: error" in r.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["landed"] and summary["success"]


@pytest.mark.parametrize(
    "args,message",
    [
        (["--allow-ip", "not-an-address"], "--allow-ip not-an-address: not an IPv4/IPv6 address or network"),
        (["--allow-ip", "0.0.0.0/0"], "--allow-ip 0.0.0.0/0: that is every address"),
        (["--wheel", "/nonexistent/touchdownd.whl"], "--wheel /nonexistent/touchdownd.whl: no such file"),
        (["--frobnicate"], "unknown option --frobnicate"),
    ],
)
def test_install_refuses_bad_options_in_one_line_before_writing_anything(tmp_path, args, message):
    root = tmp_path / "root"
    r = _run(["bash", str(INSTALL), "--root", str(root), *args], tmp_path)
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1 and message in r.stderr, r.stderr
    assert not root.exists() or not any(root.iterdir())
