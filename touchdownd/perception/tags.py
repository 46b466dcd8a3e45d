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
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyapriltags
from pyapriltags.apriltags import _ApriltagFamily

BUILTIN: tuple[str, ...] = ("tag36h11", "tagCustom48h12")  # libapriltag's own


@dataclass(frozen=True)
class CustomFamily:
    """A family libapriltag does not ship, registered at run time (no C build): the generator's
    layout string (``d`` data, ``b`` black, ``w`` white, ``x`` nothing; rows of a square), the
    minimum Hamming distance and the codes (MSB first, in the order of ``layout_bits``)."""

    layout: str
    h: int
    codes: tuple[int, ...]


CUSTOM: dict[str, CustomFamily] = {
    # The source's 7x7 family with 18 codes (SPEC.md §3, dissertation §3.4): the layout and codes
    # from its author's run of apriltag-generation (uzgit/apriltag-generation,
    # src/april/tag/TagCustom24h10.java), the data that define the family; data bits around a
    # reversed border of width 3 with an empty centre cell.
    "tagCustom24h10": CustomFamily(
        "ddddddddbbbbbddbwwwbddbwxwbddbwwwbddbbbbbdddddddd",
        10,
        (
            0x35F18B,
            0xE302DA,
            0xAE1FB3,
            0x5B3102,
            0xEEF308,
            0xDF4F58,
            0xE5476F,
            0x1719A5,
            0xE93754,
            0xA91928,
            0x6534E2,
            0xBA0B46,
            0xD91F8F,
            0x76195B,
            0xA06D5A,
            0x33C932,
            0x287ABE,
            0x60BB23,
        ),  # fmt: skip
    ),
}
FAMILIES: tuple[str, ...] = BUILTIN + tuple(CUSTOM)


class _Family(ctypes.Structure):
    """libapriltag 3's ``apriltag_family_t``, whole (pyapriltags' own struct stops before
    ``impl``, where the detector keeps its decode table: a family we allocate needs it)."""

    _fields_ = [
        ("ncodes", ctypes.c_uint32),
        ("codes", ctypes.POINTER(ctypes.c_uint64)),
        ("width_at_border", ctypes.c_int),
        ("total_width", ctypes.c_int),
        ("reversed_border", ctypes.c_bool),
        ("nbits", ctypes.c_uint32),
        ("bit_x", ctypes.POINTER(ctypes.c_int32)),
        ("bit_y", ctypes.POINTER(ctypes.c_int32)),
        ("h", ctypes.c_uint32),
        ("name", ctypes.c_char_p),
        ("impl", ctypes.c_void_p),
    ]


def layout_bits(layout: str) -> tuple[int, int, bool, list[tuple[int, int]]]:
    """(total width, width at the border, reversed border, the data bits' (x, y) from the border
    square's top-left cell) of a generator layout string, in the generator's bit order: the
    first quarter's data cells row by row (rows 0..size/2, columns y..size-2-y), then each next
    quarter turned 90 degrees, the centre cell last when the count is odd. Raises ValueError
    on a layout that is not square, not symmetric under a quarter turn or has no border."""
    size = math.isqrt(len(layout))
    if size * size != len(layout) or set(layout) - set("dbwx"):
        raise ValueError(f"tag layout {layout!r}: expected a square of d, b, w, x")
    px = [layout[r * size : (r + 1) * size] for r in range(size)]
    for y in range(size // 2 + 1):
        for x in range(y, size - 1 - y):
            if not px[y][x] == px[x][size - 1 - y] == px[size - 1 - x][y] == px[size - 1 - y][size - 1 - x]:
                raise ValueError("tag layout: not symmetric under a quarter turn")
    start, reversed_border = -1, False
    for i in range((size - 1) // 2):
        inside = px[i + 1][i + 1]
        if (px[i][i], inside) in (("w", "b"), ("b", "w")):
            outer, inner = px[i][i], inside
            if all(px[i][x] == outer for x in range(i, size - i - 1)) and all(
                px[i + 1][x] == inner for x in range(i + 1, size - i - 2)
            ):
                start, reversed_border = i + 1, outer == "b"
                break
    if start < 0:
        raise ValueError("tag layout: no border")
    bits = [(x, y) for y in range(size // 2) for x in range(y, size - 1 - y) if px[y][x] == "d"]
    n = sum(c == "d" for c in layout)
    step = n // 4
    while len(bits) < 4 * step:
        x, y = bits[len(bits) - step]
        bits.append((size - 1 - y, x))
    if len(bits) < n:
        bits.append((size // 2, size // 2))
    return size, size - 2 * start, reversed_border, [(x - start, y - start) for x, y in bits]


def new_family(family: str) -> ctypes._Pointer:  # type: ignore[type-arg]
    """A fresh ``apriltag_family_t*`` for a ``CUSTOM`` family, its arrays kept alive by the
    pointer (``_keep``). One per detector: libapriltag keeps a detector's decode table in it."""
    spec = CUSTOM[family]
    tw, wb, rev, bits = layout_bits(spec.layout)
    codes = (ctypes.c_uint64 * len(spec.codes))(*spec.codes)
    bx = (ctypes.c_int32 * len(bits))(*[b[0] for b in bits])
    by = (ctypes.c_int32 * len(bits))(*[b[1] for b in bits])
    name = ctypes.create_string_buffer(family.encode())
    label = ctypes.cast(name, ctypes.c_char_p)
    f = _Family(len(spec.codes), codes, wb, tw, rev, len(bits), bx, by, spec.h, label, None)
    ptr = ctypes.pointer(f)
    ptr._keep = (f, codes, bx, by, name)  # type: ignore[attr-defined]
    return ptr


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
    """A process-lifetime ``apriltag_family_t*`` for ``family`` (no decoder tables; not for a
    detector: ``make_detector`` gives each its own)."""
    if family not in FAMILIES:
        raise ValueError(f"unknown tag family {family!r}; expected one of {', '.join(FAMILIES)}")
    if family in CUSTOM:
        return new_family(family)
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
