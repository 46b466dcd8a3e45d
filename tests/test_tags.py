"""Marker images built from libapriltag's codes decode to the intended id."""

import ctypes

import cv2
import numpy as np
import pytest
from pyapriltags.apriltags import _ApriltagFamily

from touchdownd.perception.markers import make_detector
from touchdownd.perception.tags import family_info, family_struct, hole_fraction, layout_bits, libapriltag, tag_cells


@pytest.mark.parametrize(
    "family,tag_id",
    [("tag36h11", 564), ("tag36h11", 0), ("tagCustom48h12", 0), ("tagCustom48h12", 1), ("tagCustom48h12", 2)],
)
def test_rendered_tag_decodes_to_its_id(family, tag_id):
    cells, opaque = tag_cells(family, tag_id)
    img = np.where(opaque, cells, 255).astype(np.uint8)
    big = cv2.resize(img, (200, 200), interpolation=cv2.INTER_NEAREST)
    canvas = np.full((400, 400), 128, np.uint8)
    canvas[100:300, 100:300] = big
    dets = make_detector(family, 1, 1).detect(canvas)
    assert [(d.tag_id, d.hamming) for d in dets] == [(tag_id, 0)]


def test_other_ids_do_not_decode_as_564():
    cells, opaque = tag_cells("tag36h11", 565)
    img = cv2.resize(np.where(opaque, cells, 255).astype(np.uint8), (200, 200), interpolation=cv2.INTER_NEAREST)
    canvas = np.full((400, 400), 128, np.uint8)
    canvas[100:300, 100:300] = img
    assert [d.tag_id for d in make_detector("tag36h11", 1, 1).detect(canvas)] == [565]


def test_48h12_has_the_central_hole_a_smaller_tag_nests_in():
    assert family_info("tagCustom48h12")["total_width"] == 10
    assert hole_fraction("tagCustom48h12") == pytest.approx(0.2)
    assert hole_fraction("tag36h11") == 0.0


def test_bad_family_and_id_are_rejected():
    with pytest.raises(ValueError, match="unknown tag family"):
        tag_cells("tag25h9", 0)
    with pytest.raises(ValueError, match="out of range"):
        tag_cells("tag36h11", 587)


class _ImageU8(ctypes.Structure):
    _fields_ = [
        ("width", ctypes.c_int),
        ("height", ctypes.c_int),
        ("stride", ctypes.c_int),
        ("buf", ctypes.POINTER(ctypes.c_uint8)),
    ]


@pytest.mark.parametrize(
    "family,tag_id", [("tag36h11", 564), ("tag36h11", 0), ("tagCustom48h12", 0), ("tagCustom48h12", 2)]
)
def test_cells_agree_with_the_librarys_own_drawing(family, tag_id):
    """libapriltag 3.4.3's apriltag_to_image (3.1's drew the 36h11 border wrong) matches every opaque cell."""
    lib = libapriltag()
    lib.apriltag_to_image.restype = ctypes.POINTER(_ImageU8)
    lib.image_u8_destroy.restype = None
    im = lib.apriltag_to_image(family_struct(family), tag_id)
    try:
        c = im.contents
        drawn = np.ctypeslib.as_array(c.buf, shape=(c.height, c.stride))[:, : c.width].copy()
    finally:
        lib.image_u8_destroy(im)
    cells, opaque = tag_cells(family, tag_id)
    assert drawn.shape == cells.shape
    assert np.array_equal(drawn[opaque], cells[opaque])


class _FamilyWithImpl(ctypes.Structure):
    # apriltag_family_t as pyapriltags declares it, plus the decoder's ``impl``
    _fields_ = [*_ApriltagFamily._fields_, ("impl", ctypes.c_void_p)]


@pytest.mark.parametrize("family,bits", [("tagCustom48h12", 1), ("tag36h11", 1), ("tag36h11", 0)])
def test_decoder_table_is_built_for_the_bits_asked(family, bits):
    """The family is registered with ``bits`` corrected bits, not pyapriltags' 2 (4.6 GB for 48h12).

    libapriltag 3.4.3's table has 3 x ncodes x (1 + nbits) 16-byte entries
    for 1 bit: ~99 MB for tagCustom48h12.
    """
    det = make_detector(family, bits, 1)
    fam = ctypes.cast(det.tag_families[family], ctypes.POINTER(_FamilyWithImpl)).contents
    assert fam.impl
    nentries = ctypes.c_int.from_address(fam.impl).value  # struct quick_decode { int nentries; ... }
    info = family_info(family)
    nbits = int(fam.nbits)
    assert nentries == 3 * int(info["ncodes"]) * (1 + (nbits if bits >= 1 else 0))
    assert len(det.tag_families) == 1


def test_make_detector_rejects_unknown_families():
    with pytest.raises(ValueError, match="unknown tag family"):
        make_detector("tag25h9", 1, 1)


def _layout_of(family: str) -> str:
    """A library family's layout string, rebuilt from its cells (data where a bit is)."""
    f = family_struct(family).contents
    tw, wb = int(f.total_width), int(f.width_at_border)
    b = (tw - wb) // 2
    grid = [["x"] * tw for _ in range(tw)]
    cells, opaque = tag_cells(family, 0)
    for y in range(tw):
        for x in range(tw):
            if opaque[y, x]:
                grid[y][x] = "w" if cells[y, x] else "b"
    for i in range(int(f.nbits)):
        grid[int(f.bit_y[i]) + b][int(f.bit_x[i]) + b] = "d"
    return "".join("".join(r) for r in grid)


@pytest.mark.parametrize("family", ["tag36h11", "tagCustom48h12"])
def test_the_generators_bit_order_is_the_librarys(family):
    """layout_bits orders a layout's data cells as libapriltag's own generated families do."""
    f = family_struct(family).contents
    tw, wb, rev, bits = layout_bits(_layout_of(family))
    assert (tw, wb, rev) == (int(f.total_width), int(f.width_at_border), bool(f.reversed_border))
    assert bits == [(int(f.bit_x[i]), int(f.bit_y[i])) for i in range(int(f.nbits))]


def test_every_24h10_tag_decodes_to_its_id_upright_and_turned():
    info = family_info("tagCustom24h10")
    assert info == {"ncodes": 18, "total_width": 7, "width_at_border": 3, "reversed_border": True}
    det = make_detector("tagCustom24h10", 2, 1)
    for tag_id in range(18):
        cells, opaque = tag_cells("tagCustom24h10", tag_id)
        img = np.where(opaque, cells, 255).astype(np.uint8)
        big = cv2.resize(img, (210, 210), interpolation=cv2.INTER_NEAREST)
        for k in range(4):
            canvas = np.full((400, 400), 255, np.uint8)
            canvas[95:305, 95:305] = np.rot90(big, k)
            found = [(d.tag_id, d.hamming, d.tag_family) for d in det.detect(canvas)]
            assert found == [(tag_id, 0, b"tagCustom24h10")], (tag_id, k, found)


def test_24h10_cells_agree_with_the_librarys_drawing_of_our_family():
    lib = libapriltag()
    lib.apriltag_to_image.restype = ctypes.POINTER(_ImageU8)
    lib.image_u8_destroy.restype = None
    for tag_id in (0, 7, 17):
        im = lib.apriltag_to_image(family_struct("tagCustom24h10"), tag_id)
        try:
            c = im.contents
            drawn = np.ctypeslib.as_array(c.buf, shape=(c.height, c.stride))[:, : c.width].copy()
        finally:
            lib.image_u8_destroy(im)
        cells, opaque = tag_cells("tagCustom24h10", tag_id)
        assert np.array_equal(drawn[opaque], cells[opaque])


def test_bad_layouts_are_named():
    with pytest.raises(ValueError, match="square"):
        layout_bits("ddd")
    with pytest.raises(ValueError, match="symmetric"):
        layout_bits("dbwx" * 4)
    with pytest.raises(ValueError, match="no border"):
        layout_bits("d" * 49)
