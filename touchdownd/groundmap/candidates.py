"""Landing candidates from the ground map, not from one frame (issue 28, item 2).

A candidate is a disc of ``DiscRule.need_radius_m`` (the vehicle's footprint
plus a margin) whose every cell the fused classifier votes call safe with
``P(safe) > p_min``. Discs are found with a distance transform of that mask
(the map's edge counts as unsafe), then, best first, each is judged by what
depth has seen inside it and around it:

* **roof**: ``step_cells`` or more cells of the ring around the disc
  (``need_radius_m`` to twice that) lies more than ``roof_step_m`` below the
  disc's median height: the disc is on a roof, near its edge (**obstacle**
  when as many rise above it: a wall, a trunk); or the disc stands more
  than ``roof_step_m`` above the ground around
  (the 10th percentile of the fused heights within ``ground_radius_m``): the
  middle of a large roof. (A steep hillside can read as a roof this way: the
  hold-out surveys will tell whether the percentile needs a plane fit.)
* **canopy**: the heights within the disc spread more than
  ``canopy_spread_m`` (median of the cells' spreads), or depth returned from
  only part of what it looked at (``gap_share``..``water_share``: leaves and
  gaps);
* **water**: depth looked at most of the disc and got no return
  (``water_share`` or more of the cells it covered: water, glass, wet dark
  ground);
* **rough** / **steep**: the cells' height spread above ``max_rough_m`` or
  the fused surface's slope above ``max_slope_deg``.

A disc that fails is a ``MapRejection`` with its reason, before any descent;
the others are ``MapCandidate``s, ranked by ``score`` = confidence (the
disc's mean P(safe)) less ``per_m`` per metre from the vehicle (the time to
get there). Discs closer than ``2 * need_radius_m`` to a better one are the
same site (non-maximum suppression). Where depth has not seen a disc
(``depth_share`` 0) it stands on the classifier alone: the final geometric
check decides it.

Units: m, deg; positions in the map's local frame (north, east).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from touchdownd.groundmap.grid import GroundMap


@dataclass(frozen=True)
class DiscRule:
    """What a landing disc needs (m, deg, shares)."""

    need_radius_m: float = 1.2  # the footprint (propeller disc) plus a margin
    p_min: float = 0.8  # every cell of the disc at least this P(safe)
    max_rough_m: float = 0.08  # a cell's height spread above this: rough
    max_slope_deg: float = 10.0
    roof_step_m: float = 0.5  # a height step this large between the disc and its surroundings ...
    step_cells: int = 3  # ... in this many cells of the ring around it: a roof edge (or an obstacle)
    ground_radius_m: float = 12.0  # the ground around: the 10th percentile of the heights within this
    canopy_spread_m: float = 0.25
    gap_share: float = 0.25  # depth returned from less than 1 - this of what it looked at: gaps
    water_share: float = 0.7  # no return from this share or more of what depth looked at: water
    min_looked: int = 1  # a cell counts as looked at after this many depth frames covered it
    per_m: float = 0.004  # score lost per metre of distance (expected time)
    max_candidates: int = 8


@dataclass(frozen=True)
class MapCandidate:
    """A disc the map calls safe: centre (m, local frame), its free radius (m), confidence (mean
    P(safe) in the disc), distance from the vehicle (m), share of its cells depth has seen, score."""

    north_m: float
    east_m: float
    radius_m: float
    confidence: float
    distance_m: float
    depth_share: float
    score: float


@dataclass(frozen=True)
class MapRejection:
    """A disc the classifier called safe that depth rules out: centre (m) and why, in words."""

    north_m: float
    east_m: float
    reason: str


def candidates(
    m: GroundMap, now: float, here_ne: tuple[float, float], rule: DiscRule | None = None
) -> tuple[list[MapCandidate], list[MapRejection]]:
    """The map's landing candidates at ``now`` (best first) and the discs it rejected, for a
    vehicle at ``here_ne`` (north, east, m). Pure: reads the map, changes nothing."""
    rule = rule or DiscRule()
    c = m.cfg.cell_m
    p = m.p_safe(now)
    ok = (p > rule.p_min).astype(np.uint8)
    ok[0, :] = ok[-1, :] = ok[:, 0] = ok[:, -1] = 0  # the edge: beyond it is unknown
    free = cv2.distanceTransform(ok, cv2.DIST_L2, 5) * c  # m to the nearest cell that is not safe
    need = rule.need_radius_m
    centres = np.argwhere(free >= need + 0.5 * c)
    if len(centres) == 0:
        return [], []
    r_cells = int(math.ceil(need / c))
    conf = cv2.blur(p.astype(np.float32), (2 * r_cells + 1, 2 * r_cells + 1))
    cn, ce = m.centres()
    dist = np.hypot(cn - here_ne[0], ce - here_ne[1])
    score = conf - rule.per_m * dist
    order = centres[np.argsort(-score[centres[:, 0], centres[:, 1]], kind="stable")]
    height, spread = m.height(), m.spread()
    slope = _slope_deg(height, c)
    out: list[MapCandidate] = []
    rejected: list[MapRejection] = []
    taken: list[tuple[float, float]] = []
    for i, j in order:
        n_, e_ = float(cn[i, j]), float(ce[i, j])
        if any(math.hypot(n_ - a, e_ - b) < 2.0 * need for a, b in taken):
            continue
        taken.append((n_, e_))
        disc = np.hypot(cn - n_, ce - e_) <= need
        r = np.hypot(cn - n_, ce - e_)
        ring = (r <= 2.0 * need) & ~disc
        why = _depth_reason(m, disc, ring, r <= rule.ground_radius_m, height, spread, slope, rule)
        if why:
            rejected.append(MapRejection(n_, e_, why))
        else:
            seen = m.count[disc] > 0
            out.append(
                MapCandidate(
                    north_m=n_,
                    east_m=e_,
                    radius_m=float(free[i, j]),
                    confidence=float(conf[i, j]),
                    distance_m=float(dist[i, j]),
                    depth_share=float(seen.mean()),
                    score=float(score[i, j]),
                )
            )
        if len(out) >= rule.max_candidates:
            break
    return out, rejected


def _slope_deg(height: np.ndarray, cell_m: float) -> np.ndarray:
    """The fused surface's slope (deg) per cell from its neighbours' mean heights; NaN where a
    neighbour has no depth."""
    with np.errstate(invalid="ignore"):
        gn = (np.roll(height, -1, 0) - np.roll(height, 1, 0)) / (2.0 * cell_m)
        ge = (np.roll(height, -1, 1) - np.roll(height, 1, 1)) / (2.0 * cell_m)
        s = np.degrees(np.arctan(np.hypot(gn, ge)))
    s[0, :] = s[-1, :] = s[:, 0] = s[:, -1] = np.nan
    return s


def _depth_reason(
    m: GroundMap,
    disc: np.ndarray,
    ring: np.ndarray,
    wide_mask: np.ndarray,
    height: np.ndarray,
    spread: np.ndarray,
    slope: np.ndarray,
    rule: DiscRule,
) -> str:
    """Why depth rules the disc out ("" when it does not, or has not seen it)."""
    looked = m.looked[disc] >= rule.min_looked
    if looked.any():
        returns = m.count[disc][looked] > 0
        missing = 1.0 - float(returns.mean())
        if missing >= rule.water_share:
            return f"water: no depth return from {missing:.0%} of the disc depth looked at"
        if missing >= rule.gap_share:
            return f"canopy: depth returned from only {1.0 - missing:.0%} of the disc (gaps)"
    h_disc = height[disc]
    h_disc = h_disc[np.isfinite(h_disc)]
    if len(h_disc) == 0:
        return ""
    sp = spread[disc]
    sp = sp[np.isfinite(sp)]
    if len(sp) and float(np.median(sp)) > rule.canopy_spread_m:
        return f"canopy: heights spread {float(np.median(sp)):.2f} m within the disc"
    h_ring = height[ring]
    h_ring = h_ring[np.isfinite(h_ring)]
    if len(h_ring) >= 4:
        base = float(np.median(h_disc))
        drop = h_ring < base - rule.roof_step_m
        rise = h_ring > base + rule.roof_step_m
        if drop.sum() >= rule.step_cells:
            step = base - float(np.median(h_ring[drop]))
            return f"roof: the disc stands {step:.2f} m above {drop.mean():.0%} of its surroundings"
        wide = height[wide_mask]
        wide = wide[np.isfinite(wide)]
        if len(wide) >= 20:
            ground = float(np.percentile(wide, 10))
            if base - ground > rule.roof_step_m:
                return f"roof: the disc stands {base - ground:.2f} m above the ground around it"
        if rise.sum() >= rule.step_cells:
            step = float(np.median(h_ring[rise])) - base
            return f"obstacle: {rise.mean():.0%} of the surroundings stand {step:.2f} m above the disc"
    if len(sp) and float(np.max(sp)) > rule.max_rough_m:
        return f"rough: height spread up to {float(np.max(sp)):.2f} m"
    sl = slope[disc]
    sl = sl[np.isfinite(sl)]
    if len(sl) and float(np.max(sl)) > rule.max_slope_deg:
        return f"steep: slope up to {float(np.max(sl)):.0f} deg"
    return ""


@dataclass(frozen=True)
class LevelRule:
    """What a disc needs for a shift to it (``level_discs``; m, shares, P(safe))."""

    need_radius_m: float = 1.0  # the propeller disc (0.8 m) plus a margin
    min_points: int = 8  # a cell has a height after this many depth returns
    min_coverage: float = 0.9  # share of the disc's cells with a height
    max_step_m: float = 0.2  # highest less lowest cell height within the disc
    p_floor: float = 0.2  # no cell of the disc the classifier calls unsafe beyond this (P(safe) below)
    roof_step_m: float = 0.5  # the disc at most this above the ground around (10th percentile) ...
    ground_radius_m: float = 12.0  # ... of the heights within this of the vehicle
    separation_m: float = 1.0  # discs returned at least this far apart
    max_discs: int = 8


def level_discs(
    m: GroundMap,
    now: float,
    here_ne: tuple[float, float],
    max_m: float,
    rule: LevelRule | None = None,
    min_m: float = 0.0,
) -> list[tuple[float, float]]:
    """Discs ``min_m`` to ``max_m`` from ``here_ne`` (north, east, m) whose fused depth heights are level
    (``LevelRule``: covered, no step above ``max_step_m``, not standing above the ground around,
    not called unsafe by the classifier), nearest first, as vectors (north, east, m) from
    ``here_ne``: where the unmarked policy's site shift may move a rejected spot to
    (``touchdownd.policy.unmarked``). The final geometric check still judges each one. Pure."""
    rule = rule or LevelRule()
    c = m.cfg.cell_m
    r = max(1, int(math.ceil(rule.need_radius_m / c - 0.25)))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    kernel = ((yy * yy + xx * xx) * c * c <= (rule.need_radius_m + 0.25 * c) ** 2).astype(np.uint8)
    cn, ce = m.centres()
    dist = np.hypot(cn - here_ne[0], ce - here_ne[1])
    valid = (m.count >= rule.min_points) & np.isfinite(m.mean)
    if not valid.any():
        return []
    h = m.mean.astype(np.float32)
    cover = cv2.filter2D(valid.astype(np.float32), -1, kernel.astype(np.float32) / float(kernel.sum()),
                         borderType=cv2.BORDER_CONSTANT)  # fmt: skip
    hmax = cv2.dilate(np.where(valid, h, np.float32(-1e6)), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=-1e6)
    hmin = cv2.erode(np.where(valid, h, np.float32(1e6)), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=1e6)
    pmin = cv2.erode(m.p_safe(now).astype(np.float32), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0.0)
    ok = (dist <= max_m) & (dist >= min_m) & (cover >= rule.min_coverage)
    ok &= (hmax - hmin <= rule.max_step_m) & (pmin >= rule.p_floor)
    around = valid & (dist <= rule.ground_radius_m)
    if around.any():
        ground = float(np.percentile(h[around], 10))
        ok &= 0.5 * (hmax + hmin) - ground <= rule.roof_step_m
    idx = np.argwhere(ok)
    if len(idx) == 0:
        return []
    order = idx[np.lexsort(((hmax - hmin)[ok], dist[ok]))]
    out: list[tuple[float, float]] = []
    for i, j in order:
        n_, e_ = float(cn[i, j]), float(ce[i, j])
        if any(math.hypot(n_ - here_ne[0] - a, e_ - here_ne[1] - b) < rule.separation_m for a, b in out):
            continue
        out.append((n_ - here_ne[0], e_ - here_ne[1]))
        if len(out) >= rule.max_discs:
            break
    return out


def _disc_along(
    m: GroundMap,
    camera_ned: tuple[float, float, float],
    heading_deg: float,
    direction: tuple[float, float, float],
    ground_down_m: float,
    radius_m: float,
) -> tuple[tuple[slice, slice], np.ndarray] | None:
    """The map window and the disc mask in it (radius ``radius_m``, at least one cell) where the ray
    from ``camera_ned`` along ``direction`` (a unit vector in the heading frame at ``heading_deg``:
    forward, right, down) meets the level ground at ``ground_down_m``; None when the ray does not
    reach the ground or the disc is off the map."""
    f, r, d = direction
    if not (d > 1e-6 and all(math.isfinite(v) for v in (*camera_ned, heading_deg, f, r, d, ground_down_m))):
        return None
    k = (ground_down_m - camera_ned[2]) / d
    if k <= 0:
        return None
    h = math.radians(heading_deg)
    north = camera_ned[0] + k * (f * math.cos(h) - r * math.sin(h))
    east = camera_ned[1] + k * (f * math.sin(h) + r * math.cos(h))
    i, j = m.cell_of(north, east)
    n, c = m.cfg.size, m.cfg.cell_m
    w = max(0, int(round(max(radius_m, 0.0) / c)))
    i0, i1, j0, j1 = int(i) - w, int(i) + w + 1, int(j) - w, int(j) + w + 1
    if i0 < 0 or j0 < 0 or i1 > n or j1 > n:
        return None
    cn, ce = m.centres()
    win = np.s_[i0:i1, j0:j1]
    return win, np.hypot(cn[win] - north, ce[win] - east) <= max(radius_m, c)


def p_safe_along(
    m: GroundMap,
    now: float,
    camera_ned: tuple[float, float, float],
    heading_deg: float,
    direction: tuple[float, float, float],
    ground_down_m: float,
    radius_m: float,
) -> float:
    """The map's mean P(safe) over the disc of ``radius_m`` where the ray from ``camera_ned`` along
    ``direction`` meets the level ground at ``ground_down_m`` (``_disc_along``): what the fused
    classifier frames say of a candidate one frame picked. NaN when the ray does not reach the
    ground or the disc is off the map. Pure."""
    at = _disc_along(m, camera_ned, heading_deg, direction, ground_down_m, radius_m)
    if at is None:
        return math.nan
    p = m.p_safe(now)[at[0]][at[1]]
    return float(p.mean()) if p.size else math.nan


def dropout_along(
    m: GroundMap,
    camera_ned: tuple[float, float, float],
    heading_deg: float,
    direction: tuple[float, float, float],
    ground_down_m: float,
    radius_m: float,
    min_looked: int = 1,
) -> float:
    """The share of the disc's cells depth looked at (``min_looked`` frames or more) that never
    returned (water, glass), over the disc where the ray meets the ground (``_disc_along``); NaN
    when depth looked at none of it, the ray misses the ground or the disc is off the map. Pure."""
    at = _disc_along(m, camera_ned, heading_deg, direction, ground_down_m, radius_m)
    if at is None:
        return math.nan
    looked = m.looked[at[0]][at[1]] >= min_looked
    if not looked.any():
        return math.nan
    return float((m.count[at[0]][at[1]][looked] == 0).mean())
