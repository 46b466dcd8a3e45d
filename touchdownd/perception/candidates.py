"""Landing-site candidates from the terrain classifier's safe mask, judged by angles alone.

The unmarked-ground search (SPEC.md §4.3) needs, from one classifier frame,
the safe regions that could take the vehicle and which to try first. It has
no pose: no range, no altitude, only the gimbal attitude, the zoom and the
pixels. So size is judged as an angle, against a configured **farthest
range** ``max_range_m``:

* the region's point deepest inside it (the distance transform's maximum,
  the border of the frame counting as unsafe: a region cut by the frame
  edge is only as large as what is seen) gives the largest disc that fits
  in the image there, of angular radius ``rho`` (measured between rays, so
  exact off the axis too);
* on level ground at range ``D`` that image disc covers a ground ellipse
  whose smaller semi-axis (across the line of sight) is ``D tan(rho)``: the
  region holds a ground disc at least that large;
* ``D`` is unknown, but no farther than ``max_range_m`` for a candidate the
  search may pick, so ``radius_bound_m = max_range_m tan(rho)`` is the most
  it can be. A region whose bound is below ``need_radius_m`` is too small
  wherever it lies within that range and is dropped; one above it *may* be
  large enough. That is decided later, and without a pose too: closing in,
  the angle of a large-enough region grows as ``1 / D``, and at the end the
  geometric check measures the ground from 5.5-3.5 m.

Of the regions kept the **score** prefers near, then large: for level ground
seen from one altitude a steeper depression ``delta`` (below the horizon) is
a nearer site (``range = height / sin(delta)``), so ``score = sin(delta) *
min(radius_bound_m / need_radius_m, 3)``: size counts up to three times what
is needed, then only nearness (with a cap of 2, closed loops on Autzen
picked small, near islands among trees that the geometric check then
rejected). Points shallower than ``min_depression_deg`` are
not candidates (near the horizon the angle says little about the ground).
Directions within ``exclude_deg`` of an excluded one (ground already
rejected, as the policy carries it forward) are skipped.

Frames: pixels (u right, v down) of the stream frame of ``frame_size``;
directions in the heading frame (x forward, y right, z down;
``touchdownd.geometry.pad_direction``); angles in degrees.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from touchdownd.camera_model import CameraModel
from touchdownd.config import UnmarkedConfig
from touchdownd.geometry import angles_of_direction, focal_px, pad_direction, pixel_ray

SIZE_CAP = 3.0  # size counts in the score up to this many times what is needed
MASK_SIDE = 512  # the square-pixel mask the regions are measured on: this many rows


@dataclass(frozen=True)
class CandidateRule:
    """How candidates are judged (m, deg). ``need_radius_m``: the ground disc a site must hold (the
    vehicle's footprint plus the approach's error); ``max_range_m``: the farthest range a candidate
    may lie at (beyond it a region is not judged fairly); ``min_depression_deg``: the shallowest
    look; ``exclude_deg``: how near an excluded direction a candidate may not be;
    ``max_candidates``: how many are returned."""

    need_radius_m: float = 2.0
    max_range_m: float = 80.0
    min_depression_deg: float = 10.0
    exclude_deg: float = 3.0
    max_candidates: int = 5

    @staticmethod
    def of(u: UnmarkedConfig) -> CandidateRule:
        """The unmarked landing's rule (``policy.unmarked``)."""
        return CandidateRule(u.need_radius_m, u.max_range_m, u.min_depression_deg, u.exclude_deg)


@dataclass(frozen=True)
class Candidate:
    """One safe region's best point. ``u``, ``v``: its pixel in the stream frame; ``direction``: the
    unit heading-frame direction to it; ``pan_deg``/``tilt_deg``: the same as angles (clockwise from
    the heading; 0 horizon, -90 down); ``rho_deg``: the angular radius of the largest disc inside
    the region there; ``radius_bound_m``: the most ground radius that disc covers within
    ``max_range_m`` (``max_range_m tan(rho)``); ``area_share``: the region's share of the frame;
    ``score``: see the module docstring."""

    u: float
    v: float
    direction: tuple[float, float, float]
    pan_deg: float
    tilt_deg: float
    rho_deg: float
    radius_bound_m: float
    area_share: float
    score: float


def _check_mask(safe: np.ndarray) -> np.ndarray:
    if not isinstance(safe, np.ndarray) or safe.ndim != 2 or safe.size == 0:
        got = f"{safe.dtype} {safe.shape}" if isinstance(safe, np.ndarray) else type(safe).__name__
        raise ValueError(f"candidates: expected a 2-D safe mask (bool or 0/1), got {got}")
    if safe.dtype != bool:
        if not np.isin(safe, (0, 1)).all():
            raise ValueError(f"candidates: safe mask of {safe.dtype} holds values other than 0 and 1")
        safe = safe.astype(bool)
    return safe


def _disc_angle(
    u: float, v: float, du: float, dv: float, size: tuple[int, int], camera: CameraModel, zoom: float
) -> float:
    """The smallest angle (rad) from the ray through (u, v) to those ``du`` px across and ``dv`` px
    down from it, either way: an image disc's angular radius, exact off the axis too (a pinhole's
    pixels subtend less there)."""
    c = pixel_ray(u, v, size, camera, zoom)
    return min(
        math.acos(min(1.0, float(c @ pixel_ray(u + a, v + b, size, camera, zoom))))
        for a, b in ((du, 0.0), (-du, 0.0), (0.0, dv), (0.0, -dv))
    )


def find_candidates(
    safe: np.ndarray,
    frame_size: tuple[int, int],
    camera: CameraModel,
    zoom: float,
    gimbal_pan_deg: float,
    gimbal_tilt_deg: float,
    rule: CandidateRule,
    exclude: Sequence[np.ndarray] = (),
) -> list[Candidate]:
    """The candidates of one frame's safe mask (any size covering the whole frame of ``frame_size``
    = (w, h) px, as the classifier's 512x512 output does), best first (module docstring). The
    gimbal attitude (deg) is the frame's, at its capture time."""
    safe = _check_mask(safe)
    w, h = frame_size
    if w <= 0 or h <= 0:
        raise ValueError(f"candidates: frame size {frame_size!r} must be positive")
    if not all(math.isfinite(v) for v in (zoom, gimbal_pan_deg, gimbal_tilt_deg)) or zoom <= 0:
        raise ValueError(
            f"candidates: zoom {zoom!r} and gimbal ({gimbal_pan_deg!r}, {gimbal_tilt_deg!r}) must be finite"
        )
    # square pixels: as many rows as MASK_SIDE, the frame's aspect in columns (the classifier squashed it)
    fx, fy = focal_px(camera, zoom, (w, h))
    mh = MASK_SIDE
    mw = max(1, int(round(mh * (w / h) * (fy / fx))))
    m = cv2.resize(safe.astype(np.uint8), (mw, mh), interpolation=cv2.INTER_NEAREST)
    n, labels = cv2.connectedComponents(m, connectivity=8)
    padded = cv2.copyMakeBorder(m, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, 5)[1:-1, 1:-1]
    cos_ex = math.cos(math.radians(rule.exclude_deg))
    ex = [np.asarray(e, float) / float(np.linalg.norm(e)) for e in exclude]
    out: list[Candidate] = []
    for k in range(1, n):
        region = labels == k
        d = np.where(region, dist, 0.0)
        iy, ix = np.unravel_index(int(np.argmax(d)), d.shape)
        rho_px = float(d[iy, ix])
        u, v = (ix + 0.5) * w / mw, (iy + 0.5) * h / mh
        ray = pad_direction(u, v, (w, h), camera, zoom, gimbal_pan_deg, gimbal_tilt_deg)
        ang = angles_of_direction(ray, gimbal_pan_deg, gimbal_tilt_deg)
        depression = -ang.tilt
        if depression < rule.min_depression_deg:
            continue
        if any(float(ray @ e) >= cos_ex for e in ex):
            continue
        rho = _disc_angle(u, v, rho_px * w / mw, rho_px * h / mh, (w, h), camera, zoom)
        radius = rule.max_range_m * math.tan(rho)
        if radius < rule.need_radius_m:
            continue
        score = math.sin(math.radians(depression)) * min(radius / rule.need_radius_m, SIZE_CAP)
        out.append(
            Candidate(
                u=u,
                v=v,
                direction=(float(ray[0]), float(ray[1]), float(ray[2])),
                pan_deg=ang.pan,
                tilt_deg=ang.tilt,
                rho_deg=math.degrees(rho),
                radius_bound_m=radius,
                area_share=float(region.mean()),
                score=score,
            )
        )
    out.sort(key=lambda c: -c.score)
    return out[: rule.max_candidates]
