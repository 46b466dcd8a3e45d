"""The ceiling experiment (issue 29, item 1): gradient-boosted trees on multi-scale pixel features.

Needs the optional training extra (LightGBM); skipped, saying so, without it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

lgb = pytest.importorskip("lightgbm", reason="the [train] extra (LightGBM) is not installed")


def test_features_are_named_finite_and_see_texture_not_only_brightness():
    from touchdownd.train.ceiling import FEATURES, features

    rng = np.random.default_rng(0)
    img = np.full((128, 128), 120, np.uint8)
    img[:, 64:] = np.clip(120 + rng.normal(0, 40, (128, 64)), 0, 255).astype(np.uint8)  # same mean, rough
    f = features(img)
    assert f.shape == (128, 128, len(FEATURES)) and f.dtype == np.float32 and np.all(np.isfinite(f))
    std4 = f[..., FEATURES.index("std_r4")]
    assert std4[:, 70:120].mean() > 10 * std4[:, 5:50].mean()  # the rough half stands out
    with pytest.raises(ValueError, match="uint8 grey"):
        features(img.astype(np.float32))


def test_the_trees_learn_texture_from_renders_and_classify_frames(cfg, tmp_path):
    """Safe smooth fields and unsafe rough blocks of the same brightness (so that the grey value
    alone cannot tell them): the trees' validation pixel accuracy is well above the share a
    constant answer gets, and the model serves as a terrain classifier (P(safe) per pixel)."""
    from touchdownd.terrain.dataset import render_dataset
    from touchdownd.terrain.labels import label_grid
    from touchdownd.terrain.model import TerrainModel
    from touchdownd.train.ceiling import CeilingClassifier, train_ceiling

    res = 0.25
    n = int(240 / res)
    c, r = np.meshgrid(np.arange(n), np.arange(n))
    east, north = c * res, -r * res
    rough = ((east // 20) + (north // 20)) % 2 == 0
    rng = np.random.default_rng(0)
    height = (100.0 + np.where(rough, rng.normal(0, 0.3, east.shape), 0.0)).astype(np.float32)
    grey = (0.5 + np.where(rough, rng.normal(0, 0.2, east.shape), rng.normal(0, 0.01, east.shape))).astype(np.float32)
    lab = label_grid(height, np.ones(height.shape, bool), res)
    TerrainModel(
        height_m=height,
        grey=np.clip(grey, 0.0, 1.0),
        valid=np.ones(height.shape, bool),
        water=np.zeros(height.shape, bool),
        safety=lab.safety,
        resolution_m=res,
        origin=(0.0, 0.0),
        unit_m=1.0,
    ).save(tmp_path / "terrain")
    render_dataset(tmp_path / "terrain", tmp_path / "data", 10, 0, cfg.cameras["h20t-wide"], 60.0, 0.3)
    out = tmp_path / "m" / "trees.txt"
    card = train_ceiling(tmp_path / "data", out, seed=0, per_image=3000, rounds=60, leaves=15, threads=1)
    assert out.is_file() and json.loads(out.with_suffix(".txt.json").read_text())["val"] == card["val"]
    share = card["val_safe_share"]
    assert card["val"]["pixel_accuracy"] > max(share, 1.0 - share) + 0.1, card
    clf = CeilingClassifier(out)
    p = clf.predict(np.full((300, 400), 128, np.uint8))
    assert p.shape == (512, 512) and p.dtype == np.float32 and 0.0 <= p.min() <= p.max() <= 1.0
    with pytest.raises(FileNotFoundError, match="train ceiling"):
        CeilingClassifier(tmp_path / "none.txt")


def test_from_straight_above_colour_tells_what_grey_cannot(tmp_path):
    """Safe green and unsafe red squares of the same grey (luma): the grey trees do no better than
    the safe share, the colour ones nearly perfectly, scored on the split's validation blocks."""
    import cv2
    from colourworld import red_green

    from touchdownd.terrain.model import TerrainModel
    from touchdownd.train.ceiling import nadir_ceiling

    res, n = 0.25, 400
    bgr, unsafe = red_green(n, 20)  # the same luma: red unsafe, green safe
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float32) / 255.0
    assert np.ptp(grey) <= 2 / 255
    cv2.imwrite(str(tmp_path / "ortho.png"), bgr)
    # pixel (col, row) centre at CRS (col * res, -row * res): the model's cell centres
    (tmp_path / "ortho.wld").write_text(f"{res}\n0\n0\n{-res}\n0\n0\n")
    TerrainModel(
        height_m=np.zeros((n, n), np.float32),
        grey=grey,
        valid=np.ones((n, n), bool),
        water=np.zeros((n, n), bool),
        safety=np.where(unsafe, 0.0, 1.0).astype(np.float32),
        resolution_m=res,
        origin=(0.0, 0.0),
        unit_m=1.0,
    ).save(tmp_path / "terrain")
    data = tmp_path / "data"
    data.mkdir()
    (data / "split.json").write_text(json.dumps({"block_m": 50.0, "blocks": [2, 2], "val_blocks": [[1, 1]]}))
    out = nadir_ceiling(tmp_path / "terrain", tmp_path / "ortho.png", tmp_path / "ortho.wld", data,
                        train_cells=20_000, rounds=40, leaves=15, threads=1)  # fmt: skip
    share = out["val_safe_share"]
    assert 0.3 < share < 0.7 and out["val_cells"] == (n // 2 // 4) ** 2
    assert out["grey"]["val"]["pixel_accuracy"] < max(share, 1 - share) + 0.1, out
    assert out["colour"]["val"]["pixel_accuracy"] > 0.95, out


def test_rendered_in_colour_the_trees_tell_what_grey_cannot(cfg, tmp_path):
    """The same-luma red (unsafe) and green (safe) squares, rendered as a data set with colour: the
    grey views are the same as a grey set's, and the trees with the colour features beat the grey
    ones by far on the validation renders."""
    from colourworld import save_red_green_terrain

    from touchdownd.terrain.dataset import render_dataset
    from touchdownd.train.ceiling import COLOUR_FEATURES, FEATURES, train_ceiling
    from touchdownd.train.classifier import load_split

    save_red_green_terrain(tmp_path / "terrain", 960)
    cam = cfg.cameras["h20t-wide"]
    render_dataset(tmp_path / "terrain", tmp_path / "grey", 6, 0, cam, 60.0, 0.34)
    render_dataset(tmp_path / "terrain", tmp_path / "col", 6, 0, cam, 60.0, 0.34, colour=True)
    g_only, m0 = load_split(tmp_path / "grey", "train")
    g_col, m1 = load_split(tmp_path / "col", "train")
    assert np.array_equal(g_only, g_col) and np.array_equal(m0, m1)  # the same views
    col, _ = load_split(tmp_path / "col", "train", colour=True)
    assert col.shape == (*g_col.shape, 3)
    with pytest.raises(ValueError, match="--colour"):
        load_split(tmp_path / "grey", "train", colour=True)
    kw = dict(seed=0, per_image=3000, rounds=40, leaves=15, threads=1)
    grey = train_ceiling(tmp_path / "col", tmp_path / "g.txt", **kw)
    colour = train_ceiling(tmp_path / "col", tmp_path / "c.txt", colour=True, **kw)
    assert len(colour["features"]) == len(FEATURES) + len(COLOUR_FEATURES)
    assert colour["val"]["pixel_accuracy"] > 0.9 > grey["val"]["pixel_accuracy"] + 0.15, (grey["val"], colour["val"])
    # the fitted colour trees as a classifier see BGR frames (the bench's colour view) and refuse grey
    from touchdownd.train.ceiling import CeilingClassifier

    c_clf, g_clf = CeilingClassifier(tmp_path / "c.txt", stride=2), CeilingClassifier(tmp_path / "g.txt")
    assert (c_clf.channels, g_clf.channels) == (3, 1)
    frames, masks = load_split(tmp_path / "col", "val", colour=True)
    right = [((c_clf.predict(f) >= 0.5) == m).mean() for f, m in zip(frames, masks, strict=True)]
    assert np.mean(right) > 0.85, right
    with pytest.raises(ValueError, match="a colour model"):
        c_clf.predict(frames[0][..., 0])
