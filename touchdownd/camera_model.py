"""A camera's optics (``CameraModel``), apart from the configuration loader.

``CameraModel`` is part of the configuration schema (``cameras.yaml``), but
the pure core uses it too: ``touchdownd.geometry`` turns pixels into angles
with it. It lives here, below both, so that importing the geometry does not
import ``touchdownd.config`` (and, through its checks, the perception side);
``touchdownd.config`` re-exports it, so ``from touchdownd.config import
CameraModel`` keeps working. Field bounds come from ``touchdownd.schema``.

Units: millimetres for the sensor and lens, pixels for resolutions, zoom as
a factor of ``focal_length_mm``.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass

from touchdownd.schema import num, span


@dataclass(frozen=True)
class CameraModel:
    """A camera's optics. FOV_h = 2 atan(w / 2f), f = zoom * focal_length_mm.

    ``resolution`` is the stream as it arrives, and the size the detector
    decodes at (full-resolution tracking windows and search tiles);
    ``processing_resolution`` the size its whole-frame quad search is
    decimated to, and of its search tiles (the source method resized
    1920x1440 to 800x600 and detected there).
    ``kind`` wide|zoom|ir; an IR camera gets inversion/equalisation per pad
    marker spectrum and no zoom policy.
    """

    name: str
    kind: str
    sensor_width_mm: float = num(6.29, 0.1, 100.0)
    sensor_height_mm: float = num(4.71, 0.1, 100.0)
    focal_length_mm: float = num(4.5, 0.1, 1000.0)
    zoom_min: float = num(1.0, 1.0, 200.0)
    zoom_max: float = num(1.0, 1.0, 200.0)
    resolution: tuple[int, int] = span((1920, 1440), 16, 8192, "width, height (px)")
    processing_resolution: tuple[int, int] = span((800, 600), 16, 8192, "width, height (px)")
    zoom_rate_per_s: float = num(2.0, 1.0, 100.0, "zoom lens speed: factor per second")

    KINDS: typing.ClassVar[tuple[str, ...]] = ("wide", "zoom", "ir", "depth")


@dataclass(frozen=True)
class StereoCameraModel:
    """A stereo depth camera: two rectified imagers of one ``CameraModel`` (``imager``, a name in
    ``cameras``, of kind ``depth``) a ``baseline_m`` apart.

    ``arrangement`` ``horizontal``: the second imager to the first's right (image +x, as OpenCV's
    block matchers expect); ``vertical``: below it (image +y; the Matrice's downward pair), so the
    pair and its calibration are transposed before matching and the disparity back after.
    ``depth_range_m`` the range the camera resolves (near, far), which sets the matcher's
    disparity search. ``attitude``: where gravity comes from, ``vehicle`` (the autopilot's fused
    attitude, a camera fixed to the frame) or ``imu`` (the camera's own accelerometer and
    gyroscope, fused by an exponential moving average). ``mount_yaw_deg`` (``vehicle`` attitude):
    the camera looks straight down and its image's top edge points this far clockwise from the
    nose (deg, body frame; 0: toward the nose). ``source``: where the numbers come from.
    """

    name: str
    imager: str
    baseline_m: float = num(0.095, 0.01, 2.0, "distance between the imagers' optical centres (m)")
    arrangement: str = "horizontal"
    depth_range_m: tuple[float, float] = span((0.6, 20.0), 0.05, 200.0, "near, far (m)")
    rate_hz: float = num(30.0, 1.0, 120.0, "depth frames per second")
    attitude: str = "vehicle"
    mount_yaw_deg: float = num(0.0, -180.0, 180.0, "image top edge's azimuth from the nose (deg, clockwise)")
    source: str = ""

    ARRANGEMENTS: typing.ClassVar[tuple[str, ...]] = ("horizontal", "vertical")
    ATTITUDES: typing.ClassVar[tuple[str, ...]] = ("vehicle", "imu")
