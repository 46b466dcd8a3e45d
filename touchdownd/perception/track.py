"""Keeping a chosen ground point's pixel from frame to frame: the known rotation first, then KLT.

The unmarked-ground approach (SPEC.md §4.3) steers by the angles to a
candidate site, as the marked-pad approach steers by the pad's, but ground
has no marker to decode in every frame: its pixel must be carried from
frame to frame. Two motions move it in the image:

* **rotation** of the camera: the gimbal's pan and tilt, the vehicle's yaw
  and the zoom. They are known (telemetry at each frame's capture), they are
  the fast part (a 30 deg/s pan moves the image ~30 px per frame at 10 FPS
  and 640 px), and a pure rotation moves every pixel as its ray: each
  feature's direction of the previous frame, turned by the yaw change and
  projected with the new gimbal attitude and zoom, is where it now appears
  (``touchdownd.geometry.pad_direction`` / ``project_direction``);
* **translation** of the vehicle: unknown without a pose, but slow in the
  image (the ground is tens of metres away): pyramidal Lucas-Kanade optical
  flow (OpenCV ``calcOpticalFlowPyrLK``) finds it, started from the
  rotation's prediction (``OPTFLOW_USE_INITIAL_FLOW``).

Why KLT and not ORB matching: frame to frame the motion left after the
prediction is a few pixels and the view changes little, which is what
Lucas-Kanade is for (sub-pixel, dense in texture, cheap on a Pi); ORB's
binary descriptors match across large changes of view and scale, which
this does not need, and quantise to whole pixels. A track that is lost is
found again by the search, not by descriptors.

The camera's auto exposure rescales a frame's brightness whenever the view's
changes, which Lucas-Kanade (brightness constancy) cannot follow: the
previous frame is first brought to this frame's exposure (``_exposed``: the
median ratio of local means at the predicted correspondences).

Each update keeps the features whose forward-backward flow agrees within
``fb_max_px``, fits a similarity (scale, rotation, shift; RANSAC) from their
predicted to their tracked positions and moves the point by it: the point
itself need not be a feature (a lawn's centre has none). Too few features
left, or the point out of the frame, and the track is lost (``None``):
stale is no data. New features are picked around the point when fewer
than half remain.

Pixels (u right, v down) of the frames given, all one size; angles in
degrees (heading frame, ``touchdownd.geometry``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from touchdownd.camera_model import CameraModel
from touchdownd.geometry import pad_direction, project_direction, rotate_heading, wrap_deg


@dataclass(frozen=True)
class CameraView:
    """The camera's orientation at a frame's capture: zoom, gimbal pan and tilt (deg, heading
    frame) and the vehicle's compass heading (deg, clockwise from north)."""

    zoom: float
    gimbal_pan_deg: float
    gimbal_tilt_deg: float
    heading_deg: float


@dataclass(frozen=True)
class TrackParams:
    """``window_frac``: the side of the square features are picked in around the point (share of
    the frame's width); ``max_features`` / ``min_features``: how many are kept / below which the
    track is lost; ``klt_window_px`` and ``levels``: the Lucas-Kanade window and pyramid depth;
    ``fb_max_px``: the forward-backward disagreement a feature may have; ``ransac_px``: the
    similarity fit's inlier distance; ``min_eigen``: the least corner strength a feature needs
    (OpenCV's ``cornerMinEigenVal``, 7 px block, on frames in 0-255: an absolute floor, as
    ``goodFeaturesToTrack``'s quality is relative to the best corner in the window: in a
    featureless window, sky or still water, its "corners" are the sensor's noise, which no frame
    repeats; 2e-5 lies above the strongest corner of a grey sky with noise of 1 DN rms, 1.85e-5,
    and a track needs ``min_features`` of them: ground the renderer draws from its orthophoto
    has them at 30 m);
    ``predict_rotation``: False turns the rotation prediction off (KLT alone; for comparison)."""

    window_frac: float = 0.15
    max_features: int = 80
    min_features: int = 8
    klt_window_px: int = 21
    levels: int = 3
    fb_max_px: float = 1.0
    ransac_px: float = 2.0
    min_eigen: float = 2e-5
    predict_rotation: bool = True


class GroundTracker:
    """One ground point's pixel through a stream of grey frames of one camera (module docstring)."""

    def __init__(self, camera: CameraModel, params: TrackParams | None = None) -> None:
        self.camera = camera
        self.p = params or TrackParams()
        self.point: tuple[float, float] | None = None
        self._prev: np.ndarray | None = None
        self._prev_mean: np.ndarray | None = None  # its local mean (``_local_mean``), for the exposure
        self._pts = np.zeros((0, 2), np.float32)
        self._view: CameraView | None = None
        self.last_scale = 1.0  # the last update's similarity scale (the point's surroundings grew by it)

    @property
    def features(self) -> int:
        """How many features the track holds now."""
        return len(self._pts)

    def _check(self, grey: np.ndarray) -> None:
        self._check_frame(grey)
        if self._prev is not None and grey.shape != self._prev.shape:
            raise ValueError(f"tracker: frame {grey.shape} differs from the track's {self._prev.shape}")

    @staticmethod
    def _check_frame(grey: np.ndarray) -> None:
        if not isinstance(grey, np.ndarray) or grey.ndim != 2 or grey.dtype != np.uint8:
            got = f"{grey.dtype} {grey.shape}" if isinstance(grey, np.ndarray) else type(grey).__name__
            raise ValueError(f"tracker: expected a 2-D uint8 grey frame, got {got}")

    def _pick(self, grey: np.ndarray, keep: np.ndarray, point: tuple[float, float]) -> np.ndarray:
        """``keep`` plus new corners in the window around ``point`` (not near the kept ones)."""
        h, w = grey.shape
        half = self.p.window_frac * w / 2.0
        u, v = point
        mask = np.zeros((h, w), np.uint8)
        x0, x1 = int(max(0, u - half)), int(min(w, u + half + 1))
        y0, y1 = int(max(0, v - half)), int(min(h, v + half + 1))
        mask[y0:y1, x0:x1] = 255
        for x, y in keep:
            cv2.circle(mask, (int(x), int(y)), 5, 0, -1)
        want = self.p.max_features - len(keep)
        if want <= 0:
            return keep
        new = cv2.goodFeaturesToTrack(grey, want, 0.01, 5, mask=mask, blockSize=7)
        if new is None:
            return keep
        new = new.reshape(-1, 2).astype(np.float32)
        strength = cv2.cornerMinEigenVal(grey[y0:y1, x0:x1], 7, 3)
        at = strength[
            np.clip(np.rint(new[:, 1]).astype(int) - y0, 0, y1 - y0 - 1),
            np.clip(np.rint(new[:, 0]).astype(int) - x0, 0, x1 - x0 - 1),
        ]
        return np.vstack([keep, new[at >= self.p.min_eigen]])

    def trackable(self, grey: np.ndarray, point_px: tuple[float, float]) -> bool:
        """True when ``grey`` has texture enough around ``point_px`` for a track to begin there (at
        least ``min_features`` corners of ``min_eigen``): the test ``start`` makes, without a track."""
        self._check_frame(grey)
        point = (float(point_px[0]), float(point_px[1]))
        return len(self._pick(grey, np.zeros((0, 2), np.float32), point)) >= self.p.min_features

    def start(self, grey: np.ndarray, point_px: tuple[float, float], view: CameraView) -> bool:
        """Begin tracking ``point_px`` in this frame; False (and no track) when the frame has too
        little texture around it."""
        self._prev = None
        self._check(grey)
        self.point = (float(point_px[0]), float(point_px[1]))
        self._pts = self._pick(grey, np.zeros((0, 2), np.float32), self.point)
        if len(self._pts) < self.p.min_features:
            self.point = None
            return False
        self._prev, self._prev_mean, self._view = grey, _local_mean(grey), view
        return True

    def _predict(self, pts: np.ndarray, size: tuple[int, int], view: CameraView) -> np.ndarray | None:
        """Where ``pts`` of the previous frame appear after the camera's rotation alone."""
        assert self._view is not None
        a, b = self._view, view
        if not self.p.predict_rotation:
            return pts.copy()
        yaw = wrap_deg(b.heading_deg - a.heading_deg) if math.isfinite(a.heading_deg + b.heading_deg) else 0.0
        out = np.empty_like(pts)
        for i, (u, v) in enumerate(pts):
            d = pad_direction(float(u), float(v), size, self.camera, a.zoom, a.gimbal_pan_deg, a.gimbal_tilt_deg)
            q = project_direction(
                rotate_heading(d, yaw), size, self.camera, b.zoom, b.gimbal_pan_deg, b.gimbal_tilt_deg
            )
            if q is None:
                return None
            out[i] = q
        return out

    def update(self, grey: np.ndarray, view: CameraView) -> tuple[float, float] | None:
        """The point's pixel in this frame, or None: lost (then ``start`` again)."""
        if self.point is None or self._prev is None:
            return None
        self._check(grey)
        h, w = grey.shape
        both = np.vstack([self._pts, np.float32([self.point])])
        pred = self._predict(both, (w, h), view)
        if pred is None:
            return self._lose()
        pts, guess, point_guess = self._pts.reshape(-1, 1, 2), pred[:-1].reshape(-1, 1, 2).copy(), pred[-1]
        assert self._prev_mean is not None
        mean = _local_mean(grey)
        prev = _exposed(self._prev, self._prev_mean, mean, self._pts, pred[:-1])
        lk = {
            "winSize": (self.p.klt_window_px, self.p.klt_window_px),
            "maxLevel": self.p.levels,
            "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
        }
        nxt, ok, _ = cv2.calcOpticalFlowPyrLK(prev, grey, pts, guess, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
        back, ok_b, _ = cv2.calcOpticalFlowPyrLK(grey, prev, nxt, pts.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
        fb = np.linalg.norm((back - pts).reshape(-1, 2), axis=1)
        good = (ok.ravel() == 1) & (ok_b.ravel() == 1) & (fb <= self.p.fb_max_px)
        nxt = nxt.reshape(-1, 2)
        inside = (nxt[:, 0] >= 0) & (nxt[:, 0] < w) & (nxt[:, 1] >= 0) & (nxt[:, 1] < h)
        good &= inside
        if good.sum() < self.p.min_features:
            return self._lose()
        src, dst = pred[:-1][good], nxt[good]
        m, inl = cv2.estimateAffinePartial2D(
            src.reshape(-1, 1, 2), dst.reshape(-1, 1, 2), method=cv2.RANSAC, ransacReprojThreshold=self.p.ransac_px
        )
        if m is None or inl is None or int(inl.sum()) < self.p.min_features:
            return self._lose()
        self.last_scale = float(math.sqrt(abs(np.linalg.det(m[:, :2]))))
        u, v = m @ np.array([point_guess[0], point_guess[1], 1.0])
        if not (0 <= u < w and 0 <= v < h):
            return self._lose()
        self.point = (float(u), float(v))
        kept = dst[inl.ravel() == 1].astype(np.float32)
        self._pts = self._pick(grey, kept, self.point) if len(kept) < self.p.max_features // 2 else kept
        self._prev, self._prev_mean, self._view = grey, mean, view
        return self.point

    def _lose(self) -> None:
        self.point, self._prev, self._prev_mean, self._view = None, None, None, None
        self._pts = np.zeros((0, 2), np.float32)
        return None


EXPOSURE_MEAN_PX = 15  # the local mean the exposure ratio compares (``_exposed``)


def _local_mean(grey: np.ndarray) -> np.ndarray:
    """``grey``'s mean over ``EXPOSURE_MEAN_PX`` squares, per pixel (made once per frame: it is this
    update's current frame and the next one's previous)."""
    return cv2.blur(grey, (EXPOSURE_MEAN_PX, EXPOSURE_MEAN_PX))


def _exposed(
    prev: np.ndarray, prev_mean: np.ndarray, mean: np.ndarray, pts: np.ndarray, pred: np.ndarray
) -> np.ndarray:
    """The previous frame at this frame's exposure: auto exposure rescales the whole frame whenever
    the view's brightness changes (a dark field or bright roof coming into view), and Lucas-Kanade
    assumes the same brightness; the ratio is the median, over the features ``pts`` of the previous
    frame, of this frame's local mean (``mean``) at their predicted positions ``pred`` to the
    previous frame's (``prev_mean``) at the features (within 0.5-2; unchanged within 2 %)."""
    if len(pts) == 0:
        return prev
    h, w = mean.shape

    def at(img: np.ndarray, xy: np.ndarray) -> np.ndarray:
        c = np.clip(np.rint(xy[:, 0]).astype(int), 0, w - 1)
        r = np.clip(np.rint(xy[:, 1]).astype(int), 0, h - 1)
        return img[r, c].astype(np.float32)

    a, b = at(prev_mean, pts), at(mean, pred)
    inside = (pred[:, 0] >= 0) & (pred[:, 0] < w) & (pred[:, 1] >= 0) & (pred[:, 1] < h) & (a >= 8.0)
    if not inside.any():
        return prev
    ratio = float(np.clip(np.median(b[inside] / a[inside]), 0.5, 2.0))
    if abs(ratio - 1.0) <= 0.02:
        return prev
    return cv2.convertScaleAbs(prev, alpha=ratio)
