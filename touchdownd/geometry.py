"""Angles from the vehicle to the pad: pixels + gimbal attitude + zoom only.

Frames (see ``touchdownd.records``):

* camera: x right, y down (image ``u``, ``v``), z along the optical axis;
* heading frame: level, x forward along the vehicle's heading, y right, z down.

The gimbal is roll-stabilised: the optical axis for pan ``p`` (clockwise from
the nose) and tilt ``t`` (0 level, -90 down) is
``(cos t cos p, cos t sin p, -sin t)`` in the heading frame.

Two forms of the pixel-to-angle step are provided. ``offsets_linear_deg`` is
the source method's Eq. 14-15 (pixel offset normalised to [-0.5, 0.5] times
the FOV), with Eq. 12-13 (``angles_linear_deg``) adding the gimbal angles.
``pad_direction`` does the same job exactly (pinhole back-projection and a
rotation by the gimbal attitude); the policy uses the exact form, and the
tests show the two agree to within a degree for the small offsets the
tracking loops keep. The exact form stays well defined straight below the
vehicle, where pan/tilt sums are not.

Nothing here uses altitude, range or the marker's 6-DoF pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from touchdownd.camera_model import CameraModel


def wrap_deg(a: float) -> float:
    """Wrap an angle to (-180, 180] degrees."""
    a = math.fmod(a + 180.0, 360.0)
    if a <= 0.0:
        a += 360.0
    return a - 180.0


def focal_length_mm(camera: CameraModel, zoom: float) -> float:
    """Effective focal length f = Z * F0 (mm); zoom clipped to the lens range."""
    z = min(max(zoom, camera.zoom_min), camera.zoom_max)
    return z * camera.focal_length_mm


def fov_deg(camera: CameraModel, zoom: float = 1.0) -> tuple[float, float]:
    """Eq. 16-17: (FOV_h, FOV_v) in degrees, FOV = 2 atan(sensor / 2f)."""
    f = focal_length_mm(camera, zoom)
    return (
        math.degrees(2.0 * math.atan(camera.sensor_width_mm / (2.0 * f))),
        math.degrees(2.0 * math.atan(camera.sensor_height_mm / (2.0 * f))),
    )


def lens_step(zoom: float, target: float | None, rate_per_s: float, dt: float) -> float:
    """A zoom lens moving from ``zoom`` toward ``target`` for ``dt`` s, its zoom
    factor changing by at most ``rate_per_s`` (a factor) per second."""
    if target is None or dt <= 0.0:
        return zoom
    k = rate_per_s**dt
    return min(target, zoom * k) if target > zoom else max(target, zoom / k)


def focal_px(camera: CameraModel, zoom: float, size: tuple[int, int]) -> tuple[float, float]:
    """Focal length in pixels (fx, fy) for an image of ``size`` = (width, height)."""
    f = focal_length_mm(camera, zoom)
    return f / camera.sensor_width_mm * size[0], f / camera.sensor_height_mm * size[1]


def pinhole(camera: CameraModel, zoom: float, size: tuple[int, int]) -> np.ndarray:
    """The pinhole matrix K (px) of an image of ``size`` = (width, height) at ``zoom``, the
    principal point at its centre."""
    fx, fy = focal_px(camera, zoom, size)
    return np.array([[fx, 0.0, size[0] / 2.0], [0.0, fy, size[1] / 2.0], [0.0, 0.0, 1.0]])


def enu_to_heading(east: float, north: float, heading_deg: float) -> tuple[float, float]:
    """A level vector (east, north) in the vehicle's heading frame: (forward, right)."""
    h = math.radians(heading_deg)
    return east * math.sin(h) + north * math.cos(h), east * math.cos(h) - north * math.sin(h)


def zoom_for_focal_px(camera: CameraModel, fx: float, width: int) -> float:
    """Inverse of ``focal_px``: the zoom factor giving ``fx`` pixels at ``width``."""
    return fx * camera.sensor_width_mm / (camera.focal_length_mm * width)


def offsets_linear_deg(u: float, v: float, size: tuple[int, int], fov: tuple[float, float]) -> tuple[float, float]:
    """Eq. 14-15: (phi_u, theta_v) in degrees; +phi_u right, +theta_v up."""
    uc, vc = size[0] / 2.0, size[1] / 2.0
    return (u - uc) / (2.0 * uc) * fov[0], -(v - vc) / (2.0 * vc) * fov[1]


def angles_linear_deg(
    gimbal_pan_deg: float, gimbal_tilt_deg: float, offsets_deg: tuple[float, float]
) -> tuple[float, float]:
    """Eq. 12-13: (phi, theta) = (phi_g + phi_u, theta_g + theta_v) in degrees."""
    return gimbal_pan_deg + offsets_deg[0], gimbal_tilt_deg + offsets_deg[1]


def camera_to_heading(pan_deg: float, tilt_deg: float) -> np.ndarray:
    """Rotation matrix (3x3) taking camera-frame vectors to the heading frame."""
    p, t = math.radians(pan_deg), math.radians(tilt_deg)
    axis = np.array([math.cos(t) * math.cos(p), math.cos(t) * math.sin(p), -math.sin(t)])
    right = np.array([-math.sin(p), math.cos(p), 0.0])
    down = np.cross(axis, right)
    return np.column_stack([right, down, axis])


def pixel_ray(u: float, v: float, size: tuple[int, int], camera: CameraModel, zoom: float) -> np.ndarray:
    """Unit ray through pixel (u, v) in the camera frame (pinhole, no distortion)."""
    fx, fy = focal_px(camera, zoom, size)
    ray = np.array([(u - size[0] / 2.0) / fx, (v - size[1] / 2.0) / fy, 1.0])
    return ray / np.linalg.norm(ray)


@dataclass(frozen=True)
class PadAngles:
    """Direction to the pad in the heading frame, in several equivalent forms (deg).

    ``pan``: clockwise from the heading; ``tilt``: 0 horizon, -90 below;
    ``nadir_forward``/``nadir_right``: angle from the nadir toward forward /
    right (positive = pad ahead / to the right); ``off_nadir``: total angle
    from the nadir. ``offset_u``/``offset_v``: how far the gimbal must pan /
    tilt (deg) to centre the pad (phi_u, theta_v in the source's sense).
    """

    pan: float
    tilt: float
    nadir_forward: float
    nadir_right: float
    off_nadir: float
    offset_u: float
    offset_v: float


def angles_of_direction(d: np.ndarray, gimbal_pan_deg: float, gimbal_tilt_deg: float) -> PadAngles:
    """Describe heading-frame direction ``d`` relative to the vehicle and the gimbal."""
    x, y, z = (float(c) for c in d)
    pan = math.degrees(math.atan2(y, x))
    tilt = math.degrees(math.atan2(-z, math.hypot(x, y)))
    return PadAngles(
        pan=pan,
        tilt=tilt,
        nadir_forward=math.degrees(math.atan2(x, z)),
        nadir_right=math.degrees(math.atan2(y, z)),
        off_nadir=math.degrees(math.atan2(math.hypot(x, y), z)),
        offset_u=wrap_deg(pan - gimbal_pan_deg),
        offset_v=tilt - gimbal_tilt_deg,
    )


def pad_direction(
    u: float,
    v: float,
    size: tuple[int, int],
    camera: CameraModel,
    zoom: float,
    gimbal_pan_deg: float,
    gimbal_tilt_deg: float,
) -> np.ndarray:
    """Unit direction (heading frame) from the camera to the pixel (u, v)."""
    return camera_to_heading(gimbal_pan_deg, gimbal_tilt_deg) @ pixel_ray(u, v, size, camera, zoom)


def project_direction(
    d: np.ndarray,
    size: tuple[int, int],
    camera: CameraModel,
    zoom: float,
    gimbal_pan_deg: float,
    gimbal_tilt_deg: float,
) -> tuple[float, float] | None:
    """Pixel (u, v) where heading-frame direction ``d`` appears (``pad_direction``'s inverse), or
    None when it lies behind the camera."""
    c = camera_to_heading(gimbal_pan_deg, gimbal_tilt_deg).T @ np.asarray(d, float)
    if c[2] <= 1e-9:
        return None
    fx, fy = focal_px(camera, zoom, size)
    return (float(c[0] / c[2] * fx + size[0] / 2.0), float(c[1] / c[2] * fy + size[1] / 2.0))


def relative_yaw_deg(rotation_in_image_deg: float, gimbal_pan_deg: float) -> float:
    """psi: pad heading minus vehicle heading (deg, clockwise), looking down.

    With the camera pointing straight down, image-up is the direction at
    ``gimbal_pan_deg`` from the nose and image-clockwise is clockwise seen
    from above, so a pad axis drawn ``r`` degrees clockwise from image-up
    points ``pan + r`` from the nose.
    """
    return wrap_deg(gimbal_pan_deg + rotation_in_image_deg)


def rotate_heading(d: np.ndarray, yaw_change_deg: float) -> np.ndarray:
    """Express a heading-frame direction after the vehicle yawed by ``yaw_change_deg``.

    A fixed world direction appears to rotate the other way: a clockwise yaw
    of the vehicle decreases the pan to a fixed point.
    """
    a = math.radians(-yaw_change_deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])
