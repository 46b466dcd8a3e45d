"""The terrain classifier's post-processing (SPEC.md §4.2) and its interpreter wrapper."""

from __future__ import annotations

import numpy as np
import pytest

from touchdownd.perception.classifier import (
    FrameDecider,
    PostProcessing,
    central_region,
    central_region_safe,
    join_danger,
    safe_pixels,
    site_safe,
    temporal_mean,
)


def test_box_blur_joins_sparse_danger_pixels_and_drops_a_lone_one():
    p = np.ones((512, 512), np.float32)
    p[200:260:2, 200:260:2] = 0.0
    p[201:260:2, 201:260:2] = 0.0  # a checkerboard of danger pixels: rough ground, seen sparsely
    p[400, 400] = 0.0  # one lone danger pixel
    raw, joined = safe_pixels(p), safe_pixels(join_danger(p, 15))
    assert raw[230, 231] and not joined[230, 231]  # the gaps between danger pixels join up
    assert not joined[215:245, 215:245].any()
    assert not raw[400, 400] and joined[400, 400]  # 1/225 of a window: not a region
    assert joined[100, 100] and joined[300, 300]  # clear ground stays safe
    assert np.array_equal(safe_pixels(join_danger(p, 1)), raw)


def test_thresholds_are_the_sources_and_bias_to_danger():
    p = np.array([0.0, 0.39, 0.41, 0.59, 0.6, 0.61, 1.0], np.float32)
    assert safe_pixels(p).tolist() == [False, False, False, False, True, True, True]
    naive = PostProcessing(safe_threshold=0.5, danger_threshold=0.5)
    assert safe_pixels(p, naive).tolist() == [False, False, False, True, True, True, True]


def test_history_averages_the_last_five_frames():
    d = FrameDecider()
    danger = np.zeros((512, 512), np.float32)
    safe = np.ones((512, 512), np.float32)
    for _ in range(5):
        assert d(safe)[0]
    # two danger frames among the last five: mean 0.6 -> still safe; three: 0.4 -> not
    assert d(danger)[0] and d(danger)[0]
    ok, share, _ = d(danger)
    assert not ok and share == 0.0
    d.reset()
    assert d(safe)[0]
    assert temporal_mean([safe, danger]).mean() == pytest.approx(0.5)
    with pytest.raises(ValueError):
        temporal_mean([])


def test_central_region_and_site_decision():
    safe = np.zeros((512, 512), bool)
    rows, cols = central_region(safe.shape, 100)
    assert (rows.stop - rows.start, cols.stop - cols.start) == (100, 100) and rows.start == 206
    safe[rows, cols] = True
    assert central_region_safe(safe) == (True, 1.0)
    safe[rows.start : rows.start + 50, cols] = False
    assert central_region_safe(safe) == (False, 0.5)  # half is not "most"
    assert central_region((256, 256), 100) == (slice(103, 153), slice(103, 153))  # 100 px of 512
    assert site_safe([True] * 6 + [False] * 4) == (True, 0.6)
    assert site_safe([True] * 5 + [False] * 5) == (False, 0.5)
    assert site_safe([]) == (False, 0.0)
