"""The terrain classifier's figures on a data set's renders: a TFLite model's or the ceiling trees'.

``evaluate`` scores every image of a split (``touchdownd train evaluate``): pixel accuracy and
IoU of the unsafe class at 0.5, by the same ``_metrics`` as training. Beside both the network's
training (``train.classifier``) and the trees (``train.ceiling``), so neither imports the other.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from touchdownd.perception.classifier import TerrainClassifier
from touchdownd.train.ceiling import CeilingClassifier
from touchdownd.train.classifier import _metrics, load_split


def evaluate(
    data_dir: str | Path, model_path: str | Path | None = None, split: str = "val", limit: int | None = None,
    ceiling: str | Path | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Pixel accuracy and IoU(unsafe) at 0.5 of a TFLite model (``model_path``; None: the shipped
    one) or of the ceiling experiment's trees (``ceiling``) on a split's renders of ``data_dir``,
    every image whole (at the model's input size)."""
    clf: Any
    if ceiling is not None:
        clf = CeilingClassifier(ceiling, threads=2)
    else:
        clf = TerrainClassifier(model_path, threads=2)
    imgs, masks = load_split(data_dir, split, limit, clf.channels == 3)
    w, h = clf.input_size
    ps, ms = [], []
    for img, m in zip(imgs, masks, strict=True):
        ps.append(clf.predict(img))
        if m.shape != (h, w):
            m = cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
        ms.append(m)
    out = _metrics(np.stack(ps), np.stack(ms))
    name = str(ceiling) if ceiling is not None else str(clf.path)
    return {"model": name, "data": str(Path(data_dir).resolve()), "split": split, "images": len(imgs), **out}
