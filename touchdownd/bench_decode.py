"""``touchdownd bench decode-range``: the smallest pad that decodes, and the range it gives.

For each marker family (a 1 m single-tag pad: tag36h11 id 0, and the
concentric pad's outer tagCustom48h12 id 2) the renderer draws the pad at a
grid of image extents ``E`` (px, the pad's larger image width), square-on
(camera straight down) and oblique (seen from 30 deg above the horizon,
foreshortened to half its height), with a random heading, sub-pixel
position, ground kind and sensor noise (2 DN). Each frame goes through the
detector's own paths:

* ``window``: the tracking window at full resolution (``PadDetector.detect_window``
  around the true position, sized as the tracker sizes it);
* ``frame_dec{d}``: the whole full-resolution frame, quad search decimated by
  ``d`` (bits still decoded from full-resolution pixels);
* ``resized_800``: the frame shrunk to 800 px wide first (as the source, and
  touchdownd before, did: 1920x1440 -> 800x600), then searched at decimation 1.

``min_extent_px`` is the smallest grid extent from which *every* larger one
decoded in at least ``success`` (90 %) of its trials, in the full-resolution
frame's pixels (for ``resized_800`` also in the 800-px frame's). The
range for a lens is ``f_px / E`` for the 1 m pad (f_px: the lens's focal
length in pixels of a 1920 px wide frame, or of the 800 px one), the
distance at which the pad spans ``E``; the oblique range is the slant range
at 30 deg elevation.

Frames are rendered as a 960x720 crop of a 1920 px wide sensor (the same
pixels per degree; decimation-aligned), which keeps the bench short; the
detector's behaviour per pixel is that of the whole frame.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import cv2
import numpy as np

from touchdownd.config import CameraModel, MarkerSpec, PadSpec, load_config
from touchdownd.geometry import focal_px
from touchdownd.perception.markers import PadDetector, track_window
from touchdownd.perception.tags import family_info
from touchdownd.sim.render import Appearance, CameraPose, Renderer, intrinsics, project
from touchdownd.sim.world import PadPlacement, make_pad_textures

FULL_WIDTH = 1920
CROP = (960, 720)
FAMILIES = {"tag36h11": 0, "tagCustom48h12": 2}
LENSES = ("h20t-wide", "h20t-zoom", "fixed-62-1080p", "fixed-81-1080p")
VIEWS = {"square_on": 90.0, "oblique_30deg": 30.0}


def _crop_camera() -> CameraModel:
    """A 960x720 window of a 1920x1440 sensor: the H20T wide's pixels per degree."""
    cam = load_config().cameras["h20t-wide"]
    scale = CROP[0] / FULL_WIDTH
    return dataclasses.replace(
        cam,
        sensor_width_mm=cam.sensor_width_mm * scale,
        sensor_height_mm=cam.sensor_height_mm * scale,
        resolution=CROP,
        processing_resolution=(int(CROP[0] * 800 / FULL_WIDTH), int(CROP[1] * 800 / FULL_WIDTH)),
    )


def _pad(family: str) -> PadSpec:
    return PadSpec(name=f"bench-{family}", markers=(MarkerSpec(family=family, id=FAMILIES[family], size_m=1.0),))


def _frame(
    renderer: Renderer, cam: CameraModel, extent_px: float, elevation_deg: float, rng: np.random.Generator
) -> tuple[np.ndarray, tuple[float, float]]:
    """A frame with the 1 m pad spanning about ``extent_px`` (its larger image width), and its centre (px)."""
    fx = float(focal_px(cam, 1.0, cam.resolution)[0])
    heading = float(rng.uniform(0.0, 360.0))
    # the box of a square turned by h is |cos h| + |sin h| wide: range for the wanted extent
    box = abs(math.cos(math.radians(heading))) + abs(math.sin(math.radians(heading)))
    rng_m = fx * box / extent_px
    e = math.radians(elevation_deg)
    jitter = rng.uniform(-0.5, 0.5, size=2) / fx * rng_m
    back, up = rng_m * math.cos(e), rng_m * math.sin(e)
    pose = CameraPose(float(jitter[0]), -back + float(jitter[1]), up, 0.0, -elevation_deg)
    img = renderer.render(cam, 1.0, pose, PadPlacement(0.0, 0.0, heading))
    uv, _ = project(np.array([[0.0, 0.0, 0.0]]), pose, intrinsics(cam, 1.0))
    return img, (float(uv[0][0]), float(uv[0][1]))


def _paths(
    det: PadDetector, img: np.ndarray, cam: CameraModel, centre: tuple[float, float], extent_px: float, family: str
) -> dict[str, bool]:
    info = family_info(family)
    marker_px = extent_px * int(info["width_at_border"]) / int(info["total_width"])
    h, w = img.shape
    box = track_window(centre, marker_px, 0.0, (w, h), det.config)
    assert box is not None, "the pad's centre lies inside the frame"
    out = {"window": bool(det.detect_window(img, cam, box, marker_px))}
    for d in (1.0, 2.0, 3.0, 4.0):
        out[f"frame_dec{int(d)}"] = bool(det.detect_frame(img, cam, d))
    small_size = (int(w * 800 / FULL_WIDTH), int(h * 800 / FULL_WIDTH))
    small = cv2.resize(img, small_size, interpolation=cv2.INTER_AREA)
    out["resized_800"] = bool(det.detect_frame(small, cam, 1.0))
    return out


def _min_extent(rates: dict[float, float], success: float) -> float | None:
    """Smallest extent from which every larger one succeeds (None: not even the largest)."""
    best = None
    for e in sorted(rates, reverse=True):
        if rates[e] < success:
            break
        best = e
    return best


def bench_decode_range(trials: int = 10, seed: int = 0, success: float = 0.9) -> dict[str, Any]:
    cfg = load_config()
    cam = _crop_camera()
    extents = [float(e) for e in range(8, 41, 2)] + [44.0, 48.0, 56.0, 64.0, 80.0]
    result: dict[str, Any] = {
        "bench": "decode-range",
        "seed": seed,
        "trials": trials,
        "success": success,
        "extents_px": extents,
        "families": {},
    }
    rng = np.random.default_rng(seed)
    for family in FAMILIES:
        pad = _pad(family)
        textures = make_pad_textures(pad)
        det = PadDetector(pad, cfg.detector)
        fam: dict[str, Any] = {}
        for view, elev in VIEWS.items():
            hits: dict[str, dict[float, int]] = {}
            for e in extents:
                for _ in range(trials):
                    ground = ("grass", "gravel", "lava")[int(rng.integers(3))]
                    r = Renderer(pad, textures, ground, np.random.default_rng(int(rng.integers(1 << 30))), Appearance())
                    img, centre = _frame(r, cam, e, elev, rng)
                    for path, ok in _paths(det, img, cam, centre, e, family).items():
                        hits.setdefault(path, {}).setdefault(e, 0)
                        hits[path][e] += ok
            paths = {}
            for path, by_e in hits.items():
                rates = {e: n / trials for e, n in by_e.items()}
                m = _min_extent(rates, success)
                paths[path] = {
                    "min_extent_px": m,
                    "min_extent_px_800": None if m is None or path != "resized_800" else round(m * 800 / FULL_WIDTH, 1),
                    "rate_by_extent": {f"{e:g}": round(v, 2) for e, v in rates.items()},
                }
            fam[view] = {"elevation_deg": elev, "paths": paths}
        result["families"][family] = fam
    result["ranges_m"] = _ranges(cfg, result)
    return result


def _ranges(cfg: Any, result: dict[str, Any]) -> dict[str, Any]:
    """Range (m) at which the 1 m pad still decodes, per lens, family, view and path."""
    out: dict[str, Any] = {}
    for lens in LENSES:
        c = cfg.cameras[lens]
        f_full = focal_px(c, 1.0, (FULL_WIDTH, FULL_WIDTH))[0]
        per: dict[str, Any] = {}
        for family, fam in result["families"].items():
            for view, v in fam.items():
                row = {}
                for path, p in v["paths"].items():
                    m = p["min_extent_px"]
                    row[path] = None if m is None else round(f_full / m, 1)
                per[f"{family}/{view}"] = row
        out[lens] = per
    return out
