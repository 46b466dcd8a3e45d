"""``touchdownd train ceiling DATA --out MODEL.txt``: what the renders' pixels allow (issue 29, item 1).

A strong non-neural per-pixel model fitted to the same renders, labels and
spatial split the U-Net learns from (``touchdownd terrain render``): gradient
boosted trees (LightGBM, in the ``train`` extra only) on hand-made multi-scale
features of each pixel. Its validation pixel accuracy, and its site accuracy
through the same approach clips and decision rule (``touchdownd bench terrain
--ceiling MODEL.txt``), are the evidence of what these inputs allow: if the
trees cannot reach a target, no small network is likely to either.

Features per pixel (``FEATURES``; the grey image scaled to [0, 1]): the grey
value; for each radius in ``RADII_PX`` the local mean and standard deviation
(box windows of side ``2 r + 1``) and the mean gradient magnitude (texture
energy); for each sigma in ``SIGMAS_PX`` the magnitude of the Gaussian
derivative and the Laplacian of Gaussian; the local mean's contrast against
the wide mean (a bright patch in darker surroundings: a roof). No image
position: the U-Net is fully convolutional and sees none either.

Training pixels: ``per_image`` random pixels from each training render (the
same random draw for a seed); validation: every ``VAL_STRIDE``-th pixel of
every validation render, so that the figure covers whole images. The model is
LightGBM's text format; a JSON card beside it holds the data, the command, the
parameters and the figures.

**Grey or colour** (item 2), from straight above: ``nadir_ceiling`` fits the
same trees on the terrain model's own grid (its cells, the orthophoto sampled
onto them as the model's grey is), once on the grey features and once with
colour ones added (``COLOUR_FEATURES``: the chroma, R - G and B - G, and
saturation, each also as local means), against the model's labels, on the
same spatial split (``split.json`` of a rendered data set). The difference is
what colour adds over grey at the orthophoto's own resolution, before any
camera.

Units: pixels; probabilities of safe ground in [0, 1].
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from touchdownd.train.classifier import _metrics, load_split

RADII_PX = (2, 4, 8, 16, 32, 64, 128)
SIGMAS_PX = (1.0, 2.0, 4.0, 8.0)
VAL_STRIDE = 4


def _names() -> list[str]:
    out = ["grey"]
    for r in RADII_PX:
        out += [f"mean_r{r}", f"std_r{r}", f"grad_r{r}"]
    for s in SIGMAS_PX:
        out += [f"dog_s{s:g}", f"log_s{s:g}"]
    out.append("contrast_r4_r32")
    return out


FEATURES = tuple(_names())


def features(grey: np.ndarray) -> np.ndarray:
    """(H, W, len(FEATURES)) float32 features of a uint8 grey image (module docstring)."""
    if grey.ndim != 2 or grey.dtype != np.uint8:
        raise ValueError(f"features: expected a 2-D uint8 grey image, got {grey.dtype} {grey.shape}")
    g = grey.astype(np.float32) / 255.0
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    grad = cv2.magnitude(gx, gy)
    planes = [g]
    means = {}
    for r in RADII_PX:
        k = (2 * r + 1, 2 * r + 1)
        m = cv2.blur(g, k, borderType=cv2.BORDER_REFLECT)
        m2 = cv2.blur(g * g, k, borderType=cv2.BORDER_REFLECT)
        means[r] = m
        planes += [m, np.sqrt(np.maximum(m2 - m * m, 0.0)), cv2.blur(grad, k, borderType=cv2.BORDER_REFLECT)]
    for s in SIGMAS_PX:
        b = cv2.GaussianBlur(g, (0, 0), s)
        bx = cv2.Sobel(b, cv2.CV_32F, 1, 0, ksize=3)
        by = cv2.Sobel(b, cv2.CV_32F, 0, 1, ksize=3)
        planes += [cv2.magnitude(bx, by) * s, cv2.Laplacian(b, cv2.CV_32F) * s * s]
    planes.append(means[4] - means[32])
    return np.stack(planes, axis=-1)


COLOUR_RADII_PX = (2, 8)
COLOUR_FEATURES = tuple(
    [n for base in ("rg", "bg", "sat") for n in (base, *(f"{base}_mean_r{r}" for r in COLOUR_RADII_PX))]
)


def colour_features(bgr01: np.ndarray) -> np.ndarray:
    """(H, W, len(COLOUR_FEATURES)) float32 colour features of a float32 BGR image in [0, 1]."""
    b, g, r = (bgr01[..., i] for i in range(3))
    mx, mn = np.maximum(np.maximum(r, g), b), np.minimum(np.minimum(r, g), b)
    sat = np.where(mx > 1e-3, (mx - mn) / np.maximum(mx, 1e-3), 0.0).astype(np.float32)
    planes = []
    for plane in (r - g, b - g, sat):
        planes.append(plane)
        planes += [cv2.blur(plane, (2 * k + 1, 2 * k + 1), borderType=cv2.BORDER_REFLECT) for k in COLOUR_RADII_PX]
    return np.stack(planes, axis=-1).astype(np.float32)


def _lgb() -> Any:
    try:
        import lightgbm
    except ImportError as e:  # the optional extra
        raise RuntimeError("the ceiling experiment needs LightGBM: pip install -e '.[train]'") from e
    return lightgbm


class CeilingClassifier:
    """The fitted trees as a terrain classifier (``predict`` like ``TerrainClassifier``'s: a 512 x 512
    uint8 grey frame in, P(safe) per pixel out), for ``touchdownd bench terrain --ceiling``.
    ``stride`` > 1 predicts every ``stride``-th pixel (the features still from the whole frame)
    and fills in between bilinearly: the trees are slow (hundreds of trees per pixel)."""

    def __init__(self, model_path: str | Path, threads: int = 1, stride: int = 1) -> None:
        lgb = _lgb()
        self.path = Path(model_path)
        if not self.path.is_file():
            raise FileNotFoundError(f"ceiling model {self.path}: no such file (touchdownd train ceiling)")
        self.booster = lgb.Booster(model_file=str(self.path))
        n = self.booster.num_feature()
        if n == len(FEATURES):
            self.channels = 1  # grey frames, as a grey TerrainClassifier's
        elif n == len(FEATURES) + len(COLOUR_FEATURES):
            self.channels = 3  # BGR frames (train ceiling --colour), as a colour TerrainClassifier's
        else:
            raise ValueError(
                f"ceiling model {self.path}: {n} features, expected {len(FEATURES)} (grey)"
                f" or {len(FEATURES) + len(COLOUR_FEATURES)} (colour)"
            )
        if stride < 1:
            raise ValueError(f"stride {stride}: expected 1 or more")
        self.threads, self.stride = threads, stride
        self.input_size = (512, 512)
        self.runtime, self.device = "lightgbm", "cpu"

    def predict(self, frame: np.ndarray) -> np.ndarray:
        """P(safe) (H, W) float32 of a uint8 frame (grey; BGR for a colour model), resized to
        ``input_size`` first. A colour model's grey features come from the frame's own grey
        (OpenCV's BGR to grey, as the orthophoto's grey was made)."""
        if self.channels == 3 and (frame.ndim != 3 or frame.shape[2] != 3):
            raise ValueError(f"ceiling model {self.path}: a colour model, given a frame of shape {frame.shape}")
        img = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        if (img.shape[1], img.shape[0]) != self.input_size:
            img = cv2.resize(img, self.input_size, interpolation=cv2.INTER_AREA)
        f = features(img)
        if self.channels == 3:
            bgr = frame
            if (bgr.shape[1], bgr.shape[0]) != self.input_size:
                bgr = cv2.resize(bgr, self.input_size, interpolation=cv2.INTER_AREA)
            f = np.concatenate([f, colour_features(bgr.astype(np.float32) / 255.0)], axis=-1)
        f = f[:: self.stride, :: self.stride]
        p = self.booster.predict(f.reshape(-1, f.shape[-1]), num_threads=self.threads).reshape(f.shape[:2])
        if self.stride > 1:
            p = cv2.resize(p, self.input_size, interpolation=cv2.INTER_LINEAR)
        return p.astype(np.float32)


def _pixel_scores(p: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """The network's pixel figures (``train.classifier._metrics``) and the share of pixels called
    safe that are not."""
    m = _metrics(p, truth)
    return {
        "pixel_accuracy": m["pixel_accuracy"],
        "iou_unsafe": m["iou_unsafe"],
        "false_safe_share": round(float(((p >= 0.5) & ~truth).mean()), 4),
    }


def train_ceiling(
    data_dir: str | Path,
    out: str | Path,
    seed: int = 0,
    per_image: int = 1500,
    rounds: int = 400,
    leaves: int = 63,
    train_limit: int | None = None,
    val_limit: int | None = None,
    threads: int = 2,
    colour: bool = False,
) -> dict[str, Any]:
    """Fit the trees on ``data_dir``'s training renders and score them on its validation renders
    (module docstring); ``colour``: the colour features (``COLOUR_FEATURES``, from the renders'
    ``NAME_colour.png``) beside the grey ones. Writes ``out`` (LightGBM text) and ``out`` +
    ``.json`` (the card), and returns the card."""
    lgb = _lgb()
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    names = list(FEATURES) + (list(COLOUR_FEATURES) if colour else [])

    def frame_features(data: str | Path, split: str, limit: int | None) -> Any:
        imgs, masks = load_split(data, split, limit)
        cols = load_split(data, split, limit, colour=True)[0] if colour else [None] * len(imgs)
        for img, col, mask in zip(imgs, cols, masks, strict=True):
            f = features(img)
            if col is not None:
                f = np.concatenate([f, colour_features(col.astype(np.float32) / 255.0)], axis=-1)
            yield f, mask

    xs, ys = [], []
    n_train = 0
    for f3, mask in frame_features(data_dir, "train", train_limit):
        n_train += 1
        f = f3.reshape(-1, len(names))
        pick = rng.choice(f.shape[0], min(per_image, f.shape[0]), replace=False)
        xs.append(f[pick])
        ys.append(mask.reshape(-1)[pick])
    x, y = np.concatenate(xs), np.concatenate(ys).astype(np.int8)
    n_pixels = len(y)
    del xs, ys
    booster = _fit(lgb, x, y, names, seed, rounds, leaves, threads)
    fit_s = time.perf_counter() - t0
    train_p = booster.predict(x, num_threads=threads)
    train_scores = _pixel_scores(train_p, y.astype(bool))
    del x, y, train_p
    ps, ts = [], []
    for f3, mask in frame_features(data_dir, "val", val_limit):
        f = f3[::VAL_STRIDE, ::VAL_STRIDE].reshape(-1, len(names))
        ps.append(booster.predict(f, num_threads=threads))
        ts.append(mask[::VAL_STRIDE, ::VAL_STRIDE].reshape(-1))
    val_scores = _pixel_scores(np.concatenate(ps), np.concatenate(ts))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    booster.save_model(str(out))
    gain = booster.feature_importance("gain")
    top = sorted(zip(names, gain.tolist(), strict=True), key=lambda a: -a[1])[:8]
    card = {
        "model": out.name,
        "data": str(Path(data_dir).resolve()),
        "train_images": n_train,
        "val_images": len(ps),
        "train_pixels": n_pixels,
        "val_stride": VAL_STRIDE,
        "colour": colour,
        "features": names,
        "params": {"rounds": rounds, "leaves": leaves, "per_image": per_image, "seed": seed},
        "train_sampled": train_scores,
        "val": val_scores,
        "val_safe_share": round(float(np.concatenate(ts).mean()), 4),
        "top_features_by_gain": [[n, round(v / max(float(gain.sum()), 1e-9), 3)] for n, v in top],
        "fit_s": round(fit_s, 1),
        "total_s": round(time.perf_counter() - t0, 1),
        "lightgbm": lgb.__version__,
    }
    out.with_suffix(out.suffix + ".json").write_text(json.dumps(card, indent=1) + "\n")
    return card


def _fit(lgb: Any, x: np.ndarray, y: np.ndarray, names: list[str], seed: int, rounds: int, leaves: int,
         threads: int) -> Any:  # fmt: skip
    params = {
        "objective": "binary",
        "learning_rate": 0.08,
        "num_leaves": leaves,
        "min_data_in_leaf": 200,
        "feature_fraction": 0.9,
        "bagging_fraction": 0.8,
        "bagging_freq": 1,
        "seed": seed,
        "num_threads": threads,
        "verbose": -1,
    }
    return lgb.train(params, lgb.Dataset(x, y, feature_name=names), num_boost_round=rounds)


def nadir_ceiling(
    terrain_dir: str | Path,
    ortho: str | Path,
    ortho_world: str | Path,
    split_of: str | Path,
    seed: int = 0,
    train_cells: int = 1_500_000,
    rounds: int = 300,
    leaves: int = 63,
    threads: int = 2,
) -> dict[str, Any]:
    """Grey against colour from straight above (module docstring): the trees fitted on
    ``train_cells`` random valid training cells of the terrain model in ``terrain_dir``, once with
    the grey features, once with the colour ones too; scored on every 4th valid validation cell
    (rows and columns) by the split of the data set ``split_of``. Returns the figures (JSON)."""
    from touchdownd.terrain.dataset import val_blocks
    from touchdownd.terrain.model import TerrainModel
    from touchdownd.terrain.survey import read_orthophoto

    lgb = _lgb()
    t0 = time.perf_counter()
    model = TerrainModel.load(terrain_dir)
    h, w = model.shape
    geo = read_orthophoto(ortho, ortho_world)
    if geo.colour is None:
        raise ValueError(f"{ortho}: a grey image; the comparison needs the colour orthophoto")
    bgr = geo.colour
    cc, rr = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    oc, orow = geo.pixel_of(*model.crs_of(cc, rr))
    del cc, rr
    colour = cv2.remap(bgr.astype(np.float32) / 255.0, oc.astype(np.float32), orow.astype(np.float32),
                       cv2.INTER_LINEAR, borderValue=0.0)  # fmt: skip
    del oc, orow, bgr
    grey = np.round(np.clip(model.grey, 0.0, 1.0) * 255).astype(np.uint8)
    fg = features(grey)
    fc = colour_features(colour)
    del colour
    val = val_blocks(str(split_of), model)  # the data set's validation blocks, as the benches read them
    valid = model.valid  # water inside it is labelled ground (unsafe)
    truth = model.safe
    rng = np.random.default_rng(seed)
    tr = np.flatnonzero((valid & ~val).ravel())
    tr = rng.choice(tr, min(train_cells, tr.size), replace=False)
    sub = np.zeros((h, w), bool)
    sub[::4, ::4] = True
    va = np.flatnonzero((valid & val & sub).ravel())
    y_tr, y_va = truth.ravel()[tr].astype(np.int8), truth.ravel()[va]
    out: dict[str, Any] = {
        "bench": "ceiling-nadir",
        "terrain": str(Path(terrain_dir).resolve()),
        "ortho": str(ortho),
        "split_of": str(Path(split_of).resolve()),
        "resolution_m": model.resolution_m,
        "train_cells": int(tr.size),
        "val_cells": int(va.size),
        "val_safe_share": round(float(y_va.mean()), 4),
        "params": {"rounds": rounds, "leaves": leaves, "seed": seed},
    }
    for name, planes, names in (
        ("grey", (fg,), list(FEATURES)),
        ("colour", (fg, fc), list(FEATURES) + list(COLOUR_FEATURES)),
    ):
        flat = [p.reshape(-1, p.shape[-1]) for p in planes]
        x_tr = np.concatenate([f[tr] for f in flat], axis=1)
        x_va = np.concatenate([f[va] for f in flat], axis=1)
        t1 = time.perf_counter()
        booster = _fit(lgb, x_tr, y_tr, names, seed, rounds, leaves, threads)
        out[name] = {
            "train": _pixel_scores(booster.predict(x_tr, num_threads=threads), y_tr.astype(bool)),
            "val": _pixel_scores(booster.predict(x_va, num_threads=threads), y_va),
            "features": len(names),
            "fit_s": round(time.perf_counter() - t1, 1),
        }
        del x_tr, x_va
    out["total_s"] = round(time.perf_counter() - t0, 1)
    out["lightgbm"] = lgb.__version__
    return out
