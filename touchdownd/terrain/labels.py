"""The source's geometric safety rule on a gridded surface (SPEC.md §4.2).

A surface point is **unsafe** where its *verticality* exceeds 0.01 or its
*surface variation* exceeds 0.002, or where it lies in water. Both features
come from the covariance of the surface points in a disc around it (a
principal-component analysis, as CloudCompare computes them for the
source), with eigenvalues l1 >= l2 >= l3 and the normal n the eigenvector of
l3:

* verticality = 1 - |n_z|: 0 for level ground; 0.01 is a tilt of 8.1 deg.
  Computed in a disc of ``normal_radius_m`` (0.5 m).
* surface variation = l3 / (l1 + l2 + l3): 0 for any plane, however
  tilted; it grows with roughness, steps and kerbs within the disc.
  Computed in a disc of ``variation_radius_m`` (2 m), so that a 0.3 m step
  makes the ground within about 2 m of it unsafe.

Here the "points" are the cells of a regular grid (the surface resampled to
uniform density, as the source resampled its mesh): cell (r, c) is the point
(c * res, -r * res, height[r, c]) in metres (x east, y north, z up; row 0 the
north edge). Cells that hold no surface (``valid`` False) do not count in a
neighbourhood. The moments of each disc are box-free correlations
(``cv2.filter2D``) of the height with the disc and its coordinate-weighted
versions, so the whole grid is done at once, in float64.

The geometric rule is then smoothed with a Gaussian (``smooth_sigma_m``)
into ``safety`` in [0, 1], the label texture the renders are drawn from
(the source used the smoothed safety as the label mesh's texture): a lone
unsafe cell among safe ones (a stray return) is smoothed away, a lone safe
one among unsafe ones too. Water and cells without survey are set to 0
after the smoothing, which would round their corners. A cell is safe where
``safety >= 0.5``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

VERTICALITY_MAX = 0.01
SURFACE_VARIATION_MAX = 0.002


@dataclass(frozen=True)
class LabelRule:
    """The thresholds and radii of the rule (metres; features are dimensionless)."""

    verticality_max: float = VERTICALITY_MAX
    surface_variation_max: float = SURFACE_VARIATION_MAX
    normal_radius_m: float = 0.5
    variation_radius_m: float = 2.0
    smooth_sigma_m: float = 0.25
    # A disc needs this share of its cells with surface for its features to
    # mean anything; below it the cell is unsafe (unknown ground).
    min_support: float = 0.5


@dataclass(frozen=True)
class Labels:
    """Per-cell features and labels of a grid (all arrays shaped like the height grid)."""

    verticality: np.ndarray  # float32, 1 - |n_z| in the normal disc
    surface_variation: np.ndarray  # float32, l3 / (l1 + l2 + l3) in the variation disc
    unsafe: np.ndarray  # bool, the rule before smoothing (water and unknown included)
    safety: np.ndarray  # float32 in [0, 1], the smoothed safe indicator
    safe: np.ndarray  # bool, safety >= 0.5

    def unsafe_fraction(self, where: np.ndarray | None = None) -> float:
        """Share of cells (within ``where``, default all) whose smoothed label is unsafe."""
        sel = ~self.safe if where is None else ~self.safe[where]
        return float(sel.mean()) if sel.size else float("nan")


def _disc(radius_cells: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The disc kernel (1 inside) and its x (east) and y (north) offsets in cells."""
    n = int(math.floor(radius_cells))
    dy, dx = np.mgrid[-n : n + 1, -n : n + 1].astype(np.float64)
    k = (dx * dx + dy * dy <= radius_cells * radius_cells + 1e-9).astype(np.float64)
    return k, dx, -dy  # row offset +1 is one cell south


def _corr(img: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    # filter2D correlates: out(p) = sum_o kernel(o) * img(p + o), with zeros beyond the edge
    return cv2.filter2D(img, cv2.CV_64F, kernel, borderType=cv2.BORDER_CONSTANT)


def disc_covariance(
    height_m: np.ndarray, valid: np.ndarray, resolution_m: float, radius_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Covariance (H, W, 3, 3) of the grid points in a disc of ``radius_m`` around each cell, and
    the share (H, W) of the disc's cells that hold surface."""
    k, dx, dy = _disc(radius_m / resolution_m)
    dx, dy = dx * resolution_m, dy * resolution_m
    v = valid.astype(np.float64)
    # heights relative to a local mean keep the float64 moments well conditioned
    z0 = np.where(valid, height_m, 0.0).astype(np.float64)
    zref = _corr(z0, k) / np.maximum(_corr(v, k), 1.0)
    n = _corr(v, k)
    ones = np.maximum(n, 1.0)
    mx, my = _corr(v, k * dx) / ones, _corr(v, k * dy) / ones
    sxx, syy, sxy = _corr(v, k * dx * dx) / ones, _corr(v, k * dy * dy) / ones, _corr(v, k * dx * dy) / ones
    # z relative to the reference of the cell being evaluated: z(p+o) - zref(p)
    # expands to moments of z(p+o) minus zref(p) times moments of v.
    vz = v * z0
    mz = _corr(vz, k) / ones - zref * (n / ones)
    sxz = _corr(vz, k * dx) / ones - zref * mx
    syz = _corr(vz, k * dy) / ones - zref * my
    szz = _corr(vz * z0, k) / ones - 2.0 * zref * (_corr(vz, k) / ones) + zref * zref * (n / ones)
    cov = np.empty((*height_m.shape, 3, 3))
    cov[..., 0, 0] = sxx - mx * mx
    cov[..., 1, 1] = syy - my * my
    cov[..., 2, 2] = szz - mz * mz
    cov[..., 0, 1] = cov[..., 1, 0] = sxy - mx * my
    cov[..., 0, 2] = cov[..., 2, 0] = sxz - mx * mz
    cov[..., 1, 2] = cov[..., 2, 1] = syz - my * mz
    return cov, n / float(k.sum())


def _eig_features(cov: np.ndarray, rows_per_chunk: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Verticality and surface variation from (H, W, 3, 3) covariances (eigh in row chunks)."""
    h, w = cov.shape[:2]
    vert = np.empty((h, w), np.float32)
    var = np.empty((h, w), np.float32)
    for r0 in range(0, h, rows_per_chunk):
        c = cov[r0 : r0 + rows_per_chunk]
        lam, vec = np.linalg.eigh(c)  # ascending eigenvalues; vec[..., :, 0] the normal
        lam = np.maximum(lam, 0.0)
        total = lam.sum(axis=-1)
        var[r0 : r0 + rows_per_chunk] = np.where(total > 0, lam[..., 0] / np.maximum(total, 1e-300), 0.0)
        vert[r0 : r0 + rows_per_chunk] = 1.0 - np.abs(vec[..., 2, 0])
    return vert, var


def _banded(
    height_m: np.ndarray, valid: np.ndarray, resolution_m: float, radius_m: float, band_rows: int = 512
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Verticality, surface variation and disc support, computed in bands of rows (each with the
    disc's radius of rows above and below, so the band's own rows are exact) to bound memory:
    the (H, W, 3, 3) float64 covariances of a whole survey are gigabytes."""
    h = height_m.shape[0]
    margin = int(math.floor(radius_m / resolution_m)) + 1
    vert = np.empty(height_m.shape, np.float32)
    var = np.empty(height_m.shape, np.float32)
    support = np.empty(height_m.shape, np.float64)
    for r0 in range(0, h, band_rows):
        r1 = min(h, r0 + band_rows)
        a, b = max(0, r0 - margin), min(h, r1 + margin)
        cov, sup = disc_covariance(height_m[a:b], valid[a:b], resolution_m, radius_m)
        v, s = _eig_features(cov)
        vert[r0:r1], var[r0:r1], support[r0:r1] = v[r0 - a : r1 - a], s[r0 - a : r1 - a], sup[r0 - a : r1 - a]
    return vert, var, support


def verticality(height_m: np.ndarray, valid: np.ndarray, resolution_m: float, radius_m: float) -> np.ndarray:
    """1 - |n_z| of the disc's PCA normal at every cell (float32)."""
    cov, _ = disc_covariance(height_m, valid, resolution_m, radius_m)
    return _eig_features(cov)[0]


def surface_variation(height_m: np.ndarray, valid: np.ndarray, resolution_m: float, radius_m: float) -> np.ndarray:
    """l3 / (l1 + l2 + l3) of the disc's covariance at every cell (float32)."""
    cov, _ = disc_covariance(height_m, valid, resolution_m, radius_m)
    return _eig_features(cov)[1]


def label_grid(
    height_m: np.ndarray,
    valid: np.ndarray,
    resolution_m: float,
    water: np.ndarray | None = None,
    rule: LabelRule | None = None,
) -> Labels:
    """Apply the rule to a grid: features, the binary rule, the smoothed safety."""
    rule = rule or LabelRule()
    if height_m.shape != valid.shape or (water is not None and water.shape != height_m.shape):
        raise ValueError(f"label_grid: height {height_m.shape}, valid {valid.shape} and water must be one shape")
    vert, _, support_n = _banded(height_m, valid, resolution_m, rule.normal_radius_m)
    _, var, support_v = _banded(height_m, valid, resolution_m, rule.variation_radius_m)
    geometric = (vert > rule.verticality_max) | (var > rule.surface_variation_max)
    # water and ground without survey are unsafe outright, not by degree:
    # they are applied after the smoothing, which would round their corners
    hard = ~valid | (support_n < rule.min_support) | (support_v < rule.min_support)
    if water is not None:
        hard = hard | water
    sigma = rule.smooth_sigma_m / resolution_m
    safety = (~(geometric | hard)).astype(np.float32)
    if sigma > 0:
        safety = cv2.GaussianBlur(safety, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    safety[hard] = 0.0
    return Labels(verticality=vert, surface_variation=var, unsafe=geometric | hard, safety=safety, safe=safety >= 0.5)
