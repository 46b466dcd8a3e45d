"""The functional altitude from the ground map: a height above the ground below that is always
there, with its uncertainty and where it came from (issue 28, item 4).

The unmarked policy waited for the depth camera's functional altitude and
stalled where it had none (over water, or before the depth camera reaches the
ground: 35 of 40 rejections over the whole survey). ``height_above_ground``
gives the best estimate the map holds, in this order:

1. ``depth``: the fused depth heights within ``below_radius_m`` of the point
   straight below (median of the cells' mean heights; at least
   ``min_cells``), sigma from their spread and the cell size;
2. ``rangefinder``: a downward rangefinder's reading within its range (it
   sees whatever is below, canopy included), sigma ``RANGEFINDER_SIGMA_M``;
3. ``map``: the ground heights depth has seen anywhere within
   ``around_radius_m`` (their median), sigma their spread (median absolute
   deviation, scaled) plus ``AROUND_SIGMA_M``;
4. ``home``: the autopilot's altitude above home (ground taken at the home's
   height), sigma ``HOME_SIGMA_M`` + ``HOME_SIGMA_SHARE`` of the altitude.

``functional_altitude`` is what the unmarked policy descends by (the simulator
and the daemon both): the depth camera's own reading when it has one (it sees
what is below now, canopy and roofs included), else ``height_above_ground``
lowered by ``CONSERVATIVE_SIGMAS`` of its uncertainty: an estimate that errs
low enters the check window early (and the check, which needs the depth
camera, then waits for it or rejects), never late.

Pure: the map and the pose in, a value out. Units: m; the local NED frame
(``down`` positive below the origin; heights are up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from touchdownd.groundmap.grid import GroundMap

RANGEFINDER_SIGMA_M = 0.1
RANGEFINDER_RANGE_M = (0.2, 40.0)
AROUND_SIGMA_M = 1.0
HOME_SIGMA_M = 3.0
HOME_SIGMA_SHARE = 0.1
CONSERVATIVE_SIGMAS = 2.0  # the policy descends by the map's estimate less this many sigma
DEPTH_CAMERA_SIGMA_M = 0.2  # the depth camera's own reading of the ground below
MEASURED_SOURCES = ("depth camera", "rangefinder")  # what ``GroundHeight.measured`` means


@dataclass(frozen=True)
class GroundHeight:
    """Height above the ground below (m), its 1-sigma uncertainty (m) and its source (module
    docstring: depth, rangefinder, map or home); ``ground_up_m`` the ground's height (m, up)."""

    altitude_m: float
    sigma_m: float
    source: str
    ground_up_m: float

    @property
    def measured(self) -> bool:
        """A reading of the ground below now (the depth camera's or a rangefinder's), not an
        estimate from the map or home."""
        return self.source in MEASURED_SOURCES


def height_above_ground(
    m: GroundMap,
    north_m: float,
    east_m: float,
    down_m: float,
    rangefinder_m: float = math.nan,
    below_radius_m: float = 2.0,
    around_radius_m: float = 30.0,
    min_cells: int = 4,
) -> GroundHeight:
    """The functional altitude of a vehicle at (north, east, down) (module docstring)."""
    up = -down_m
    cn, ce = m.centres()
    r = np.hypot(cn - north_m, ce - east_m)
    seen = m.count > 0
    below = seen & (r <= below_radius_m)
    if int(below.sum()) >= min_cells:
        h = m.mean[below].astype(np.float64)
        ground = float(np.median(h))
        sp = m.spread()[below]
        sp = sp[np.isfinite(sp)]
        sigma = math.hypot(float(np.median(sp)) if len(sp) else 0.0, m.cfg.cell_m / 2.0)
        return GroundHeight(up - ground, sigma, "depth", ground)
    lo, hi = RANGEFINDER_RANGE_M
    if math.isfinite(rangefinder_m) and lo <= rangefinder_m <= hi:
        return GroundHeight(rangefinder_m, RANGEFINDER_SIGMA_M, "rangefinder", up - rangefinder_m)
    around = seen & (r <= around_radius_m)
    if int(around.sum()) >= min_cells:
        h = m.mean[around].astype(np.float64)
        ground = float(np.median(h))
        mad = 1.4826 * float(np.median(np.abs(h - ground)))
        return GroundHeight(up - ground, mad + AROUND_SIGMA_M, "map", ground)
    return GroundHeight(up, HOME_SIGMA_M + HOME_SIGMA_SHARE * abs(up), "home", 0.0)


def functional_altitude(
    m: GroundMap | None,
    depth_altitude_m: float,
    north_m: float,
    east_m: float,
    down_m: float,
    rangefinder_m: float = math.nan,
) -> GroundHeight | None:
    """The height above the ground below the policy descends by (module docstring): the depth
    camera's reading ``depth_altitude_m`` when finite and positive (source "depth camera"), else
    the map's ``height_above_ground`` less ``CONSERVATIVE_SIGMAS`` sigma (its source, its sigma);
    None without a map or a finite position, or when that leaves no height above the ground."""
    if math.isfinite(depth_altitude_m) and depth_altitude_m > 0.0:
        up = -down_m if math.isfinite(down_m) else math.nan
        return GroundHeight(depth_altitude_m, DEPTH_CAMERA_SIGMA_M, "depth camera", up - depth_altitude_m)
    if m is None or not all(math.isfinite(v) for v in (north_m, east_m, down_m)):
        return None
    g = height_above_ground(m, north_m, east_m, down_m, rangefinder_m)
    low = g.altitude_m - CONSERVATIVE_SIGMAS * g.sigma_m
    if not (math.isfinite(low) and low > 0.0):
        return None
    return GroundHeight(low, g.sigma_m, g.source, g.ground_up_m)
