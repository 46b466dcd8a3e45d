"""Depth frames into the ground map: the one path the simulator and the daemon both take.

A depth frame's drop map (``touchdownd.perception.geometric``: m along
gravity below the camera) becomes ``DepthGround``: every few pixels' surface
point as (forward, right, drop) in the camera's level axes (forward toward
the image's top edge), and the frame's footprint on the ground at the
functional altitude (its four corners, forward and right). ``fuse`` turns
them into the local NED frame with the camera's position and the image's
top-edge azimuth, and adds them to a ``GroundMap`` (heights, and the cells
looked at, so that drop-outs are known).

Only frames from at most ``FUSE_BELOW_M`` are fused: the D455's depth error
grows with the square of the range (about 6 cm at 5 m at 848x480, 0.4 m at
9 m at 424x240), and the map's flatness is judged in centimetres.

Units: m, deg; NED (down positive), heights up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from touchdownd.groundmap.grid import GroundMap, MapPose
from touchdownd.perception.geometric import Intrinsics, ground_points

FUSE_BELOW_M = 8.0  # depth frames from higher than this (functional altitude) are too coarse to fuse
FUSE_STEP_PX = 8  # every this-many-th pixel of an 848-wide depth frame (proportionally fewer when smaller)
FUSE_REF_WIDTH = 848


@dataclass(frozen=True, eq=False)
class DepthGround:
    """One depth frame's ground: ``points`` (N x 3 float32: forward, right, drop in m, the camera's
    level axes) and ``footprint`` (4 x 2: the frame's corners on the ground, forward and right, m)."""

    points: np.ndarray
    footprint: np.ndarray


def depth_ground(drop_m: np.ndarray, k: Intrinsics, gravity: np.ndarray, altitude_m: float) -> DepthGround | None:
    """The frame's ``DepthGround`` (module docstring), or None when the functional altitude
    ``altitude_m`` is not finite, not positive or above ``FUSE_BELOW_M``."""
    if not (math.isfinite(altitude_m) and 0.0 < altitude_m <= FUSE_BELOW_M):
        return None
    h, w = drop_m.shape
    step = max(1, FUSE_STEP_PX * w // FUSE_REF_WIDTH)
    pts = ground_points(drop_m, k, gravity, step).astype(np.float32)
    corners = [((u - k.cx) / k.fx, (v - k.cy) / k.fy) for u, v in ((0, 0), (w - 1, 0), (w - 1, h - 1), (0, h - 1))]
    foot = np.array([[-yn * altitude_m, xn * altitude_m] for xn, yn in corners], np.float32)
    return DepthGround(pts, foot)


def ground_problem(g: object) -> str | None:
    """Why ``g`` (from a worker) is not a usable ``DepthGround`` (None: it is)."""
    if not isinstance(g, DepthGround):
        return f"ground is a {type(g).__name__}, not a DepthGround"
    p, f = g.points, g.footprint
    if not (isinstance(p, np.ndarray) and p.ndim == 2 and p.shape[1] == 3 and p.dtype.kind == "f"):
        return "ground points are not an N x 3 float array"
    if not (isinstance(f, np.ndarray) and f.shape == (4, 2) and np.all(np.isfinite(f))):
        return "ground footprint is not 4 finite corners"
    return None


def fuse(m: GroundMap, g: DepthGround, pose: MapPose, azimuth_deg: float, now: float) -> str | None:
    """Add ``g`` to ``m``: the camera at ``pose`` (its north, east, down; the pose's time, attitude
    and staleness checked by the map), the image's top edge toward ``azimuth_deg`` (clockwise from
    north: the heading plus the camera's mount yaw). Returns None, or why the map did not take it."""
    if not math.isfinite(azimuth_deg):
        return m.reject("pose not finite")
    a = math.radians(azimuth_deg)
    ca, sa = math.cos(a), math.sin(a)
    p = g.points.astype(np.float64)
    ned = np.column_stack(
        [pose.north_m + p[:, 0] * ca - p[:, 1] * sa, pose.east_m + p[:, 0] * sa + p[:, 1] * ca, pose.down_m + p[:, 2]]
    )
    f = g.footprint.astype(np.float64)
    poly = np.column_stack([pose.north_m + f[:, 0] * ca - f[:, 1] * sa, pose.east_m + f[:, 0] * sa + f[:, 1] * ca])
    return m.add_depth(ned, poly, pose, now)
