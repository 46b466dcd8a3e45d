"""``touchdownd train classifier DATA --out MODEL.tflite --seed S``: the terrain U-Net, trained and quantised.

The network is the source's U-Net (SPEC.md §4.2) in its Edge-TPU-friendly
form: ``depth`` encoder steps (two 3x3 convolutions + ReLU6, 2x2 max pool),
a bridge, ``depth`` decoder steps (a 2x2 stride-2 transposed convolution +
ReLU6, concatenation with the encoder's skip, two 3x3 convolutions + ReLU6),
a 1x1 convolution to two softmax classes (safe, danger). No batch
normalisation (the Edge TPU compiler cannot fold it everywhere), ReLU6 as the
fixed activation (bounded, so that int8 scales stay fine), transposed
convolutions for upsampling. ``base`` channels in the
first step, doubling per step (the source found its smallest net, 2-4 first
channels, as good as the large ones).

Inputs are grey images scaled once to [0, 1]. Training: Adam, categorical
cross-entropy, random 256x256 crops with flips from the 512x512 renders
(the net is fully convolutional; evaluated on whole 512x512 validation
images), early stopping on the validation loss (patience 15 epochs, the
source's; measured each epoch on 160 validation images spread through the
set), a wall-clock budget. Export: full-integer TFLite (uint8 input and
output, int8 weights and activations) calibrated on a representative set of
training images, plus the float TFLite for the agreement check, and a model
card (``MODEL.md`` beside the model) with the data, the split, the epochs,
the metrics and the exact command.
"""

from __future__ import annotations

import json
import math
import platform
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np


def _tf() -> Any:
    try:
        import tensorflow as tf
    except ImportError as e:  # the optional extra
        raise RuntimeError("training needs TensorFlow: pip install -e '.[train]'") from e
    return tf


def load_split(data_dir: str | Path, split: str, limit: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Images (N, H, W) uint8 and masks (N, H, W) bool (True safe) of one split of a rendered data set."""
    d = Path(data_dir) / split
    names = sorted(p for p in d.glob("*.png") if not p.name.endswith("_mask.png"))
    if limit is not None:
        names = names[:limit]
    if not names:
        raise FileNotFoundError(f"{d}: no images (render a data set with touchdownd terrain render)")
    imgs, masks = [], []
    for p in names:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        mask = cv2.imread(str(p.with_name(p.stem + "_mask.png")), cv2.IMREAD_GRAYSCALE)
        if img is None or mask is None:
            raise ValueError(f"{p}: image or its mask unreadable")
        imgs.append(img)
        masks.append(mask >= 128)
    return np.stack(imgs), np.stack(masks)


def build_unet(base: int = 4, depth: int = 4, size: int | None = None) -> Any:
    """The U-Net (see the module docstring); ``size`` None builds it fully convolutional."""
    tf = _tf()
    keras = tf.keras
    layers = keras.layers

    # He initialisation: without batch normalisation, Keras's default (Glorot) let the signal
    # fade through the ReLU stack and the first Autzen run sat at ln 2 (a constant 0.5) for 10 epochs
    init = "he_normal"

    # ReLU6 everywhere, the transposed convolutions included: int8 export gives a CONCATENATION's
    # inputs one shared scale, and with a linear upsampling (outputs in about [-14, 12] on the
    # Autzen renders) that scale left the skip features (mostly < 0.1) a level or two; the first
    # model's int8 export agreed with its float one on only 56 % of the validation pixels
    act = "relu6"

    def block(x: Any, f: int, name: str) -> Any:
        x = layers.Conv2D(f, 3, padding="same", activation=act, kernel_initializer=init, name=f"{name}_conv1")(x)
        return layers.Conv2D(f, 3, padding="same", activation=act, kernel_initializer=init, name=f"{name}_conv2")(x)

    inp = keras.Input((size, size, 1), name="grey")
    x = layers.Rescaling(2.0, offset=-1.0, name="centre")(inp)  # [0, 1] -> [-1, 1]: zero-mean input
    skips = []
    for i in range(depth):
        x = block(x, base * 2**i, f"enc{i}")
        skips.append(x)
        x = layers.MaxPooling2D(2, name=f"enc{i}_pool")(x)
    x = block(x, base * 2**depth, "bridge")
    for i in reversed(range(depth)):
        x = layers.Conv2DTranspose(
            base * 2**i, 2, strides=2, padding="same", activation=act, kernel_initializer=init, name=f"dec{i}_up"
        )(x)
        x = layers.Concatenate(name=f"dec{i}_cat")([x, skips[i]])
        x = block(x, base * 2**i, f"dec{i}")
    out = layers.Conv2D(2, 1, activation="softmax", name="classes")(x)
    return keras.Model(inp, out, name=f"terrain_unet_b{base}_d{depth}")


def _crops(
    imgs: np.ndarray, masks: np.ndarray, rng: np.random.Generator, crop: int, batch: int
) -> tuple[np.ndarray, np.ndarray]:
    n, h, w = imgs.shape
    idx = rng.integers(0, n, batch)
    ys, xs = rng.integers(0, h - crop + 1, batch), rng.integers(0, w - crop + 1, batch)
    x = np.empty((batch, crop, crop, 1), np.float32)
    y = np.empty((batch, crop, crop, 2), np.float32)
    for k in range(batch):
        im = imgs[idx[k], ys[k] : ys[k] + crop, xs[k] : xs[k] + crop]
        m = masks[idx[k], ys[k] : ys[k] + crop, xs[k] : xs[k] + crop]
        if rng.random() < 0.5:
            im, m = im[:, ::-1], m[:, ::-1]
        if rng.random() < 0.5:
            im, m = im[::-1], m[::-1]
        x[k, ..., 0] = im / 255.0
        y[k, ..., 0] = m
        y[k, ..., 1] = ~m
    return x, y


def _metrics(p_safe: np.ndarray, masks: np.ndarray) -> dict[str, float]:
    """Pixel accuracy and IoU of the unsafe class at 0.5."""
    pred_unsafe = p_safe < 0.5
    true_unsafe = ~masks
    inter = float(np.logical_and(pred_unsafe, true_unsafe).sum())
    union = float(np.logical_or(pred_unsafe, true_unsafe).sum())
    return {
        "pixel_accuracy": round(float((pred_unsafe == true_unsafe).mean()), 4),
        "iou_unsafe": round(inter / union, 4) if union else 1.0,
        "unsafe_fraction_true": round(float(true_unsafe.mean()), 4),
    }


def train_classifier(
    data_dir: str | Path,
    out_path: str | Path,
    seed: int = 0,
    base: int = 4,
    depth: int = 4,
    epochs: int = 100,
    steps_per_epoch: int = 50,
    batch: int = 8,
    crop: int = 256,
    patience: int = 15,
    budget_s: float = 3000.0,
    learning_rate: float = 5e-4,
    limit: int | None = None,
    size: int = 512,
    command: str | None = None,
    val_epoch_images: int = 160,
) -> dict[str, Any]:
    """Train, export (int8 + float TFLite) and write the model card; returns the card's figures."""
    tf = _tf()
    keras = tf.keras
    keras.utils.set_random_seed(seed)
    tf.config.experimental.enable_op_determinism()
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    tr_x, tr_y = load_split(data_dir, "train", limit)
    va_x, va_y = load_split(data_dir, "val", None if limit is None else max(2, limit // 4))
    crop = min(crop, tr_x.shape[1], tr_x.shape[2])
    model = build_unet(base, depth)
    model.compile(optimizer=keras.optimizers.Adam(learning_rate), loss="categorical_crossentropy")
    # the per-epoch validation loss (early stopping) on an evenly spread subset; the card's
    # metrics use every validation image
    pick = np.linspace(0, len(va_x) - 1, min(len(va_x), val_epoch_images)).astype(int)
    va_in = va_x[pick][..., None].astype(np.float32) / 255.0
    va_t = np.stack([va_y[pick], ~va_y[pick]], axis=-1).astype(np.float32)
    history: list[dict[str, float]] = []
    best = (math.inf, -1)
    best_weights = model.get_weights()
    stopped = "epochs"
    for epoch in range(epochs):
        losses = []
        for _ in range(steps_per_epoch):
            x, y = _crops(tr_x, tr_y, rng, crop, batch)
            losses.append(float(model.train_on_batch(x, y)))
        val_loss = float(model.evaluate(va_in, va_t, batch_size=4, verbose=0))
        history.append({"epoch": epoch + 1, "loss": round(float(np.mean(losses)), 5), "val_loss": round(val_loss, 5)})
        print(f"epoch {epoch + 1}: loss {np.mean(losses):.4f} val_loss {val_loss:.4f}", flush=True)
        if val_loss < best[0]:
            best = (val_loss, epoch + 1)
            best_weights = model.get_weights()
        elif epoch + 1 - best[1] >= patience:
            stopped = f"early stop (no better validation loss for {patience} epochs)"
            break
        if time.perf_counter() - t0 > budget_s:
            stopped = f"time budget {budget_s:g} s"
            break
    model.set_weights(best_weights)
    train_s = time.perf_counter() - t0
    fixed = build_unet(base, depth, size)
    fixed.set_weights(model.get_weights())
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    float_path = out.with_name(out.stem.replace("-int8", "") + "-float.tflite")
    conv = tf.lite.TFLiteConverter.from_keras_model(fixed)
    float_path.write_bytes(conv.convert())
    rep = tr_x[rng.permutation(len(tr_x))[: min(100, len(tr_x))]]
    if rep.shape[1:] != (size, size):
        rep = np.stack([cv2.resize(r, (size, size), interpolation=cv2.INTER_AREA) for r in rep])

    def representative() -> Any:
        for r in rep:
            yield [r[None, :, :, None].astype(np.float32) / 255.0]

    conv = tf.lite.TFLiteConverter.from_keras_model(fixed)
    conv.optimizations = [tf.lite.Optimize.DEFAULT]
    conv.representative_dataset = representative
    conv.target_spec.supported_ops = [tf.lite.OpsSet.TFLITE_BUILTINS_INT8]
    conv.inference_input_type = tf.uint8
    conv.inference_output_type = tf.uint8
    out.write_bytes(conv.convert())
    # the exported models on the validation images, through the runtime the daemon uses
    from touchdownd.perception.classifier import TerrainClassifier

    q, f = TerrainClassifier(out), TerrainClassifier(float_path)
    va_r = va_x if va_x.shape[1:] == (size, size) else np.stack([cv2.resize(v, (size, size)) for v in va_x])
    va_m = (
        va_y
        if va_y.shape[1:] == (size, size)
        else np.stack([cv2.resize(v.astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST) > 0 for v in va_y])
    )
    pq = np.stack([q.predict(v) for v in va_r])
    pf = np.stack([f.predict(v) for v in va_r])
    card = {
        "model": out.name,
        "float_model": float_path.name,
        "bytes": out.stat().st_size,
        "architecture": {
            "base_channels": base,
            "depth": depth,
            "input": [size, size, 1],
            "params": fixed.count_params(),
        },
        "data": json.loads((Path(data_dir) / "summary.json").read_text())
        if (Path(data_dir) / "summary.json").is_file()
        else str(data_dir),
        "train_images": int(len(tr_x)),
        "val_images": int(len(va_x)),
        "training": {
            "seed": seed,
            "epochs_run": len(history),
            "best_epoch": best[1],
            "stopped": stopped,
            "steps_per_epoch": steps_per_epoch,
            "batch": batch,
            "crop_px": crop,
            "learning_rate": learning_rate,
            "wall_s": round(train_s, 1),
            "history": history,
        },
        "validation": {"int8": _metrics(pq, va_m), "float": _metrics(pf, va_m)},
        "int8_vs_float": {
            "pixel_agreement_at_0.5": round(float(((pq >= 0.5) == (pf >= 0.5)).mean()), 4),
            "mean_abs_prob_diff": round(float(np.abs(pq - pf).mean()), 4),
        },
        "environment": {"python": sys.version.split()[0], "tensorflow": tf.__version__, "machine": platform.machine()},
        "command": command,
    }
    out.with_suffix(".json").write_text(json.dumps(card, indent=1) + "\n")
    _write_card_md(out.with_name("MODEL.md") if out.parent.name == "models" else out.with_suffix(".md"), card)
    return card


def _write_card_md(path: Path, card: dict[str, Any]) -> None:
    v, t, a = card["validation"], card["training"], card["architecture"]
    data = card["data"] if isinstance(card["data"], dict) else {}
    lines = [
        f"# Model card: {card['model']}",
        "",
        "Terrain classifier (appearance): a U-Net segmenting a 512x512 grey frame into safe / danger",
        "ground (SPEC.md §4.2). Trained on renders of a real airborne LiDAR survey; see `touchdownd",
        'train classifier` and README "Unmarked ground".',
        "",
        f"* **Command**: `{card['command']}`",
        f"* **Architecture**: {a['depth']} encoder/decoder steps, {a['base_channels']} first channels,"
        f" {a['params']:,} parameters, ReLU6, transposed-convolution upsampling, no batch norm;"
        f" full-integer TFLite (uint8 in/out), {card['bytes']:,} bytes.",
        f"* **Data**: {card['train_images']} training and {card['val_images']} validation renders"
        f" ({data.get('camera', '?')} camera, 512x512), split by {data.get('split', {}).get('block_m', '?')} m"
        " spatial blocks of the survey (never by image).",
        "  Survey: Autzen Stadium 2010 airborne LiDAR and orthophoto, Watershed Sciences, Inc., via the PDAL",
        "  project, CC BY 4.0 (the withheld south-east quarter never seen).",
        f"* **Training**: seed {t['seed']}, {t['epochs_run']} epochs of {t['steps_per_epoch']} steps"
        f" (batch {t['batch']}, {t['crop_px']} px crops), best epoch {t['best_epoch']}, stopped by {t['stopped']},"
        f" {t['wall_s']} s.",
        f"* **Validation (pixels, at 0.5)**: int8 accuracy {v['int8']['pixel_accuracy']}, IoU(unsafe)"
        f" {v['int8']['iou_unsafe']}; float accuracy {v['float']['pixel_accuracy']}, IoU(unsafe)"
        f" {v['float']['iou_unsafe']}.",
        f"* **int8 vs float**: {card['int8_vs_float']['pixel_agreement_at_0.5']} of validation pixels agree"
        f" at 0.5; mean |p_int8 - p_float| {card['int8_vs_float']['mean_abs_prob_diff']}.",
        f"* **Environment**: Python {card['environment']['python']}, TensorFlow {card['environment']['tensorflow']},"
        f" {card['environment']['machine']}.",
        "",
    ]
    path.write_text("\n".join(lines))
