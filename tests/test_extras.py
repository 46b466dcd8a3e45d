"""The optional extras (issue 32, item 6): the aircraft's install carries only what flies, and a
tooling command without the extra it needs says which, in one line, with exit code 2
(``touchdownd.extras``). Modules are made unimportable by ``sys.modules[name] = None``, which
``import`` refuses as it refuses a module that is not installed."""

from __future__ import annotations

import gzip
import re
import subprocess
import sys
import tomllib
import types
from pathlib import Path

import pytest

from touchdownd import cli, extras
from touchdownd.extras import EXTRAS, MissingExtra, require

REPO = Path(__file__).parents[1]
REFERENCE = REPO / "tests" / "reference" / "demo-seed1.jsonl.gz"
TOOLING_ONLY = ("matplotlib", "laspy", "lazrs")


def _pyproject() -> dict:
    with open(REPO / "pyproject.toml", "rb") as f:
        return tomllib.load(f)


def _name(requirement: str) -> str:
    """The distribution name of a requirement string ("laspy>=2.5" -> "laspy")."""
    return re.match(r"[A-Za-z0-9][A-Za-z0-9._-]*", requirement).group(0).lower().replace("_", "-")


def _one_line(capsys, argv: list[str]) -> str:
    """Run ``touchdownd ARGV``: exit code 2, and the one line it wrote on stderr (no traceback)."""
    assert cli.main(argv) == 2
    out = capsys.readouterr()
    lines = out.err.splitlines()
    assert len(lines) == 1 and "Traceback" not in out.err, out.err
    return lines[0]


# ------------------------------------------------------------------------ pyproject.toml
def test_the_base_dependencies_carry_none_of_the_tooling_modules():
    base = {_name(r) for r in _pyproject()["project"]["dependencies"]}
    assert base and not base & set(TOOLING_ONLY), base & set(TOOLING_ONLY)


def test_the_plot_and_terrain_extras_hold_them():
    extras = _pyproject()["project"]["optional-dependencies"]
    assert extras["plot"] == ["matplotlib>=3.8"]
    assert extras["terrain"] == ["laspy>=2.5", "lazrs>=0.6"]
    for extra, (_, modules) in EXTRAS.items():  # the guard's table is pyproject's
        assert sorted(modules) == sorted(_name(r) for r in extras[extra]), extra


def test_setup_and_ci_install_the_extras_and_the_vehicle_install_does_not():
    make = (REPO / "Makefile").read_text()
    installs = re.findall(r"pip install -q -e '\.\[([a-z,]+)\]'", make)
    assert len(installs) == 2, installs
    run_set, full_set = (set(s.split(",")) for s in installs)
    assert "plot" in run_set  # make demo: its run folder keeps plot.png
    assert {"test", "train", "psdk", "docs", "plot", "terrain"} <= full_set  # make setup: tests, CI, docs
    assert "make setup" in (REPO / ".ci" / "run").read_text()
    install = (REPO / "systemd" / "install.sh").read_text()
    pip_lines = [line for line in install.splitlines() if "-m pip install" in line]
    assert pip_lines and all(line.rstrip().endswith('"$wheel"') for line in pip_lines), pip_lines


def test_what_flies_imports_without_the_tooling_modules():
    """The daemon's modules (``touchdownd run``, ``touchdownd check``) and the CLI's parser load
    in a process where matplotlib, laspy and lazrs cannot be imported."""
    code = (
        "import sys\n"
        f"for m in {TOOLING_ONLY!r}: sys.modules[m] = None\n"
        "import touchdownd.cli, touchdownd.check, touchdownd.daemon.app, touchdownd.daemon.camera\n"
        "import touchdownd.perception.worker, touchdownd.perception.classifier, touchdownd.vehicle.mavsdk_vehicle\n"
        "import touchdownd.plot, touchdownd.terrain.survey, touchdownd.terrain.model\n"
        "touchdownd.cli.build_parser()\n"
        "print('ok')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stdout + r.stderr


# ------------------------------------------------------------------------ the guard
def test_require_returns_the_module_and_its_message_names_the_extra(monkeypatch):
    assert require("laspy", "terrain", "reading a LAS/LAZ survey") is pytest.importorskip("laspy")
    monkeypatch.setitem(sys.modules, "laspy", None)
    with pytest.raises(MissingExtra) as e:
        require("laspy", "terrain", "reading a LAS/LAZ survey")
    assert str(e.value) == (
        "reading a LAS/LAZ survey needs the 'terrain' extra: pip install 'touchdownd[terrain]' (laspy is not installed)"
    )
    assert (e.value.extra, e.value.module) == ("terrain", "laspy")
    assert isinstance(e.value, ImportError)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(MissingExtra, match=r"needs the 'plot' extra: pip install 'touchdownd\[plot\]'"):
        require("matplotlib", "plot", "drawing")


def test_require_knows_only_the_extras_modules():
    with pytest.raises(LookupError):
        require("numpy", "plot", "x")
    with pytest.raises(LookupError):
        require("laspy", "no-such-extra", "x")


def test_a_broken_install_of_an_extra_is_not_called_missing(monkeypatch):
    """A module the extra's module imports, missing, is a broken install: its own error, whole."""

    def broken(name: str):
        raise ModuleNotFoundError("No module named 'kiwisolver'", name="kiwisolver")

    monkeypatch.setattr(extras, "importlib", types.SimpleNamespace(import_module=broken))  # in extras only
    with pytest.raises(ModuleNotFoundError) as e:
        require("matplotlib", "plot", "drawing")
    assert not isinstance(e.value, MissingExtra) and e.value.name == "kiwisolver"


# ------------------------------------------------------------------------ the commands
@pytest.fixture
def survey(tmp_path, monkeypatch) -> Path:
    """A survey file (its content never read: the extra is missing) and an empty terrain cache."""
    monkeypatch.setenv("TOUCHDOWND_CACHE", str(tmp_path / "cache"))
    p = tmp_path / "site.laz"
    p.write_bytes(b"LASF" + bytes(400))
    return p


def test_terrain_build_without_laspy(survey, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "laspy", None)
    line = _one_line(capsys, ["terrain", "build", str(survey), "--out", str(tmp_path / "out")])
    assert line == (
        "touchdownd terrain build: reading a LAS/LAZ survey needs the 'terrain' extra: "
        "pip install 'touchdownd[terrain]' (laspy is not installed)"
    )
    assert not (tmp_path / "out").exists()


def test_a_laz_survey_without_lazrs(survey, tmp_path, monkeypatch, capsys):
    pytest.importorskip("laspy")
    monkeypatch.setitem(sys.modules, "lazrs", None)
    line = _one_line(capsys, ["bench", "terrain", "--survey", str(survey), "--sites", "2"])
    assert line == (
        "touchdownd bench terrain: decompressing a LAZ survey needs the 'terrain' extra: "
        "pip install 'touchdownd[terrain]' (lazrs is not installed)"
    )


def test_plot_without_matplotlib(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    out = tmp_path / "plot.png"
    line = _one_line(capsys, ["plot", str(REFERENCE), "--out", str(out)])
    assert line == (
        "touchdownd plot: drawing a flight log's plot needs the 'plot' extra: "
        "pip install 'touchdownd[plot]' (matplotlib is not installed)"
    )
    assert not out.exists()


def test_train_classifier_without_matplotlib_stops_before_training(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "tensorflow", None)  # never reached: the curve's extra is said first
    line = _one_line(capsys, ["train", "classifier", str(tmp_path / "data"), "--out", str(tmp_path / "m.tflite")])
    assert line.startswith("touchdownd train classifier: drawing the training curve (MODEL-curve.png) needs the")
    assert "'plot' extra: pip install 'touchdownd[plot]'" in line


def test_the_demo_skips_its_plot_with_a_note(tmp_path, monkeypatch, capsys):
    """``plot_run`` (the demos' plot.png) without matplotlib: a note on stderr, the rest goes on."""
    from touchdownd.plot import plot_run

    (tmp_path / "flight.jsonl").write_bytes(gzip.decompress(REFERENCE.read_bytes()))
    with monkeypatch.context() as m:
        m.setitem(sys.modules, "matplotlib", None)
        assert plot_run(tmp_path) is None
    err = capsys.readouterr().err
    assert err.strip() == (
        "touchdownd demo: note: no plot.png: drawing a flight log's plot needs the 'plot' extra: "
        "pip install 'touchdownd[plot]' (matplotlib is not installed)"
    )
    assert not (tmp_path / "plot.png").exists()
    pytest.importorskip("matplotlib")  # with it: the plot
    assert plot_run(tmp_path) == tmp_path / "plot.png" and (tmp_path / "plot.png").stat().st_size > 0


def test_a_real_process_without_the_extra_exits_2_without_a_traceback(survey, tmp_path):
    code = "import sys\nsys.modules['laspy'] = None\nfrom touchdownd.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    argv = ["terrain", "build", str(survey), "--out", str(tmp_path / "out")]
    r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "Traceback" not in r.stderr and r.stderr.count("\n") == 1, r.stderr
    assert "needs the 'terrain' extra: pip install 'touchdownd[terrain]'" in r.stderr
