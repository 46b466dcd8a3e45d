"""Rendering a camera's view of a terrain model: grey image, safety mask and depth, with relief.

Each pixel's ray is intersected with the height field, so roofs and
canopies hide what is behind them. No GPU: the rays are marched together in
NumPy, with ``cv2.remap`` sampling the grids:

1. **Safe steps on max maps.** ``max_r`` is the terrain's maximum within a
   square of half-width r (m) around each cell. A ray point that is above
   ``max_r`` at its own position can move r horizontally, or down to that
   height, whichever comes first, without passing through anything. The
   rays start where they cross the highest point of the terrain; one coarse
   ray per 8x8-pixel block steps with r = 8 m, then 2 m (keeping clear by
   the block's angular radius), until it comes within 5 cm of a level's
   height; the block's pixel rays start there, with r = 8 m again (a
   pixel ray far from any max, at the horizon, moves faster so).
2. **Fine march** on the bilinear height in steps of the survey's own
   surface cell (``dsm_cell_m``, 0.5 m for Autzen: the grid is that surface
   resampled, nothing narrower stands on it), or straight to the surface
   height where that is nearer, back to the 2 m level when far above it,
   until the ray is below the surface; then **regula falsi** (3 steps)
   between the last point above and the first below for the crossing:
   exact where the surface is planar along the step.
3. **Half resolution first.** An even view of 128x128 or more is cast at
   half its resolution; a pixel whose 3x3 half-resolution neighbourhood is
   all ground, with depths within 3 % of each other, takes that grid's
   bilinear depth if the point it gives lies within 5 cm (along the ray) of
   the surface; the rest (roof and canopy edges, the horizon, ground seen
   edge-on: about 12 % of the pixels of the Autzen training views) are cast
   in full. On those views the depth agrees with the full cast within 5 cm
   on 99.9 % of the pixels; a feature narrower than two pixels that no
   half-resolution ray meets can be missed. ``cast(..., exact=True)`` casts
   every pixel.

The rest is per hit: grey and safety sampled bilinearly at the hit's
position, depth = distance along the ray (m). Rays that leave the terrain,
or reach no ground within ``max_range_m``, see sky: grey ``sky_grey``,
safety 0 (not ground to land on), depth inf.

The camera model is the project's own (``CameraModel``, ``intrinsics`` at
any output size, ``CameraPose``: position in the terrain's local metric
frame, east = col * res, north = -row * res, up = height; yaw clockwise
from north, tilt 0 level, -90 down). Output sizes other than the camera's
own aspect squash the image as resizing the stream would (the classifier
sees 512x512).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from touchdownd.camera_model import CameraModel, StereoCameraModel
from touchdownd.geometry import focal_px
from touchdownd.sim.render import CameraPose, world_to_camera
from touchdownd.terrain.model import TerrainModel

_LEVELS_M = (8.0, 2.0)
_BLOCK = 8  # pixels per side of a coarse pre-pass block
_GAP_M = 0.05  # a ray this close above a level's max height goes on to the next level
_FALSI_STEPS = 3  # regula falsi steps for the crossing (the fine march lands within 1 cm of it)
_SMOOTH_DEPTH = 0.03  # a half-resolution neighbourhood whose depths span less (relative) is interpolated
_SMOOTH_TOL_M = 0.05  # ... and its interpolated point is this close to the surface (along the ray)
_MAX_STEPS = 400  # a ray not down by then (grazing the terrain far away) is counted as sky
_REMAP_W = 1024  # remap's maps must be narrower than 32767 px: rays are sampled in rows of this
# The detail texture (``render(detail=...)``): a fixed random tile anchored to the ground, in two
# octaves (2 cm and 8 cm texels; the tile repeats every 5.12 m and 20.48 m).
_DETAIL_TEXEL_M = (0.02, 0.08)
_DETAIL_TILE = 256
# Water's detail is anchored to the ray's direction (a reflection at infinity): this many metres of
# the detail tile per unit of the direction's horizontal-over-down slope.
_WATER_DIRECTION_M = 10.0


@dataclass(frozen=True)
class TerrainView:
    """One rendered view; arrays are (H, W)."""

    grey: np.ndarray  # uint8, exposed and noisy, as a camera delivers
    safety: np.ndarray  # float32 [0, 1]: the label texture at each pixel's ground (0 for sky)
    depth_m: np.ndarray  # float32, distance along the ray to the ground (inf: sky)
    ground: np.ndarray  # bool: the ray hit the terrain
    east_m: np.ndarray  # float32, the ground point's local east (m; NaN for sky)
    north_m: np.ndarray  # float32, its local north (m; NaN for sky)
    gain: float = 1.0  # the exposure gain applied (grey texture to DN)
    colour: np.ndarray | None = None  # uint8 (H, W, 3) BGR, the same exposure (render(colour=True) only)

    @property
    def safe(self) -> np.ndarray:
        """bool: the pixel's ground is safe by the label."""
        return self.safety >= 0.5


@dataclass(frozen=True)
class StereoPair:
    """A rendered rectified pair: the first imager's full view, the second's grey image, the
    first's true depth Z (m along the optical axis; NaN: sky) and their pinhole matrix (px)."""

    first: TerrainView
    second: np.ndarray
    z_m: np.ndarray
    intrinsics: np.ndarray


def view_intrinsics(camera: CameraModel, zoom: float, size: tuple[int, int]) -> np.ndarray:
    """Pinhole matrix of ``camera`` at ``zoom`` for an output image of ``size`` = (w, h) px."""
    fx, fy = focal_px(camera, zoom, size)
    return np.array([[fx, 0.0, size[0] / 2.0], [0.0, fy, size[1] / 2.0], [0.0, 0.0, 1.0]])


def _unit_rays(K: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Unit rays (len(v) * len(u), 3), row-major, through pixel positions ``u`` x ``v`` (px) in the
    camera frame (right, down, forward)."""
    uu, vv = np.meshgrid(np.asarray(u, np.float64), np.asarray(v, np.float64))
    cam = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], axis=-1).reshape(-1, 3)
    return cam / np.linalg.norm(cam, axis=-1, keepdims=True)


class TerrainRenderer:
    """Renders views of one terrain model (its max maps are built once)."""

    def __init__(self, model: TerrainModel, sky_grey: float = 0.9, max_range_m: float = 400.0) -> None:
        self.model = model
        self.res = model.resolution_m
        self.height = np.ascontiguousarray(model.height_m, np.float32)
        self.top = float(self.height.max())
        self.sky_grey = sky_grey
        # The fine march's step: the surface's own cell (the survey's, before resampling to the
        # grid): nothing narrower than it stands on the bilinear surface to be stepped over.
        self.fine_step_m = float(model.meta.get("dsm_cell_m") or self.res)
        self.max_range_m = max_range_m
        # The max maps and the height, stacked in one atlas so that each ray samples its own
        # level in one remap. A max map is sampled bilinearly: each of the four cells it mixes
        # must hold the max of the bilinear surface in the square around the point: the
        # surface within r of the point mixes cells within r + 1 cell of it, which lie within
        # r + 2 cells of each of the four.
        h, w = self.height.shape
        self._rows = h + 4  # a level's row offset in the atlas (4 rows apart: no bleeding)
        atlas = np.full(((len(_LEVELS_M) + 1) * self._rows, w), self.top, np.float32)
        for i, r in enumerate(_LEVELS_M):
            k = 2 * int(math.ceil(r / self.res + 2.0)) + 1
            atlas[i * self._rows : i * self._rows + h] = cv2.dilate(
                self.height, np.ones((k, k), np.uint8), borderType=cv2.BORDER_REPLICATE
            )
        atlas[len(_LEVELS_M) * self._rows : len(_LEVELS_M) * self._rows + h] = self.height
        self._atlas = atlas
        self._ray_cache: dict[tuple[object, ...], np.ndarray] = {}
        self._texture = cv2.merge(
            [model.grey.astype(np.float32), model.safety.astype(np.float32), model.water.astype(np.float32)]
        )
        self._colour_texture: np.ndarray | None = None  # float32 BGR [0, 1], built on the first colour view
        self._noise: dict[tuple[int, int], np.ndarray] = {}
        tile = np.random.default_rng(0xD7A1).standard_normal((_DETAIL_TILE, _DETAIL_TILE)).astype(np.float32)
        # smoothed periodically (OpenCV's filters do not wrap): blur a wrapped copy, keep the middle
        tile = cv2.GaussianBlur(np.pad(tile, 8, mode="wrap"), (0, 0), 1.0)[8:-8, 8:-8]
        self._detail_tile = tile / float(tile.std())

    def _noise_bank(self, w: int, h: int) -> np.ndarray:
        """Unit Gaussian noise a little larger than a frame (fixed); each frame takes a window of it
        at an offset its own generator draws."""
        if (w, h) not in self._noise:
            self._noise[(w, h)] = np.random.default_rng(0x5EED).standard_normal((h + 64, w + 64), dtype=np.float32)
        return self._noise[(w, h)]

    # -- sampling -----------------------------------------------------------
    def _remap_atlas(self, col: np.ndarray, row: np.ndarray) -> np.ndarray:
        """Bilinear samples of the atlas at float32 (col, row) cells (1-D arrays)."""
        m = col.size
        if m == 0:
            return np.empty(0, np.float32)
        pad = (-m) % _REMAP_W
        if pad:
            col = np.concatenate([col, np.zeros(pad, np.float32)])
            row = np.concatenate([row, np.zeros(pad, np.float32)])
        out = cv2.remap(
            self._atlas,
            col.reshape(-1, _REMAP_W),
            row.reshape(-1, _REMAP_W),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        return out.ravel()[:m]

    def _surface_at(self, east: np.ndarray, north: np.ndarray) -> np.ndarray:
        """The bilinear surface height (m) at local (east, north) points (m; float32 1-D)."""
        inv_res = np.float32(1.0 / self.res)
        return self._remap_atlas(east * inv_res, north * -inv_res + np.float32(len(_LEVELS_M) * self._rows))

    # -- ray casting ----------------------------------------------------------
    def _camera_rays(self, K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """Unit rays (H*W, 3) of each pixel centre in the camera frame (right, down, forward)."""
        key = (size, tuple(np.round(K.ravel(), 9)))
        if key not in self._ray_cache:
            w, h = size
            if len(self._ray_cache) > 8:
                self._ray_cache.clear()
            self._ray_cache[key] = _unit_rays(K, np.arange(w) + 0.5, np.arange(h) + 0.5).astype(np.float32)
        return self._ray_cache[key]

    def _block_starts(self, pose: CameraPose, K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """Per pixel, a distance (m) along its ray before which it cannot meet the terrain.

        One coarse ray per ``_BLOCK`` x ``_BLOCK`` block of pixels (its centre) marches the max
        maps with a slack: every ray of the block is within ``k * t`` of it at distance t
        (k: the block's angular radius), so the coarse ray keeps ``k * t`` clear of a level's
        max height and ``k * t`` inside its square, and moves only while both hold. Where it
        stops, the block's rays start: most of their empty way down is done in 1/64 of the rays.
        """
        w, h = size
        f32 = np.float32
        bw, bh = math.ceil(w / _BLOCK), math.ceil(h / _BLOCK)
        u = (np.arange(bw, dtype=np.float64) * _BLOCK + _BLOCK / 2.0).clip(0, w)
        v = (np.arange(bh, dtype=np.float64) * _BLOCK + _BLOCK / 2.0).clip(0, h)
        d = (_unit_rays(K, u, v) @ world_to_camera(pose)).astype(f32)
        # the block's angular radius (rad), with a margin: its corner rays' angle from its centre ray
        k = f32(1.05 * math.hypot(_BLOCK / K[0, 0], _BLOCK / K[1, 1]) / 2.0)
        start = np.zeros(bw * bh, f32)
        down = d[:, 2] < -1e-6
        if down.any():
            dd = d[down]
            de, dn, dz = dd[:, 0], dd[:, 1], -dd[:, 2]
            horiz = np.hypot(de, dn)
            ce, cn, cz = f32(pose.x), f32(pose.y), f32(pose.z)
            # where the block's steepest ray (dz + k) reaches the terrain's highest point
            t = np.maximum((cz - f32(self.top)) / (dz + k), f32(0.0))
            inv_res = f32(1.0 / self.res)
            for lv, r in enumerate(_LEVELS_M):
                r = f32(r)
                for _ in range(64):
                    col = (ce + t * de) * inv_res
                    row = (cn + t * dn) * -inv_res + f32(lv * self._rows)
                    gap = (cz - t * dz) - self._remap_atlas(col, row)
                    slack = k * t
                    # the step s that keeps every ray of the block inside the square and above the max
                    s = np.minimum((r - slack) / (horiz + k), (gap - slack - _GAP_M) / (dz + k))
                    go = s > f32(0.01)
                    if not go.any():
                        break
                    t = t + np.where(go, s, f32(0.0))
            start[down] = t
        # back to pixels: each pixel takes its block's start
        grid = start.reshape(bh, bw)
        return np.repeat(np.repeat(grid, _BLOCK, axis=0), _BLOCK, axis=1)[:h, :w].ravel()

    def cast(
        self, pose: CameraPose, K: np.ndarray, size: tuple[int, int], exact: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distance along each pixel's ray to the terrain (m; inf where none) and the unit rays
        (H, W, 3) in the local frame (east, north, up).

        Unless ``exact``, an even-sized view of at least 128x128 is cast at half its resolution
        first: where a pixel's 3x3 half-resolution neighbourhood is all ground and its depths
        lie within ``_SMOOTH_DEPTH`` of each other, the depth is that grid's bilinear
        interpolation (the surface there is smooth at two pixels' scale); every other pixel
        (edges of roofs and canopies, the horizon, steep ground seen edge-on) is cast at full
        resolution. A feature narrower than two pixels that no half-resolution ray meets can
        be missed.
        """
        w, h = size
        f32 = np.float32
        # world = R^T cam: rows of R are the camera axes in world coordinates
        R = world_to_camera(pose).astype(f32)
        rays = self._camera_rays(K, size) @ R
        if exact or w % 2 or h % 2 or min(w, h) < 128:
            start = self._block_starts(pose, K, size)
            return self._march(pose, rays, start).reshape(h, w), rays.reshape(h, w, 3)
        wc, hc = w // 2, h // 2
        Kc = K.copy()
        Kc[:2] *= 0.5  # the same camera at half the pixels (continuous pixel coordinates)
        start_c = self._block_starts(pose, Kc, (wc, hc))
        dist_c = self._march(pose, self._camera_rays(Kc, (wc, hc)) @ R, start_c).reshape(hc, wc)
        ground_c = np.isfinite(dist_c)
        d0 = np.where(ground_c, dist_c, f32(0.0))
        k3 = np.ones((3, 3), np.uint8)
        all_ground = cv2.erode(ground_c.view(np.uint8), k3, borderType=cv2.BORDER_REPLICATE).astype(bool)
        lo = cv2.erode(d0, k3, borderType=cv2.BORDER_REPLICATE)
        hi = cv2.dilate(d0, k3, borderType=cv2.BORDER_REPLICATE)
        smooth_c = all_ground & (hi <= lo * f32(1.0 + _SMOOTH_DEPTH))
        smooth = cv2.resize(smooth_c.view(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool).ravel()
        dist = cv2.resize(d0, (w, h), interpolation=cv2.INTER_LINEAR).ravel()
        # and the interpolated point must lie on the surface: within _SMOOTH_TOL_M along its ray
        cand = np.flatnonzero(smooth)
        t, r = dist[cand], rays[cand]
        surf = self._surface_at(f32(pose.x) + t * r[:, 0], f32(pose.y) + t * r[:, 1])
        off = np.abs(f32(pose.z) + t * r[:, 2] - surf) > f32(_SMOOTH_TOL_M) * np.abs(r[:, 2])
        smooth[cand[off]] = False
        redo = np.flatnonzero(~smooth)
        if redo.size:
            # a full-resolution pixel lies inside its half-resolution pixel's block (same angles)
            start = np.repeat(np.repeat(start_c.reshape(hc, wc), 2, axis=0), 2, axis=1).ravel()
            dist[redo] = self._march(pose, rays[redo], start[redo])
        return dist.reshape(h, w), rays.reshape(h, w, 3)

    def _march(self, pose: CameraPose, rays: np.ndarray, start: np.ndarray) -> np.ndarray:
        """Distance (m; inf: none) along each of ``rays`` (N, 3 unit, local frame) to the
        terrain, each starting at ``start`` (m, before which it cannot meet it)."""
        f32 = np.float32
        dist = np.full(len(rays), np.inf, f32)
        idx = np.flatnonzero(rays[:, 2] < -1e-6)
        if idx.size == 0:
            return dist
        d = rays[idx]
        ce, cn, cz = f32(pose.x), f32(pose.y), f32(pose.z)
        de, dn = d[:, 0].copy(), d[:, 1].copy()
        inv_dz = f32(1.0) / -d[:, 2]
        horiz = np.hypot(de, dn)
        # t per metre moved horizontally (huge for a vertical ray: any horizontal step is free)
        tph = f32(1.0) / np.maximum(horiz, f32(1e-6))
        # where the ray leaves the grid (or max_range_m): past it, sky
        gh, gw = self.height.shape
        e_max, n_min = f32((gw - 1) * self.res), f32(-(gh - 1) * self.res)
        with np.errstate(divide="ignore", invalid="ignore"):
            te = np.where(de > 0, (e_max - ce) / de, np.where(de < 0, -ce / de, np.inf))
            tn = np.where(dn > 0, -cn / dn, np.where(dn < 0, (n_min - cn) / dn, np.inf))
        t_exit = np.minimum(np.minimum(te, tn), f32(self.max_range_m)).astype(f32)
        if not (0 <= pose.x <= e_max and n_min <= pose.y <= 0):
            t_exit[:] = -1.0  # a camera outside the terrain's grid sees none of it (kept simple)
        # per level: the horizontal radius a step may cover (m), the gap (m) at or below which
        # a ray stops stepping at it (the fine level: once below the surface), the nudge (m)
        # added to a step down to the surface height (so that it is crossed, not approached)
        fine = len(_LEVELS_M)
        radius = np.array([*_LEVELS_M, self.fine_step_m], f32)
        stop_gap = np.array([_GAP_M] * fine + [0.0], f32)
        nudge = np.array([0.0] * fine + [_GAP_M / 5], f32)
        rows = np.arange(fine + 1, dtype=f32) * f32(self._rows)
        back_gap = f32(_LEVELS_M[-1])  # far above the surface in the fine march: back to the finest max map
        # start where the ray crosses the terrain's highest point (or at the camera, if below it),
        # or later: where its block's coarse ray says nothing can be met before
        t = np.maximum((cz - f32(self.top)) * inv_dz, f32(0.0))
        t = np.maximum(t, start[idx])
        n_down = idx.size
        t_prev = t.copy()
        g_prev = np.zeros(n_down, f32)
        level = np.zeros(n_down, np.intp)
        ray = np.arange(n_down)
        fin = np.zeros(n_down, bool)  # finished (hit or gone) but not yet compacted away
        hit_lo, hit_hi, hit_glo, hit_ghi, hit_ray = [], [], [], [], []
        inv_res = f32(1.0 / self.res)
        dz = f32(1.0) / inv_dz
        # positions in atlas cells: col = c0 + t * dc, row = r0 + t * dr (+ the level's rows)
        c0, r0 = ce * inv_res, cn * -inv_res
        dc, dr = de * inv_res, dn * -inv_res
        live = n_down
        for _ in range(_MAX_STEPS):
            if live == 0:
                break
            col = t * dc
            col += c0
            row = t * dr
            row += r0
            row += rows[level]
            gap = self._remap_atlas(col, row)
            np.subtract(cz - t * dz, gap, out=gap)  # the ray's height above the level's surface
            go = gap > stop_gap[level]
            go &= ~fin
            step = radius[level]
            step *= tph
            down = gap + nudge[level]
            down *= inv_dz
            np.minimum(step, down, out=step)
            step *= go
            at_fine = level == fine
            stop = ~go
            # a ray below the surface (fine level) is a hit, between where it last moved from
            # (t_prev, above the surface) and here; past its exit it is sky
            newly = (stop & at_fine) | (t > t_exit)
            newly &= ~fin
            n_new = int(np.count_nonzero(newly))
            if n_new:
                hb = newly & at_fine & stop
                hb &= t <= t_exit
                hit_lo.append(t_prev[hb])
                hit_hi.append(t[hb])
                hit_glo.append(g_prev[hb])
                hit_ghi.append(gap[hb])
                hit_ray.append(ray[hb])
                fin |= newly
                live -= n_new
            # close above a level's max: the next level; far above the surface in the fine
            # march: back to the finest max map (past an edge, over a hollow)
            level += stop & ~at_fine
            level -= at_fine & (gap > back_gap)
            # keep, per ray, where it last moved from and its gap there (a masked copy by
            # arithmetic: np.copyto's where= is several times slower on scattered masks)
            t_prev += (t - t_prev) * go
            g_prev += (gap - g_prev) * go
            t += step
            # compact once a quarter of the arrays is finished rays (not every step)
            if n_new and live < 0.75 * fin.size:
                keep = ~fin
                t, t_prev, g_prev, level, ray = t[keep], t_prev[keep], g_prev[keep], level[keep], ray[keep]
                dc, dr, dz, inv_dz, tph, t_exit = (
                    dc[keep],
                    dr[keep],
                    dz[keep],
                    inv_dz[keep],
                    tph[keep],
                    t_exit[keep],
                )
                fin = fin[keep]
        if hit_ray:
            got = np.concatenate(hit_ray)
            lo, hi = np.concatenate(hit_lo), np.concatenate(hit_hi)
            glo, ghi = np.concatenate(hit_glo), np.concatenate(hit_ghi)
            ge, gn, gz = d[got, 0], d[got, 1], -d[got, 2]
            # The crossing lies between the last point above (height glo > 0 over the
            # surface) and the first below (ghi <= 0), less than a cell apart horizontally:
            # regula falsi, exact where the surface is a plane along the step.
            for _ in range(_FALSI_STEPS):
                mid = lo + (hi - lo) * (glo / np.maximum(glo - ghi, f32(1e-9)))
                surf = self._surface_at(ce + mid * ge, cn + mid * gn)
                g = cz - mid * gz - surf
                under = g <= 0.0
                hi, ghi = np.where(under, mid, hi), np.where(under, g, ghi)
                lo, glo = np.where(under, lo, mid), np.where(under, glo, g)
            dist[idx[got]] = np.where(-ghi < glo, hi, lo)  # the end nearer the surface
        return dist

    def render(
        self,
        camera: CameraModel,
        zoom: float,
        pose: CameraPose,
        size: tuple[int, int] = (512, 512),
        rng: np.random.Generator | None = None,
        noise_sigma: float = 2.0,
        blur_px: float = 0.0,
        detail: float = 0.0,
        gain: float | None = None,
        exact: bool = False,
        colour: bool = False,
    ) -> TerrainView:
        """Render one view; ``rng`` draws the sensor noise (none without one).

        ``detail``: the contrast (a share of the grey) of a fine texture anchored to the ground (two
        octaves of fixed noise, 2 and 8 cm texels), for what the 0.3 m orthophoto cannot show close up:
        a stereo matcher needs texture at its own scale, and both views of a pair see the same; on water
        (the model's polygons) that texture follows the ray's direction instead: a calm surface shows
        the reflection of what is far away (and a depth camera's infrared pattern does not come back
        from it), so both views of a pair see it at zero disparity, as at infinity, and a stereo matcher
        finds no surface there. ``gain``: the exposure gain to apply (default: auto exposure, the mean
        to 110 DN); a stereo pair shares its first view's, as synchronised imagers do. ``exact``: cast
        every pixel (``cast``), no half-resolution interpolation: its 5 cm tolerance along the ray moves
        the texture by centimetres sideways off the axis, which a stereo matcher reads as disparity.
        ``colour``: also the colour view (``TerrainView.colour``, BGR) of a model with colour
        (ValueError without): its channels take the same detail, blur and gain as the grey (the gain
        the grey's auto exposure chose) and noise of their own; the grey view is unchanged by it."""
        if colour and self.model.colour is None:
            raise ValueError("a colour view of a terrain model without colour (built without a colour orthophoto)")
        K = view_intrinsics(camera, zoom, size)
        dist, rays = self.cast(pose, K, size, exact=exact)
        ground = np.isfinite(dist)
        t = np.where(ground, dist, np.float32(0.0))
        pe = np.float32(pose.x) + t * rays[..., 0]
        pn = np.float32(pose.y) + t * rays[..., 1]
        inv = np.float32(1.0 / self.res)
        # grey, safety and water in one bilinear lookup (a three-channel texture)
        gs = cv2.remap(self._texture, pe * inv, pn * -inv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        grey = np.where(ground, gs[..., 0], np.float32(self.sky_grey))
        safety = np.where(ground, gs[..., 1], np.float32(0.0))
        bgr = None
        if colour:
            if self._colour_texture is None:
                assert self.model.colour is not None
                self._colour_texture = self.model.colour.astype(np.float32) * np.float32(1.0 / 255.0)
            bgr = cv2.remap(
                self._colour_texture, pe * inv, pn * -inv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
            )
            bgr = np.where(ground[..., None], bgr, np.float32(self.sky_grey))
        if detail > 0:
            fine = np.where(ground, self._detail(pe, pn), np.float32(0))
            wet = ground & (gs[..., 2] > 0.5)
            if wet.any():
                # water reflects what is far away: its detail follows the ray's direction, not the ground
                down = np.maximum(-rays[..., 2], np.float32(0.05))
                k = np.float32(_WATER_DIRECTION_M)
                fine = np.where(wet, self._detail(rays[..., 0] / down * k, rays[..., 1] / down * k), fine)
            lift = np.float32(1.0) + np.float32(detail) * fine
            grey = grey * lift
            if bgr is not None:
                bgr = bgr * lift[..., None]
        if blur_px > 0:
            grey = cv2.GaussianBlur(grey, (0, 0), blur_px)
            if bgr is not None:
                bgr = cv2.GaussianBlur(bgr, (0, 0), blur_px)
        if gain is None:
            # auto exposure: the mean to 110 DN, as the pad renderer's
            gain = 110.0 / max(float(grey[::4, ::4].mean()), 0.02)
        noisy = rng is not None and noise_sigma > 0
        oy = ox = 0
        if noisy:
            assert rng is not None
            oy, ox = (int(v) for v in rng.integers(0, 64, size=2))

        def expose(plane: np.ndarray, dy: int = 0, dx: int = 0) -> np.ndarray:
            """``plane`` at the gain, rounded to 8 bits, with the noise bank's window (dy, dx) from the
            frame's offset."""
            if not noisy:
                return cv2.addWeighted(plane, gain, plane, 0.0, -0.5, dtype=cv2.CV_8U)
            h, w = plane.shape
            y, x = (oy + dy) % 64, (ox + dx) % 64
            noise = self._noise_bank(w, h)[y : y + h, x : x + w]
            return cv2.addWeighted(plane, gain, noise, float(noise_sigma), -0.5, dtype=cv2.CV_8U)

        img = expose(grey)
        col8 = None
        if bgr is not None:
            # each channel its own window of the bank, shifted from the grey's: no draw of its own, so
            # a colour view leaves the generator (and every later view) as a grey one leaves it
            col8 = np.stack(
                [expose(np.ascontiguousarray(bgr[..., ch]), 21 * (ch + 1), 37 * (ch + 1)) for ch in range(3)], axis=-1
            )
        nan = np.float32(np.nan)
        return TerrainView(
            grey=img,
            safety=safety,
            depth_m=dist,
            ground=ground,
            east_m=np.where(ground, pe, nan),
            north_m=np.where(ground, pn, nan),
            gain=float(gain),
            colour=col8,
        )

    def _detail(self, east: np.ndarray, north: np.ndarray) -> np.ndarray:
        """The detail texture (zero mean, unit-ish spread) at local (east, north) points (m)."""
        out = np.zeros(east.shape, np.float32)
        period = np.float32(_DETAIL_TILE)
        for texel in _DETAIL_TEXEL_M:
            inv = np.float32(1.0 / texel)
            # into one period first: remap turns its coordinates into 16-bit fixed point, and beyond
            # 32767 texels (655 m at 2 cm) they saturate, the texture goes flat and a stereo pair
            # over it matches nothing but noise
            u = np.mod(east * inv, period)
            v = np.mod(north * -inv, period)
            out += cv2.remap(self._detail_tile, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        return out * np.float32(1.0 / math.sqrt(len(_DETAIL_TEXEL_M)))

    def render_pair(
        self,
        stereo: StereoCameraModel,
        imager: CameraModel,
        pose: CameraPose,
        size: tuple[int, int],
        rng: np.random.Generator | None = None,
        noise_sigma: float = 2.0,
        detail: float = 0.15,
        exact: bool = False,
    ) -> StereoPair:
        """A rectified stereo pair: the first imager at ``pose``, the second ``baseline_m`` along the
        camera's right axis (horizontal pair) or its down axis (vertical pair), the same
        orientation; each with its own sensor noise, one exposure. Ground truth: the first view's
        depth Z (m along the optical axis). ``exact``: cast every pixel of both (slower; on
        Autzen descents the disparity errors were the same either way)."""
        first = self.render(imager, 1.0, pose, size, rng, noise_sigma, detail=detail, exact=exact)
        R = world_to_camera(pose)
        axis = R[0] if stereo.arrangement == "horizontal" else R[1]
        o = stereo.baseline_m * axis
        pose2 = CameraPose(pose.x + o[0], pose.y + o[1], pose.z + o[2], pose.yaw_deg, pose.tilt_deg)
        second = self.render(imager, 1.0, pose2, size, rng, noise_sigma, detail=detail, gain=first.gain, exact=exact)
        K = view_intrinsics(imager, 1.0, size)
        cos_axis = self._camera_rays(K, size)[:, 2].reshape(size[1], size[0])
        z = np.where(first.ground, first.depth_m * cos_axis, np.float32(np.nan)).astype(np.float32)
        return StereoPair(first=first, second=second.grey, z_m=z, intrinsics=K)
