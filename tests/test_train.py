"""Training smoke test: a few steps on small renders; the loss falls and the int8 export runs in LiteRT.

Needs the optional training extra (TensorFlow CPU); skipped, saying so, without it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

tf = pytest.importorskip("tensorflow", reason="the [train] extra (TensorFlow CPU) is not installed")


def test_a_few_steps_lower_the_loss_and_the_int8_export_agrees_with_the_float(cfg, tmp_path):
    from touchdownd.perception.classifier import TerrainClassifier
    from touchdownd.terrain.dataset import render_dataset
    from touchdownd.terrain.labels import label_grid
    from touchdownd.terrain.model import TerrainModel
    from touchdownd.train.classifier import train_classifier

    res = 0.25
    n = int(240 / res)
    c, r = np.meshgrid(np.arange(n), np.arange(n))
    east, north = c * res, -r * res
    # bright smooth fields (safe) and dark rough blocks (unsafe): learnable from appearance
    rough = ((east // 20) + (north // 20)) % 2 == 0
    rng = np.random.default_rng(0)
    height = (100.0 + np.where(rough, rng.normal(0, 0.3, east.shape), 0.0)).astype(np.float32)
    grey = np.where(rough, 0.25, 0.7).astype(np.float32) + rng.normal(0, 0.03, east.shape).astype(np.float32)
    lab = label_grid(height, np.ones(height.shape, bool), res)
    TerrainModel(
        height_m=height,
        grey=grey,
        valid=np.ones(height.shape, bool),
        water=np.zeros(height.shape, bool),
        safety=lab.safety,
        resolution_m=res,
        origin=(0.0, 0.0),
        unit_m=1.0,
    ).save(tmp_path / "terrain")
    render_dataset(tmp_path / "terrain", tmp_path / "data", 8, 0, cfg.cameras["h20t-wide"], 60.0, 0.25)
    card = train_classifier(
        tmp_path / "data",
        tmp_path / "m" / "tiny-int8.tflite",
        seed=0,
        base=2,
        depth=2,
        epochs=6,
        steps_per_epoch=4,
        batch=4,
        crop=64,
        size=64,
        patience=50,
        learning_rate=3e-3,
        command="test",
    )
    hist = card["training"]["history"]
    assert hist[-1]["loss"] < hist[0]["loss"]
    assert (tmp_path / "m" / "tiny-int8.tflite").is_file() and (tmp_path / "m" / "tiny-float.tflite").is_file()
    assert json.loads((tmp_path / "m" / "tiny-int8.json").read_text())["architecture"]["depth"] == 2
    assert card["int8_vs_float"]["pixel_agreement_at_0.5"] >= 0.9
    q = TerrainClassifier(tmp_path / "m" / "tiny-int8.tflite")
    assert q.input_size == (64, 64)
    p = q.predict(np.full((512, 512), 128, np.uint8))
    assert p.shape == (64, 64) and 0.0 <= float(p.min()) <= float(p.max()) <= 1.0
    # the curve and the checkpoint beside the model; the same command with more epochs continues
    assert (tmp_path / "m" / "tiny-int8-curve.png").stat().st_size > 1000
    assert (tmp_path / "m" / "tiny-int8.ckpt" / "state.json").is_file()
    more = dict(seed=0, base=2, depth=2, steps_per_epoch=4, batch=4, crop=64, size=64, patience=50,
                learning_rate=3e-3, command="test")  # fmt: skip
    card2 = train_classifier(tmp_path / "data", tmp_path / "m" / "tiny-int8.tflite", epochs=8, **more)
    hist2 = card2["training"]["history"]
    assert card2["training"]["resumed"] and [h["epoch"] for h in hist2] == list(range(1, 9))
    assert hist2[:6] == hist  # the first six epochs are the stopped run's, not run again
    assert card2["training"]["wall_s"] > card["training"]["wall_s"]
    # ``touchdownd train evaluate``: the same figure as the card's, for any model on any split
    from touchdownd.train.evaluate import evaluate

    ev = evaluate(tmp_path / "data", tmp_path / "m" / "tiny-int8.tflite")
    assert ev["pixel_accuracy"] == card2["validation"]["int8"]["pixel_accuracy"] and ev["images"] == 2
    # another setting: refused, naming it (never a silent fresh start over the old run)
    with pytest.raises(ValueError, match="other settings: seed 0"):
        train_classifier(tmp_path / "data", tmp_path / "m" / "tiny-int8.tflite", epochs=9, **{**more, "seed": 1})


def test_a_colour_model_trains_exports_and_takes_only_colour_frames(cfg, tmp_path):
    """``--colour``: the U-Net takes BGR (three channels) from a set rendered with colour, the int8
    export runs in LiteRT, the classifier says it is a colour model and refuses a grey frame."""
    from colourworld import save_red_green_terrain

    from touchdownd.perception.classifier import TerrainClassifier
    from touchdownd.terrain.dataset import render_dataset
    from touchdownd.train.classifier import train_classifier
    from touchdownd.train.evaluate import evaluate

    save_red_green_terrain(tmp_path / "terrain", 480)
    render_dataset(tmp_path / "terrain", tmp_path / "data", 6, 0, cfg.cameras["h20t-wide"], 60.0, 0.34, colour=True)
    card = train_classifier(tmp_path / "data", tmp_path / "m" / "c-int8.tflite", seed=0, base=2, depth=2, epochs=2,
                            steps_per_epoch=3, batch=4, crop=64, size=64, patience=50, command="test",
                            colour=True)  # fmt: skip
    assert card["architecture"]["input"] == [64, 64, 3] and card["architecture"]["camera_input"].startswith("colour")
    q = TerrainClassifier(tmp_path / "m" / "c-int8.tflite")
    assert q.channels == 3
    assert q.predict(np.zeros((100, 120, 3), np.uint8)).shape == (64, 64)
    with pytest.raises(ValueError, match="colour model"):
        q.predict(np.zeros((100, 120), np.uint8))
    assert evaluate(tmp_path / "data", tmp_path / "m" / "c-int8.tflite")["images"] == 2


def test_the_classifier_worker_hands_a_colour_model_colour_frames(tmp_path):
    """A colour model in the terrain worker: it says so at start-up (``channels`` 3), BGR frames go
    over whole and are classified; a grey frame gets an error answer naming the colour model, and
    the grey shipped model's worker still converts colour frames to grey."""
    from touchdownd.perception.worker import ClassifierWorker
    from touchdownd.records import Frame
    from touchdownd.train.classifier import build_unet

    net = build_unet(base=2, depth=1, size=64, channels=3)
    path = tmp_path / "colour-float.tflite"
    path.write_bytes(tf.lite.TFLiteConverter.from_keras_model(net).convert())
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 256, (96, 128, 3), dtype=np.uint8)
    with ClassifierWorker(str(path)) as w:
        assert w.info["channels"] == 3 and w.colour
        w.submit(Frame(1.0, 1, "h20t-wide", bgr))
        res = w.result(30.0)
        assert res is not None and res.error is None and res.site is not None and res.site.seq == 1
        w.submit(Frame(1.1, 2, "h20t-wide", bgr[..., 1].copy()))
        res = w.result(30.0)
        assert res is not None and res.error is not None and "colour model" in res.error
    from touchdownd.perception.classifier import GREY_MODEL

    with ClassifierWorker(str(GREY_MODEL)) as g:
        assert g.info["channels"] == 1 and not g.colour
        g.submit(Frame(1.0, 3, "h20t-wide", bgr))
        res = g.result(30.0)
        assert res is not None and res.error is None and res.site is not None
