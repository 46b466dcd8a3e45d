"""``touchdownd classify``: what the terrain classifier sees, drawn over the frames.

Safe ground tinted green, danger red (after the post-processing: E1 blur,
E2 history, 0.6/0.4 thresholds), the central region's square in white when
it is safe in that frame and in red when not, and the running site verdict
(fraction of safe frames) written in the corner. A video gives a video
(``--out`` .mp4, else ``<input>-classified.mp4``); a directory of images
gives PNGs (``--out`` directory, else ``<input>-classified/``), in name
order, the history running over them as over a clip.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from touchdownd.perception.classifier import (
    FrameDecider,
    PostProcessing,
    TerrainClassifier,
    central_region,
    site_safe,
)

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


def draw_overlay(
    gray: np.ndarray, safe: np.ndarray, region_ok: bool, verdict: tuple[bool, float], pp: PostProcessing
) -> np.ndarray:
    """BGR overlay at the frame's own size; ``safe`` at the model's size."""
    h, w = gray.shape
    mask = cv2.resize(safe.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    bgr = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR).astype(np.float32)
    tint = np.where(mask[..., None], np.array([0, 200, 0], np.float32), np.array([0, 0, 220], np.float32))
    out = (0.65 * bgr + 0.35 * tint).astype(np.uint8)
    rs, cs = central_region(safe.shape, pp.region_px)
    sy, sx = h / safe.shape[0], w / safe.shape[1]
    cv2.rectangle(
        out,
        (int(cs.start * sx), int(rs.start * sy)),
        (int(cs.stop * sx), int(rs.stop * sy)),
        (255, 255, 255) if region_ok else (0, 0, 255),
        2,
    )
    text = f"site {'SAFE' if verdict[0] else 'UNSAFE'} {verdict[1]:.2f}"
    cv2.putText(out, text, (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
    return out


def _frames(path: Path) -> Iterator[tuple[str, np.ndarray]]:
    if path.is_dir():
        names = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and not p.stem.endswith("_mask"))
        if not names:
            raise ValueError(f"{path}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        for p in names:
            img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise ValueError(f"{p}: not an image OpenCV can read")
            yield p.stem, img
        return
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ValueError(f"{path}: not a video OpenCV can open")
    n = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            yield f"{n:06d}", cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
            n += 1
    finally:
        cap.release()
    if n == 0:
        raise ValueError(f"{path}: the video has no frames")


def classify_path(input_path: str, out: str | None, model: str | None = None, edgetpu: bool = False) -> dict[str, Any]:
    """Classify every frame of a video or an image folder and write the overlay; returns a summary."""
    src = Path(input_path)
    if not src.exists():
        raise FileNotFoundError(f"{src}: no such video or directory")
    clf = TerrainClassifier(model, edgetpu=edgetpu)
    pp = PostProcessing()
    decide = FrameDecider(pp)
    flags: list[bool] = []
    writer: Any = None
    if src.is_dir():
        dst = Path(out) if out else src.with_name(src.name + "-classified")
        dst.mkdir(parents=True, exist_ok=True)
    else:
        dst = Path(out) if out else src.with_name(src.stem + "-classified.mp4")
    for name, gray in _frames(src):
        ok, _, safe = decide(clf.predict(gray))
        flags.append(ok)
        img = draw_overlay(gray, safe, ok, site_safe(flags, pp), pp)
        if src.is_dir():
            cv2.imwrite(str(dst / f"{name}.png"), img)
        else:
            if writer is None:
                writer = cv2.VideoWriter(str(dst), cv2.VideoWriter_fourcc(*"mp4v"), 15.0, (img.shape[1], img.shape[0]))
            writer.write(img)
    if writer is not None:
        writer.release()
    verdict, frac = site_safe(flags, pp)
    return {
        "input": str(src.resolve()),
        "out": str(dst.resolve()),
        "frames": len(flags),
        "safe_frames": int(sum(flags)),
        "site_safe": verdict,
        "safe_frame_fraction": round(frac, 3),
        "model": str(clf.path),
        "runtime": clf.runtime,
        "device": clf.device,
    }
