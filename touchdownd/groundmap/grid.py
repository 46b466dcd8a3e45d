"""A ground map fused over frames: classifier votes and depth heights in one metric grid.

Pure like the policy: records in, grid out, time as an argument (s, the
daemon's monotonic clock); no I/O, no clock of its own.

The grid: square cells of ``MapConfig.cell_m`` in the autopilot's local
frame (north, east; NED, so "down" is positive below the origin), ``size``
cells a side, recentred by whole cells when the vehicle moves more than a
quarter of the side from its centre (what falls off the edge is forgotten).
Cell ``[i, j]`` covers north ``origin_n + i * cell_m`` .. ``+ cell_m`` and
east ``origin_e + j * cell_m`` .. ``+ cell_m``.

Per cell:

* ``logodds``: the classifier's evidence that the cell is safe ground
  (log-odds; 0 unknown). Every classifier frame is projected through the one
  camera model (``touchdownd.geometry``: the gimbal's pan/tilt in the heading
  frame, the pinhole of the camera and zoom) onto a level ground plane at the
  pose's ``ground_down_m``; each map cell whose centre falls in the frame takes
  the vote of the classifier grid cell it lands in, ``logit(share)`` scaled by
  the viewing geometry: ``sin(depression)`` (a grazing ray says little about
  the ground) times ``min(1, ref_range_m / range)`` (a far cell covers few
  pixels). Votes decay toward 0 with time constant ``decay_s``, and one cell's
  evidence is bounded by ``max_logodds`` so that new views can still overturn
  it.
* heights from depth frames: ``count``, ``mean``, the spread (standard
  deviation, Welford) and ``max`` of the ground heights (m, up, the local
  frame's ``-down``) of every depth point that fell in the cell, and
  ``looked``: how many depth frames covered it at all (returns or not), so that
  drop-outs (water, glass, sky) can be told from ground the camera never saw.

A frame whose pose is older than ``max_pose_age_s`` at ``now``, whose roll or
pitch exceeds ``max_attitude_deg``, or whose pose has a non-finite value never
touches the map: ``add_classified``/``add_depth`` return the reason instead
(and count it in ``rejected``).

Units: m, s, deg; heights are up (-NED down).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from touchdownd.camera_model import CameraModel
from touchdownd.geometry import camera_to_heading, enu_to_heading, focal_px
from touchdownd.records import DropCounter


@dataclass(frozen=True)
class MapConfig:
    """The ground map's constants (m, s, deg)."""

    cell_m: float = 0.5
    size: int = 192  # cells a side (96 m at 0.5 m)
    decay_s: float = 90.0  # classifier evidence halves in decay_s * ln 2
    max_logodds: float = 6.0  # |evidence| bound per cell (p 0.0025 .. 0.9975)
    vote_gain: float = 0.6  # log-odds of one frame's vote at the best geometry, per unit logit
    share_clip: float = 0.05  # a classifier share is clipped to [clip, 1 - clip] before its logit
    ref_range_m: float = 25.0  # votes from farther than this count less (1 / range)
    max_range_m: float = 120.0  # cells farther than this along the ray take no vote
    min_depression_deg: float = 8.0  # rays shallower than this below the horizon take no vote
    max_pose_age_s: float = 0.25  # a frame whose pose is older at `now` is stale: ignored
    max_attitude_deg: float = 35.0  # roll or pitch beyond this: the pose is not trusted


@dataclass(frozen=True)
class MapPose:
    """Where a frame was taken from (the telemetry at its capture time).

    ``t``: the pose's time (s); ``north_m``/``east_m``/``down_m``: the vehicle
    (camera) in the local NED frame; ``heading_deg`` clockwise from north;
    ``roll_deg``/``pitch_deg``: the vehicle's attitude (only checked against
    the bounds: the gimbal is stabilised); ``pan_deg``/``tilt_deg``: the
    camera's pan from the nose and tilt (0 level, -90 down); ``ground_down_m``:
    the ground plane the classifier's rays are cut with (NED down of the
    ground below, e.g. the home altitude's 0 or the map's fused heights).
    """

    t: float
    north_m: float
    east_m: float
    down_m: float
    heading_deg: float
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    pan_deg: float = 0.0
    tilt_deg: float = -90.0
    ground_down_m: float = 0.0


@dataclass
class GroundMap:
    """The fused grid (module docstring). Make it with ``GroundMap.around(north, east, cfg)``."""

    cfg: MapConfig
    origin_n: float  # m: the north edge of row 0 (its southern boundary)
    origin_e: float
    logodds: np.ndarray
    count: np.ndarray
    mean: np.ndarray
    m2: np.ndarray  # Welford's sum of squared deviations
    hmax: np.ndarray
    looked: np.ndarray
    t: float = -math.inf  # the last update (decay is applied up to it)
    rejected: DropCounter = field(default_factory=DropCounter)  # frames not used, by reason
    frames: int = 0  # frames that touched the map
    _centres: tuple[float, float, np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @classmethod
    def around(cls, north_m: float, east_m: float, cfg: MapConfig | None = None) -> GroundMap:
        """An empty map centred on (``north_m``, ``east_m``), on the cell lattice of the origin."""
        cfg = cfg or MapConfig()
        n, c = cfg.size, cfg.cell_m
        half = n * c / 2.0
        on = math.floor((north_m - half) / c) * c
        oe = math.floor((east_m - half) / c) * c
        z = lambda dt: np.zeros((n, n), dt)  # noqa: E731
        return cls(cfg, on, oe, z(np.float32), z(np.int32), z(np.float32), z(np.float32),
                   np.full((n, n), -np.inf, np.float32), z(np.int32))  # fmt: skip

    # ------------------------------------------------------------------ where
    def cell_of(self, north_m: np.ndarray | float, east_m: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) of the cells holding these points (may be outside 0..size-1)."""
        c = self.cfg.cell_m
        i = np.floor((np.asarray(north_m) - self.origin_n) / c).astype(np.int64)
        j = np.floor((np.asarray(east_m) - self.origin_e) / c).astype(np.int64)
        return i, j

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """North and east (m) of every cell's centre, each (size, size); made once per origin (the
        fusion, the candidates and the altitude all read them every frame). Read only."""
        got = self._centres
        if got is None or got[0] != self.origin_n or got[1] != self.origin_e:
            c, n = self.cfg.cell_m, self.cfg.size
            k = (np.arange(n) + 0.5) * c
            cn, ce = np.meshgrid(self.origin_n + k, self.origin_e + k, indexing="ij")
            cn.flags.writeable = ce.flags.writeable = False
            got = self._centres = (self.origin_n, self.origin_e, cn, ce)
        return got[2], got[3]

    def recentre(self, north_m: float, east_m: float) -> bool:
        """Shift the grid by whole cells so (north, east) is near its centre again, when it has moved
        more than a quarter of the side away; what falls off the edge is forgotten. True if shifted."""
        c, n = self.cfg.cell_m, self.cfg.size
        ci = (north_m - self.origin_n) / c - n / 2.0
        cj = (east_m - self.origin_e) / c - n / 2.0
        if abs(ci) <= n / 4.0 and abs(cj) <= n / 4.0:
            return False
        di, dj = int(round(ci)), int(round(cj))
        for name, fill in (("logodds", 0), ("count", 0), ("mean", 0), ("m2", 0), ("hmax", -np.inf), ("looked", 0)):
            setattr(self, name, _shift(getattr(self, name), di, dj, fill))
        self.origin_n += di * c
        self.origin_e += dj * c
        return True

    # ------------------------------------------------------------------ time
    def decay(self, now: float) -> None:
        """Let the classifier evidence decay up to ``now`` (s); earlier times are ignored."""
        if math.isfinite(self.t) and now > self.t:
            self.logodds *= np.float32(math.exp(-(now - self.t) / self.cfg.decay_s))
        if now > self.t or not math.isfinite(self.t):
            self.t = now

    def reject(self, why: str) -> str:
        """Count a frame not used, by ``why``; returns ``why``."""
        self.rejected.add(why)
        return why

    def pose_problem(self, pose: MapPose, now: float) -> str | None:
        """Why a frame taken from ``pose`` must not touch the map at ``now`` (None: it may)."""
        vals = (pose.t, pose.north_m, pose.east_m, pose.down_m, pose.heading_deg, pose.roll_deg, pose.pitch_deg,
                pose.pan_deg, pose.tilt_deg, pose.ground_down_m)  # fmt: skip
        if not all(math.isfinite(v) for v in vals):
            return "pose not finite"
        if now - pose.t > self.cfg.max_pose_age_s:
            return "stale pose"
        if pose.t > now + 1e-6:
            return "pose from the future"
        lim = self.cfg.max_attitude_deg
        if abs(pose.roll_deg) > lim or abs(pose.pitch_deg) > lim:
            return "attitude out of bounds"
        return None

    # ------------------------------------------------------------------ classifier votes
    def add_classified(
        self,
        share: np.ndarray,
        camera: CameraModel,
        zoom: float,
        frame_size: tuple[int, int],
        pose: MapPose,
        now: float,
    ) -> str | None:
        """Fuse one classifier frame: ``share`` (G x H, 0..1: the safe share of each cell of a grid
        over the frame, row 0 at the top, as ``SiteEstimate.grid`` / 100), taken by ``camera`` at
        ``zoom`` with a stream frame of ``frame_size`` (w, h) from ``pose``. Returns None, or why the
        frame was not used (nothing changed then but the count of rejections)."""
        why = self.pose_problem(pose, now)
        if why is None and (share.ndim != 2 or share.size == 0 or not np.all(np.isfinite(share))):
            why = "classifier grid not finite"
        if why is not None:
            return self.reject(why)
        self.recentre(pose.north_m, pose.east_m)
        self.decay(now)
        cfg = self.cfg
        cn, ce = self.centres()
        # cell centres on the ground plane, relative to the camera, in NED
        dn, de = cn - pose.north_m, ce - pose.east_m
        dd = np.full_like(dn, pose.ground_down_m - pose.down_m)
        # NED -> heading frame (x forward, y right, z down) -> camera frame
        fwd, right = enu_to_heading(de, dn, pose.heading_deg)
        rot = camera_to_heading(pose.pan_deg, pose.tilt_deg).T  # heading -> camera
        xc = rot[0, 0] * fwd + rot[0, 1] * right + rot[0, 2] * dd
        yc = rot[1, 0] * fwd + rot[1, 1] * right + rot[1, 2] * dd
        zc = rot[2, 0] * fwd + rot[2, 1] * right + rot[2, 2] * dd
        rng = np.sqrt(dn * dn + de * de + dd * dd)
        w, hgt = frame_size
        fx, fy = focal_px(camera, zoom, frame_size)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = xc / zc * fx + w / 2.0
            v = yc / zc * fy + hgt / 2.0
            depression = np.degrees(np.arcsin(np.clip(dd / np.maximum(rng, 1e-9), -1.0, 1.0)))
        seen = (zc > 1e-6) & (u >= 0) & (u < w) & (v >= 0) & (v < hgt)
        seen &= (depression >= cfg.min_depression_deg) & (rng <= cfg.max_range_m)
        if not np.any(seen):
            self.frames += 1
            return None
        gh, gw = share.shape
        gi = np.clip((v[seen] / hgt * gh).astype(np.int64), 0, gh - 1)
        gj = np.clip((u[seen] / w * gw).astype(np.int64), 0, gw - 1)
        p = np.clip(share[gi, gj], cfg.share_clip, 1.0 - cfg.share_clip)
        logit = np.log(p / (1.0 - p))
        weight = np.sin(np.radians(depression[seen])) * np.minimum(1.0, cfg.ref_range_m / np.maximum(rng[seen], 1e-6))
        vote = (cfg.vote_gain * weight * logit).astype(np.float32)
        lo = self.logodds
        lo[seen] = np.clip(lo[seen] + vote, -cfg.max_logodds, cfg.max_logodds)
        self.frames += 1
        return None

    # ------------------------------------------------------------------ depth heights
    def add_depth(
        self, points_ned: np.ndarray, footprint_ne: np.ndarray | None, pose: MapPose, now: float
    ) -> str | None:
        """Fuse one depth frame's ground points (N x 3: north, east, down in m, the local frame;
        non-finite rows are dropped) taken from ``pose``; ``footprint_ne`` (K x 2 north, east: the
        polygon the frame covered on the ground, or None) counts every covered cell as looked at,
        so that cells with no return are drop-outs. Returns None, or why the frame was not used."""
        why = self.pose_problem(pose, now)
        pts = np.asarray(points_ned, dtype=np.float64).reshape(-1, 3) if points_ned is not None else np.zeros((0, 3))
        if why is not None:
            return self.reject(why)
        self.recentre(pose.north_m, pose.east_m)
        self.decay(now)
        n = self.cfg.size
        if footprint_ne is not None and len(footprint_ne) >= 3:
            self.looked += self._polygon_cells(np.asarray(footprint_ne, dtype=np.float64)).astype(np.int32)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts):
            i, j = self.cell_of(pts[:, 0], pts[:, 1])
            keep = (i >= 0) & (i < n) & (j >= 0) & (j < n)
            i, j, up = i[keep], j[keep], -pts[keep, 2]
            if len(up):
                flat = i * n + j
                order = np.argsort(flat, kind="stable")
                flat, up = flat[order], up[order]
                cells, start, k = np.unique(flat, return_index=True, return_counts=True)
                sums = np.add.reduceat(up, start)
                mean_b = sums / k
                m2_b = np.add.reduceat((up - np.repeat(mean_b, k)) ** 2, start)
                max_b = np.maximum.reduceat(up, start)
                # Chan et al.'s parallel Welford: merge the frame's batch into each cell
                ci, cj = cells // n, cells % n
                na = self.count[ci, cj].astype(np.float64)
                ma = self.mean[ci, cj].astype(np.float64)
                tot = na + k
                delta = mean_b - ma
                self.mean[ci, cj] = (ma + delta * k / tot).astype(np.float32)
                self.m2[ci, cj] = (self.m2[ci, cj] + m2_b + delta * delta * na * k / tot).astype(np.float32)
                self.count[ci, cj] = tot.astype(np.int32)
                self.hmax[ci, cj] = np.maximum(self.hmax[ci, cj], max_b.astype(np.float32))
        self.frames += 1
        return None

    def _polygon_cells(self, poly_ne: np.ndarray) -> np.ndarray:
        """Boolean (size, size): the cells whose centres lie inside the polygon (north, east), by
        the even-odd rule over the polygon's bounding box."""
        n, c = self.cfg.size, self.cfg.cell_m
        out = np.zeros((n, n), bool)
        if not np.all(np.isfinite(poly_ne)):
            return out
        i0, j0 = self.cell_of(poly_ne[:, 0].min(), poly_ne[:, 1].min())
        i1, j1 = self.cell_of(poly_ne[:, 0].max(), poly_ne[:, 1].max())
        i0, j0, i1, j1 = max(0, int(i0)), max(0, int(j0)), min(n - 1, int(i1)), min(n - 1, int(j1))
        if i0 > i1 or j0 > j1:
            return out
        pn = self.origin_n + (np.arange(i0, i1 + 1) + 0.5) * c
        pe = self.origin_e + (np.arange(j0, j1 + 1) + 0.5) * c
        yn, xe = np.meshgrid(pn, pe, indexing="ij")
        inside = np.zeros(yn.shape, bool)
        a = poly_ne
        b = np.roll(poly_ne, -1, axis=0)
        for (an, ae), (bn, be) in zip(a, b, strict=True):
            crosses = (an > yn) != (bn > yn)
            with np.errstate(divide="ignore", invalid="ignore"):
                at = ae + (yn - an) * (be - ae) / (bn - an)
            inside ^= crosses & (xe < at)
        out[i0 : i1 + 1, j0 : j1 + 1] = inside
        return out

    # ------------------------------------------------------------------ reading
    def p_safe(self, now: float | None = None) -> np.ndarray:
        """P(safe) per cell (0.5 unknown), with the decay up to ``now`` when given (not stored)."""
        lo = self.logodds
        if now is not None and math.isfinite(self.t) and now > self.t:
            lo = lo * np.float32(math.exp(-(now - self.t) / self.cfg.decay_s))
        return 1.0 / (1.0 + np.exp(-lo))

    def spread(self) -> np.ndarray:
        """Height spread (m, standard deviation) per cell; NaN where fewer than 2 returns."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.count >= 2, np.sqrt(self.m2 / np.maximum(self.count - 1, 1)), np.nan)

    def height(self) -> np.ndarray:
        """Mean ground height (m, up) per cell; NaN where depth never returned."""
        return np.where(self.count > 0, self.mean, np.nan)

    def ground_up_near(self, north_m: float, east_m: float, radius_m: float = 3.0) -> tuple[float, int]:
        """The median fused ground height (m, up) within ``radius_m`` of a point, and how many cells it
        rests on (0: NaN, depth has not seen there)."""
        cn, ce = self.centres()
        near = (np.hypot(cn - north_m, ce - east_m) <= radius_m) & (self.count > 0)
        k = int(near.sum())
        return (float(np.median(self.mean[near])) if k else math.nan), k

    def summary(self, now: float) -> dict[str, float | int]:
        """For the status socket and the flight log: cells known (|log-odds| > 0.5), confidently safe
        (p > 0.8), with depth, and the frames used and rejected."""
        p = self.p_safe(now)
        return {
            "cells": int(self.cfg.size**2),
            "known": int(np.count_nonzero(np.abs(self.logodds) > 0.5)),
            "safe": int(np.count_nonzero(p > 0.8)),
            "with_depth": int(np.count_nonzero(self.count)),
            "frames": self.frames,
            "rejected": self.rejected.total,
        }


SNAPSHOT_SIDE = 48  # cells a side of a flight-log snapshot (the grid averaged down to it)
SNAPSHOT_EVERY_S = 2.0  # a running map's snapshot goes into the flight log this often (daemon and simulator)


def snapshot(m: GroundMap, now: float, side: int = SNAPSHOT_SIDE) -> dict[str, object]:
    """A flight-log record of the map at ``now``: the grid averaged down to ``side`` x ``side``
    blocks, P(safe) in percent (0-100; 50 unknown) and the mean fused height (cm, up; null where
    depth never returned), row 0 at the south edge, with the block size (m) and the origin (m,
    local frame). JSON-ready, about 25 kB at most: the caller bounds how often it writes one
    (one every 2 s is 3.7 MB over a 300 s landing before compression)."""
    n = m.cfg.size
    k = max(1, n // side)
    b = n // k
    p = m.p_safe(now)[: b * k, : b * k].reshape(b, k, b, k).mean(axis=(1, 3))
    cnt = m.count[: b * k, : b * k].reshape(b, k, b, k)
    hsum = (m.mean[: b * k, : b * k].reshape(b, k, b, k) * cnt).sum(axis=(1, 3))
    csum = cnt.sum(axis=(1, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        h = np.where(csum > 0, hsum / np.maximum(csum, 1), np.nan)
    return {
        "type": "ground_map",
        "t": now,
        "origin_ne_m": [m.origin_n, m.origin_e],
        "block_m": k * m.cfg.cell_m,
        "side": b,
        "p_safe_pct": np.rint(p * 100).astype(int).ravel().tolist(),
        "height_cm": [None if not math.isfinite(v) else int(round(v * 100)) for v in h.ravel()],
        **m.summary(now),
    }


def _shift(a: np.ndarray, di: int, dj: int, fill: float) -> np.ndarray:
    """``a`` moved so that cell [i + di, j + dj] is now at [i, j]; new cells ``fill``."""
    out = np.full_like(a, fill)
    n, m = a.shape
    si0, si1 = max(0, di), min(n, n + di)
    sj0, sj1 = max(0, dj), min(m, m + dj)
    if si0 < si1 and sj0 < sj1:
        out[si0 - di : si1 - di, sj0 - dj : sj1 - dj] = a[si0:si1, sj0:sj1]
    return out
