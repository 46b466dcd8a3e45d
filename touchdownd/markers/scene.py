"""Synthetic views of printed markers for the ambiguity study: a flat image on a plane seen by a
pinhole camera, with known pose.

``plane_view`` warps an image whose full extent is ``width_m`` across (centred on the marker
frame's origin; x right, y up, seen from the front) by the plane's homography into a camera
frame (``K``; the marker's axes are the columns of ``R`` in the camera frame x right, y down,
z forward, its origin at ``t``). ``apriltag_image`` draws a tag's cells at a pixel size (cells
outside the tag white, as on a printed sheet).
"""

from __future__ import annotations

import cv2
import numpy as np


def plane_view(
    image: np.ndarray,
    width_m: float,
    R: np.ndarray,
    t: np.ndarray,
    K: np.ndarray,
    size: tuple[int, int],
    background: int = 190,
) -> np.ndarray:
    """The camera's view (``size`` w x h px) of ``image`` printed ``width_m`` across."""
    h_px, w_px = image.shape[:2]
    m_per_px = width_m / w_px
    to_plane = np.array(
        [[m_per_px, 0.0, -w_px / 2.0 * m_per_px], [0.0, -m_per_px, h_px / 2.0 * m_per_px], [0.0, 0.0, 1.0]]
    )
    H = K @ np.column_stack([R[:, 0], R[:, 1], t]) @ to_plane
    return cv2.warpPerspective(image, H, size, flags=cv2.INTER_LINEAR, borderValue=background)


def marker_view(
    image: np.ndarray,
    radius_m: float,
    R: np.ndarray,
    t: np.ndarray,
    K: np.ndarray,
    size: tuple[int, int],
    background: int = 190,
    margin: float = 0.15,
) -> np.ndarray:
    """A camera's view of a WhyCode ``marker_image`` (``touchdownd.perception.whycode``, with its
    ``margin``) whose black disc has ``radius_m`` (``plane_view``: pose and frames there)."""
    return plane_view(image, 2.0 * radius_m * (1.0 + 2.0 * margin), R, t, K, size, background)


def apriltag_image(family: str, tag_id: int, size_px: int = 512) -> np.ndarray:
    """An AprilTag of ``family`` as a grey image ``size_px`` square, the whole tag across it."""
    from touchdownd.perception.tags import tag_cells

    cells, opaque = tag_cells(family, tag_id)
    img = np.where(opaque, cells, 255).astype(np.uint8)
    return cv2.resize(img, (size_px, size_px), interpolation=cv2.INTER_NEAREST)
