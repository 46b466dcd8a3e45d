"""Where the search should look next: the ground map's most promising, least known ground.

The marked machine's search spins the vehicle and sweeps the gimbal from
one place. Over unmarked ground that place may see no disc the candidate
rule can accept: safe ground too far to be judged (a region's size is only
bounded within ``max_range_m``), ground too grazing to classify, or nothing
but roofs and trees. ``explore_target`` reads the map for somewhere better
to search from, a vector (m, north, east) from the vehicle that the
unmarked policy (``touchdownd.policy.unmarked``) flies along while it keeps
searching:

* **promise**: over a square of ``ExploreRule.window_m``, the mean of
  ``p_safe - 0.5`` of the cells the classifier has voted on (|log-odds|
  above ``KNOWN_LOGODDS``), times the share of them that are known (half-known
  ground promises half as much);
* **need to look**: the target is at least ``min_m`` from the vehicle (what is
  nearer has been seen from here and held no candidate) and within
  ``radius_m`` of the engagement point, the area the operator handed over;
  ground the map calls unsafe (promise at most 0) is never a target;
* **least known** when nothing promises: the nearest window, within the same
  bounds, that is mostly unknown (known share under ``unknown_share``), so
  the search moves to see new ground rather than stay;
* **leaning** when all in reach is known and nothing promises: the window
  that leans safe the most (promise above 0, below ``min_promise``), so a
  search over doubtful ground goes to look at the least doubtful closer;
  none of these: None (the search stays, and gives up on its own time).

Ties go to the nearer window (distance is time). Pure: map and time in,
vector out; units m.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from touchdownd.groundmap.grid import GroundMap

KNOWN_LOGODDS = 0.5  # a cell the classifier has voted on (as the map's summary counts "known")


@dataclass(frozen=True)
class ExploreRule:
    """``window_m``: the side of the square promise is averaged over (m); ``min_m``: targets at
    least this far from the vehicle (m); ``radius_m``: and within this of the engagement point
    (m); ``min_promise``: the least mean ``p_safe - 0.5`` a promising window has; ``unknown_share``:
    a window whose known share is below this counts as unknown ground."""

    window_m: float = 8.0
    min_m: float = 20.0
    radius_m: float = 60.0
    min_promise: float = 0.1
    unknown_share: float = 0.2


@dataclass(frozen=True)
class ExploreTarget:
    """A vector (m, north, east) from the vehicle, and why: "promising", "unknown" or "leaning" ground, with
    the window's ``promise`` (mean ``p_safe - 0.5`` times its known share)."""

    north_m: float
    east_m: float
    why: str
    promise: float


def explore_target(
    m: GroundMap,
    now: float,
    here_ne: tuple[float, float],
    engaged_ne: tuple[float, float],
    rule: ExploreRule | None = None,
    allowed: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> ExploreTarget | None:
    """The search's next place (module docstring), from the vehicle at ``here_ne`` (local north,
    east, m) with the area centred on the engagement point ``engaged_ne``; None: nowhere.
    ``allowed``: given the map cells' centres (north, east, m), which the search may go to (a
    geofence; in the simulator, ground the survey holds: past its edge the renderer draws no
    ground, which stays unknown however long it is looked at); None: all within the radius."""
    rule = rule or ExploreRule()
    c = m.cfg.cell_m
    k = max(1, int(round(rule.window_m / c)))
    known = (np.abs(m.logodds) > KNOWN_LOGODDS).astype(np.float32)
    lean = np.where(known > 0, m.p_safe(now).astype(np.float32) - np.float32(0.5), np.float32(0.0))
    share = cv2.blur(known, (k, k), borderType=cv2.BORDER_CONSTANT)
    # the mean lean of the known cells times their share is the window's mean lean over all its
    # cells (unknown cells lean 0)
    promise = cv2.blur(lean, (k, k), borderType=cv2.BORDER_CONSTANT)
    cn, ce = m.centres()
    dist = np.hypot(cn - here_ne[0], ce - here_ne[1])
    inside = (dist >= rule.min_m) & (np.hypot(cn - engaged_ne[0], ce - engaged_ne[1]) <= rule.radius_m)
    if allowed is not None:
        inside &= np.asarray(allowed(cn, ce), bool)

    def nearest(where: np.ndarray, why: str) -> ExploreTarget:
        i, j = np.unravel_index(int(np.argmin(np.where(where, dist, np.inf))), dist.shape)
        return ExploreTarget(float(cn[i, j] - here_ne[0]), float(ce[i, j] - here_ne[1]), why, float(promise[i, j]))

    good = inside & (promise >= rule.min_promise)
    if good.any():
        # the most promising; among windows within 0.05 of it, the nearest
        return nearest(good & (promise >= float(promise[good].max()) - 0.05), "promising")
    unknown = inside & (share < rule.unknown_share)
    if unknown.any():
        return nearest(unknown, "unknown")
    # everything in reach known and none of it promising: the ground that leans safe the most
    # (a window of mixed votes, or one the classifier doubts); what leans unsafe never is a target
    leaning = inside & (promise > 0.0)
    if leaning.any():
        return nearest(leaning & (promise >= float(promise[leaning].max()) - 0.02), "leaning")
    return None


def bearing_deg(t: ExploreTarget) -> float:
    """The target's compass bearing (deg, clockwise from north)."""
    return math.degrees(math.atan2(t.east_m, t.north_m)) % 360.0
