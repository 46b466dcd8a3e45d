"""Real AprilTag marker images, built from the apriltag library's own codes.

The simulator must render the *real* marker bit patterns, not look-alikes, so
that passing it means the detector works on the real pad. The codes and the
bit layout come from the family structures of the ``libapriltag`` (3.4.3)
that ships inside ``pyapriltags`` 3.4.3.1.

Family structs come straight from ``<family>_create()``: a pyapriltags
``Detector`` would also build the decoding tables, which for
tagCustom48h12 at its fixed 2 corrected bits take 4.6 GB.

We draw the cells ourselves rather than call ``apriltag_to_image`` because
the renderer also needs to know which cells belong to the tag (``opaque``:
a reversed-border tag has no cells outside its outer ring nor in its hole).
(The libapriltag 3.1 in pupil-apriltags, used before, drew the 36h11 border
one cell too far in; 3.4.3's ``apriltag_to_image`` agrees with ``cells`` on
every opaque cell, and ``tests/test_tags.py`` checks that and, by
detection, that each image decodes to the intended id.)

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
import sys
from pathlib import Path

import numpy as np
import pyapriltags
from pyapriltags.apriltags import _ApriltagFamily

FAMILIES: tuple[str, ...] = ("tag36h11", "tagCustom48h12")


@functools.cache
def libapriltag() -> ctypes.CDLL:
    """The libapriltag shipped inside pyapriltags (the file its ``Detector`` loads)."""
    ext = ".dylib" if sys.platform == "darwin" else ".dll" if sys.platform == "win32" else ".so"
    path = Path(pyapriltags.__file__).parent / f"libapriltag{ext}"
    if not path.exists():
        raise RuntimeError(f"libapriltag not found at {path}")
    return ctypes.CDLL(str(path))


@functools.cache
def family_struct(family: str) -> ctypes._Pointer:  # type: ignore[type-arg]
    """A process-lifetime ``apriltag_family_t*`` for ``family`` (no decoder tables)."""
    if family not in FAMILIES:
        raise ValueError(f"unknown tag family {family!r}; expected one of {', '.join(FAMILIES)}")
    create = getattr(libapriltag(), f"{family}_create")
    create.restype = ctypes.POINTER(_ApriltagFamily)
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
        # pyapriltags declares bit_x/bit_y int32 (the C header: uint32_t
        # holding small negative offsets), so they read back signed
        x = int(f.bit_x[i]) + b
        y = int(f.bit_y[i]) + b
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
