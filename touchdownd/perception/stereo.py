"""Stereo depth: rectified image pairs to depth through OpenCV's semi-global block matcher.

The depth source of the geometric site check (SPEC.md §4.1) has three
adapters; this module holds the matching one and the depth-stream one:

* ``StereoMatcher``: a rectified pair (first, second imager) -> disparity
  (px) -> depth (m along the optical axis, ``Z``) with OpenCV's
  ``StereoSGBM`` (semi-global matching: on the Middlebury pair in
  ``tests/test_stereo.py`` it covers more and errs less than ``StereoBM``
  at a similar cost, see the "Unmarked ground" figures in docs/unmarked.md). A
  **vertical** pair (the Matrice's downward cameras: the second imager below
  the first) is transposed before matching, since OpenCV's matchers search
  along rows, and the disparity transposed back: image rows become columns,
  so a displacement along the image's y axis becomes one along x, and the
  calibration's (fx, cx) and (fy, cy) swap roles.
* ``depth_image``: a depth frame as a RealSense delivers it (uint16 in
  ``depth_scale_m`` units, 0 = no depth) -> metres, NaN where there is none,
  which ``touchdownd.perception.geometric.GeometricCheck.from_depth`` takes.

The renderer's pairs (``touchdownd.terrain.render``) come through the
matcher like a real camera's, never as their true depth.

Conventions: images are rows x columns, uint8 grey; disparity ``d = x_first
- x_second`` (px, > 0) along the baseline's image axis; ``Z = f * B / (d +
doffs)`` with ``doffs`` the principal points' offset along that axis (0 for
pairs rectified to one principal point). Pixels without a valid match are NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from touchdownd.camera_model import CameraModel, StereoCameraModel
from touchdownd.geometry import focal_px


class StereoError(ValueError):
    """A stereo input that cannot be matched: the message names what was wrong."""


@dataclass(frozen=True)
class MatcherParams:
    """``StereoSGBM`` settings (px; ``num_disparities`` a multiple of 16).

    ``block_size`` the matched window's side (odd); ``p1``/``p2`` the
    smoothness penalties per grey level squared and window pixel (OpenCV's
    suggested 8 and 32 times the window's area); ``uniqueness`` the margin
    (%) by which the best match must beat the second; ``speckle_window`` and
    ``speckle_range`` the largest blob (px) of disparities differing by more
    than the range (px) that is dropped as noise; ``max_lr_diff`` the
    left-right consistency check's tolerance (px); ``mode`` ``sgbm`` (5
    directions) or ``3way`` (OpenCV's faster 3-direction variant).
    """

    min_disparity: int = 0
    num_disparities: int = 64
    block_size: int = 5
    p1: int = 8
    p2: int = 32
    uniqueness: int = 10
    speckle_window: int = 100
    speckle_range: int = 2
    max_lr_diff: int = 1
    mode: str = "3way"

    MODES = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY, "hh": cv2.STEREO_SGBM_MODE_HH}


def disparity_range(f_px: float, baseline_m: float, near_m: float) -> int:
    """The number of disparities (a multiple of 16) that reaches depths down to ``near_m``."""
    return max(16, int(math.ceil(f_px * baseline_m / near_m / 16.0)) * 16)


class StereoMatcher:
    """Rectified pairs of one stereo camera -> depth (m), see the module docstring."""

    def __init__(
        self,
        stereo: StereoCameraModel,
        imager: CameraModel,
        size: tuple[int, int] | None = None,
        params: MatcherParams | None = None,
        doffs_px: float = 0.0,
        near_m: float | None = None,
    ) -> None:
        """``size`` the pair's (width, height) (default the imager's resolution: the focal length
        scales with it); ``params`` the matcher's settings, by default the disparity search that
        reaches ``near_m`` (default the camera's near range: a check that only runs from 3 m
        needs far fewer disparities, and the search's cost grows with them)."""
        if stereo.arrangement not in StereoCameraModel.ARRANGEMENTS:
            raise StereoError(f"{stereo.name}: arrangement {stereo.arrangement!r} is not horizontal or vertical")
        self.stereo = stereo
        self.size: tuple[int, int] = tuple(size or imager.resolution)
        # the pair's focal lengths (px) at its size; the one along the baseline: x for a
        # horizontal pair, y for a vertical one
        self.fx, self.fy = focal_px(imager, 1.0, self.size)
        self.f_px = self.fx if stereo.arrangement == "horizontal" else self.fy
        self.doffs_px = float(doffs_px)
        if params is None:
            near = stereo.depth_range_m[0] if near_m is None else near_m
            params = MatcherParams(num_disparities=disparity_range(self.f_px, stereo.baseline_m, near))
        self.params = params
        if params.mode not in MatcherParams.MODES:
            raise StereoError(f"matcher mode {params.mode!r}: expected one of {', '.join(MatcherParams.MODES)}")
        area = params.block_size * params.block_size
        self._sgbm = cv2.StereoSGBM_create(
            minDisparity=params.min_disparity,
            numDisparities=params.num_disparities,
            blockSize=params.block_size,
            P1=params.p1 * area,
            P2=params.p2 * area,
            disp12MaxDiff=params.max_lr_diff,
            uniquenessRatio=params.uniqueness,
            speckleWindowSize=params.speckle_window,
            speckleRange=params.speckle_range,
            mode=MatcherParams.MODES[params.mode],
        )

    def _check(self, first: np.ndarray, second: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        for name, img in (("first", first), ("second", second)):
            if not isinstance(img, np.ndarray) or img.ndim not in (2, 3) or img.size == 0:
                raise StereoError(f"{self.stereo.name}: {name} image is not a 2-D (grey) or 3-D (colour) array")
        if first.shape != second.shape:
            raise StereoError(f"{self.stereo.name}: the pair's shapes differ: {first.shape} and {second.shape}")
        if (first.shape[1], first.shape[0]) != self.size:
            raise StereoError(
                f"{self.stereo.name}: pair is {first.shape[1]}x{first.shape[0]}, the matcher expects"
                f" {self.size[0]}x{self.size[1]}"
            )
        out = []
        for img in (first, second):
            if img.ndim == 3:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            if img.dtype != np.uint8:
                raise StereoError(f"{self.stereo.name}: images must be uint8, got {img.dtype}")
            out.append(img)
        return out[0], out[1]

    def disparity(self, first: np.ndarray, second: np.ndarray) -> np.ndarray:
        """float32 disparity (px, image rows x columns of the pair), NaN where no valid match."""
        a, b = self._check(first, second)
        vertical = self.stereo.arrangement == "vertical"
        if vertical:
            a, b = np.ascontiguousarray(a.T), np.ascontiguousarray(b.T)
        raw = self._sgbm.compute(a, b)  # int16, 16ths of a pixel; below min_disparity: invalid
        disp = raw.astype(np.float32) / 16.0
        disp[raw < (self.params.min_disparity * 16)] = np.nan
        return np.ascontiguousarray(disp.T) if vertical else disp

    def depth(self, first: np.ndarray, second: np.ndarray) -> np.ndarray:
        """float32 depth Z (m along the optical axis), NaN where no match or outside the camera's range."""
        return self.depth_of(self.disparity(first, second))

    def depth_of(self, disp: np.ndarray) -> np.ndarray:
        """Depth (m) of a disparity map (px): Z = f B / (d + doffs), NaN outside the depth range."""
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (self.f_px * self.stereo.baseline_m / (disp + self.doffs_px)).astype(np.float32)
        near, far = self.stereo.depth_range_m
        z[~((z >= near) & (z <= far))] = np.nan
        return z


def depth_image(
    raw: np.ndarray, depth_scale_m: float = 0.001, depth_range_m: tuple[float, float] | None = None
) -> np.ndarray:
    """A depth stream's frame (uint16 in ``depth_scale_m`` units, 0 = no depth; a RealSense's Z16)
    as float32 metres, NaN where there is no depth or it lies outside ``depth_range_m``."""
    if not isinstance(raw, np.ndarray) or raw.ndim != 2 or raw.dtype != np.uint16:
        got = f"{raw.dtype} {raw.shape}" if isinstance(raw, np.ndarray) else type(raw).__name__
        raise StereoError(f"depth frame: expected a 2-D uint16 array, got {got}")
    if not (depth_scale_m > 0 and math.isfinite(depth_scale_m)):
        raise StereoError(f"depth scale {depth_scale_m!r}: expected a positive number of metres per unit")
    z = raw.astype(np.float32) * np.float32(depth_scale_m)
    bad = raw == 0
    if depth_range_m is not None:
        bad |= (z < depth_range_m[0]) | (z > depth_range_m[1])
    z[bad] = np.nan
    return z
