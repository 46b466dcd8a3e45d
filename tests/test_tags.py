"""Marker images built from libapriltag's codes decode to the intended id."""

import cv2
import numpy as np
import pytest

from touchdownd.perception.markers import make_detector
from touchdownd.perception.tags import family_info, hole_fraction, tag_cells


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
