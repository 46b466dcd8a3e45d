"""The simulated world: flat ground with a texture, and pads with real markers.

World frame: x east, y north, z up (m); the ground is the plane z = 0.
Headings are clockwise from north (deg).

Textures are single-channel "appearance" maps in [0, 1]: reflectance for
the visual cameras, apparent radiance (temperature) for the IR camera. Each
comes as a mip pyramid so that far-away surfaces are drawn from a level of
matching resolution instead of aliasing (an apriltag that aliases into noise
at 100 m would make the simulator harder than the sky, in the wrong way).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from touchdownd.config import MarkerSpec, PadSpec
from touchdownd.perception.tags import hole_fraction, tag_cells
from touchdownd.perception.whycode import FAMILIES as WHYCODE
from touchdownd.perception.whycode import marker_image as whycode_image

GROUND_KINDS = ("grass", "gravel", "lava")


def _octave_noise(rng: np.random.Generator, size: int, scales: tuple[tuple[int, float], ...]) -> np.ndarray:
    """Sum of bilinear-upsampled random grids; wraps at the tile edge."""
    out = np.zeros((size, size), np.float32)
    for cells, amp in scales:
        grid = rng.standard_normal((cells, cells)).astype(np.float32)
        # wrap: tile 3x3, resize, crop the middle, so the tile is seamless
        big = cv2.resize(np.tile(grid, (3, 3)), (3 * size, 3 * size), interpolation=cv2.INTER_CUBIC)
        out += amp * big[size : 2 * size, size : 2 * size]
    return out


def ground_texture(kind: str, rng: np.random.Generator, size: int = 1024) -> np.ndarray:
    """A seamless ground tile (float32 in [0, 1]) of visual reflectance."""
    if kind == "grass":
        base, scales = 0.22, ((4, 0.03), (32, 0.03), (256, 0.05), (1024, 0.05))
    elif kind == "gravel":
        base, scales = 0.40, ((4, 0.04), (64, 0.04), (512, 0.08), (1024, 0.08))
    elif kind == "lava":
        base, scales = 0.12, ((3, 0.03), (16, 0.05), (128, 0.05), (1024, 0.04))
    else:
        raise ValueError(f"unknown ground kind {kind!r}; expected one of {', '.join(GROUND_KINDS)}")
    tex = base + _octave_noise(rng, size, scales)
    return np.clip(tex, 0.02, 0.95).astype(np.float32)


@dataclass(frozen=True)
class Pyramid:
    """Mip levels of a texture; level k has ``metres_per_px * 2**k``."""

    levels: tuple[np.ndarray, ...]
    alphas: tuple[np.ndarray | None, ...]
    metres_per_px: float

    def level_for(self, wanted_metres_per_px: float) -> int:
        """The finest level whose texel is not smaller than half the wanted footprint."""
        k = 0
        while k + 1 < len(self.levels) and self.metres_per_px * 2 ** (k + 1) <= wanted_metres_per_px:
            k += 1
        return k


def make_pyramid(tex: np.ndarray, alpha: np.ndarray | None, metres_per_px: float, min_size: int = 8) -> Pyramid:
    levels, alphas = [tex], [alpha]
    while min(levels[-1].shape) // 2 >= min_size:
        levels.append(cv2.pyrDown(levels[-1]))
        alphas.append(cv2.pyrDown(alphas[-1]) if alphas[-1] is not None else None)
    return Pyramid(tuple(levels), tuple(alphas), metres_per_px)


def _marker_raster(marker: MarkerSpec, px: int) -> tuple[np.ndarray, np.ndarray]:
    """Marker cells scaled to ``px`` pixels: (white mask float, opaque float)."""
    if marker.family in WHYCODE:  # the printed sheet: the marker and its white margin, all opaque
        img = whycode_image(marker.id, WHYCODE[marker.family], px)
        return (img > 127).astype(np.float32), np.ones((px, px), np.float32)
    cells, opaque = tag_cells(marker.family, marker.id)
    white = cv2.resize((cells > 127).astype(np.float32), (px, px), interpolation=cv2.INTER_NEAREST)
    op = cv2.resize(opaque.astype(np.float32), (px, px), interpolation=cv2.INTER_NEAREST)
    return white, op


def pad_raster(pad: PadSpec, spectrum: str, metres_per_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The pad's markers of one spectrum on a square canvas centred on the pad.

    Returns (white, opaque) float32 maps, rows running from the pad's forward
    edge (row 0) backwards, columns from its left to its right. Nested markers
    (concentric pads) are drawn largest first so each fills its parent's hole.
    """
    markers = sorted(pad.markers_for(spectrum), key=lambda m: -m.size_m)
    if not markers:
        raise ValueError(f"pad {pad.name!r} has no {spectrum} markers")
    extent = pad.extent_m
    n = int(math.ceil(extent / metres_per_px))
    white = np.zeros((n, n), np.float32)
    opaque = np.zeros((n, n), np.float32)
    for m in markers:
        px = max(4, int(round(m.size_m / metres_per_px)))
        w, o = _marker_raster(m, px)
        if m.rotation_deg:
            rot = cv2.getRotationMatrix2D((px / 2.0, px / 2.0), -m.rotation_deg, 1.0)
            w = cv2.warpAffine(w, rot, (px, px), flags=cv2.INTER_NEAREST)
            o = cv2.warpAffine(o, rot, (px, px), flags=cv2.INTER_NEAREST)
        cu = n / 2.0 + m.offset_m[1] / metres_per_px
        cv_ = n / 2.0 - m.offset_m[0] / metres_per_px
        x0, y0 = int(round(cu - px / 2.0)), int(round(cv_ - px / 2.0))
        if x0 < 0 or y0 < 0 or x0 + px > n or y0 + px > n:
            raise ValueError(f"pad {pad.name!r}: marker {m.family}:{m.id} lies outside the pad extent")
        sl = (slice(y0, y0 + px), slice(x0, x0 + px))
        if spectrum == "visual" and m.family not in WHYCODE and hole_fraction(m.family) > 0:
            # the vinyl shows white in a hole that no smaller marker fills;
            # smaller markers are drawn after this one and cover it
            k = int(round(px * hole_fraction(m.family) / 2))
            o[px // 2 - k : px // 2 + k, px // 2 - k : px // 2 + k] = 1.0
            w[px // 2 - k : px // 2 + k, px // 2 - k : px // 2 + k] = 1.0
        sel = o > 0.5
        white[sl][sel] = w[sel]
        opaque[sl][sel] = 1.0
    return white, opaque


@dataclass(frozen=True)
class PadTextures:
    """Visual and IR appearance pyramids of one pad.

    ``visual``: reflectance (white ink 0.85, black 0.06), opaque where printed.
    ``ir``: apparent radiance of the metal (white) cells, opaque only there:
    the black cells of a cut-metal IR pad are holes showing the ground.
    """

    visual: Pyramid | None
    ir: Pyramid | None
    ir_metal_radiance: float


def make_pad_textures(pad: PadSpec, metres_per_px: float = 0.001) -> PadTextures:
    vis = ir = None
    if pad.markers_for("visual"):
        white, opaque = pad_raster(pad, "visual", metres_per_px)
        refl = np.where(white > 0.5, 0.85, 0.06).astype(np.float32)
        vis = make_pyramid(refl, opaque, metres_per_px)
    metal = 0.0
    if pad.markers_for("ir"):
        # IR textures need less resolution: the IR camera is 640x512
        mpp = max(metres_per_px, 0.002)
        white, opaque = pad_raster(pad, "ir", mpp)
        inverted = any(m.inverted for m in pad.markers_for("ir"))
        metal = 0.92 if pad.heated else (0.08 if inverted else 0.5)
        alpha = (white > 0.5).astype(np.float32) * opaque
        ir = make_pyramid(np.full_like(white, metal), alpha, mpp)
    return PadTextures(vis, ir, metal)


@dataclass
class PadPlacement:
    """Where the pad lies: centre (x east, y north) in m, heading in deg."""

    x: float
    y: float
    heading_deg: float
    visible: bool = True
