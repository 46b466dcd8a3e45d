"""The gridded terrain model: height, grey, valid mask, water and safety labels, in metres.

Built from a survey (``touchdownd.terrain.survey``) in three steps:

1. **Surface** (``dsm_cell_m``): the highest point in each cell (what
   a camera above sees: roofs, canopy, ground), a 3x3 median against single
   stray returns, holes filled by a push-pull pyramid (each empty cell takes
   the mean of the nearest coarser level that has data). The cell is the
   finest multiple of the grid's that holds >= 1.5 points on average
   (``dsm_cell_for``): 0.5 m at the Autzen survey's ~7 points/m^2 (finer
   cells would be mostly holes), 0.25 m for lone-star's ~390. Cells farther than ``max_fill_m`` (1 m) from
   any point are not ``valid``: no ground is claimed there (and the labels
   call it unsafe).
2. **Grid** (``resolution_m``, 0.25 m): the surface resampled bilinearly, so
   that the labelling rule's 0.5 m disc spans ~13 cells; grey from the
   orthophoto where one is given (its 0.3 m pixels sampled bilinearly; ground
   it does not show, beyond its edges or blacked out, is not ``valid``) else
   from the points' colour, gridded and filled like the surface.
3. **Labels** (``touchdownd.terrain.labels``) on that grid, water polygons
   included.

Grid convention: cell (r, c) has its centre at CRS ``(x0 + c * res / unit_m,
y0 - r * res / unit_m)``: row 0 is the north edge, columns go east. In the
local metric frame used by the renderer, east = c * res, north = -r * res
(metres from the top-left cell's centre), up = height (metres, the survey's
vertical datum).

Files: ``terrain.npz`` (height as uint16 centimetres above ``height_base_m``,
grey and safety as uint8, masks bit-packed; compressed) and ``terrain.json``
(origin, resolution, CRS, units, source, statistics), plus PNG previews.
"""

from __future__ import annotations

import json
import math
import typing
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from touchdownd.terrain.labels import LabelRule, Labels, label_grid
from touchdownd.terrain.survey import Orthophoto, Polygon, SurveyError, SurveyPoints

FORMAT_VERSION = 1


@dataclass(frozen=True)
class BuildParams:
    """Grid sizes (m) and limits of a terrain build."""

    resolution_m: float = 0.25
    dsm_cell_m: float | None = None  # None: from the point density (see dsm_cell_for)
    max_fill_m: float = 1.0
    rule: LabelRule = field(default_factory=LabelRule)
    # "auto": the orthophoto, else the points' colour or intensity; "relief": shaded by slope and
    # height (for a survey with no colour, such as lone-star: an honest stand-in, not its look)
    grey: str = "auto"

    GREYS: typing.ClassVar[tuple[str, ...]] = ("auto", "relief")


@dataclass
class TerrainModel:
    """A terrain grid (see the module docstring for its frame)."""

    height_m: np.ndarray  # float32 (H, W), up
    grey: np.ndarray  # float32 (H, W) in [0, 1]
    valid: np.ndarray  # bool: surface within max_fill_m of a survey point
    water: np.ndarray  # bool: inside a water polygon
    safety: np.ndarray  # float32 in [0, 1]: the smoothed safe label
    resolution_m: float
    origin: tuple[float, float]  # CRS (x, y) of cell (0, 0)'s centre
    unit_m: float  # metres per CRS unit
    meta: dict[str, Any] = field(default_factory=dict)
    colour: np.ndarray | None = None  # uint8 (H, W, 3) BGR: the orthophoto's colour, where it has one

    @property
    def shape(self) -> tuple[int, int]:
        return self.height_m.shape  # type: ignore[return-value]

    @property
    def safe(self) -> np.ndarray:
        """bool (H, W): the smoothed label says safe."""
        return self.safety >= 0.5

    def cell_of(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(col, row) (float) of CRS points."""
        k = self.unit_m / self.resolution_m
        return (np.asarray(x) - self.origin[0]) * k, (self.origin[1] - np.asarray(y)) * k

    def crs_of(self, col: np.ndarray | float, row: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """CRS (x, y) of (col, row) cell coordinates."""
        k = self.resolution_m / self.unit_m
        return self.origin[0] + np.asarray(col) * k, self.origin[1] - np.asarray(row) * k

    # -- files ---------------------------------------------------------------
    def save(self, out_dir: str | Path) -> None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        base = float(np.floor(np.min(self.height_m))) if self.height_m.size else 0.0
        cm = np.clip(np.round((self.height_m - base) * 100.0), 0, 65535).astype(np.uint16)
        np.savez_compressed(
            out / "terrain.npz",
            height_cm=cm,
            grey=np.round(np.clip(self.grey, 0, 1) * 255).astype(np.uint8),
            safety=np.round(np.clip(self.safety, 0, 1) * 255).astype(np.uint8),
            valid=np.packbits(self.valid),
            water=np.packbits(self.water),
            **({} if self.colour is None else {"colour": np.ascontiguousarray(self.colour, np.uint8)}),
        )
        meta = dict(self.meta)
        meta.update(
            format_version=FORMAT_VERSION,
            shape=list(self.shape),
            resolution_m=self.resolution_m,
            origin_crs=list(self.origin),
            unit_m=self.unit_m,
            height_base_m=base,
        )
        (out / "terrain.json").write_text(json.dumps(meta, indent=2) + "\n")

    @classmethod
    def load(cls, out_dir: str | Path) -> TerrainModel:
        d = Path(out_dir)
        try:
            meta = json.loads((d / "terrain.json").read_text())
            arrs = np.load(d / "terrain.npz")
        except (OSError, ValueError) as e:
            raise SurveyError(f"{d}: not a terrain model directory (terrain.json + terrain.npz): {e}") from e
        if meta.get("format_version") != FORMAT_VERSION:
            raise SurveyError(f"{d}: terrain format {meta.get('format_version')!r}, expected {FORMAT_VERSION}")
        h, w = meta["shape"]
        n = h * w
        return cls(
            height_m=(arrs["height_cm"].astype(np.float32) / 100.0 + np.float32(meta["height_base_m"])),
            grey=arrs["grey"].astype(np.float32) / 255.0,
            valid=np.unpackbits(arrs["valid"])[:n].reshape(h, w).astype(bool),
            water=np.unpackbits(arrs["water"])[:n].reshape(h, w).astype(bool),
            safety=arrs["safety"].astype(np.float32) / 255.0,
            resolution_m=float(meta["resolution_m"]),
            origin=(float(meta["origin_crs"][0]), float(meta["origin_crs"][1])),
            unit_m=float(meta["unit_m"]),
            meta=meta,
            colour=arrs["colour"] if "colour" in arrs.files else None,
        )

    def write_previews(self, out_dir: str | Path, max_side: int = 2048) -> list[Path]:
        """height.png (colour-mapped), grey.png, labels.png (safe white, unsafe black, water blue,
        no survey red), each at most ``max_side`` px."""
        out = Path(out_dir)
        h, w = self.shape
        f = min(1.0, max_side / max(h, w))
        size = (max(1, int(w * f)), max(1, int(h * f)))

        def small(img: np.ndarray, interp: int = cv2.INTER_AREA) -> np.ndarray:
            return cv2.resize(img, size, interpolation=interp)

        hv = self.height_m[self.valid] if self.valid.any() else self.height_m
        lo, hi = np.percentile(hv, [1, 99]) if hv.size else (0.0, 1.0)
        hn = np.clip((self.height_m - lo) / max(hi - lo, 1e-6), 0, 1)
        height = cv2.applyColorMap(small((hn * 255).astype(np.uint8)), cv2.COLORMAP_VIRIDIS)
        grey = small((np.clip(self.grey, 0, 1) * 255).astype(np.uint8))
        lab = np.zeros((h, w, 3), np.uint8)
        lab[self.safe] = (255, 255, 255)
        lab[self.water] = (200, 90, 0)
        lab[~self.valid] = (0, 0, 200)
        labels = small(lab, cv2.INTER_NEAREST)
        paths = []
        for name, img in (("height", height), ("grey", grey), ("labels", labels)):
            p = out / f"{name}.png"
            cv2.imwrite(str(p), img)
            paths.append(p)
        return paths


def dsm_cell_for(points_per_m2: float, resolution_m: float, min_points_per_cell: float = 1.5) -> float:
    """The finest surface cell (a whole multiple of ``resolution_m``, m) that holds on average at
    least ``min_points_per_cell`` points at this density: 0.5 m for Autzen's ~7 points/m^2,
    0.25 m for lone-star's ~390."""
    k = 1
    while points_per_m2 * (k * resolution_m) ** 2 < min_points_per_cell and k < 64:
        k += 1
    return k * resolution_m


def _grid_max(col: np.ndarray, row: np.ndarray, values: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Max of ``values`` per cell (NaN where empty)."""
    h, w = shape
    idx = row * w + col
    out = np.full(h * w, -np.inf)
    np.maximum.at(out, idx, values)
    out[~np.isfinite(out)] = np.nan
    return out.reshape(shape)


def _grid_mean(col: np.ndarray, row: np.ndarray, values: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    h, w = shape
    idx = row * w + col
    s = np.bincount(idx, weights=values, minlength=h * w)
    n = np.bincount(idx, minlength=h * w)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (s / n).reshape(shape)


def fill_holes(grid: np.ndarray) -> np.ndarray:
    """NaN cells filled from the nearest coarser pyramid level with data (push-pull; each level
    interpolated bilinearly from the one above, so fills are smooth, not blocky)."""
    have = np.isfinite(grid)
    if have.all():
        return grid.astype(np.float32)
    if not have.any():
        raise SurveyError("the survey grid holds no data at all")
    levels = [(np.where(have, grid, 0.0).astype(np.float64), have.astype(np.float64))]
    while max(levels[-1][0].shape) > 1:
        v, n = levels[-1]
        h, w = v.shape
        hp, wp = h + (h & 1), w + (w & 1)
        v = np.pad(v, ((0, hp - h), (0, wp - w)))
        n = np.pad(n, ((0, hp - h), (0, wp - w)))
        vs = v.reshape(hp // 2, 2, wp // 2, 2).sum(axis=(1, 3))
        ns = n.reshape(hp // 2, 2, wp // 2, 2).sum(axis=(1, 3))
        levels.append((vs, ns))
    # pull down: a cell without data takes its parent's (filled) mean
    filled = levels[-1][0] / np.maximum(levels[-1][1], 1e-12)
    for v, n in reversed(levels[:-1]):
        h, w = v.shape
        hp, wp = filled.shape
        up = cv2.resize(filled, (2 * wp, 2 * hp), interpolation=cv2.INTER_LINEAR)[:h, :w]
        filled = np.where(n > 0, v / np.maximum(n, 1e-12), up)
    return filled.astype(np.float32)


def _rasterise(polys: list[Polygon], model_cell_of: Any, shape: tuple[int, int]) -> np.ndarray:
    mask = np.zeros(shape, np.uint8)
    shift = 4
    for rings in polys:
        for i, ring in enumerate(rings):
            c, r = model_cell_of(ring[:, 0], ring[:, 1])
            pts = np.round(np.stack([c, r], axis=1) * (1 << shift)).astype(np.int32)
            cv2.fillPoly(mask, [pts], 0 if i > 0 else 1, lineType=cv2.LINE_8, shift=shift)
    return mask.astype(bool)


def relief_grey(height_m: np.ndarray, resolution_m: float) -> np.ndarray:
    """A grey texture from the surface alone (float32 [0, 1]): hill shading (light from the
    north-west, 45 deg up) for the slopes, plus the height against its 5 m neighbourhood (hollows
    darker), so that a survey with no colour still renders with the contrast its relief gives."""
    h = height_m.astype(np.float32)
    gx = cv2.Sobel(h, cv2.CV_32F, 1, 0, ksize=3) / np.float32(8 * resolution_m)  # d height / d east
    gy = -cv2.Sobel(h, cv2.CV_32F, 0, 1, ksize=3) / np.float32(8 * resolution_m)  # / d north (rows run south)
    n = np.stack([-gx, -gy, np.ones_like(h)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    light = np.array([-0.5, 0.5, math.sqrt(0.5)], np.float32)
    shade = np.clip(n @ light, 0.0, 1.0)
    k = max(3, int(round(5.0 / resolution_m)) | 1)
    local = h - cv2.blur(h, (k, k), borderType=cv2.BORDER_REPLICATE)
    return np.clip(0.15 + 0.6 * shade + 0.25 * np.tanh(local / 0.5), 0.0, 1.0).astype(np.float32)


def build_terrain(
    points: SurveyPoints,
    ortho: Orthophoto | None = None,
    water: list[Polygon] | None = None,
    params: BuildParams | None = None,
) -> TerrainModel:
    """Grid, fill and label a survey (see the module docstring)."""
    p = params or BuildParams()
    u = points.unit_m
    xmin, xmax = float(points.x.min()), float(points.x.max())
    ymin, ymax = float(points.y.min()), float(points.y.max())
    if p.dsm_cell_m is None:
        # density over the occupied 2 m cells (a bounding box would count the empty corners)
        occ = np.unique(
            ((points.x - xmin) * u // 2.0).astype(np.int64) * 1_000_003
            + ((points.y - ymin) * u // 2.0).astype(np.int64)
        )
        dsm_cell = dsm_cell_for(len(points.x) / (len(occ) * 4.0), p.resolution_m)
    else:
        dsm_cell = p.dsm_cell_m
    k = dsm_cell / p.resolution_m
    if abs(k - round(k)) > 1e-9 or round(k) < 1:
        raise ValueError(f"dsm_cell_m {dsm_cell} must be a whole multiple of resolution_m {p.resolution_m}")
    k = int(round(k))
    cell_u = dsm_cell / u  # a DSM cell in CRS units
    wd, hd = int(math.floor((xmax - xmin) / cell_u)) + 1, int(math.floor((ymax - ymin) / cell_u)) + 1
    col = np.minimum(((points.x - xmin) / cell_u).astype(np.int64), wd - 1)
    row = np.minimum(((ymax - points.y) / cell_u).astype(np.int64), hd - 1)
    z_m = points.z * u
    dsm = _grid_max(col, row, z_m, (hd, wd))
    have = np.isfinite(dsm)
    # a 3x3 median against stray single returns (birds, multipath), on filled data only where there was data
    filled = fill_holes(dsm)
    med = cv2.medianBlur(filled, 3)
    dsm = np.where(have, med, filled).astype(np.float32)
    dist_m = cv2.distanceTransform((~have).astype(np.uint8), cv2.DIST_L2, 5) * dsm_cell
    valid_d = dist_m <= p.max_fill_m
    h, w = hd * k, wd * k
    height = cv2.resize(dsm, (w, h), interpolation=cv2.INTER_LINEAR)
    valid = cv2.resize(valid_d.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    # fine-grid cell centres: the DSM's top-left corner is (xmin, ymax)
    origin = (xmin + 0.5 * p.resolution_m / u, ymax - 0.5 * p.resolution_m / u)
    model = TerrainModel(
        height_m=height,
        grey=np.zeros((h, w), np.float32),
        valid=valid,
        water=np.zeros((h, w), bool),
        safety=np.zeros((h, w), np.float32),
        resolution_m=p.resolution_m,
        origin=origin,
        unit_m=u,
    )
    grey_source = "none"
    if p.grey not in BuildParams.GREYS:
        raise ValueError(f"grey {p.grey!r}: expected one of {', '.join(BuildParams.GREYS)}")
    if p.grey == "relief":
        model.grey = relief_grey(height, p.resolution_m)
        grey_source = "relief (slope shading and height)"
    elif ortho is not None:
        cc, rr = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        x, y = model.crs_of(cc, rr)
        oc, orow = ortho.pixel_of(x, y)
        oc, orow = oc.astype(np.float32), orow.astype(np.float32)
        model.grey = cv2.remap(ortho.grey, oc, orow, cv2.INTER_LINEAR, borderValue=0.0)
        if ortho.colour is not None:
            model.colour = cv2.remap(ortho.colour, oc, orow, cv2.INTER_LINEAR, borderValue=(0, 0, 0))
        # Ground the orthophoto does not show (beyond its edges, or blacked out as the withheld
        # quarter is) has no appearance to learn or to render: not valid, as a hole in the survey.
        shown = cv2.medianBlur(np.round(ortho.grey * 255).astype(np.uint8), 5) > 5
        covered = cv2.remap(shown.astype(np.uint8), oc, orow, cv2.INTER_NEAREST, borderValue=0).astype(bool)
        model.valid = valid = valid & covered
        grey_source = "orthophoto"
    elif points.grey is not None:
        g = fill_holes(_grid_mean(col, row, points.grey.astype(np.float64), (hd, wd)))
        model.grey = cv2.resize(g, (w, h), interpolation=cv2.INTER_LINEAR)
        grey_source = "points"
    if water:
        model.water = _rasterise(water, model.cell_of, (h, w))
    labels: Labels = label_grid(height, valid, p.resolution_m, model.water, p.rule)
    model.safety = labels.safety
    covered_m2 = float(valid_d.sum()) * dsm_cell**2  # within max_fill_m of a point
    model.meta = {
        "source": points.path,
        "points": int(len(points.x)),
        "unit": points.unit,
        "unit_source": points.unit_source,
        "crs_wkt": points.crs_wkt,
        "points_per_m2": round(len(points.x) / covered_m2, 2) if covered_m2 else None,
        "dsm_cell_m": dsm_cell,
        "dsm_cells_with_points": round(float(have.mean()), 4),
        "max_fill_m": p.max_fill_m,
        "grey_source": grey_source,
        "water_polygons": len(water or []),
        "rule": asdict(p.rule),
        "stats": {
            "valid_fraction": round(float(valid.mean()), 4),
            "water_fraction": round(float(model.water.mean()), 4),
            "unsafe_fraction_of_valid": round(labels.unsafe_fraction(valid), 4),
            "unsafe_by_verticality": round(float((labels.verticality[valid] > p.rule.verticality_max).mean()), 4),
            "unsafe_by_surface_variation": round(
                float((labels.surface_variation[valid] > p.rule.surface_variation_max).mean()), 4
            ),
        },
    }
    return model


def build_from_files(
    survey: str | Path,
    ortho: str | Path | None = None,
    ortho_world: str | Path | None = None,
    water: str | Path | None = None,
    unit: str | None = None,
    crs_wkt: str | Path | None = None,
    params: BuildParams | None = None,
) -> TerrainModel:
    """``build_terrain`` from the files ``touchdownd terrain build`` takes (the orthophoto and its
    world file go together)."""
    from touchdownd.terrain.survey import read_orthophoto, read_points, read_water

    if (ortho is None) != (ortho_world is None):
        raise ValueError("--ortho and --ortho-world go together (the image and its world file)")
    points = read_points(survey, unit=unit, crs_wkt=crs_wkt)
    orth = read_orthophoto(ortho, ortho_world) if ortho is not None and ortho_world is not None else None
    wat = read_water(water) if water else None
    return build_terrain(points, orth, wat, params)
