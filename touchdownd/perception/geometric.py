"""The geometric site check: depth -> height along gravity -> a safe circle or not (SPEC.md §4.1).

Pure functions and small state machines; no I/O, no clocks.

**Frames.** Camera coordinates are OpenCV's: x to the image's right, y to
its bottom, z along the optical axis (m). ``gravity`` is the unit vector
of gravity's direction in those coordinates: (0, 0, 1) for a camera looking
straight down. Heights are *drops*: the distance (m) from the camera down to
the surface along gravity, so higher ground has a smaller drop.

**Attitude** (where gravity comes from): ``gravity_from_angles`` for a
camera whose tilt from the nadir is known (the autopilot's fused attitude,
the Matrice's camera fixed to the frame), or ``ImuAttitude``, the source's
exponential moving average of the camera's own accelerometer (drift-free)
and gyroscope (fast) for the D455.

**Height map** (``drop_map``): the exact form rotates each pixel's ray,
``h = Z (x_n, y_n, 1) . g``; ``drop_map_small_angle`` is the source's Eq.
18-23 (each pixel an equal share of the FOV, the row offset rotated by the
roll), kept as the documented approximation (``tests/test_geometric.py``
bounds their difference). ``displacements`` gives the forward and right
horizontal offsets (Eq. 24-26, exactly).

**Decision** (``GeometricDecider``): the functional altitude is the mean
drop of a central region; the mask is the connected region around the image
centre whose drop lies within ``tolerance_m`` of the centre's (a flood fill
with a fixed tolerance from the seed), median-filtered and kept where most
of the last ``mask_history`` masks agree. A circle is projected with the
intrinsics (``r_px = f r_m / altitude``) and placed where it is farthest
from what it must avoid (a distance transform) within ``max_shift_m`` of the
image centre, its position smoothed over frames. Rules:

* ``source``: the ``footprint_radius_m`` circle must lie >= ``circle_share``
  in the mask (any drop-off or protrusion inside 1 m fails, the G4S miss);
* ``two-radii`` (the fix the source proposed): the *contact* circle (the
  skids', ``contact_radius_m``) must lie >= ``circle_share`` in the mask, and
  no more than ``protrusion_share_max`` of the *propeller* disc
  (``propeller_radius_m``) may rise above the seed by more than the
  tolerance. Ground that drops away outside the skids is fine; a rock under
  a propeller is not.

Parts of a circle outside the image count against it. A site's verdict
(``SiteWindow``) is the share of safe frames among those evaluated while
descending through ``eval_altitude_m`` (3.5-5.5 m); safe when above
``site_safe_fraction``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from touchdownd.camera_model import CameraModel, StereoCameraModel
from touchdownd.config import GeometricConfig
from touchdownd.perception.stereo import StereoMatcher
from touchdownd.records import (
    GeometricEstimate,
    GeometricVerdict,
)  # the decision is a record of the flight log's vocabulary


# ------------------------------------------------------------------ attitude
def gravity_from_angles(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Gravity's unit direction in camera coordinates for a camera tilted from the nadir by
    ``pitch_deg`` (the optical axis toward the image's top edge: gravity appears toward +y) and
    ``roll_deg`` (toward the image's right edge: gravity toward -x)."""
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    return np.array([-math.sin(r) * math.cos(p), math.sin(p), math.cos(r) * math.cos(p)])


def gravity_from_vehicle(roll_deg: float, pitch_deg: float, mount_yaw_deg: float = 0.0) -> np.ndarray:
    """Gravity's unit direction in the camera frame (x right, y down, z forward) of a camera fixed
    to the airframe looking straight down, its image's top edge ``mount_yaw_deg`` clockwise from
    the nose, from the vehicle's attitude (deg; MAVLink ATTITUDE: roll right wing down +, pitch
    nose up +). In body axes (forward, right, down) gravity is (-sin p, sin r cos p, cos r cos p);
    the camera's z is the body's down, its -y the top edge's azimuth. Nose up tilts the optical
    axis toward the nose: with ``mount_yaw_deg`` 0 this is ``gravity_from_angles(pitch, -roll)``."""
    r, p, m = math.radians(roll_deg), math.radians(pitch_deg), math.radians(mount_yaw_deg)
    g_body = np.array([-math.sin(p), math.sin(r) * math.cos(p), math.cos(r) * math.cos(p)])
    x_cam = np.array([-math.sin(m), math.cos(m), 0.0])  # image right, in body axes
    y_cam = np.array([-math.cos(m), -math.sin(m), 0.0])  # image down
    return np.array([x_cam @ g_body, y_cam @ g_body, g_body[2]])


def angles_from_gravity(g: np.ndarray) -> tuple[float, float]:
    """(pitch_deg, roll_deg) of ``gravity_from_angles`` back from a gravity vector (any length)."""
    g = np.asarray(g, float) / float(np.linalg.norm(g))
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, g[1]))))
    roll = math.degrees(math.atan2(-g[0], g[2]))
    return pitch, roll


CLEARANCE_MARGIN_M = 0.3  # beyond the propeller disc: the airframe and its sway


class ImuAttitude:
    """Pitch and roll of a camera from its own IMU: gyroscope rates integrated, pulled toward the
    accelerometer's gravity by an exponential moving average (a complementary filter).

    ``update(accel, gyro, dt_s)``: ``accel`` the specific force (m/s^2, camera coordinates; at rest
    it points *up*, against gravity: a RealSense's accelerometer reads (0, -9.81, 0) when its image
    top faces the sky), ``gyro`` the body rates (rad/s, camera axes, right-handed), ``dt_s`` since
    the last sample. ``alpha`` the gyroscope's weight per update (0.98: the source's order of
    magnitude); the first sample sets the attitude from the accelerometer alone.
    """

    def __init__(self, alpha: float = 0.98) -> None:
        if not 0.0 <= alpha < 1.0:
            raise ValueError(f"ImuAttitude alpha {alpha!r}: expected 0 <= alpha < 1")
        self.alpha = alpha
        self._g: np.ndarray | None = None

    @property
    def gravity(self) -> np.ndarray | None:
        """The current gravity direction (unit, camera coordinates), None before the first sample."""
        return None if self._g is None else self._g.copy()

    def update(self, accel: np.ndarray, gyro: np.ndarray, dt_s: float) -> np.ndarray:
        a = np.asarray(accel, float)
        w = np.asarray(gyro, float)
        if a.shape != (3,) or w.shape != (3,) or not (np.isfinite(a).all() and np.isfinite(w).all()):
            raise ValueError("ImuAttitude.update: accel and gyro must be 3 finite numbers each")
        if not (dt_s >= 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"ImuAttitude.update: dt_s {dt_s!r} must be >= 0")
        na = float(np.linalg.norm(a))
        g_acc = -a / na if na > 1e-6 else None  # gravity points against the specific force at rest
        if self._g is None:
            if g_acc is None:
                raise ValueError("ImuAttitude.update: the first sample needs a non-zero acceleration")
            self._g = g_acc
            return self._g.copy()
        # a vector fixed in the world seen from a frame rotating at w: dg/dt = -w x g
        g = self._g - np.cross(w, self._g) * dt_s
        g /= np.linalg.norm(g)
        if g_acc is not None:
            g = self.alpha * g + (1.0 - self.alpha) * g_acc
            g /= np.linalg.norm(g)
        self._g = g
        return g.copy()


# ---------------------------------------------------------------- height map
@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a depth image (px): focal lengths and principal point."""

    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def centred(cls, fx: float, fy: float, size: tuple[int, int]) -> Intrinsics:
        """The principal point at the image centre of ``size`` (width, height)."""
        w, h = size
        return cls(fx, fy, (w - 1) / 2.0, (h - 1) / 2.0)


def _rays(shape: tuple[int, int], k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    h, w = shape
    xn = (np.arange(w, dtype=np.float32) - np.float32(k.cx)) / np.float32(k.fx)
    yn = (np.arange(h, dtype=np.float32) - np.float32(k.cy)) / np.float32(k.fy)
    return xn[None, :], yn[:, None]


def drop_map(z_m: np.ndarray, k: Intrinsics, gravity: np.ndarray) -> np.ndarray:
    """The drop (m) along gravity from the camera to each pixel's surface point, from the depth
    ``z_m`` (m along the optical axis; NaN: none): the exact ray rotation."""
    g = np.asarray(gravity, np.float32)
    g = g / np.float32(np.linalg.norm(g))
    xn, yn = _rays(z_m.shape, k)
    return (z_m * (xn * g[0] + yn * g[1] + g[2])).astype(np.float32)


def range_of(z_m: np.ndarray, k: Intrinsics) -> np.ndarray:
    """The distance (m) along each pixel's ray from its depth Z (what the source's d is)."""
    xn, yn = _rays(z_m.shape, k)
    return (z_m * np.sqrt(xn * xn + yn * yn + 1.0)).astype(np.float32)


def drop_map_small_angle(range_m: np.ndarray, gravity: np.ndarray, vfov_deg: float) -> np.ndarray:
    """The source's Eq. 18-23: ``h = d cos(theta_p + h_d theta_v)``, ``d`` the range along the ray,
    ``theta_p`` the optical axis's angle from gravity, every pixel an equal share ``theta_v`` of the
    vertical FOV, and ``h_d`` the pixel's offset from the centre along the image direction in which
    the view tilts away from gravity (the source rotates the row offset by the roll to get it; a
    camera with pitch and roll is a tilt of one size in one image direction). Ignores the ray's
    angle across that direction: good near the image centre only (``tests/test_geometric.py``)."""
    g = np.asarray(gravity, float) / float(np.linalg.norm(gravity))
    h, w = range_m.shape
    theta_v = math.radians(vfov_deg) / h
    tilt = math.acos(max(-1.0, min(1.0, g[2])))
    side = math.hypot(g[0], g[1])
    dx, dy = (-g[0] / side, -g[1] / side) if side > 1e-12 else (0.0, -1.0)
    cu, cv = (w - 1) / 2.0, (h - 1) / 2.0
    uu = np.arange(w, dtype=np.float32)[None, :] - np.float32(cu)
    vv = np.arange(h, dtype=np.float32)[:, None] - np.float32(cv)
    h_d = uu * np.float32(dx) + vv * np.float32(dy)
    return (range_m * np.cos(np.float32(tilt) + h_d * np.float32(theta_v))).astype(np.float32)


def displacements(z_m: np.ndarray, k: Intrinsics, gravity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward and right horizontal offsets (m) of each pixel's surface point from the camera:
    forward toward the image's top edge, right toward its right edge, both level (at right angles
    to gravity). Undefined (NaN) for a camera looking straight along the horizon's top axis."""
    g = np.asarray(gravity, float) / float(np.linalg.norm(gravity))
    up_img, right_img = np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    fwd = up_img - up_img.dot(g) * g
    rgt = right_img - right_img.dot(g) * g
    fwd /= max(np.linalg.norm(fwd), 1e-12)
    rgt /= max(np.linalg.norm(rgt), 1e-12)
    xn, yn = _rays(z_m.shape, k)
    f = z_m * (xn * fwd[0] + yn * fwd[1] + fwd[2])
    r = z_m * (xn * rgt[0] + yn * rgt[1] + rgt[2])
    return f.astype(np.float32), r.astype(np.float32)


def ground_points(drop_m: np.ndarray, k: Intrinsics, gravity: np.ndarray, step: int = 1) -> np.ndarray:
    """Every ``step``-th pixel's surface point with depth, as (forward, right, drop) rows (m; the
    level axes of ``displacements``, drop along gravity as ``drop_map``'s), from a drop map: what a
    ground map fuses (``touchdownd.groundmap``). Pixels without depth are left out."""
    g = np.asarray(gravity, float) / float(np.linalg.norm(gravity))
    d = np.asarray(drop_m, np.float32)[::step, ::step]
    xn, yn = _rays(drop_m.shape, k)
    xn, yn = xn[:, ::step], yn[::step, :]
    along = xn * np.float32(g[0]) + yn * np.float32(g[1]) + np.float32(g[2])  # ray . gravity per unit z
    with np.errstate(divide="ignore", invalid="ignore"):
        z = d / along
    up_img, right_img = np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    fwd = up_img - up_img.dot(g) * g
    rgt = right_img - right_img.dot(g) * g
    fwd /= max(np.linalg.norm(fwd), 1e-12)
    rgt /= max(np.linalg.norm(rgt), 1e-12)
    f = z * (xn * np.float32(fwd[0]) + yn * np.float32(fwd[1]) + np.float32(fwd[2]))
    r = z * (xn * np.float32(rgt[0]) + yn * np.float32(rgt[1]) + np.float32(rgt[2]))
    out = np.stack([f, r, d], axis=-1).reshape(-1, 3)
    return out[np.all(np.isfinite(out), axis=1) & (out[:, 2] > 0)]


# ------------------------------------------------------------------ decision
def centre_median(drop_m: np.ndarray) -> float:
    """The median drop (m) of the 5x5 pixels at the image centre with depth (the flood fill's
    seed); NaN when none has depth."""
    h, w = drop_m.shape
    cy, cx = h // 2, w // 2
    patch = drop_m[max(0, cy - 2) : cy + 3, max(0, cx - 2) : cx + 3]
    patch = patch[np.isfinite(patch)]
    return float(np.median(patch)) if patch.size else math.nan


def _disc_share(mask: np.ndarray, centre: tuple[float, float], radius_px: float) -> float:
    """Share of the disc's pixels (those outside the image count as False) that are True."""
    h, w = mask.shape
    cx, cy = centre
    r = max(radius_px, 0.5)
    x0, x1 = int(math.floor(cx - r)), int(math.ceil(cx + r)) + 1
    y0, y1 = int(math.floor(cy - r)), int(math.ceil(cy + r)) + 1
    yy, xx = np.mgrid[y0:y1, x0:x1]
    disc = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    inside = disc & (xx >= 0) & (xx < w) & (yy >= 0) & (yy < h)
    total = int(disc.sum())
    hits = int(mask[yy[inside], xx[inside]].sum())
    return hits / total if total else 0.0


class GeometricDecider:
    """The per-frame decision with its filters over time (see the module docstring).

    ``f_px`` the depth image's focal length (px) that projects the circles; call with the drop map
    of each frame, in order. ``reset()`` forgets the history (a new site)."""

    def __init__(self, cfg: GeometricConfig, f_px: float) -> None:
        if not (f_px > 0 and math.isfinite(f_px)):
            raise ValueError(f"GeometricDecider: focal length {f_px!r} px must be positive")
        self.cfg = cfg
        self.f_px = float(f_px)
        self._masks: deque[np.ndarray] = deque(maxlen=cfg.mask_history)
        self._drops: deque[np.ndarray] = deque(maxlen=cfg.depth_history)
        self._centre: tuple[float, float] | None = None
        self._tan: dict[tuple[int, int], np.ndarray] = {}  # per frame size: tan of each pixel off the axis

    def reset(self) -> None:
        self._masks.clear()
        self._drops.clear()
        self._centre = None

    def smooth_drop(self, drop_m: np.ndarray, altitude_m: float) -> np.ndarray:
        """The drop map averaged over ``depth_filter_m`` on the ground and the last
        ``depth_history`` frames (NaN-aware: a pixel keeps a value where at least a third of its
        window had depth)."""
        k = int(round(self.f_px * self.cfg.depth_filter_m / altitude_m)) | 1 if self.cfg.depth_filter_m > 0 else 1
        ok = np.isfinite(drop_m)
        filled = np.where(ok, drop_m, np.float32(0)).astype(np.float32)
        count = ok.astype(np.float32)
        if k > 1:
            filled = cv2.blur(filled, (k, k), borderType=cv2.BORDER_REPLICATE)
            count = cv2.blur(count, (k, k), borderType=cv2.BORDER_REPLICATE)
        self._drops.append(np.stack([filled, count]))
        if len(self._drops) > 1 and all(d.shape == self._drops[-1].shape for d in self._drops):
            filled, count = np.mean(np.stack(self._drops), axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(count >= 1.0 / 3.0, filled / count, np.float32(np.nan)).astype(np.float32)

    def functional_altitude(self, drop_m: np.ndarray) -> float:
        """Mean drop (m) of the central region (``central_share`` of each side); NaN without depth."""
        h, w = drop_m.shape
        s = self.cfg.central_share
        rh, rw = max(1, round(h * s)), max(1, round(w * s))
        c = drop_m[(h - rh) // 2 : (h - rh) // 2 + rh, (w - rw) // 2 : (w - rw) // 2 + rw]
        c = c[np.isfinite(c)]
        return float(c.mean()) if c.size else math.nan

    def clearance(self, drop_m: np.ndarray) -> float:
        """The drop (m) to the nearest surface under the airframe: the 2nd percentile of the drop
        over the pixels whose surface point lies within ``propeller_radius_m`` +
        ``CLEARANCE_MARGIN_M`` horizontally of the optical axis (offset = pixel radius / f x drop:
        exact for a nadir camera, so a raised edge counts where it is, not where the ground
        behind it would be); NaN without depth there."""
        h, w = drop_m.shape
        tan = self._tan.get((h, w))
        if tan is None:
            yy, xx = np.ogrid[:h, :w]
            tan = self._tan[(h, w)] = (np.hypot(xx - (w - 1) / 2.0, yy - (h - 1) / 2.0) / self.f_px).astype(np.float32)
        with np.errstate(invalid="ignore"):
            under = np.isfinite(drop_m) & (tan * drop_m <= self.cfg.propeller_radius_m + CLEARANCE_MARGIN_M)
        d = drop_m[under]
        return float(np.percentile(d, 2.0)) if d.size else math.nan

    def __call__(self, drop_m: np.ndarray) -> tuple[GeometricVerdict, np.ndarray]:
        """(verdict, the filtered safe mask) of one frame's drop map (m, NaN: no depth)."""
        if drop_m.ndim != 2 or drop_m.size == 0:
            raise ValueError(f"GeometricDecider: drop map must be a 2-D array, got shape {drop_m.shape}")
        cfg = self.cfg
        h, w = drop_m.shape
        centre0 = ((w - 1) / 2.0, (h - 1) / 2.0)
        altitude = self.functional_altitude(drop_m)
        clearance = self.clearance(drop_m)
        cy, cx = h // 2, w // 2
        empty = np.zeros((h, w), bool)
        seed = centre_median(drop_m)
        if math.isfinite(seed) and math.isfinite(altitude) and altitude > 0:
            drop_m = self.smooth_drop(drop_m, altitude)
            seed = centre_median(drop_m)
        if not (math.isfinite(seed) and math.isfinite(altitude) and altitude > 0):
            self._masks.append(empty)
            why = "no depth at the image centre" if not math.isfinite(seed) else "no depth in the central region"
            return GeometricVerdict(False, altitude, centre0, 0.0, 0.0, 0.0, 0.0, why, clearance), empty
        finite = np.isfinite(drop_m)
        d = np.where(finite, drop_m, np.float32(np.inf))
        within = (np.abs(d - seed) <= cfg.tolerance_m).astype(np.uint8)
        high = finite & (drop_m < seed - cfg.tolerance_m)  # ground that rises above the seed
        # the flood fill: the connected part of "within tolerance of the seed" holding the centre
        _, comp = cv2.connectedComponents(within, connectivity=8)
        seed_label = comp[cy, cx]
        mask = (comp == seed_label) & (within > 0) if seed_label else empty
        k = cfg.spatial_filter_px | 1
        if k > 1:
            mask = cv2.medianBlur(mask.astype(np.uint8), k) > 0
        self._masks.append(mask)
        if len(self._masks) > 1 and all(m.shape == mask.shape for m in self._masks):
            mask = np.mean(np.stack(self._masks), axis=0) >= 0.5
        two = cfg.rule == "two-radii"
        inner_m = cfg.contact_radius_m if two else cfg.footprint_radius_m
        outer_m = cfg.propeller_radius_m if two else cfg.footprint_radius_m
        r_in, r_out = self.f_px * inner_m / altitude, self.f_px * outer_m / altitude
        shift_px = self.f_px * cfg.max_shift_m / altitude
        if shift_px < 1.0:
            best = centre0  # no shift: the spot straight below, where the vehicle lands
        else:
            # place the circle where it is farthest from what it must avoid (in its own radii);
            # outside the image counts as "avoid": a border of zeros (wider than a circle needs is useless)
            pad = int(math.ceil(min(r_out, max(h, w)))) + 1
            m_pad = cv2.copyMakeBorder(mask.astype(np.uint8), pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
            dist_mask = cv2.distanceTransform(m_pad, cv2.DIST_L2, 5)[pad:-pad, pad:-pad]
            score = dist_mask / max(r_in, 1e-6)
            if two:
                free = cv2.copyMakeBorder((~high).astype(np.uint8), pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=1)
                dist_high = cv2.distanceTransform(free, cv2.DIST_L2, 5)[pad:-pad, pad:-pad]
                score = np.minimum(score, dist_high / max(r_out, 1e-6))
            # the circle stays within max_shift_m of the image centre (the site below)
            yy, xx = np.ogrid[:h, :w]
            score = np.where((xx - centre0[0]) ** 2 + (yy - centre0[1]) ** 2 <= shift_px * shift_px, score, -1.0)
            iy, ix = np.unravel_index(int(np.argmax(score)), score.shape)
            best = (float(ix), float(iy))
        if self._centre is None:
            self._centre = best
        else:
            a = cfg.circle_alpha
            self._centre = (a * best[0] + (1 - a) * self._centre[0], a * best[1] + (1 - a) * self._centre[1])
        share = _disc_share(mask, self._centre, r_in)
        protrusion = _disc_share(high, self._centre, r_out) if two else 0.0
        reasons = []
        if share < cfg.circle_share:
            reasons.append(f"{share:.0%} of the {inner_m:g} m circle on level ground (< {cfg.circle_share:.0%})")
        if protrusion > cfg.protrusion_share_max:
            reasons.append(f"{protrusion:.1%} of the {outer_m:g} m propeller disc rises above the ground")
        verdict = GeometricVerdict(
            not reasons, altitude, self._centre, r_in, r_out, share, protrusion, "; ".join(reasons), clearance
        )
        return verdict, mask


class SiteWindow:
    """A site's geometric verdict over a descent: the share of safe frames among those whose
    functional altitude lies in ``eval_altitude_m`` while descending (frames climbing, or with no
    altitude, are not counted)."""

    def __init__(self, cfg: GeometricConfig) -> None:
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        """Forget the frames counted (a new site)."""
        self.safe_frames = 0
        self.frames = 0
        self._last_alt: float | None = None

    def add(self, verdict: GeometricVerdict) -> bool:
        """Count a frame if it is in the window; returns whether it was counted."""
        alt = verdict.altitude_m
        lo, hi = self.cfg.eval_altitude_m
        descending = self._last_alt is None or alt <= self._last_alt + 0.05  # depth noise: 5 cm
        if math.isfinite(alt):
            self._last_alt = alt if self._last_alt is None else min(self._last_alt, alt)
        if not (math.isfinite(alt) and lo <= alt <= hi and descending):
            return False
        self.frames += 1
        self.safe_frames += int(verdict.safe)
        return True

    @property
    def safety(self) -> float:
        """Safe frames / frames evaluated (NaN before any frame was)."""
        return self.safe_frames / self.frames if self.frames else math.nan

    @property
    def safe(self) -> bool:
        """Safe when frames were evaluated and more than ``site_safe_fraction`` of them were safe."""
        return self.frames > 0 and self.safety > self.cfg.site_safe_fraction


class GeometricCheck:
    """One stereo camera's whole check, pair by pair: SGBM depth (``StereoMatcher``), the drop map,
    the decision with its filters (``GeometricDecider``) and the site window (``SiteWindow``); what
    the worker, the bench and ``classify-stereo`` each run.

    ``size`` the pairs' (width, height); the principal point is taken at the image centre.
    ``near_m`` the nearest depth the matcher searches (default 0.8 x the window's low end, what a
    descent through the window needs)."""

    def __init__(
        self,
        cfg: GeometricConfig,
        stereo: StereoCameraModel,
        imager: CameraModel,
        size: tuple[int, int],
        near_m: float | None = None,
    ) -> None:
        near = 0.8 * cfg.eval_altitude_m[0] if near_m is None else near_m
        self.matcher = StereoMatcher(stereo, imager, size=size, near_m=near)
        self.intrinsics = Intrinsics.centred(self.matcher.fx, self.matcher.fy, self.matcher.size)
        self.decider = GeometricDecider(cfg, self.matcher.f_px)
        self.window = SiteWindow(cfg)

    def __call__(
        self, first: np.ndarray, second: np.ndarray, gravity: np.ndarray
    ) -> tuple[GeometricVerdict, np.ndarray, np.ndarray]:
        """(verdict, filtered safe mask, drop map in m) of one rectified pair (grey, ``size``), with
        gravity's direction in the first imager's camera frame; the frame counts in the window."""
        return self.from_depth(self.matcher.depth(first, second), gravity)

    def from_depth(self, z_m: np.ndarray, gravity: np.ndarray) -> tuple[GeometricVerdict, np.ndarray, np.ndarray]:
        """The same for a depth image (m along the optical axis, NaN: none; ``size``, the first
        imager's intrinsics): what a depth stream delivers (``touchdownd.perception.stereo.depth_image``
        turns a RealSense Z16 frame into it)."""
        w, h = self.matcher.size
        if not isinstance(z_m, np.ndarray) or z_m.shape != (h, w):
            got = z_m.shape if isinstance(z_m, np.ndarray) else type(z_m).__name__
            raise ValueError(f"depth image {got}: expected ({h}, {w}) metres")
        drop = drop_map(z_m.astype(np.float32, copy=False), self.intrinsics, gravity)
        verdict, mask = self.decider(drop)
        self.window.add(verdict)
        return verdict, mask, drop

    def estimate(self, t: float, seq: int, source: str, verdict: GeometricVerdict) -> GeometricEstimate:
        """The flight-log record of ``verdict`` (the newest frame's) with the site window so far."""
        rule = self.decider.cfg.rule
        return GeometricEstimate(
            t, seq, source, self.matcher.size, rule, verdict, self.window.safety, self.window.frames
        )

    def reset(self) -> None:
        """A new site: forget the filters' history and the window's frames."""
        self.decider.reset()
        self.window.reset()
