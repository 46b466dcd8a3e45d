"""Where the configuration comes from: the packaged defaults, then /etc/touchdownd/touchdownd.yaml
(``$TOUCHDOWND_SYSTEM_CONFIG`` in these tests) if it exists, then ``--config``, section by section."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import touchdownd.config as config
from touchdownd.cli import main
from touchdownd.config import CONFIG_DIR, DEFAULT_CONFIG, SYSTEM_CONFIG_ENV, ConfigError, config_layers, load_config


@pytest.fixture
def system(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A system file (not yet written) that the loader takes as /etc/touchdownd/touchdownd.yaml."""
    p = tmp_path / "etc" / "touchdownd.yaml"
    p.parent.mkdir()
    monkeypatch.setenv(SYSTEM_CONFIG_ENV, str(p))
    return p


def test_the_defaults_are_package_data_beside_the_module():
    assert CONFIG_DIR == Path(config.__file__).resolve().parent / "defaults"
    assert {p.name for p in CONFIG_DIR.glob("*.yaml")} >= {
        "default.yaml", "cameras.yaml", "daemon.yaml", "depth_cameras.yaml", "pads.yaml", "policy.yaml",
    }  # fmt: skip
    assert not (Path(__file__).parents[1] / "config").exists()  # no second copy at the repository's top


def test_the_default_system_file_is_etc_touchdownd(monkeypatch):
    monkeypatch.delenv(SYSTEM_CONFIG_ENV)
    assert config.SYSTEM_CONFIG == Path("/etc/touchdownd/touchdownd.yaml")
    seen = config.system_config()
    assert seen == (config.SYSTEM_CONFIG if config.SYSTEM_CONFIG.exists() else None)


def test_without_a_system_file_or_config_the_packaged_defaults_load(system):
    assert config_layers() == [DEFAULT_CONFIG]
    cfg = load_config()
    assert cfg.daemon.connection == "udpin://127.0.0.1:14540" and cfg.daemon.camera.source == "/dev/video0"


def test_the_system_file_overrides_the_defaults_section_by_section(system):
    system.write_text("daemon:\n  connection: serial:///dev/null:921600\n  camera: {source: rtsp://10.1.2.3/s}\n")
    assert config_layers() == [DEFAULT_CONFIG, system]
    cfg = load_config()
    assert cfg.daemon.connection == "serial:///dev/null:921600"
    assert cfg.daemon.camera.source == "rtsp://10.1.2.3/s"
    assert cfg.daemon.camera.model == "generic-1080p"  # the rest of daemon.camera: still the default
    assert "h20t-zoom" in cfg.cameras and cfg.pad == "visual-concentric"


def test_config_overrides_the_system_file_which_keeps_what_config_does_not_set(system, tmp_path):
    system.write_text("daemon:\n  connection: udpin://127.0.0.1:14550\n  recorder: {dir: /srv/flights}\n")
    user = tmp_path / "user.yaml"
    user.write_text("daemon:\n  connection: udpin://127.0.0.1:14560\npad: ir-active\n")
    assert config_layers(user) == [DEFAULT_CONFIG, system, user]
    cfg = load_config(user)
    assert cfg.daemon.connection == "udpin://127.0.0.1:14560"  # --config wins
    assert cfg.daemon.recorder.dir == "/srv/flights"  # the system file's, kept
    assert cfg.pad == "ir-active"
    assert cfg.daemon.recorder.keep == 50  # the packaged default


def test_config_naming_the_system_file_reads_it_once(system):
    system.write_text("pad: ir-passive\n")
    assert config_layers(system) == [DEFAULT_CONFIG, system]
    assert load_config(str(system)).pad == "ir-passive"


def test_includes_still_merge_relative_to_their_file(system, tmp_path):
    (tmp_path / "site.yaml").write_text("daemon:\n  allowed_systems: [254]\n")
    user = tmp_path / "user.yaml"
    user.write_text("include: [site.yaml]\ndaemon:\n  component_id: 190\n")
    cfg = load_config(user)
    assert cfg.daemon.allowed_systems == (254,) and cfg.daemon.component_id == 190


def test_a_file_that_includes_the_old_way_loads_the_same(system, tmp_path):
    """A config written with ``include: [.../default.yaml]`` (SITL, the PSDK demo, older vehicles): the
    packaged defaults are not merged again over the system file (that would undo its settings)."""
    system.write_text("daemon:\n  connection: udpin://127.0.0.1:14550\n")
    user = tmp_path / "user.yaml"
    user.write_text(f"include: [{DEFAULT_CONFIG}]\npolicy: {{approach: {{forward_gain: 1.0}}}}\n")
    plain = tmp_path / "plain.yaml"
    plain.write_text("policy: {approach: {forward_gain: 1.0}}\n")
    assert load_config(user) == load_config(plain)
    cfg = load_config(user)
    assert cfg.policy.approach.forward_gain == 1.0 and cfg.daemon.connection == "udpin://127.0.0.1:14550"
    parts = tmp_path / "parts.yaml"  # the packaged parts named one by one (tests/test_config.py's way)
    parts.write_text(f"include: [{CONFIG_DIR}/cameras.yaml, {CONFIG_DIR}/daemon.yaml]\n")
    assert load_config(parts).daemon.connection == "udpin://127.0.0.1:14550"


def test_a_missing_config_is_one_error_naming_it(system, tmp_path):
    with pytest.raises(ConfigError, match=r"missing\.yaml: cannot read config file \(No such file or directory\)"):
        load_config(tmp_path / "missing.yaml")


def test_a_system_file_that_exists_but_cannot_be_read_is_an_error_not_skipped(system):
    system.mkdir()  # something there that is no readable file (as root, a mode 000 file would still be read)
    assert config.system_config() == system
    with pytest.raises(ConfigError, match=r"touchdownd\.yaml: cannot read config file"):
        load_config()


def test_an_empty_variable_means_no_system_file(monkeypatch, tmp_path):
    monkeypatch.setenv(SYSTEM_CONFIG_ENV, "")
    assert config.system_config() is None
    assert config_layers(tmp_path / "x.yaml") == [DEFAULT_CONFIG, tmp_path / "x.yaml"]


def test_an_error_names_the_files_above_the_defaults(system, tmp_path):
    system.write_text("daemon:\n  connect_timeout_s: fast\n")
    user = tmp_path / "user.yaml"
    user.write_text("pad: ir-active\n")
    with pytest.raises(ConfigError) as e:
        load_config(user)
    assert str(e.value) == f"{system} + {user}: daemon.connect_timeout_s = 'fast': expected a finite number"


def test_the_command_line_says_a_missing_config_in_one_line(system, tmp_path, capsys):
    missing = tmp_path / "missing.yaml"
    assert main(["--config", str(missing), "demo", "--no-video"]) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [
        f"touchdownd: config error: {missing}: cannot read config file (No such file or directory)"
    ]


def test_the_settings_template_loads_as_is_and_with_its_examples_uncommented(system):
    """systemd/touchdownd.yaml: '#' then a key (its indentation after the '#') is an example line;
    uncommented, the examples must be valid settings."""
    template = Path(__file__).parents[1] / "systemd" / "touchdownd.yaml"
    text = template.read_text()
    system.write_text(text)
    assert load_config() == load_config(DEFAULT_CONFIG)  # all comments: the defaults
    example = re.compile(r"#( *[A-Za-z_][A-Za-z0-9_]*:( |$))")
    examples = "".join(example.sub(r"\1", ln, count=1) if example.match(ln) else ln for ln in text.splitlines(True))
    assert "daemon:\n" in examples and "  connection: " in examples and "pad: " in examples
    system.write_text(examples)
    cfg = load_config()
    assert cfg.daemon.connection == "udpin://127.0.0.1:14540" and cfg.daemon.camera.source == "/dev/video0"
