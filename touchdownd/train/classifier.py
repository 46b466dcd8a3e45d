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
set), a wall-clock budget. ``unsafe_weight`` weighs the unsafe pixels' loss
(a false safe is the costly error: the site rule turns a frame down on its
unsafe share). Every epoch ends with a checkpoint (``checkpoint``: the
model with its optimiser state, the best weights, the generator's state and
the history) and the validation curve (``*-curve.png`` beside the model:
matplotlib, the ``plot`` extra, checked before training starts): a stopped
run given the same command continues from its last epoch, with the
time it already spent counted against the budget; one made with other
settings is refused, naming them. Export: full-integer TFLite (uint8 input and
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

from touchdownd.plot import pyplot

# the validation curve is drawn with matplotlib: the plot extra, besides the train extra
CURVE_NEEDS = "drawing the training curve (MODEL-curve.png)"


def _tf() -> Any:
    try:
        import tensorflow as tf
    except ImportError as e:  # the optional extra
        raise RuntimeError("training needs TensorFlow: pip install -e '.[train]'") from e
    return tf


def load_split(
    data_dir: str | Path, split: str, limit: int | None = None, colour: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Images (N, H, W) uint8 grey, or (N, H, W, 3) BGR with ``colour`` (``NAME_colour.png``), and
    masks (N, H, W) bool (True safe) of one split of a rendered data set."""
    d = Path(data_dir) / split
    names = sorted(p for p in d.glob("*.png") if not p.name.endswith(("_mask.png", "_colour.png")))
    if limit is not None:
        names = names[:limit]
    if not names:
        raise FileNotFoundError(f"{d}: no images (render a data set with touchdownd terrain render)")
    imgs, masks = [], []
    for p in names:
        if colour:
            img = cv2.imread(str(p.with_name(p.stem + "_colour.png")), cv2.IMREAD_COLOR)
        else:
            img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        mask = cv2.imread(str(p.with_name(p.stem + "_mask.png")), cv2.IMREAD_GRAYSCALE)
        if img is None or mask is None:
            what = "colour image (render the set with --colour)" if colour else "image"
            raise ValueError(f"{p}: {what} or its mask unreadable")
        imgs.append(img)
        masks.append(mask >= 128)
    return np.stack(imgs), np.stack(masks)


def build_unet(base: int = 4, depth: int = 4, size: int | None = None, channels: int = 1) -> Any:
    """The U-Net (see the module docstring); ``size`` None builds it fully convolutional;
    ``channels`` 1 (grey) or 3 (BGR colour)."""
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

    inp = keras.Input((size, size, channels), name="grey" if channels == 1 else "bgr")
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
    n, h, w = imgs.shape[:3]
    idx = rng.integers(0, n, batch)
    ys, xs = rng.integers(0, h - crop + 1, batch), rng.integers(0, w - crop + 1, batch)
    x = np.empty((batch, crop, crop, 1 if imgs.ndim == 3 else imgs.shape[3]), np.float32)
    y = np.empty((batch, crop, crop, 2), np.float32)
    for k in range(batch):
        im = imgs[idx[k], ys[k] : ys[k] + crop, xs[k] : xs[k] + crop]
        m = masks[idx[k], ys[k] : ys[k] + crop, xs[k] : xs[k] + crop]
        if rng.random() < 0.5:
            im, m = im[:, ::-1], m[:, ::-1]
        if rng.random() < 0.5:
            im, m = im[::-1], m[::-1]
        if im.ndim == 2:
            x[k, ..., 0] = im / 255.0
        else:
            x[k] = im / 255.0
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


def _curve_png(path: Path, history: list[dict[str, float]]) -> None:
    """The training and validation loss (and the validation pixel accuracy) per epoch."""
    plt = pyplot(CURVE_NEEDS)

    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    ax.plot(ep, [h["loss"] for h in history], label="training loss")
    ax.plot(ep, [h["val_loss"] for h in history], label="validation loss")
    ax.set_xlabel("epoch")
    ax.set_ylabel("cross-entropy")
    if any("val_pixel_accuracy" in h for h in history):
        ax2 = ax.twinx()
        ax2.plot(ep, [h.get("val_pixel_accuracy", math.nan) for h in history], "g:", label="validation pixel accuracy")
        ax2.set_ylabel("pixel accuracy")
        ax2.legend(loc="upper right")
    ax.legend(loc="upper left")
    ax.set_title(path.stem)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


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
    unsafe_weight: float = 1.0,
    checkpoint: str | Path | None = None,
    colour: bool = False,
) -> dict[str, Any]:
    """Train, export (int8 + float TFLite) and write the model card; returns the card's figures.
    ``checkpoint``: the directory of the run's checkpoint (default: beside the model, ``.ckpt``);
    an existing one is continued (module docstring)."""
    if not (math.isfinite(unsafe_weight) and unsafe_weight > 0):
        raise ValueError(f"unsafe_weight {unsafe_weight!r}: expected a positive number")
    pyplot(CURVE_NEEDS)  # MissingExtra now, not after the first epoch
    tf = _tf()
    keras = tf.keras
    keras.utils.set_random_seed(seed)
    tf.config.experimental.enable_op_determinism()
    rng = np.random.default_rng(seed)
    tr_x, tr_y = load_split(data_dir, "train", limit, colour)
    va_x, va_y = load_split(data_dir, "val", None if limit is None else max(2, limit // 4), colour)
    channels = 3 if colour else 1
    crop = min(crop, tr_x.shape[1], tr_x.shape[2])
    out = Path(out_path)
    ckpt = Path(checkpoint) if checkpoint is not None else out.with_suffix(".ckpt")
    settings = {"data": str(Path(data_dir).resolve()), "seed": seed, "base": base, "depth": depth,
                "steps_per_epoch": steps_per_epoch, "batch": batch, "crop": crop, "learning_rate": learning_rate,
                "limit": limit, "unsafe_weight": unsafe_weight, "val_epoch_images": val_epoch_images,
                "colour": colour}  # fmt: skip
    resumed = _load_checkpoint(ckpt, settings)
    if resumed is not None:
        model = keras.models.load_model(ckpt / "last.keras")
    else:
        model = build_unet(base, depth, channels=channels)
        model.compile(optimizer=keras.optimizers.Adam(learning_rate), loss="categorical_crossentropy")
    # the per-epoch validation loss (early stopping) on an evenly spread subset; the card's
    # metrics use every validation image
    pick = np.linspace(0, len(va_x) - 1, min(len(va_x), val_epoch_images)).astype(int)
    va_in = (va_x[pick] if colour else va_x[pick][..., None]).astype(np.float32) / 255.0
    va_t = np.stack([va_y[pick], ~va_y[pick]], axis=-1).astype(np.float32)
    history: list[dict[str, float]] = []
    best = (math.inf, -1)
    best_weights = model.get_weights()
    spent = 0.0  # training time of the runs before this one (s)
    if resumed is not None:
        history, best, spent = resumed["history"], (resumed["best_loss"], resumed["best_epoch"]), resumed["train_s"]
        rng.bit_generator.state = resumed["rng"]
        with np.load(ckpt / "best.npz") as z:
            best_weights = [z[f"w{i}"] for i in range(len(z.files))]
        print(f"resuming {ckpt} after epoch {len(history)} ({spent:.0f} s spent)", flush=True)
    stopped = "epochs"
    t_run = time.perf_counter()
    for epoch in range(len(history), epochs):
        if history and len(history) - best[1] >= patience:
            stopped = f"early stop (no better validation loss for {patience} epochs)"
            break
        if spent + time.perf_counter() - t_run > budget_s:
            stopped = f"time budget {budget_s:g} s"
            break
        losses = []
        for _ in range(steps_per_epoch):
            x, y = _crops(tr_x, tr_y, rng, crop, batch)
            sw = np.where(y[..., 1] > 0.5, np.float32(unsafe_weight), np.float32(1.0))
            losses.append(float(model.train_on_batch(x, y, sample_weight=sw)))
        val_loss = float(model.evaluate(va_in, va_t, batch_size=4, verbose=0))
        val_acc = _metrics(model.predict(va_in, batch_size=4, verbose=0)[..., 0], va_y[pick])["pixel_accuracy"]
        history.append({"epoch": epoch + 1, "loss": round(float(np.mean(losses)), 5), "val_loss": round(val_loss, 5),
                        "val_pixel_accuracy": val_acc})  # fmt: skip
        print(f"epoch {epoch + 1}: loss {np.mean(losses):.4f} val_loss {val_loss:.4f} acc {val_acc:.4f}", flush=True)
        if val_loss < best[0]:
            best = (val_loss, epoch + 1)
            best_weights = model.get_weights()
        _save_checkpoint(ckpt, model, best_weights, settings, history, best, spent + time.perf_counter() - t_run, rng)
        out.parent.mkdir(parents=True, exist_ok=True)
        _curve_png(out.with_name(out.stem + "-curve.png"), history)
    model.set_weights(best_weights)
    train_s = spent + time.perf_counter() - t_run
    fixed = build_unet(base, depth, size, channels)
    fixed.set_weights(model.get_weights())
    out.parent.mkdir(parents=True, exist_ok=True)
    float_path = out.with_name(out.stem.replace("-int8", "") + "-float.tflite")
    conv = tf.lite.TFLiteConverter.from_keras_model(fixed)
    float_path.write_bytes(conv.convert())
    rep = tr_x[rng.permutation(len(tr_x))[: min(100, len(tr_x))]]
    if rep.shape[1:3] != (size, size):
        rep = np.stack([cv2.resize(r, (size, size), interpolation=cv2.INTER_AREA) for r in rep])

    def representative() -> Any:
        for r in rep:
            yield [(r[None] if colour else r[None, :, :, None]).astype(np.float32) / 255.0]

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
    va_r = va_x  # the classifier resizes as it does in flight (INTER_AREA)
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
            "input": [size, size, channels],
            "camera_input": "colour (BGR, 8 bit)" if colour else "grey (8 bit)",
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
            "unsafe_weight": unsafe_weight,
            "wall_s": round(train_s, 1),
            "resumed": resumed is not None,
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


def _load_checkpoint(ckpt: Path, settings: dict[str, Any]) -> dict[str, Any] | None:
    """The checkpoint's state to continue from, None when there is none; refused (ValueError,
    naming the settings) when it was made with other settings."""
    path = ckpt / "state.json"
    if not path.is_file():
        return None
    try:
        st = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"checkpoint {path}: unreadable ({e}); remove {ckpt} to start over") from e
    differ = [k for k in settings if st.get("settings", {}).get(k) != settings[k]]
    if differ:
        what = ", ".join(f"{k} {st.get('settings', {}).get(k)!r} (now {settings[k]!r})" for k in differ)
        raise ValueError(f"checkpoint {ckpt} was made with other settings: {what}; remove it or pass another")
    return st


def _save_checkpoint(
    ckpt: Path,
    model: Any,
    best_weights: list[np.ndarray],
    settings: dict[str, Any],
    history: list[dict[str, float]],
    best: tuple[float, int],
    train_s: float,
    rng: np.random.Generator,
) -> None:
    """Write the checkpoint, the state last (a run stopped while writing resumes from the one before)."""
    ckpt.mkdir(parents=True, exist_ok=True)
    model.save(ckpt / "last.keras")
    np.savez(ckpt / "best.npz", **{f"w{i}": w for i, w in enumerate(best_weights)})
    st = {"settings": settings, "history": history, "best_loss": best[0], "best_epoch": best[1],
          "train_s": train_s, "rng": rng.bit_generator.state}  # fmt: skip
    tmp = ckpt / "state.json.tmp"
    tmp.write_text(json.dumps(st, indent=1))
    tmp.replace(ckpt / "state.json")


def _write_card_md(path: Path, card: dict[str, Any]) -> None:
    v, t, a = card["validation"], card["training"], card["architecture"]
    data = card["data"] if isinstance(card["data"], dict) else {}
    lines = [
        f"# Model card: {card['model']}",
        "",
        f"Terrain classifier (appearance): a U-Net segmenting a 512x512 {a.get('camera_input', 'grey')} frame"
        " into safe / danger",
        "ground (SPEC.md §4.2). Trained on renders of a real airborne LiDAR survey; see `touchdownd",
        "train classifier` and docs/unmarked.md.",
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
