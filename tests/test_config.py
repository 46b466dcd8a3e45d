"""The configuration schema: defaults load; every bad file names key, value, expectation."""

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from touchdownd.config import CONFIG_DIR, ConfigError, load_config


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(f"include: [{CONFIG_DIR}/cameras.yaml, {CONFIG_DIR}/pads.yaml, {CONFIG_DIR}/policy.yaml]\n" + text)
    return p


def test_default_config_has_h20t_cameras_pads_and_policy(cfg):
    assert {"h20t-wide", "h20t-zoom", "h20t-ir", "generic-1080p"} <= set(cfg.cameras)
    z = cfg.cameras["h20t-zoom"]
    assert (z.focal_length_mm, z.sensor_width_mm, z.sensor_height_mm) == (6.83, 7.41, 5.56)
    assert z.zoom_max * z.focal_length_mm == pytest.approx(119.94, abs=0.05)
    assert cfg.cameras["h20t-ir"].resolution == (640, 512)
    pad = cfg.pads["visual-concentric"]
    assert [(m.family, m.id, m.size_m) for m in pad.markers] == [
        ("tagCustom48h12", 2, 1.0),
        ("tagCustom48h12", 1, 0.2),
        ("tagCustom48h12", 0, 0.04),
    ]
    assert cfg.pads["ir-passive"].markers[0].inverted and not cfg.pads["ir-active"].markers[0].inverted
    p = cfg.policy
    assert p.approach.forward_gain == 2.82 and p.approach.right_gain == 1.41
    assert p.clamps.forward_m_s == (-0.5, 2.0) and p.clamps.yaw_rate_deg_s == (-10.0, 10.0)
    sr = p.search
    assert (sr.yaw_rate_deg_s, sr.tilt_rate_deg_s, sr.down_max_s, sr.up_max_s) == (10.0, 30.0, 3.4, 3.2)
    span = sr.tilt_max_deg - sr.tilt_min_deg
    # every sweep reaches the far tilt limit, the gimbal can move that fast, and the spin is within Table 4's clamp
    assert min(sr.down_max_s, sr.up_max_s) * sr.tilt_rate_deg_s >= span
    assert sr.tilt_rate_deg_s <= p.clamps.gimbal_rate_deg_s
    assert p.clamps.yaw_rate_deg_s[0] <= sr.yaw_rate_deg_s <= p.clamps.yaw_rate_deg_s[1]
    assert sr.down_max_s != sr.up_max_s  # out of step with the turn
    assert p.descent.commit_max_zoom == 2.0 and p.descent.commit_min_pixel_size == 0.32
    assert cfg.daemon.commit == "touchdownd"  # today's plain LAND unless precland is asked for


@pytest.mark.parametrize(
    "text,message",
    [
        ("policy: {approach: {forward_gain: fast}}", "policy.approach.forward_gain = 'fast': expected a finite number"),
        (
            "policy: {approach: {forward_gain: 99}}",
            "policy.approach.forward_gain = 99.0: expected a number in [0.0, 10.0]",
        ),
        ("policy: {aproach: {}}", "policy.aproach = {}: unknown key"),
        ("pad: nowhere", "pad = 'nowhere': unknown pad"),
        ("policy: {clamps: {forward_m_s: [2, -1]}}", "policy.clamps.forward_m_s = [2, -1]: expected [low, high]"),
        ("cameras: {h20t-zoom: {kind: thermal}}", "cameras.h20t-zoom.kind = 'thermal': expected one of wide, zoom, ir"),
        ("pads: {x: {markers: [{family: tag16h5, id: 1}]}}", "pads.x.markers[0].family = 'tag16h5'"),
        ("pads: {x: {markers: [{family: tag36h11, id: 9999}]}}", "pads.x.markers[0].id = 9999: expected 0..586"),
        ("policy: {search: {static_duration_s: .nan}}", "static_duration_s = nan: expected a finite number"),
        ("detector: {max_hamming: true}", "detector.max_hamming = True: expected an integer"),
        ("policy: {zoom: {look_down_fill: 0.9}}", "policy.zoom.look_down_fill = 0.9: expected <= look_down_fill_max"),
        ("daemon: {camera: {fixed_zoom: 3.0}}", "daemon.camera.fixed_zoom = 3.0: a fixed zoom above"),
        ("daemon: {commit: arducopter}", "daemon.commit = 'arducopter': expected one of touchdownd, precland"),
        ("daemon: {commit: 1}", "daemon.commit = 1: expected a string"),
        ("daemon: {vehicle: dji}", "daemon.vehicle = 'dji': expected one of mavlink, psdk"),
        ("daemon: {vehicle: psdk}", "a DJI aircraft is reached at psdk:///PATH/TO/BRIDGE.sock"),
        ("daemon: {connection: 'psdk:///run/b.sock'}", "and only with daemon.vehicle: psdk"),
        (
            "daemon: {vehicle: psdk, connection: 'psdk:///run/b.sock', commit: precland}",
            "DJI has no precision-landing input",
        ),
        ("daemon: {camera: {latency_s: -0.1}}", "daemon.camera.latency_s = -0.1: expected a number in [0.0, 2.0]"),
        ("daemon: {camera: {latency_jitter_s: soon}}", "daemon.camera.latency_jitter_s = 'soon': expected a finite"),
    ],
)
def test_bad_values_name_key_value_and_expectation(tmp_path, text, message):
    with pytest.raises(ConfigError) as e:
        load_config(write(tmp_path, text))
    assert message in str(e.value)
    assert str(tmp_path / "c.yaml") in str(e.value)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config file"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("policy: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    top = tmp_path / "list.yaml"
    top.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="expected a mapping at the top level"):
        load_config(top)


def test_include_cycle_is_reported(tmp_path):
    (tmp_path / "a.yaml").write_text("include: [b.yaml]\n")
    (tmp_path / "b.yaml").write_text("include: [a.yaml]\n")
    with pytest.raises(ConfigError, match="include cycle"):
        load_config(tmp_path / "a.yaml")


def test_overrides_merge_section_by_section(tmp_path):
    cfg = load_config(write(tmp_path, yaml.safe_dump({"policy": {"descent": {"up_m_s": -0.3}}})))
    assert cfg.policy.descent.up_m_s == -0.3
    assert cfg.policy.descent.horizontal_gain == 0.10  # untouched key keeps its file value


# ----------------------------------------------- import layering (issue 8, F)
def _modules_after(code: str) -> set[str]:
    """The touchdownd modules a fresh interpreter has imported after ``code``."""
    script = f"import sys\n{code}\nprint(' '.join(m for m in sys.modules if m.startswith('touchdownd')))"
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=True)
    return set(r.stdout.split())


def test_geometry_does_not_import_the_config_loader():
    mods = _modules_after("import touchdownd.geometry")
    assert "touchdownd.geometry" in mods and "touchdownd.config" not in mods, sorted(mods)


def test_loading_the_config_does_not_import_the_vehicle_side():
    mods = _modules_after("import touchdownd.config as c\nc.load_config()")
    assert not any(m.startswith("touchdownd.vehicle") for m in mods), sorted(mods)


def test_camera_model_is_still_importable_from_config():
    from touchdownd import config, geometry

    assert config.CameraModel is geometry.CameraModel


@pytest.mark.parametrize(
    "safety,message",
    [
        ({"handover_mode": ""}, "daemon.safety.handover_mode = '': expected a flight mode name"),
        ({"land_mode": "land"}, "daemon.safety.land_mode = 'land': expected a flight mode name"),
        ({"fallback_mode": "POS HOLD"}, "daemon.safety.fallback_mode = 'POS HOLD': expected"),
    ],
)
def test_mode_names_are_checked_for_syntax(tmp_path, safety, message):
    with pytest.raises(ConfigError) as e:
        load_config(write(tmp_path, yaml.safe_dump({"daemon": {"safety": safety}})))
    assert message in str(e.value)


def test_mode_names_are_not_checked_against_an_autopilot(tmp_path):
    # which autopilot the vehicle runs is known only once it is connected: the vehicle side checks
    cfg = load_config(write(tmp_path, yaml.safe_dump({"daemon": {"safety": {"fallback_mode": "HOVER"}}})))
    assert cfg.daemon.safety.fallback_mode == "HOVER"
    cfg = load_config(write(tmp_path, yaml.safe_dump({"daemon": {"safety": {"fallback_mode": ""}}})))
    assert cfg.daemon.safety.fallback_mode == ""


# ------------------------------------------------ duplicate keys (issue 8, D)
def test_a_duplicate_top_level_key_is_an_error_naming_key_and_lines(tmp_path):
    p = write(tmp_path, "daemon:\n  allowed_systems: [1, 255]\nrig: h20t\ndaemon:\n  component_id: 191\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert str(p) in msg and "daemon: duplicate key at line 5 (first at line 2)" in msg, msg


def test_a_duplicate_nested_key_names_its_path(tmp_path):
    p = write(tmp_path, "policy:\n  clamps:\n    max_speed_m_s: 2.0\n    max_speed_m_s: 5.0\n")
    with pytest.raises(ConfigError, match=r"policy\.clamps\.max_speed_m_s: duplicate key at line 5 \(first at line 4"):
        load_config(p)
    p = write(tmp_path, "pads:\n  x:\n    markers:\n      - {family: tag36h11, id: 1, id: 2}\n")
    with pytest.raises(ConfigError, match=r"pads\.x\.markers\[0\]\.id: duplicate key at line 5"):
        load_config(p)


def test_yaml_merge_keys_and_includes_are_not_duplicates(tmp_path):
    text = (
        "daemon:\n  safety: &s {hold_s: 1.0, max_distance_m: 50.0}\n"
        "policy:\n  recovery:\n    <<: {ascent_max_s: 4.0, zoom_out_max_s: 3.0}\n    ascent_max_s: 6.0\n"
    )
    cfg = load_config(write(tmp_path, text))
    assert cfg.policy.recovery.ascent_max_s == 6.0 and cfg.policy.recovery.zoom_out_max_s == 3.0
    assert cfg.daemon.safety.max_distance_m == 50.0


# -------------------------------------------- tuple element bounds (issue 8, D)
@pytest.mark.parametrize(
    "text,message",
    [
        (
            "policy: {clamps: {forward_m_s: [-1, 1.0e+40]}}",
            "policy.clamps.forward_m_s[1] = 1e+40: expected a number in",
        ),
        ("policy: {clamps: {right_m_s: [-25, 1]}}", "policy.clamps.right_m_s[0] = -25.0: expected a number in [-20.0"),
        ("policy: {clamps: {up_m_s: [-1, 21]}}", "policy.clamps.up_m_s[1] = 21.0: expected a number in"),
        ("policy: {clamps: {yaw_rate_deg_s: [-200, 10]}}", "policy.clamps.yaw_rate_deg_s[0] = -200.0: expected"),
        ("policy: {clamps: {gimbal_tilt_deg: [-1.0e+300, 0]}}", "policy.clamps.gimbal_tilt_deg[0] = -1e+300: expected"),
        ("policy: {clamps: {gimbal_tilt_deg: [-90, 45]}}", "policy.clamps.gimbal_tilt_deg[1] = 45.0: expected"),
        ("policy: {clamps: {gimbal_pan_deg: [-1.0e+300, 1.0e+300]}}", "policy.clamps.gimbal_pan_deg[0] = -1e+300"),
        ("pads: {x: {markers: [{family: tag36h11, id: 1, offset_m: [1.0e+9, 0]}]}}", "offset_m[0] = 1000000000.0"),
        ("cameras: {c: {kind: wide, resolution: [1920, 99999]}}", "cameras.c.resolution[1] = 99999: expected an"),
        ("policy: {clamps: {up_m_s: [0.2, 1.0]}}", "policy.clamps.up_m_s = [0.2, 1.0]: expected low <= 0 <= high"),
    ],
)
def test_every_numeric_tuple_element_is_bounded(tmp_path, text, message):
    with pytest.raises(ConfigError) as e:
        load_config(write(tmp_path, text))
    assert message in str(e.value)


# ------------------------------------------------ lo/hi pairs (issue 8, D)
@pytest.mark.parametrize(
    "data,message",
    [
        (
            {"daemon": {"safety": {"min_altitude_m": 50.0, "max_altitude_m": 40.0}}},
            "daemon.safety.min_altitude_m = 50.0: expected below daemon.safety.max_altitude_m (40.0)",
        ),
        (
            {"policy": {"search": {"tilt_min_deg": -20.0, "tilt_max_deg": -30.0}}},
            "policy.search.tilt_min_deg = -20.0: expected <= policy.search.tilt_max_deg (-30.0)",
        ),
        (
            {"policy": {"recovery": {"detection_hold_s": 1.5, "detection_lost_s": 1.0}}},
            "policy.recovery.detection_hold_s = 1.5: expected <= policy.recovery.detection_lost_s (1.0)",
        ),
        (
            {"policy": {"descent": {"realign_deg": 1.0}, "align": {"horizontal_aligned_deg": 2.0}}},
            "policy.descent.realign_deg = 1.0: expected >= policy.align.horizontal_aligned_deg (2.0)",
        ),
        (
            {"cameras": {"c": {"kind": "zoom", "zoom_min": 4.0, "zoom_max": 2.0}}},
            "cameras.c.zoom_max = 2.0: expected >= zoom_min (4.0)",
        ),
    ],
)
def test_low_high_pairs_are_checked_and_name_both_keys(tmp_path, data, message):
    with pytest.raises(ConfigError) as e:
        load_config(write(tmp_path, yaml.safe_dump(data)))
    assert message in str(e.value)


def test_the_default_connection_listens_on_loopback_only(cfg):
    # mavlink-router on the same machine sends to 127.0.0.1:14540; 0.0.0.0 took commands from every interface
    from touchdownd.config import DaemonConfig

    assert DaemonConfig().connection == "udpin://127.0.0.1:14540"
    assert cfg.daemon.connection == "udpin://127.0.0.1:14540"


def test_camera_latency_is_null_by_default_and_takes_a_number(cfg, tmp_path):
    assert cfg.daemon.camera.latency_s is None and cfg.daemon.camera.latency_jitter_s is None
    c = load_config(write(tmp_path, "daemon: {camera: {latency_s: 0.12, latency_jitter_s: null}}"))
    assert c.daemon.camera.latency_s == 0.12 and c.daemon.camera.latency_jitter_s is None


def test_a_camera_latency_beyond_the_detection_hold_is_refused_naming_both(tmp_path):
    """Every detection would arrive older than the hold: the vehicle would never be steered."""

    path = tmp_path / "c.yaml"
    inc = f"include: [{CONFIG_DIR / 'default.yaml'}]\n"
    path.write_text(inc + "daemon:\n  camera: {latency_s: 0.35}\npolicy:\n  recovery: {detection_hold_s: 0.3}\n")
    with pytest.raises(ConfigError, match=r"daemon.camera.latency_s = 0.35.*policy.recovery.detection_hold_s"):
        load_config(str(path))
    path.write_text(inc + "daemon:\n  camera: {latency_s: 0.35}\npolicy:\n  recovery: {detection_hold_s: 0.8}\n")
    assert load_config(str(path)).daemon.camera.latency_s == 0.35


def test_a_dji_vehicle_through_the_psdk_bridge(tmp_path):
    text = (
        "daemon: {vehicle: psdk, connection: 'psdk:///run/touchdownd-psdk/psdk.sock',\n"
        "         safety: {handover_mode: SDK, fallback_mode: P_GPS, land_mode: LAND}}\n"
    )
    cfg = load_config(write(tmp_path, text))
    assert cfg.daemon.vehicle == "psdk" and cfg.daemon.safety.fallback_mode == "P_GPS"
    assert load_config(write(tmp_path, "")).daemon.vehicle == "mavlink"


def test_whycode_pads_load_and_bad_ones_are_named(tmp_path, cfg):
    (m,) = cfg.pads["whycode-single"].markers
    assert (m.family, m.id, m.size_m) == ("whycode6", 3, 1.3)
    with pytest.raises(ConfigError, match=r"pads.w.markers\[0\].id = 10: expected 1..9 for whycode6"):
        load_config(str(write(tmp_path, "pads:\n  w:\n    markers:\n      - {family: whycode6, id: 10}\n")))
    with pytest.raises(ConfigError, match="expected one of .*whycode8"):
        load_config(str(write(tmp_path, "pads:\n  w:\n    markers:\n      - {family: whycode5, id: 1}\n")))


def test_a_marker_offset_is_a_vector_not_a_range(tmp_path, cfg):
    """offset_m is (forward, right): forward > right is a place on the pad, not a reversed range
    (the bundle's first marker sits ahead and to the left)."""
    offsets = [m.offset_m for m in cfg.pads["whycode-bundle"].markers]
    assert offsets == [(0.25, -0.25), (0.25, 0.25), (-0.25, 0.25), (-0.25, -0.25)]
    # a real range is still checked
    with pytest.raises(ConfigError, match=r"policy.clamps.forward_m_s = \[2.0, -0.5\]: expected \[low, high\]"):
        load_config(str(write(tmp_path, "policy:\n  clamps:\n    forward_m_s: [2.0, -0.5]\n")))


def test_a_bad_whycode_choice_is_named(tmp_path):
    with pytest.raises(ConfigError, match="detector.whycode_choice = 'multi': expected one of orig, ellipse"):
        load_config(str(write(tmp_path, "detector:\n  whycode_choice: multi\n")))


def test_the_whycode_choices_are_the_detectors_methods():
    from touchdownd.config import DetectorConfig
    from touchdownd.perception.whycode import METHODS

    assert DetectorConfig.WHYCODE_CHOICES == METHODS  # config stays free of the detector's imports
