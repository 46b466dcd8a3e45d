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

import math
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
from touchdownd.perception.geometric import centre_median
from touchdownd.records import GeometricVerdict

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


def tint_safe(gray: np.ndarray, safe: np.ndarray) -> np.ndarray:
    """BGR of a grey frame with ``safe`` (any size, resized to the frame's) tinted green, the rest red."""
    h, w = gray.shape
    mask = cv2.resize(safe.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    bgr = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR).astype(np.float32)
    tint = np.where(mask[..., None], np.array([0, 200, 0], np.float32), np.array([0, 0, 220], np.float32))
    return (0.65 * bgr + 0.35 * tint).astype(np.uint8)


def draw_overlay(
    gray: np.ndarray, safe: np.ndarray, region_ok: bool, verdict: tuple[bool, float], pp: PostProcessing
) -> np.ndarray:
    """BGR overlay at the frame's own size; ``safe`` at the model's size."""
    h, w = gray.shape
    out = tint_safe(gray, safe)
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


# ------------------------------------------------------------------ geometric
def draw_geometric(
    first: np.ndarray, drop_m: np.ndarray, mask: np.ndarray, verdict: GeometricVerdict, span_m: float = 0.3
) -> np.ndarray:
    """The geometric check's view of one pair, BGR, two panels side by side at the pair's size:
    the first image with the level mask tinted green (the rest red) and the placed circles (the
    contact or footprint circle white when the frame is safe, red when not; the propeller disc
    yellow), and the height map: the drop against the seed, +-``span_m`` (m) from blue (higher
    ground) to red (lower), black without depth."""
    left = tint_safe(first, mask)
    seed = centre_median(drop_m)  # the flood fill's seed pixels, as the decider picks them
    seed = seed if math.isfinite(seed) else 0.0
    rel = np.clip((drop_m - seed) / span_m, -1.0, 1.0)  # + : lower ground (larger drop)
    level = np.nan_to_num((rel + 1.0) * 127.5, nan=0.0).astype(np.uint8)
    right = cv2.applyColorMap(level, cv2.COLORMAP_JET)
    right[~np.isfinite(drop_m)] = 0
    centre = (int(round(verdict.centre_px[0])), int(round(verdict.centre_px[1])))
    for img in (left, right):
        if verdict.outer_radius_px > verdict.radius_px:
            cv2.circle(img, centre, int(round(verdict.outer_radius_px)), (0, 255, 255), 1, cv2.LINE_AA)
        cv2.circle(
            img, centre, max(1, int(round(verdict.radius_px))), (255, 255, 255) if verdict.safe else (0, 0, 255), 2
        )
    alt = f"{verdict.altitude_m:.2f} m" if np.isfinite(verdict.altitude_m) else "no depth"
    text = f"{'SAFE' if verdict.safe else 'UNSAFE'} {alt}"
    cv2.putText(left, text, (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
    return np.hstack([left, right])


def classify_pairs(
    input_dir: str,
    stereo_camera: str,
    out: str | None = None,
    gravity: tuple[float, float, float] = (0.0, 0.0, 1.0),
    model: str | None = None,
) -> dict[str, Any]:
    """``touchdownd classify-stereo``: each rectified pair of ``input_dir`` (``NAME_first.png`` and
    ``NAME_second.png``, grey, the stereo camera's resolution or any one size; name order, the
    filters running over them as over a descent) through the stereo depth and the geometric
    check, drawn beside the appearance classifier's overlay of the first image. ``gravity`` its
    direction in the first imager's camera frame (default: a camera looking straight down)."""
    from touchdownd.config import load_config
    from touchdownd.perception.geometric import GeometricCheck

    src = Path(input_dir)
    firsts = sorted(src.glob("*_first.png")) if src.is_dir() else []
    if not firsts:
        raise ValueError(f"{src}: no NAME_first.png / NAME_second.png pairs")
    cfg = load_config()
    if stereo_camera not in cfg.stereo_cameras:
        raise ValueError(f"--stereo-camera {stereo_camera!r}: expected one of {', '.join(cfg.stereo_cameras)}")
    g = np.asarray(gravity, float)
    if g.shape != (3,) or not np.isfinite(g).all() or not g.any():
        raise ValueError(f"--gravity {gravity!r}: expected three finite numbers, not all zero")
    stereo = cfg.stereo_cameras[stereo_camera]
    imager = cfg.cameras[stereo.imager]
    dst = Path(out) if out else src.with_name(src.name + "-geometric")
    dst.mkdir(parents=True, exist_ok=True)
    clf = TerrainClassifier(model)
    pp = PostProcessing()
    decide_app = FrameDecider(pp)
    app_flags: list[bool] = []
    check: GeometricCheck | None = None
    frames = []
    for p in firsts:
        second_path = p.with_name(p.name.replace("_first.png", "_second.png"))
        a = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        b = cv2.imread(str(second_path), cv2.IMREAD_GRAYSCALE)
        if a is None or b is None:
            raise ValueError(f"{p}: the pair's image or its {second_path.name} is missing or unreadable")
        if check is None:  # the first pair's size is the pairs' size (the matcher checks the rest)
            check = GeometricCheck(cfg.geometric, stereo, imager, (a.shape[1], a.shape[0]))
        verdict, mask, drop = check(a, b, g)
        ok, _, safe = decide_app(clf.predict(a))
        app_flags.append(ok)
        appearance = draw_overlay(a, safe, ok, site_safe(app_flags, pp), pp)
        cv2.imwrite(
            str(dst / f"{p.name[: -len('_first.png')]}.png"),
            np.hstack([appearance, draw_geometric(a, drop, mask, verdict)]),
        )
        frames.append(
            {
                "name": p.name[: -len("_first.png")],
                "safe": verdict.safe,
                "altitude_m": round(verdict.altitude_m, 3),
                "reason": verdict.reason,
            }
        )
    assert check is not None  # there was a first pair
    return {
        "input": str(src.resolve()),
        "out": str(dst.resolve()),
        "stereo_camera": stereo_camera,
        "pairs": len(frames),
        "geometric_safe_frames": sum(1 for f in frames if f["safe"]),
        "site_frames_in_window": check.window.frames,
        "site_safety": round(check.window.safety, 3) if check.window.frames else None,
        "site_safe": check.window.safe,
        "appearance_site": site_safe(app_flags, pp)[0],
        "frames": frames,
    }
