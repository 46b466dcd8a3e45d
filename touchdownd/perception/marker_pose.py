"""A marker's 6-DoF pose solutions as records, for the daemon's detections (``touchdownd.perception.markers``).

A square marker (an AprilTag's border) from its four image corners by OpenCV's IPPE for a planar
square (``square_solutions``: both solutions, the better-reprojecting first); a WhyCode circle's
from ``touchdownd.perception.whycode``. Frames: the marker's x right, y up, z out of its face; the
camera's x right, y down, z forward; metres. ``to_solution`` / ``carried`` make the records
(``PoseSolution``: rotation and the camera's position in the marker's, or the pad's, frame). The
five systems' study over these is ``touchdownd.markers.pose`` (tooling).
"""

from __future__ import annotations

import cv2
import numpy as np

from touchdownd.perception.whycode import MarkerPose
from touchdownd.records import PoseSolution


def square_object(half_m: float) -> np.ndarray:
    """A square's corners (m) in its frame (x right, y up), in IPPE_SQUARE's order: top-left,
    top-right, bottom-right, bottom-left; ``half_m``: half its side."""
    h = half_m
    return np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], float)


def square_solutions(
    corners_px: object, square: np.ndarray, K: np.ndarray
) -> tuple[MarkerPose, MarkerPose | None] | None:
    """A square marker's two poses from its image corners in libapriltag's order (bottom-left,
    bottom-right, top-right, top-left, px), by OpenCV's IPPE for a square: the one that
    reprojects better first, as libapriltag's own pose chooses. ``square``: ``square_object``.
    None when IPPE finds none."""
    img = np.asarray(corners_px, float).reshape(4, 2)[[3, 2, 1, 0]]
    n, rvecs, tvecs, errs = cv2.solvePnPGeneric(square, img, K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if n < 1:
        return None
    poses = [
        MarkerPose(cv2.Rodrigues(r)[0], np.asarray(t, float).reshape(3)) for r, t in zip(rvecs, tvecs, strict=True)
    ]
    order = np.argsort(np.asarray(errs).reshape(-1))
    return poses[int(order[0])], (poses[int(order[1])] if n > 1 else None)


def _record(R: np.ndarray, camera_m: np.ndarray) -> PoseSolution:
    return PoseSolution(tuple(float(v) for v in R.reshape(-1)), tuple(float(v) for v in camera_m))  # type: ignore[arg-type]


def to_solution(pose: MarkerPose) -> PoseSolution:
    """A marker pose as a record (the marker's own frame)."""
    return _record(pose.R, pose.camera_in_marker())


def carried(sol: PoseSolution, placement: np.ndarray, at: np.ndarray) -> PoseSolution:
    """A marker-frame solution in the frame of the pad it lies on: ``placement`` (3x3) holds the
    marker's axes as columns in the pad frame, ``at`` (m) its centre there."""
    M = np.asarray(placement, float)
    return _record(sol.matrix() @ M.T, M @ np.asarray(sol.camera_m, float) + np.asarray(at, float))
