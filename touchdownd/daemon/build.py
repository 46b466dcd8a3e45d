"""One assembly of the daemon from its configuration.

``touchdownd run``, the fault campaign and the test rigs build the daemon here,
so that what flies and what is tested are put together the same way:

* ``build_parts(cfg)``: the camera (an OpenCV source, or the PSDK bridge's
  live view for ``psdk://``), the stereo pair's source when the geometric
  check is enabled, and the vehicle (MAVSDK, with MAVLink 2 signing when
  ``daemon.signing.key_file`` is set, or the PSDK bridge). Each is checked as
  it is made; nothing talks to the vehicle yet (``Vehicle.connect`` does);
  a bad source, connection URL or signing key raises ``BuildError`` naming it.
* ``detection_worker(cfg)``: the marker detection worker for a pad, on the
  configured camera model.
* ``build_daemon(cfg, vehicle, camera, ...)``: the ``Daemon`` over those
  parts (the worker factory defaulting to ``detection_worker(cfg)``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from touchdownd.config import Config
from touchdownd.daemon.app import Daemon
from touchdownd.daemon.camera import CameraUnavailable, OpenCVCamera
from touchdownd.perception.worker import DetectionWorker
from touchdownd.vehicle.port import BadConnectionUrl, Vehicle
from touchdownd.vehicle.signed_link import SignedLink, SigningKeyError, load_key


class BuildError(ValueError):
    """A part of the daemon could not be made from the configuration (the message names it)."""


@dataclass
class Parts:
    """What the daemon runs on: its camera, the stereo pair's source (None: no geometric check)
    and the vehicle. The caller starts and closes them (``Daemon.run`` does not)."""

    camera: Any
    stereo_source: OpenCVCamera | None
    vehicle: Vehicle


def build_parts(cfg: Config, loop_camera_file: bool = False) -> Parts:
    """The camera, stereo source and vehicle of ``cfg.daemon``; ``loop_camera_file``: a video file
    as the camera starts again at its end (rehearsals). Raises ``BuildError``."""
    dm = cfg.daemon
    model = cfg.cameras[dm.camera.model]
    try:
        camera: Any
        if dm.camera.source.startswith("psdk://"):
            # the PSDK bridge's live view (H.264 on its video socket): decoded here
            from touchdownd.psdk.vehicle import socket_path
            from touchdownd.psdk.video import PsdkCamera

            camera = PsdkCamera(
                socket_path(dm.camera.source),
                model.name,
                dm.camera.latency_s or 0.0,
                dm.camera.latency_jitter_s,
                dm.camera.retry_s,
            )
        else:
            camera = OpenCVCamera(
                dm.camera.source,
                model.name,
                dm.camera.retry_s,
                loop_file=loop_camera_file,
                latency_s=dm.camera.latency_s,
                jitter_s=dm.camera.latency_jitter_s,
            )
        stereo_source = None
        if dm.geometric.enabled:
            stereo_source = OpenCVCamera(
                dm.geometric.source,
                dm.geometric.stereo_camera,
                dm.geometric.retry_s,
                loop_file=loop_camera_file,
                latency_s=dm.geometric.latency_s,
            )
        vehicle: Vehicle
        if dm.vehicle == "psdk":
            from touchdownd.psdk.vehicle import PsdkVehicle

            vehicle = PsdkVehicle(dm.connection)
        else:
            from touchdownd.vehicle.mavsdk_vehicle import MavsdkVehicle

            signing = None
            if dm.signing.key_file:
                sg = dm.signing
                key = load_key(sg.key_file)
                try:
                    signing = SignedLink(
                        dm.connection,
                        key,
                        sg.link_id,
                        require_signed=sg.require_signed,
                        allow_unsigned=sg.allow_unsigned,
                        timestamp_file=sg.timestamp_file or None,
                    )
                except ValueError as e:  # e.g. an allow_unsigned name the MAVLink dialect does not know
                    raise BuildError(f"daemon.signing: {e}") from e
            zoom = (model.zoom_min, model.zoom_max) if dm.camera.zoom_control else None
            vehicle = MavsdkVehicle(
                dm.connection,
                dm.component_id,
                dm.gimbal_protocol,
                zoom,
                1.0 / cfg.policy.control_rate_hz,
                dm.camera.zoom_component,
                signing=signing,
            )
    except (CameraUnavailable, BadConnectionUrl, SigningKeyError) as e:
        raise BuildError(str(e)) from e
    return Parts(camera, stereo_source, vehicle)


def detection_worker(cfg: Config) -> Callable[[str], DetectionWorker]:
    """The daemon's worker factory: a pad's name -> its detection worker on the configured camera."""
    model = cfg.cameras[cfg.daemon.camera.model]

    def worker(pad: str) -> DetectionWorker:
        return DetectionWorker(cfg.pads[pad], cfg.detector, {model.name: model})

    return worker


def build_daemon(
    cfg: Config,
    vehicle: Vehicle,
    camera: Any,
    *,
    stereo_source: OpenCVCamera | None = None,
    worker: Callable[[str], DetectionWorker] | None = None,
) -> Daemon:
    """The daemon over its parts (``build_parts``, or a test's own); ``worker`` defaults to
    ``detection_worker(cfg)``."""
    return Daemon(cfg, vehicle, camera, worker or detection_worker(cfg), stereo_source=stereo_source)
