"""touchdownd.daemon.build: the one assembly of the daemon (``touchdownd run``, the fault campaign, the rigs)."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from touchdownd.daemon.build import BuildError, build_daemon, build_parts, detection_worker


def _with(cfg, tmp_path, **daemon):
    """``cfg`` with a video file for the camera (the default, /dev/video0, is not on a test machine)."""
    video = tmp_path / "v.mp4"
    video.write_bytes(b"")
    camera = dataclasses.replace(cfg.daemon.camera, source=str(video))
    return dataclasses.replace(cfg, daemon=dataclasses.replace(cfg.daemon, **{"camera": camera, **daemon}))


def test_the_parts_of_the_default_config_on_a_video_file(cfg, tmp_path):
    from touchdownd.daemon.camera import OpenCVCamera
    from touchdownd.vehicle.mavsdk_vehicle import MavsdkVehicle

    parts = build_parts(_with(cfg, tmp_path))
    assert isinstance(parts.camera, OpenCVCamera) and isinstance(parts.vehicle, MavsdkVehicle)
    assert parts.stereo_source is None  # no geometric check configured


def test_a_bad_connection_url_is_a_build_error_naming_it(cfg, tmp_path):
    with pytest.raises(BuildError, match="nowhere://x"):
        build_parts(_with(cfg, tmp_path, connection="nowhere://x"))


def test_a_missing_signing_key_is_a_build_error_naming_the_file(cfg, tmp_path):
    missing = tmp_path / "no.key"
    c = _with(cfg, tmp_path, signing=dataclasses.replace(cfg.daemon.signing, key_file=str(missing)))
    with pytest.raises(BuildError, match="no.key"):
        build_parts(c)


def test_an_unknown_allow_unsigned_message_is_a_build_error_naming_the_section(cfg, tmp_path):
    key = tmp_path / "k.key"
    key.write_text("5a" * 32 + "\n")
    key.chmod(0o600)
    sg = dataclasses.replace(cfg.daemon.signing, key_file=str(key), allow_unsigned=("NOT_A_MESSAGE",))
    with pytest.raises(BuildError, match="daemon.signing"):
        build_parts(_with(cfg, tmp_path, signing=sg))


def test_the_worker_is_made_for_the_configured_camera_model(cfg):
    from touchdownd.perception.worker import DetectionWorker

    w = detection_worker(cfg)(cfg.pad)
    assert isinstance(w, DetectionWorker)


def test_every_assembly_of_the_daemon_goes_through_build_daemon():
    """``touchdownd run``, the fault campaign and the GCS rig construct no ``Daemon`` of their own."""
    import gcsrig

    from touchdownd import cli
    from touchdownd.faults import campaign

    for mod in (cli, campaign, gcsrig):
        src = inspect.getsource(mod)
        assert "build_daemon(" in src and "Daemon(" not in src.replace("build_daemon(", ""), mod.__name__
    assert callable(build_daemon)
