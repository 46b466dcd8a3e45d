"""Training data for the terrain classifier: rendered (grey image, safety mask) pairs with a spatial split.

``touchdownd terrain render DIR --out DATA --images N --seed S`` renders N
views of a terrain model (``touchdownd terrain build``) from random cameras
of two kinds, half each:

* **survey** (as the source generated its data, SPEC.md §4.2): a target
  point anywhere on valid ground, the camera 15-45 m above it and up to 45
  deg from the nadir, any azimuth;
* **landing** (as the landing will look at a site): 5-20 m from the target,
  between 45 deg below the horizon and straight down.

The camera looks at the target (the H20T wide camera at zoom 1 by default,
the project's camera model), rendered straight to 512x512 (what the
classifier gets: the stream resized).

**Split by space, never by image**: the terrain is cut into square blocks
(``block_m``, 100 m); a seeded draw puts about ``val_fraction`` of the
valid area's blocks in validation. A view belongs to its target's block's
split and is drawn again if more than 2 % of its ground pixels lie in blocks
of the other split, so that no validation ground is trained on (neighbouring
renders share ground).

Files: ``DATA/{train,val}/NNNNNN.png`` (grey) and ``NNNNNN_mask.png`` (255
safe, 0 unsafe or sky), ``DATA/index.json`` (per view: split, kind, target,
pose, safe fraction), ``DATA/split.json`` and ``split.png`` (the blocks).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from touchdownd.camera_model import CameraModel
from touchdownd.sim.render import CameraPose
from touchdownd.terrain.model import TerrainModel
from touchdownd.terrain.render import TerrainRenderer, TerrainView

SIZE = (512, 512)
MAX_OTHER_SPLIT = 0.02


@dataclass(frozen=True)
class CameraSampling:
    """Ranges of the random cameras (m, deg)."""

    survey_height_m: tuple[float, float] = (15.0, 45.0)
    survey_off_nadir_deg: tuple[float, float] = (0.0, 45.0)
    landing_range_m: tuple[float, float] = (5.0, 20.0)
    landing_elevation_deg: tuple[float, float] = (45.0, 90.0)
    max_sky_fraction: float = 0.02
    max_invalid_fraction: float = 0.05


@dataclass(frozen=True)
class Split:
    """Spatial train/validation blocks of a terrain grid."""

    block_m: float
    blocks: tuple[int, int]  # rows, cols of blocks
    val: np.ndarray  # bool (rows, cols): the block is in validation

    def block_of(self, model: TerrainModel, col: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cells = self.block_m / model.resolution_m
        br = np.clip((np.asarray(row) // cells).astype(int), 0, self.blocks[0] - 1)
        bc = np.clip((np.asarray(col) // cells).astype(int), 0, self.blocks[1] - 1)
        return br, bc

    def is_val(self, model: TerrainModel, col: np.ndarray, row: np.ndarray) -> np.ndarray:
        br, bc = self.block_of(model, col, row)
        return self.val[br, bc]


def make_split(model: TerrainModel, block_m: float, val_fraction: float, seed: int) -> Split:
    """Seeded blocks: about ``val_fraction`` of the valid area in validation (whole blocks)."""
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction {val_fraction}: expected between 0 and 1")
    cells = int(round(block_m / model.resolution_m))
    h, w = model.shape
    rows, cols = math.ceil(h / cells), math.ceil(w / cells)
    pad = np.zeros((rows * cells, cols * cells), bool)
    pad[:h, :w] = model.valid
    area = pad.reshape(rows, cells, cols, cells).mean(axis=(1, 3))
    rng = np.random.default_rng(seed)
    order = rng.permutation(rows * cols)
    val = np.zeros(rows * cols, bool)
    total, got = float(area.sum()), 0.0
    for b in order:
        if got >= val_fraction * total:
            break
        if area.flat[b] > 0:
            val[b] = True
            got += float(area.flat[b])
    return Split(block_m=block_m, blocks=(rows, cols), val=val.reshape(rows, cols))


def look_at(target: tuple[float, float, float], az_deg: float, elev_deg: float, range_m: float) -> CameraPose:
    """A camera ``range_m`` from ``target`` (local east, north, up), seen from azimuth ``az_deg``
    (the camera's heading, clockwise from north) and ``elev_deg`` below the horizon."""
    e = math.radians(elev_deg)
    a = math.radians(az_deg)
    back = range_m * math.cos(e)
    return CameraPose(
        target[0] - back * math.sin(a),
        target[1] - back * math.cos(a),
        target[2] + range_m * math.sin(e),
        az_deg,
        -elev_deg,
    )


def sample_view(
    model: TerrainModel, rng: np.random.Generator, kind: str, sampling: CameraSampling, cells: np.ndarray | None = None
) -> tuple[tuple[float, float, float], CameraPose]:
    """A random target (one of ``cells``, flat grid indices; default any valid cell) and a camera
    looking at it."""
    h, w = model.shape
    if cells is None:
        cells = np.flatnonzero(model.valid)
    r, c = divmod(int(cells[rng.integers(cells.size)]), w)
    target = (c * model.resolution_m, -r * model.resolution_m, float(model.height_m[r, c]))
    az = float(rng.uniform(0.0, 360.0))
    if kind == "survey":
        height = float(rng.uniform(*sampling.survey_height_m))
        off = float(rng.uniform(*sampling.survey_off_nadir_deg))
        elev = 90.0 - off
        rng_m = height / max(math.sin(math.radians(elev)), 1e-6)
    elif kind == "landing":
        rng_m = float(rng.uniform(*sampling.landing_range_m))
        elev = float(rng.uniform(*sampling.landing_elevation_deg))
    else:
        raise ValueError(f"view kind {kind!r}: expected survey or landing")
    return target, look_at(target, az, min(elev, 89.999), rng_m)


def view_ok(model: TerrainModel, view: TerrainView, split: Split, want_val: bool, sampling: CameraSampling) -> bool:
    """Little sky, little ground without survey (no image to learn from), and no more than 2 %
    of the ground in the other split's blocks."""
    if 1.0 - float(view.ground.mean()) > sampling.max_sky_fraction:
        return False
    g = view.ground[::8, ::8]
    if not g.any():
        return False
    col = view.east_m[::8, ::8][g] / model.resolution_m
    row = -view.north_m[::8, ::8][g] / model.resolution_m
    h, w = model.shape
    ci, ri = np.clip(col.astype(int), 0, w - 1), np.clip(row.astype(int), 0, h - 1)
    if 1.0 - float(model.valid[ri, ci].mean()) > sampling.max_invalid_fraction:
        return False
    other = split.is_val(model, col, row) != want_val
    return float(other.mean()) <= MAX_OTHER_SPLIT


_job: dict[str, Any] = {}


def _job_init(terrain_dir: str, block_m: float, val_fraction: float, seed: int, colour: bool = False) -> None:
    model = TerrainModel.load(terrain_dir)
    if colour and model.colour is None:
        raise ValueError(f"{terrain_dir}: no colour (build it from a colour orthophoto) for --colour")
    split = make_split(model, block_m, val_fraction, seed)
    h, w = model.shape
    cc, rr = np.meshgrid(np.arange(w), np.arange(h))
    in_val = split.is_val(model, cc, rr)
    _job.update(
        model=model,
        split=split,
        renderer=TerrainRenderer(model),
        colour=colour,
        cells={True: np.flatnonzero(model.valid & in_val), False: np.flatnonzero(model.valid & ~in_val)},
    )


def _render_view(
    i: int, out: str, seed: int, camera: CameraModel, val_fraction: float, sampling: CameraSampling, max_tries: int
) -> tuple[dict[str, Any], int]:
    """Render view ``i`` (its own seeded generator: the set does not depend on how it is split
    among processes); returns its index entry and the views rejected on the way."""
    model, split, renderer = _job["model"], _job["split"], _job["renderer"]
    rng = np.random.default_rng([seed, i])
    kind = "survey" if i % 2 == 0 else "landing"
    # exactly round(images * val_fraction) validation views, spread through the set
    want_val = math.floor((i + 1) * val_fraction + 1e-9) > math.floor(i * val_fraction + 1e-9)
    cells = _job["cells"][want_val]
    if cells.size == 0:
        raise RuntimeError(f"no valid ground in the {'validation' if want_val else 'training'} blocks")
    rejected = 0
    for _ in range(max_tries):
        target, pose = sample_view(model, rng, kind, sampling, cells)
        view = renderer.render(camera, 1.0, pose, SIZE, rng, colour=_job["colour"])
        if view_ok(model, view, split, want_val, sampling):
            break
        rejected += 1
    else:
        raise RuntimeError(f"view {i}: no acceptable {kind} camera in {max_tries} tries (terrain too small?)")
    sub = "val" if want_val else "train"
    name = f"{i:06d}"
    cv2.imwrite(str(Path(out) / sub / f"{name}.png"), view.grey)
    cv2.imwrite(str(Path(out) / sub / f"{name}_mask.png"), np.where(view.safe, 255, 0).astype(np.uint8))
    if view.colour is not None:
        cv2.imwrite(str(Path(out) / sub / f"{name}_colour.png"), view.colour)
    entry = {
        "name": name,
        "split": sub,
        "kind": kind,
        "target_local_m": [round(v, 3) for v in target],
        "pose": {k: round(v, 4) for k, v in asdict(pose).items()},
        "safe_fraction": round(float(view.safe.mean()), 4),
    }
    return entry, rejected


def render_dataset(
    terrain_dir: str | Path,
    out_dir: str | Path,
    images: int,
    seed: int,
    camera: CameraModel,
    block_m: float = 100.0,
    val_fraction: float = 0.2,
    sampling: CameraSampling | None = None,
    max_tries: int = 50,
    jobs: int = 1,
    colour: bool = False,
) -> dict[str, Any]:
    """Render the data set (see the module docstring) in ``jobs`` processes; returns its summary.
    ``colour``: each view's colour too (``NAME_colour.png``, BGR, beside the grey ``NAME.png``: the
    same views, the same exposure), from a terrain model built from a colour orthophoto."""
    sampling = sampling or CameraSampling()
    out = Path(out_dir)
    for sub in ("train", "val"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    init = (str(terrain_dir), block_m, val_fraction, seed, colour)
    args = (str(out), seed, camera, val_fraction, sampling, max_tries)
    if jobs <= 1:
        _job_init(*init)
        results = [_render_view(i, *args) for i in range(images)]
    else:
        import concurrent.futures as cf
        import multiprocessing as mp

        with cf.ProcessPoolExecutor(
            jobs, mp_context=mp.get_context("spawn"), initializer=_job_init, initargs=init
        ) as ex:
            futs = [ex.submit(_render_view, i, *args) for i in range(images)]
            results = [f.result() for f in futs]
        _job_init(*init)  # for the split's preview below
    index = [r[0] for r in results]
    rejected = sum(r[1] for r in results)
    model, split = _job["model"], _job["split"]
    split_doc = {
        "block_m": block_m,
        "blocks": list(split.blocks),
        "val_blocks": np.argwhere(split.val).tolist(),
        "val_fraction_asked": val_fraction,
        "seed": seed,
    }
    (out / "split.json").write_text(json.dumps(split_doc, indent=1) + "\n")
    (out / "index.json").write_text(json.dumps(index, indent=1) + "\n")
    _split_png(model, split, out / "split.png")
    n_val = sum(1 for v in index if v["split"] == "val")
    summary = {
        "terrain": str(Path(terrain_dir).resolve()),
        "out": str(out.resolve()),
        "images": images,
        "train": images - n_val,
        "val": n_val,
        "rejected_views": rejected,
        "safe_pixel_fraction": round(float(np.mean([v["safe_fraction"] for v in index])), 4) if index else None,
        "camera": camera.name,
        "colour": colour,
        "size": list(SIZE),
        "sampling": asdict(sampling),
        "split": split_doc,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def _split_png(model: TerrainModel, split: Split, path: Path, max_side: int = 1024) -> None:
    h, w = model.shape
    f = min(1.0, max_side / max(h, w))
    size = (max(1, int(w * f)), max(1, int(h * f)))
    grey = cv2.resize((model.grey * 255).astype(np.uint8), size, interpolation=cv2.INTER_AREA)
    img = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    cc, rr = np.meshgrid(np.arange(size[0]) / f, np.arange(size[1]) / f)
    val = split.is_val(model, cc, rr)
    img[val] = (0.5 * img[val] + np.array([0, 0, 127])).astype(np.uint8)  # validation tinted red
    cv2.imwrite(str(path), img)


def val_blocks(data_dir: str, model: TerrainModel) -> np.ndarray:
    """bool grid over ``model``'s cells: True in the data set ``data_dir``'s validation blocks (its
    ``split.json``, written by ``render_dataset``), the benches' and the ceiling's one reading."""
    doc = json.loads((Path(data_dir) / "split.json").read_text())
    cells = int(round(doc["block_m"] / model.resolution_m))
    val = np.zeros(doc["blocks"], bool)
    for r, c in doc["val_blocks"]:
        val[r, c] = True
    h, w = model.shape
    rr, cc = np.arange(h) // cells, np.arange(w) // cells
    return val[np.minimum(rr, val.shape[0] - 1)][:, np.minimum(cc, val.shape[1] - 1)]
