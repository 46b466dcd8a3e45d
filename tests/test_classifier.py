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


# -- the shipped model, through the runtime the daemon uses ----------------------------------


def _shipped(which: str = "grey"):
    """A shipped model's path: ``grey`` (GREY_MODEL) or ``colour`` (COLOUR_MODEL, the default)."""
    from touchdownd.perception.classifier import COLOUR_MODEL, GREY_MODEL

    path = GREY_MODEL if which == "grey" else COLOUR_MODEL
    if not path.is_file():
        pytest.skip(f"no shipped classifier model at {path}")
    return path


def _frames(n: int = 6) -> list[np.ndarray]:
    """Grey frames with structure: bright smooth fields, dark textured blocks, a road."""
    rng = np.random.default_rng(11)
    out = []
    for k in range(n):
        img = np.full((512, 512), 150, np.float32)
        img[:, 200 + 20 * k : 260 + 20 * k] = 90  # a road
        for _ in range(6):
            y, x = rng.integers(0, 450, 2)
            img[y : y + 60, x : x + 60] = rng.normal(60, 25, (60, 60))  # bushes
        out.append(np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8))
    return out


@pytest.mark.parametrize("which", ["grey", "colour"])
def test_the_int8_model_agrees_with_its_float_twin(which):
    import cv2

    from touchdownd.perception.classifier import TerrainClassifier

    path = _shipped(which)
    q, f = TerrainClassifier(path), TerrainClassifier(path.with_name(path.name.replace("-int8", "-float")))
    assert q.runtime in ("ai_edge_litert", "tflite_runtime") and q.device == "cpu"
    assert q.channels == f.channels == (1 if which == "grey" else 3)
    agree, diff = [], []
    for img in _frames():
        if which == "colour":  # the grey scene in colour: blue-green fields, a brown road
            img = cv2.merge([img, (img * 0.9).astype(np.uint8), (img * 0.7).astype(np.uint8)])
        pq, pf = q.predict(img), f.predict(img)
        assert pq.shape == pf.shape == (512, 512)
        agree.append(np.mean((pq >= 0.5) == (pf >= 0.5)))
        diff.append(np.mean(np.abs(pq - pf)))
    assert np.mean(agree) >= 0.95 and np.mean(diff) <= 0.05


def test_an_edgetpu_that_will_not_load_falls_back_to_the_cpu_and_says_so(caplog):
    from touchdownd.perception.classifier import TerrainClassifier

    with caplog.at_level("WARNING"):
        clf = TerrainClassifier(_shipped("grey"), edgetpu=True)
    assert clf.device == "cpu"
    assert any("Edge TPU" in r.message and "CPU" in r.message for r in caplog.records)
    assert clf.predict(_frames(1)[0]).shape == (512, 512)


def test_bad_models_and_frames_are_named(tmp_path):
    from touchdownd.perception.classifier import TerrainClassifier

    with pytest.raises(FileNotFoundError, match="no such file"):
        TerrainClassifier(tmp_path / "none.tflite")
    junk = tmp_path / "junk.tflite"
    junk.write_bytes(b"not a flatbuffer")
    with pytest.raises(ValueError, match="not a model"):
        TerrainClassifier(junk)
    clf = TerrainClassifier(_shipped())
    with pytest.raises(ValueError, match="2-D uint8"):
        clf.predict(np.zeros((512, 512, 3), np.uint8))


def test_the_classifier_worker_answers_restarts_and_reports_its_device():
    from touchdownd.perception.worker import ClassifierWorker
    from touchdownd.records import Frame

    _shipped()
    with ClassifierWorker() as w:
        assert w.info["device"] == "cpu" and w.info["kind"] == "terrain"
        img = _frames(1)[0]
        w.submit(Frame(1.0, 7, "h20t-wide", img))
        res = w.result(30.0)
        assert res is not None and res.error is None and res.site is not None
        assert res.site.seq == 7 and len(res.site.grid) == 256 and 0.0 <= res.site.safe_share <= 1.0
        assert np.unpackbits(res.safe_mask)[: 512 * 512].mean() == pytest.approx(res.site.safe_share, abs=1e-3)
        w.crash_for_test()
        with pytest.raises(RuntimeError, match="terrain worker died"):
            w.submit(Frame(1.1, 8, "h20t-wide", img))
            w.result(5.0)
        w.restart()
        w.submit(Frame(1.2, 9, "h20t-wide", img))
        assert w.result(30.0).site.seq == 9
        # the shipped pair: a colour frame goes over whole (to the colour model), grey ones to the grey
        assert w.info["channels"] == 3 and w.colour and w.info["model"] == "terrain-unet-colour-int8.tflite"
        w.submit(Frame(1.3, 10, "h20t-wide", np.dstack([img, img // 2, img // 3])))
        res = w.result(30.0)
        assert res is not None and res.error is None and res.site is not None and res.site.seq == 10


def test_the_shipped_pair_takes_colour_frames_to_the_colour_model_and_grey_to_the_grey_one():
    """No model named: the default is the shipped pair. A BGR frame gives the colour model's map, a
    grey frame the grey model's (loaded then, not before); a colour model named by its path takes
    colour only, and says so."""
    from touchdownd.perception.classifier import DEFAULT_MODEL, TerrainClassifier

    grey_path, colour_path = _shipped("grey"), _shipped("colour")
    assert DEFAULT_MODEL == colour_path
    pair = TerrainClassifier()
    assert pair.shipped and pair.channels == 3 and pair.accepts_grey and pair.path == colour_path
    img = _frames(1)[0]
    bgr = np.dstack([img, img // 2, img // 3])
    assert np.array_equal(pair.predict(bgr), TerrainClassifier(colour_path).predict(bgr))
    assert pair._grey is None  # the grey model only once a grey frame comes
    assert np.array_equal(pair.predict(img), TerrainClassifier(grey_path).predict(img))
    assert pair._grey is not None and pair._grey.path == grey_path
    named = TerrainClassifier(colour_path)
    assert not named.shipped and not named.accepts_grey
    with pytest.raises(ValueError, match="a colour model"):
        named.predict(img)
