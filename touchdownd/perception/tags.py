"""Real AprilTag marker images, built from the apriltag library's own codes.

The simulator must render the *real* marker bit patterns, not look-alikes, so
that passing it means the detector works on the real pad. The codes and the
bit layout come from the family structures of the ``libapriltag`` that ships
inside ``pupil-apriltags``.

Family structs come straight from ``<family>_create()``: a pupil
``Detector`` would also build the decoding tables, which for
tagCustom48h12 at pupil's fixed 2 corrected bits take 4.6 GB.

Why not ``apriltag_to_image``: the build shipped in pupil-apriltags 1.0.4
draws the white outer border of classic (non-reversed) families one cell too
far in, over the black border, so its 36h11 images do not decode. We apply
the same layout rules ourselves and ``tests/test_tags.py`` proves, by
detection, that the result decodes to the intended id.

Layout (apriltag 3 "bit_x/bit_y" convention): bit coordinates are signed
cells relative to the top-left corner of the border square of width
``width_at_border``, which sits centred in the ``total_width`` grid.
Classic families (tag36h11): white outer ring, black border ring, data
inside. Reversed-border families (tagCustom48h12): a white border ring with a
black ring just outside it, data cells inside and outside, and a central hole
that belongs to no cell (where a smaller tag nests on a concentric pad).

Image convention: ``cells`` is ``uint8`` ``total_width × total_width``,
0 = black, 255 = white, row 0 at the tag's top ("tag up"); ``opaque`` is
False where the tag has no cell.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import numpy as np
import pupil_apriltags
import pupil_apriltags.bindings as _b

FAMILIES: tuple[str, ...] = ("tag36h11", "tagCustom48h12")


@functools.cache
def libapriltag() -> ctypes.CDLL:
    """The libapriltag shipped inside pupil-apriltags (found as pupil finds it)."""
    root = Path(pupil_apriltags.__file__).parent
    for sub in ("lib", "lib64"):
        for pattern in ("libapriltag.so*", "libapriltag.dylib", "apriltag.dll"):
            hits = sorted((root / sub).glob(pattern))
            if hits:
                return ctypes.CDLL(str(hits[0]))
    raise RuntimeError(f"libapriltag not found under {root}")


@functools.cache
def family_struct(family: str) -> ctypes._Pointer:  # type: ignore[type-arg]
    """A process-lifetime ``apriltag_family_t*`` for ``family`` (no decoder tables)."""
    if family not in FAMILIES:
        raise ValueError(f"unknown tag family {family!r}; expected one of {', '.join(FAMILIES)}")
    create = getattr(libapriltag(), f"{family}_create")
    create.restype = ctypes.POINTER(_b._ApriltagFamily)
    return create()


def family_info(family: str) -> dict[str, int | bool]:
    """Return ``ncodes``, ``total_width``, ``width_at_border``, ``reversed_border``."""
    f = family_struct(family).contents
    return {
        "ncodes": int(f.ncodes),
        "total_width": int(f.total_width),
        "width_at_border": int(f.width_at_border),
        "reversed_border": bool(f.reversed_border),
    }


def _signed(v: int) -> int:
    return v - (1 << 32) if v >= 1 << 31 else v


@functools.cache
def tag_cells(family: str, tag_id: int) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(cells, opaque)`` for one tag (see the module docstring)."""
    f = family_struct(family).contents
    n = int(f.ncodes)
    if not 0 <= tag_id < n:
        raise ValueError(f"tag id {tag_id} out of range for {family} (0..{n - 1})")
    tw, wb, nbits = int(f.total_width), int(f.width_at_border), int(f.nbits)
    code = int(f.codes[tag_id])
    b = (tw - wb) // 2
    cells = np.zeros((tw, tw), dtype=np.uint8)
    opaque = np.zeros((tw, tw), dtype=bool)
    if f.reversed_border:
        # white border ring at width wb, black ring just outside it
        opaque[b - 1 : b + wb + 1, b - 1 : b + wb + 1] = True
        opaque[b + 1 : b + wb - 1, b + 1 : b + wb - 1] = False
        cells[b : b + wb, b : b + wb] = 255
        cells[b + 1 : b + wb - 1, b + 1 : b + wb - 1] = 0
    else:
        # white outer ring, black border ring, data inside: every cell is tag
        opaque[:, :] = True
        cells[:, :] = 255
        cells[b : b + wb, b : b + wb] = 0
    for i in range(nbits):
        x = _signed(int(f.bit_x[i])) + b
        y = _signed(int(f.bit_y[i])) + b
        opaque[y, x] = True
        cells[y, x] = 255 if code & (1 << (nbits - i - 1)) else 0
    return cells, opaque


def hole_fraction(family: str) -> float:
    """Width of the central hole as a fraction of the tag's total width (0 if none)."""
    _, opaque = tag_cells(family, 0)
    tw = opaque.shape[0]
    c = tw // 2
    k = 0
    while k < c and not opaque[c - 1 - k, c - 1 - k]:
        k += 1
    return 2 * k / tw
