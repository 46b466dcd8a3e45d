"""Classifier frames into the ground map, and a frame's candidates checked against it: the one
path the simulator and the daemon both take (issue 28).

``fuse_classified``: a classifier frame's safe shares (a grid over the frame)
are cut with the ground below the camera as the map knows it
(``height_above_ground``: fused depth, else the heights seen around, else the
home altitude) and voted into the map (``GroundMap.add_classified``).

``vetted``: the candidates one frame picked (``touchdownd.perception.candidates``,
best first) less those whose ground the map's fused votes call unsafe: mean
P(safe) below ``p_min`` over the disc of ``radius_m`` where the candidate's ray
meets that ground (``p_safe_along``); those whose disc depth looked at and got
no return from (``DiscRule.water_share`` of the cells or more,
``dropout_along``: water, whatever the classifier says); and those whose ray
meets it beyond ``max_range_m``. Unknown ground (NaN) is kept: the approach and
the final geometric check still judge it.

Units: m, deg; the local NED frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from touchdownd.camera_model import CameraModel
from touchdownd.groundmap.altitude import GroundHeight, height_above_ground
from touchdownd.groundmap.candidates import DiscRule, dropout_along, p_safe_along
from touchdownd.groundmap.grid import GroundMap, MapPose
from touchdownd.perception.candidates import Candidate

VET_RADIUS_M = 1.5  # a frame's candidate is vetted by the map's votes over this disc
WATER = DiscRule()  # the map candidates' water rule (water_share, min_looked) vets frame candidates too


def fuse_classified(
    m: GroundMap,
    share: np.ndarray,
    camera: CameraModel,
    zoom: float,
    frame_size: tuple[int, int],
    pose: MapPose,
    now: float,
) -> tuple[GroundHeight, str | None]:
    """Vote one classifier frame (``share``: G x G safe shares 0..1, row 0 at the top) taken from
    ``pose`` (its ``ground_down_m`` is replaced by the map's ground below the camera) into ``m``.
    Returns that ground and None, or why the map did not take the frame."""
    ground = height_above_ground(m, pose.north_m, pose.east_m, pose.down_m)
    at = MapPose(pose.t, pose.north_m, pose.east_m, pose.down_m, pose.heading_deg, pose.roll_deg, pose.pitch_deg,
                 pose.pan_deg, pose.tilt_deg, -ground.ground_up_m)  # fmt: skip
    return ground, m.add_classified(share, camera, zoom, frame_size, at, now)


def vetted(
    m: GroundMap,
    now: float,
    camera_ned: tuple[float, float, float],
    heading_deg: float,
    ground_down_m: float,
    found: Sequence[Candidate],
    p_min: float,
    max_range_m: float = math.inf,
    radius_m: float = VET_RADIUS_M,
) -> tuple[Candidate, ...]:
    """``found`` (in order) less the candidates the map calls unsafe (module docstring; by the votes
    none when ``p_min`` is 0), those on water depth looked at, and those whose ray meets that
    ground farther than ``max_range_m``: the candidate rule judges a region's size on the premise
    that it lies no farther (``CandidateRule``), which the frame alone cannot check and the map's
    ground can."""
    out = []
    height = ground_down_m - camera_ned[2]
    for c in found:
        d = c.direction[2] / max(math.sqrt(sum(v * v for v in c.direction)), 1e-12)
        if math.isfinite(height) and height > 0 and (d <= 1e-6 or height / d > max_range_m):
            continue
        if p_min > 0:
            p = p_safe_along(m, now, camera_ned, heading_deg, c.direction, ground_down_m, radius_m)
            if p < p_min:
                continue
        dropped = dropout_along(m, camera_ned, heading_deg, c.direction, ground_down_m, radius_m, WATER.min_looked)
        if dropped >= WATER.water_share:
            continue
        out.append(c)
    return tuple(out)
