"""Depth frames into the ground map: the one path the simulator and the daemon both take.

A depth frame's drop map (``touchdownd.perception.geometric``: m along
gravity below the camera) becomes ``DepthGround``: every few pixels' surface
point as (forward, right, drop) in the camera's level axes (forward toward
the image's top edge), the frame's footprint per metre of height (its four
corners, forward and right, on ground 1 m below) and the depth camera's own
altitude (NaN when it measured none). ``fuse`` turns them into the local NED
frame with the camera's position and the image's top-edge azimuth, and adds
them to a ``GroundMap`` (heights, and the cells looked at, so that drop-outs
are known).

Only returns from at most ``FUSE_BELOW_M`` are fused: the D455's depth error
grows with the square of the range (about 6 cm at 5 m at 848x480, 0.4 m at
9 m at 424x240), and the map's flatness is judged in centimetres.

The footprint is laid at the depth camera's altitude; a frame that measured
none (water, glass: nothing returned) is laid at the map's estimate instead
(``touchdownd.groundmap.altitude.functional_altitude``, already lowered by
its uncertainty, so the footprint errs small) when the estimate itself (the
lowered figure ``+ CONSERVATIVE_SIGMAS`` sigma) lies within the camera's
reach: then its cells are drop-outs, the map's evidence of water
(``touchdownd.groundmap.candidates``), not ground it never saw. Where the
estimate errs low and the ground was in fact beyond reach, the error only
ever turns candidates down (drop-outs are never a reason to land).

Units: m, deg; NED (down positive), heights up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from touchdownd.groundmap.altitude import CONSERVATIVE_SIGMAS, GroundHeight, functional_altitude
from touchdownd.groundmap.grid import GroundMap, MapPose
from touchdownd.perception.geometric import Intrinsics, ground_points

FUSE_BELOW_M = 8.0  # depth frames from higher than this (functional altitude) are too coarse to fuse
FUSE_STEP_PX = 8  # every this-many-th pixel of an 848-wide depth frame (proportionally fewer when smaller)
FUSE_REF_WIDTH = 848


@dataclass(frozen=True, eq=False)
class DepthGround:
    """One depth frame's ground: ``points`` (N x 3 float32: forward, right, drop in m, the camera's
    level axes; those from at most ``FUSE_BELOW_M``), ``footprint`` (4 x 2: the frame's corners on
    ground 1 m below, forward and right, m per m of height) and ``altitude_m`` (the depth camera's
    functional altitude, m; NaN: it measured none)."""

    points: np.ndarray
    footprint: np.ndarray
    altitude_m: float = math.nan


def depth_ground(drop_m: np.ndarray, k: Intrinsics, gravity: np.ndarray, altitude_m: float) -> DepthGround | None:
    """The frame's ``DepthGround`` (module docstring), or None when the depth camera's functional
    altitude ``altitude_m`` is above ``FUSE_BELOW_M`` (too high to fuse). A frame with no altitude
    (NaN: nothing, or too little, returned) keeps its returns within ``FUSE_BELOW_M``: ``fuse``
    lays its footprint at the map's estimate."""
    if math.isfinite(altitude_m) and not 0.0 < altitude_m <= FUSE_BELOW_M:
        return None
    h, w = drop_m.shape
    step = max(1, FUSE_STEP_PX * w // FUSE_REF_WIDTH)
    pts = ground_points(drop_m, k, gravity, step).astype(np.float32)
    if not math.isfinite(altitude_m):
        pts = pts[pts[:, 2] <= FUSE_BELOW_M]
    corners = [((u - k.cx) / k.fx, (v - k.cy) / k.fy) for u, v in ((0, 0), (w - 1, 0), (w - 1, h - 1), (0, h - 1))]
    foot = np.array([[-yn, xn] for xn, yn in corners], np.float32)
    return DepthGround(pts, foot, float(altitude_m) if math.isfinite(altitude_m) else math.nan)


def footprint_altitude(g: DepthGround, estimate: GroundHeight | None, reach_m: float) -> float | None:
    """The height (m) ``g``'s footprint is laid at (module docstring): the depth camera's altitude;
    else the map's lowered ``estimate`` when the estimate lies within ``reach_m`` (the depth
    camera's far range); else None (the frame's returns count, its drop-outs do not)."""
    if math.isfinite(g.altitude_m):
        return g.altitude_m
    if estimate is None or estimate.measured:
        return None
    low, sigma = estimate.altitude_m, estimate.sigma_m
    if not (math.isfinite(low) and math.isfinite(sigma) and 0.0 < low <= FUSE_BELOW_M):
        return None
    return low if low + CONSERVATIVE_SIGMAS * sigma <= reach_m else None


def ground_problem(g: object) -> str | None:
    """Why ``g`` (from a worker) is not a usable ``DepthGround`` (None: it is)."""
    if not isinstance(g, DepthGround):
        return f"ground is a {type(g).__name__}, not a DepthGround"
    p, f = g.points, g.footprint
    if not (isinstance(p, np.ndarray) and p.ndim == 2 and p.shape[1] == 3 and p.dtype.kind == "f"):
        return "ground points are not an N x 3 float array"
    if not (isinstance(f, np.ndarray) and f.shape == (4, 2) and np.all(np.isfinite(f))):
        return "ground footprint is not 4 finite corners"
    a = g.altitude_m
    if not (isinstance(a, float) and (math.isnan(a) or 0.0 < a <= FUSE_BELOW_M)):
        return f"ground altitude {a!r} is neither NaN nor within 0-{FUSE_BELOW_M:g} m"
    return None


def fuse(
    m: GroundMap,
    g: DepthGround,
    pose: MapPose,
    azimuth_deg: float,
    now: float,
    reach_m: float = 0.0,
) -> str | None:
    """Add ``g`` to ``m``: the camera at ``pose`` (its north, east, down; the pose's time, attitude
    and staleness checked by the map), the image's top edge toward ``azimuth_deg`` (clockwise from
    north: the heading plus the camera's mount yaw); its footprint at ``footprint_altitude``: for
    a frame that measured no altitude, the map's own estimate below the pose (before this frame)
    when ``reach_m`` (the depth camera's far range) is given. Returns None, or why the map did not
    take it."""
    if not math.isfinite(azimuth_deg):
        return m.reject("pose not finite")
    estimate = None
    if not math.isfinite(g.altitude_m) and reach_m > 0:
        estimate = functional_altitude(m, math.nan, pose.north_m, pose.east_m, pose.down_m)
    alt = footprint_altitude(g, estimate, reach_m)
    if len(g.points) == 0 and alt is None:
        return "no depth return, and the ground may lie beyond the depth camera's reach"  # not counted: from high
    a = math.radians(azimuth_deg)
    ca, sa = math.cos(a), math.sin(a)
    p = g.points.astype(np.float64)
    ned = np.column_stack(
        [pose.north_m + p[:, 0] * ca - p[:, 1] * sa, pose.east_m + p[:, 0] * sa + p[:, 1] * ca, pose.down_m + p[:, 2]]
    )
    poly = None
    if alt is not None:
        f = g.footprint.astype(np.float64) * alt
        poly = np.column_stack([pose.north_m + f[:, 0] * ca - f[:, 1] * sa, pose.east_m + f[:, 0] * sa + f[:, 1] * ca])
    return m.add_depth(ned, poly, pose, now)
