"""The simulator's world on real terrain (issue 12): a terrain model instead of the flat plane.

What the closed-loop simulator needs from the ground when it flies over a
survey (``touchdownd.terrain``):

* ``ground_m(x, y)``: the surface's height under the vehicle, bilinear
  between the grid's cells (``Vehicle.ground_m``: it touches down there,
  not on a plane);
* ``gimbal_view``: the gimbal camera's frame from the vehicle's pose, through
  the terrain renderer the classifier was trained on;
* ``depth_pair``: the depth camera's rectified pair from the vehicle's pose:
  fixed to the frame, looking straight down, its image top ``mount_yaw_deg``
  clockwise from the nose (the simulated vehicle flies level, so gravity is
  straight down the optical axis);
* ``touchdown``: the truth where it set down: the labels' verdict on the
  whole footprint disc (the issue's "safe by the labels") and the vehicle's
  (the two-radii rule on the survey's own heights), with the touchdown
  speeds.

Frames: the simulator's x east, y north, z up (m) are the terrain model's
local metres: east = column x resolution, north = -row x resolution, z the
survey's height.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from touchdownd.camera_model import CameraModel, StereoCameraModel
from touchdownd.sim.render import CameraPose
from touchdownd.terrain.labels import label_grid
from touchdownd.terrain.model import TerrainModel
from touchdownd.terrain.render import StereoPair, TerrainRenderer, TerrainView
from touchdownd.terrain.truth import BENCH_TRUTH, TruthRadii, footprint_label_safe, vehicle_truth


@dataclass(frozen=True)
class Touchdown:
    """Where and how the vehicle set down (m, m/s) and whether it could: ``label_safe`` every cell
    of the ``footprint_radius_m`` disc label-safe; ``vehicle_safe`` the two-radii rule on the true
    surface; ``horizontal_m_s``/``vertical_m_s`` the speeds at contact (down positive)."""

    x: float
    y: float
    z: float
    label_safe: bool
    vehicle_safe: bool
    horizontal_m_s: float
    vertical_m_s: float


class TerrainWorld:
    """The ground of one terrain model, rendered and judged (module docstring)."""

    def __init__(self, model: TerrainModel, renderer: TerrainRenderer | None = None) -> None:
        self.model = model
        self.renderer = renderer or TerrainRenderer(model)
        self._inside: dict[float, np.ndarray] = {}  # eroded survey masks by margin (``inside``)

    def cell(self, x: float, y: float) -> tuple[float, float]:
        """(row, col) of a point, fractional."""
        res = self.model.resolution_m
        return -y / res, x / res

    def cell_index(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the cell holding a point (rounded; not clamped to the grid)."""
        r, c = self.cell(x, y)
        return int(round(r)), int(round(c))

    def ground_m(self, x: float, y: float) -> float:
        """The surface's height (m) at (x, y), bilinear between cells; off the grid the nearest edge."""
        h = self.model.height_m
        r, c = self.cell(x, y)
        r = min(max(r, 0.0), h.shape[0] - 1.0)
        c = min(max(c, 0.0), h.shape[1] - 1.0)
        r0, c0 = min(int(r), h.shape[0] - 2), min(int(c), h.shape[1] - 2)
        fr, fc = r - r0, c - c0
        top = (1 - fc) * h[r0, c0] + fc * h[r0, c0 + 1]
        bottom = (1 - fc) * h[r0 + 1, c0] + fc * h[r0 + 1, c0 + 1]
        return float((1 - fr) * top + fr * bottom)

    def inside(self, margin_m: float = 10.0) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """Which points (north, east, m: the simulator's local frame, y and x) lie on surveyed
        ground at least ``margin_m`` from its edge (the renderer draws no ground past it): the
        search's ``allowed`` (``touchdownd.groundmap.explore``). The eroded mask is made once."""
        import cv2

        mask = self._inside.get(margin_m)
        if mask is None:
            k = 2 * int(math.ceil(margin_m / self.model.resolution_m)) + 1
            valid = self.model.valid.astype(np.uint8)
            mask = cv2.erode(valid, np.ones((k, k), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
            self._inside[margin_m] = mask
        res, (h, w) = self.model.resolution_m, mask.shape

        def allowed(north: np.ndarray, east: np.ndarray) -> np.ndarray:
            r = np.rint(-np.asarray(north) / res).astype(np.int64)
            c = np.rint(np.asarray(east) / res).astype(np.int64)
            ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            out = np.zeros(r.shape, bool)
            out[ok] = mask[r[ok], c[ok]]
            return out

        return allowed

    def gimbal_view(
        self,
        camera: CameraModel,
        zoom: float,
        pose: CameraPose,
        size: tuple[int, int],
        rng: np.random.Generator,
        colour: bool = False,
    ) -> TerrainView:
        """The gimbal camera's frame (grey, with the renderer's truth; its colour too with ``colour``)
        at ``pose``."""
        return self.renderer.render(camera, zoom, pose, size, rng, colour=colour)

    def depth_pose(self, stereo: StereoCameraModel, x: float, y: float, z: float, heading_deg: float) -> CameraPose:
        """The frame-fixed, downward depth camera's pose for a vehicle at (x, y, z) and heading."""
        return CameraPose(x, y, z, (heading_deg + stereo.mount_yaw_deg) % 360.0, -90.0)

    def depth_pair(
        self,
        stereo: StereoCameraModel,
        imager: CameraModel,
        x: float,
        y: float,
        z: float,
        heading_deg: float,
        size: tuple[int, int],
        rng: np.random.Generator,
    ) -> StereoPair:
        """The depth camera's rectified pair (and its true depth, for tests) from the vehicle."""
        pose = self.depth_pose(stereo, x, y, z, heading_deg)
        return self.renderer.render_pair(stereo, imager, pose, size, rng)

    def ray_hit(
        self, origin: tuple[float, float, float], direction: np.ndarray, max_m: float = 200.0, step_m: float = 0.1
    ) -> tuple[float, float, float] | None:
        """Where the ray from ``origin`` (x, y, z, m) along ``direction`` (x east, y north, z up)
        first meets the surface (marched at ``step_m``, then halved to 1 cm), or None within ``max_m``."""
        d = np.asarray(direction, float)
        d = d / np.linalg.norm(d)
        o = np.asarray(origin, float)
        n = int(max_m / step_m)
        ts = np.arange(1, n + 1) * step_m
        pts = o + ts[:, None] * d
        below = np.array([p[2] <= self.ground_m(p[0], p[1]) for p in pts])
        if not below.any():
            return None
        k = int(np.argmax(below))
        lo, hi = (ts[k - 1] if k else 0.0), ts[k]
        while hi - lo > 0.01:
            mid = 0.5 * (lo + hi)
            p = o + mid * d
            lo, hi = (lo, mid) if p[2] <= self.ground_m(p[0], p[1]) else (mid, hi)
        p = o + hi * d
        return float(p[0]), float(p[1]), float(p[2])

    def touchdown(self, x: float, y: float, z: float, velocity: Any, truth: TruthRadii = BENCH_TRUTH) -> Touchdown:
        """The truth where the vehicle set down (``velocity`` its (east, north, up) m/s at contact), by
        the bench's own constants (``touchdownd.terrain.truth.BENCH_TRUTH``), never a config's."""
        r, c = self.cell_index(x, y)
        vx, vy, vz = (float(v) for v in velocity)
        return Touchdown(
            x=x,
            y=y,
            z=z,
            label_safe=footprint_label_safe(self.model, r, c, truth.footprint_radius_m),
            vehicle_safe=vehicle_truth(self.model, r, c, truth),
            horizontal_m_s=math.hypot(vx, vy),
            vertical_m_s=-vz,
        )


def box_terrain(size_m: float = 120.0, res_m: float = 0.25, texture_seed: int = 5) -> TerrainModel:
    """A synthetic world (the tests' and the unmarked reference log's): level ground at 100 m with a
    6 x 6 m, 5 m tall box at (30, -30), labelled by the survey's rule, under a fine random grey
    (stereo needs texture a matcher can place)."""
    import cv2

    n = int(size_m / res_m)
    c, r = np.meshgrid(np.arange(n), np.arange(n))
    east, north = c * res_m, -r * res_m
    box = (np.abs(east - 30) < 3) & (np.abs(north + 30) < 3)
    height = np.where(box, 105.0, 100.0).astype(np.float32)
    ones = np.ones(height.shape, bool)
    lab = label_grid(height, ones, res_m)
    rng = np.random.default_rng(texture_seed)
    grey = cv2.GaussianBlur(rng.random(height.shape).astype(np.float32), (0, 0), 1.0)
    grey = ((grey - grey.min()) / (grey.max() - grey.min())).astype(np.float32)
    return TerrainModel(height, grey, ones, ~ones, lab.safety, res_m, (0.0, 0.0), 1.0)
