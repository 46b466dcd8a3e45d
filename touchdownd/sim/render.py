"""Pinhole rendering of the ground and the pad for one camera of the rig.

Each frame is built from two homographies (ground tile -> image, pad ->
image) drawn with ``cv2.warpPerspective`` from mip levels that match the
on-screen scale, then sky above the horizon, exposure (auto exposure for
visual, AGC for IR), motion blur along the pad's pixel velocity, and sensor
noise. The image is the camera's stream resolution (``CameraModel.resolution``,
e.g. 1920x1440 for the H20T), the frame as it arrives from the camera: the
detector decimates its own whole-frame search and tracks the pad in
full-resolution windows (the source method resized the stream to 800x600
before detecting). The pad, the motion blur and the noise are drawn at that
resolution; the ground and sky at the processing resolution, scaled up (see
``Renderer.render``).

Camera pose: position (x east, y north, z up), yaw ``a`` = vehicle heading +
gimbal pan (clockwise from north), tilt ``t`` (0 level, -90 down), no roll.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from touchdownd.config import CameraModel, PadSpec
from touchdownd.geometry import pinhole
from touchdownd.sim.world import PadPlacement, PadTextures, Pyramid, ground_texture, make_pyramid


@dataclass(frozen=True)
class CameraPose:
    """Camera position (m, world ENU) and orientation (deg)."""

    x: float
    y: float
    z: float
    yaw_deg: float
    tilt_deg: float


def world_to_camera(pose: CameraPose) -> np.ndarray:
    """Rotation (3x3) whose rows are camera right, down, forward in world axes."""
    a, t = math.radians(pose.yaw_deg), math.radians(pose.tilt_deg)
    fwd = np.array([math.sin(a) * math.cos(t), math.cos(a) * math.cos(t), math.sin(t)])
    right = np.array([math.cos(a), -math.sin(a), 0.0])
    down = np.cross(fwd, right)
    return np.vstack([right, down, fwd])


def intrinsics(camera: CameraModel, zoom: float) -> np.ndarray:
    """Pinhole matrix (px) of the camera's stream-resolution frame at ``zoom``."""
    return pinhole(camera, zoom, camera.resolution)


def project(points_world: np.ndarray, pose: CameraPose, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) world points: returns (N, 2) pixels and (N,) depths (m)."""
    R = world_to_camera(pose)
    cam = (points_world - np.array([pose.x, pose.y, pose.z])) @ R.T
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (cam[:, :2] / z[:, None]) * np.array([K[0, 0], K[1, 1]]) + K[:2, 2]
    return uv, z


@dataclass(frozen=True)
class Appearance:
    """Imaging conditions. Noise sigma in digital numbers (0-255 scale)."""

    noise_sigma: float = 2.0
    exposure_s: float = 1.0 / 500.0
    sky_visual: float = 0.9
    sky_ir: float = 0.05
    ground_ir_mean: float = 0.45
    ground_ir_contrast: float = 0.08
    reflection_alt_m: float = 2.0
    reflection_radius_m: float = 0.35
    drone_ir_radiance: float = 0.8


class Renderer:
    """Renders frames of a fixed world (ground kind, pad) for any camera pose."""

    def __init__(
        self,
        pad: PadSpec,
        pad_textures: PadTextures,
        ground_kind: str,
        rng: np.random.Generator,
        appearance: Appearance,
    ) -> None:
        self.pad = pad
        self.pads = pad_textures
        self.appearance = appearance
        self.rng = rng
        tile = ground_texture(ground_kind, rng)
        self.ground_visual = make_pyramid(tile, None, 0.025, min_size=16)
        ir = appearance.ground_ir_mean + appearance.ground_ir_contrast * (tile - float(tile.mean()))
        self.ground_ir = make_pyramid(ir.astype(np.float32), None, 0.025, min_size=16)
        self._grids: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._noise: dict[tuple[int, int], np.ndarray] = {}
        self._noise_scaled: dict[tuple[int, int, float], np.ndarray] = {}

    # ------------------------------------------------------------------
    def _grid(self, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
        if (w, h) not in self._grids:
            u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
            self._grids[(w, h)] = (u, v)
        return self._grids[(w, h)]

    def _noise_bank(self, w: int, h: int) -> np.ndarray:
        if (w, h) not in self._noise:
            self._noise[(w, h)] = self.rng.standard_normal((h + 64, w + 64)).astype(np.float32)
        return self._noise[(w, h)]

    def _noise_bank_scaled(self, w: int, h: int, sigma: float) -> np.ndarray:
        """The noise bank times ``sigma`` (DN), kept so that a frame adds it in one pass."""
        key = (w, h, sigma)
        if key not in self._noise_scaled:
            self._noise_scaled[key] = sigma * self._noise_bank(w, h)
        return self._noise_scaled[key]

    @staticmethod
    def _warp_ground(pyr: Pyramid, H_world: np.ndarray, footprint_m: float, size: tuple[int, int]) -> np.ndarray:
        k = pyr.level_for(footprint_m)
        s = pyr.metres_per_px * 2**k
        T = np.array([[s, 0.0, 0.0], [0.0, -s, 0.0], [0.0, 0.0, 1.0]])
        return cv2.warpPerspective(pyr.levels[k], H_world @ T, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)

    def render(
        self,
        camera: CameraModel,
        zoom: float,
        pose: CameraPose,
        placement: PadPlacement,
        pad_velocity_px_s: tuple[float, float] = (0.0, 0.0),
    ) -> np.ndarray:
        """Render one uint8 grayscale frame at ``camera.resolution``; see the module docstring."""
        w, h = camera.resolution
        K = intrinsics(camera, zoom)
        R = world_to_camera(pose)
        C = np.array([pose.x, pose.y, pose.z])
        H_world = K @ np.column_stack([R[:, 0], R[:, 1], -R @ C])
        ir = camera.kind == "ir"
        ap = self.appearance
        # Ground footprint of one pixel (m), taken where the visible ground is
        # farthest (the top rows, up to 4x the centre's range) so that far
        # texture is not minified into aliasing noise: real optics blur it.
        centre_ray = R.T @ np.array([0.0, 0.0, 1.0])
        top_ray = R.T @ np.array([0.0, -h / 2.0 / K[1, 1], 1.0])
        top_ray /= np.linalg.norm(top_ray)
        rng_c = pose.z / max(-centre_ray[2], 0.05)
        rng_t = pose.z / max(-top_ray[2], 0.05) if top_ray[2] < -1e-3 else 4.0 * rng_c
        # The ground and sky are drawn at the processing resolution and scaled
        # up (the pad below is drawn at the stream's full resolution): a
        # full-resolution ground warp costs 5-15x a processing-sized one
        # (texture cache misses), which would make the simulator slower than
        # real time, and the ground texture's finest level (2.5 cm) is
        # coarser than a full-resolution pixel at the ranges that matter.
        gw, gh = camera.processing_resolution if camera.processing_resolution[0] < w else (w, h)
        S = np.diag([gw / w, gh / h, 1.0])
        Kg = S @ K
        footprint = min(max(rng_c, rng_t), 4.0 * rng_c) / Kg[0, 0]
        img = self._warp_ground(self.ground_ir if ir else self.ground_visual, S @ H_world, footprint, (gw, gh))
        sky = sky_mask(R.T @ np.linalg.inv(Kg), pose.z, gw, gh, self._grid(gw, gh))
        if sky is not None:
            img[sky] = ap.sky_ir if ir else ap.sky_visual
        # Motion blur along the pad's pixel velocity over the exposure: the
        # ground at its own (processing) resolution, the pad below at full
        # resolution in its own region (a whole-frame full-resolution blur
        # cost 9 ms a frame, most of a frame's rendering).
        blur = math.hypot(*pad_velocity_px_s) * ap.exposure_s
        if blur * gw / w >= 1.5:
            img = _motion_blur(img, pad_velocity_px_s, blur * gw / w)
        if (gw, gh) != (w, h):
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_LINEAR)
        box = self._draw_pad(img, camera, pose, placement, K, ir) if placement.visible else None
        gain, bias = self._exposure(img, ir)
        if blur >= 1.5 and box is not None:
            _blur_region(img, box, pad_velocity_px_s, blur)
        return self._finish(img, gain, bias)

    def _exposure(self, img: np.ndarray, ir: bool) -> tuple[float, float]:
        """Gain and bias (DN) mapping scene radiance to digital numbers: auto exposure or IR AGC."""
        if ir:
            # span the whole (noise-free) scene: a small cold or hot pad keeps its contrast
            lo, hi = float(img.min()), float(img.max())
            # AGC with a floor on the span: a flat night scene is not stretched into noise
            gain = 235.0 / max(hi - lo, 0.35)
            return gain, 10.0 - lo * gain
        return 110.0 / max(float(img[::8, ::8].mean()), 0.02), 0.0

    def _finish(self, img: np.ndarray, gain: float, bias: float) -> np.ndarray:
        """Exposure, sensor noise, saturation to uint8 in one pass (truncating, as a cast does)."""
        h, w = img.shape
        sigma = self.appearance.noise_sigma
        if sigma > 0:
            bank = self._noise_bank_scaled(w, h, sigma)
            oy, ox = self.rng.integers(0, 64, size=2)
            noise = bank[oy : oy + h, ox : ox + w]
            return cv2.addWeighted(img, gain, noise, 1.0, bias - 0.5, dtype=cv2.CV_8U)
        return cv2.addWeighted(img, gain, img, 0.0, bias - 0.5, dtype=cv2.CV_8U)

    def _draw_pad(
        self, img: np.ndarray, camera: CameraModel, pose: CameraPose, placement: PadPlacement, K: np.ndarray, ir: bool
    ) -> tuple[int, int, int, int] | None:
        """Draw the pad into ``img`` (in place); its pixel box (x0, y0, x1, y1), or None if not drawn."""
        pyr = self.pads.ir if ir else self.pads.visual
        if pyr is None:
            return None
        h, w = img.shape
        ph = math.radians(placement.heading_deg)
        fwd = np.array([math.sin(ph), math.cos(ph), 0.0])
        right = np.array([math.cos(ph), -math.sin(ph), 0.0])
        n0 = pyr.levels[0].shape[0]
        half = n0 * pyr.metres_per_px / 2.0
        centre = np.array([placement.x, placement.y, 0.0])
        corners = np.array(
            [centre + fwd * half * sf + right * half * sr for sf, sr in ((1, -1), (1, 1), (-1, 1), (-1, -1))]
        )
        uv, z = project(corners, pose, K)
        if np.any(z < 0.05):
            return None
        x0, y0 = np.floor(uv.min(axis=0)).astype(int)
        x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + 1
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1 - x0 < 1 or y1 - y0 < 1:
            return None
        size_px = float(np.max(np.ptp(uv, axis=0)))
        k = pyr.level_for(2 * half / max(size_px, 1.0))
        tex, alpha = pyr.levels[k], pyr.alphas[k]
        n = tex.shape[0]
        if ir and not self.pads.ir_metal_radiance > 0.5 and pose.z < self.appearance.reflection_alt_m:
            tex = self._reflection(tex, placement, pose, n, half)
        src = np.array([[0, 0], [n, 0], [n, n], [0, n]], dtype=np.float32)
        dst = (uv - np.array([x0, y0])).astype(np.float32)
        Hp = cv2.getPerspectiveTransform(src, dst)
        roi = (x1 - x0, y1 - y0)
        col = cv2.warpPerspective(tex, Hp, roi, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        a = cv2.warpPerspective(alpha, Hp, roi, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        patch = img[y0:y1, x0:x1]
        patch[...] = patch * (1.0 - a) + col * a
        return x0, y0, x1, y1

    def _reflection(
        self, tex: np.ndarray, placement: PadPlacement, pose: CameraPose, n: int, half: float
    ) -> np.ndarray:
        """A passive (mirror-like) pad shows the drone's own warm reflection.

        Seen from the camera, the mirrored drone lies straight below it; on
        the pad that covers a disk around the camera's nadir point.
        """
        ph = math.radians(placement.heading_deg)
        dx, dy = pose.x - placement.x, pose.y - placement.y
        fwd = dx * math.sin(ph) + dy * math.cos(ph)
        right = dx * math.cos(ph) - dy * math.sin(ph)
        col = (right + half) / (2 * half) * n
        row = (half - fwd) / (2 * half) * n
        radius = self.appearance.reflection_radius_m / (2 * half) * n
        out = tex.copy()
        cv2.circle(out, (int(col), int(row)), max(1, int(radius)), float(self.appearance.drone_ir_radiance), -1)
        return out


def sky_mask(
    A: np.ndarray, height_m: float, w: int, h: int, grid: tuple[np.ndarray, np.ndarray], horizon_m: float = 3000.0
) -> np.ndarray | None:
    """Pixels whose ray misses the ground within ``horizon_m`` (sky), or None if there are none.

    ``A`` maps a pixel (u, v, 1) to its ray in world ENU. Ground rays form a
    convex cone (ray_z <= -k |ray_xy|, k = height / horizon) and pixels map
    to rays linearly, so a frame whose four corners see ground has no sky:
    the per-pixel test runs only on frames that show the horizon.
    """
    k = height_m / horizon_m
    c = A @ np.array([[0.0, w, 0.0, w], [0.0, 0.0, h, h], [1.0, 1.0, 1.0, 1.0]])
    if not np.any(c[2] > -k * np.hypot(c[0], c[1])):
        return None
    u, v = grid
    ray_z = A[2, 0] * u + A[2, 1] * v + A[2, 2]
    ray_n = np.sqrt((A[0, 0] * u + A[0, 1] * v + A[0, 2]) ** 2 + (A[1, 0] * u + A[1, 1] * v + A[1, 2]) ** 2)
    sky = ray_z > -k * ray_n
    return sky if sky.any() else None


def _motion_blur(img: np.ndarray, velocity: tuple[float, float], length_px: float) -> np.ndarray:
    """Linear motion blur of ``length_px`` along ``velocity`` (px/s direction)."""
    n = int(min(length_px, 41)) | 1
    kernel = np.zeros((n, n), np.float32)
    c = n // 2
    ang = math.atan2(velocity[1], velocity[0])
    for i in range(n):
        r = i - c
        kernel[int(round(c + r * math.sin(ang))), int(round(c + r * math.cos(ang)))] = 1.0
    kernel /= kernel.sum()
    return cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REFLECT)


def _blur_region(
    img: np.ndarray, box: tuple[int, int, int, int], velocity: tuple[float, float], length_px: float
) -> None:
    """Motion-blur ``img`` in place around the pixel box ``box`` (x0, y0, x1, y1).

    The box is grown by the kernel size so that the blurred pad's smear is
    kept; the pixels written are blurred exactly as a whole-frame blur would
    blur them (the kernel reads a further margin), except at the frame edge.
    """
    h, w = img.shape
    n = int(min(length_px, 41)) | 1
    x0, y0, x1, y1 = max(box[0] - n, 0), max(box[1] - n, 0), min(box[2] + n, w), min(box[3] + n, h)
    X0, Y0, X1, Y1 = max(x0 - n, 0), max(y0 - n, 0), min(x1 + n, w), min(y1 + n, h)
    blurred = _motion_blur(img[Y0:Y1, X0:X1], velocity, length_px)
    img[y0:y1, x0:x1] = blurred[y0 - Y0 : y1 - Y0, x0 - X0 : x1 - X0]
