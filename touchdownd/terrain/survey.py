"""Reading a terrain survey: LiDAR points (LAS/LAZ), an orthophoto with its world file, water polygons.

Everything here stays in the survey's coordinate reference system (CRS)
units (US survey feet for the Autzen survey); ``SurveyPoints.unit_m`` says
how many metres one unit is, and ``touchdownd.terrain.model`` converts.
The unit is read from the file's GeoTIFF keys (LAS 1.0-1.3) or its WKT
(LAS 1.4), from a WKT file given or found beside it (``sidecar_wkt``), or
given explicitly; an unknown
unit is an error, never a guess: feet taken for metres would put the
labelling rule's radii and every camera height 3.3 times off.

Reading the points needs laspy, and lazrs for LAZ: the ``terrain`` extra
(``pip install 'touchdownd[terrain]'``; ``touchdownd.extras``), imported only
in ``read_points``: orthophotos, water polygons and a terrain model already
built (``touchdownd.bench_terrain.cached_terrain``) do without it.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from touchdownd.extras import require

US_SURVEY_FOOT_M = 1200.0 / 3937.0
FOOT_M = 0.3048
UNITS_M = {"m": 1.0, "ft": FOOT_M, "us-ft": US_SURVEY_FOOT_M}
# EPSG linear unit codes in GeoTIFF keys
_EPSG_UNITS = {9001: "m", 9002: "ft", 9003: "us-ft"}
_GEOKEY_PROJ_LINEAR_UNITS = 3076
_GEOKEY_VERTICAL_UNITS = 4099


class SurveyError(ValueError):
    """A survey file that cannot be used as given; the message says which file and why."""


@dataclass(frozen=True)
class SurveyPoints:
    """Survey points in CRS units; ``grey`` in [0, 1] from the points' colour (else their return
    intensity, stretched between its 1st and 99th percentiles), or None."""

    x: np.ndarray  # float64 (N,)
    y: np.ndarray
    z: np.ndarray
    grey: np.ndarray | None  # float32 (N,)
    unit: str  # "m", "ft" or "us-ft"
    unit_source: str  # where the unit came from
    crs_wkt: str | None
    path: str

    @property
    def unit_m(self) -> float:
        return UNITS_M[self.unit]


def unit_from_wkt(wkt: str) -> str | None:
    """The linear unit of a projected CRS's WKT (its last top-level UNIT), or None if none is named."""
    units = re.findall(r'UNIT\s*\[\s*"([^"]+)"\s*,\s*([0-9.eE+-]+)', wkt)
    if not units:
        return None
    name, factor = units[-1]
    name = name.lower()
    f = float(factor)
    if "us" in name and ("foot" in name or "feet" in name) or abs(f - US_SURVEY_FOOT_M) < 1e-9:
        return "us-ft"
    if "foot" in name or "feet" in name or abs(f - FOOT_M) < 1e-9:
        return "ft"
    if name in ("metre", "meter", "m") or abs(f - 1.0) < 1e-12:
        return "m"
    return None


def _unit_from_header(las: Any) -> tuple[str | None, str, str | None]:
    wkt = None
    for vlr in las.header.vlrs:
        name = type(vlr).__name__
        if name == "GeoKeyDirectoryVlr":
            keys = {int(k.id): int(k.value_offset) for k in vlr.geo_keys}
            for key in (_GEOKEY_PROJ_LINEAR_UNITS, _GEOKEY_VERTICAL_UNITS):
                if key in keys and keys[key] in _EPSG_UNITS:
                    return _EPSG_UNITS[keys[key]], f"GeoTIFF key {key} = EPSG {keys[key]}", wkt
        if name == "WktCoordinateSystemVlr":
            wkt = vlr.string
            u = unit_from_wkt(wkt)
            if u is not None:
                return u, "the file's WKT", wkt
    return None, "", wkt


def sidecar_wkt(path: Path) -> Path | None:
    """A CRS file beside the survey: ``.prj``, ``.wkt`` or ``.srs.wkt`` whose name (less those
    suffixes) is the survey's own or a prefix of it (``autzen-2010.srs.wkt`` for
    ``autzen-2010-train.laz``); the longest such name, or None."""
    stem = path.name.split(".")[0]
    best: Path | None = None
    for p in path.parent.iterdir():
        name = p.name
        for suffix in (".srs.wkt", ".wkt", ".prj"):
            if name.endswith(suffix):
                base = name[: -len(suffix)]
                if base and stem.startswith(base) and (best is None or len(base) > len(best.name.split(".")[0])):
                    best = p
                break
    return best


def read_points(path: str | Path, unit: str | None = None, crs_wkt: str | Path | None = None) -> SurveyPoints:
    """Read a LAS/LAZ survey. ``unit`` ("m", "ft", "us-ft") overrides what the file says;
    ``crs_wkt``: a WKT file for files that carry no CRS (default: a sidecar, see ``sidecar_wkt``).
    laspy (and lazrs, for a .laz file) are the ``terrain`` extra: ``MissingExtra`` without them."""
    path = Path(path)
    if not path.is_file():
        raise SurveyError(f"{path}: no such survey file")
    laspy = require("laspy", "terrain", "reading a LAS/LAZ survey")
    if path.suffix.lower() == ".laz":  # laspy reads LAZ through a backend: lazrs (else "no LazBackend")
        require("lazrs", "terrain", "decompressing a LAZ survey")
    try:
        las = laspy.read(str(path))
    except Exception as e:  # laspy raises its own and OS errors; all mean "not a survey we can read"
        raise SurveyError(f"{path}: not a readable LAS/LAZ file ({type(e).__name__}: {e})") from e
    if len(las.points) == 0:
        raise SurveyError(f"{path}: the survey holds no points")
    found, source, wkt = _unit_from_header(las)
    if found is None and crs_wkt is None:
        crs_wkt = sidecar_wkt(path)
    if crs_wkt is not None:
        wkt = Path(crs_wkt).read_text()
        if found is None:
            found, source = unit_from_wkt(wkt), f"{crs_wkt}"
    if unit is not None:
        if unit not in UNITS_M:
            raise SurveyError(f"unit {unit!r}: expected one of {sorted(UNITS_M)}")
        found, source = unit, "given"
    if found is None:
        raise SurveyError(
            f"{path}: the file names no linear unit (no GeoTIFF unit key or WKT); "
            "give one (--units m|ft|us-ft) or the CRS as WKT (--crs-wkt FILE)"
        )
    grey = None
    dims = set(las.point_format.dimension_names)
    if {"red", "green", "blue"} <= dims:
        rgb = np.stack([np.asarray(las.red), np.asarray(las.green), np.asarray(las.blue)], axis=1).astype(np.float32)
        # LAS stores 16-bit colour; many writers put 8-bit values in it unscaled
        scale = 255.0 if float(rgb.max()) <= 255.0 else 65535.0
        if float(rgb.max()) > 0:
            grey = (rgb @ np.array([0.299, 0.587, 0.114], np.float32)) / scale
    if grey is None and "intensity" in dims:
        # no colour: the return intensity is the laser's reflectance, a texture all the same
        inten = np.asarray(las.intensity, np.float32)
        lo, hi = np.percentile(inten, [1, 99])
        if hi > lo:
            grey = np.clip((inten - lo) / (hi - lo), 0.0, 1.0)
    return SurveyPoints(
        x=np.asarray(las.x, np.float64),
        y=np.asarray(las.y, np.float64),
        z=np.asarray(las.z, np.float64),
        grey=grey,
        unit=found,
        unit_source=source,
        crs_wkt=wkt,
        path=str(path),
    )


@dataclass(frozen=True)
class Orthophoto:
    """A grey orthophoto in [0, 1] (and its colour, when it has one) and its world file: CRS (x, y)
    of pixel (col, row) centres is ``(a*col + b*row + c, d*col + e*row + f)``."""

    grey: np.ndarray  # float32 (H, W)
    a: float
    b: float
    c: float
    d: float
    e: float
    f: float
    colour: np.ndarray | None = None  # uint8 (H, W, 3) BGR, as OpenCV reads it

    def pixel_of(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(col, row) of CRS points (float arrays)."""
        det = self.a * self.e - self.b * self.d
        dx, dy = x - self.c, y - self.f
        return (self.e * dx - self.b * dy) / det, (-self.d * dx + self.a * dy) / det


def read_orthophoto(image: str | Path, world: str | Path) -> Orthophoto:
    """Read an orthophoto (any format OpenCV reads) and its six-line world file (A D B E C F); a
    colour image keeps its colour (BGR) beside the grey."""
    img = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE)  # the grey as it always was (a JPEG's own luma)
    if img is None:
        raise SurveyError(f"{image}: not an image OpenCV can read")
    colour = cv2.imread(str(image), cv2.IMREAD_COLOR)
    if (
        colour is not None
        and np.array_equal(colour[..., 0], colour[..., 1])
        and np.array_equal(colour[..., 1], colour[..., 2])
    ):
        colour = None  # a grey image read as three equal channels has no colour
    try:
        vals = [float(v) for v in Path(world).read_text().split()]
    except (OSError, ValueError) as e:
        raise SurveyError(f"{world}: not a world file ({e})") from e
    if len(vals) != 6:
        raise SurveyError(f"{world}: a world file has 6 numbers (A D B E C F), this one {len(vals)}")
    a, d, b, e, c, f = vals
    if abs(a * e - b * d) < 1e-12:
        raise SurveyError(f"{world}: the pixel size is zero (A={a}, E={e})")
    return Orthophoto(img.astype(np.float32) / 255.0, a, b, c, d, e, f, colour)


Polygon = list[np.ndarray]  # exterior ring, then holes; each (N, 2) CRS x, y


def read_water(path: str | Path) -> list[Polygon]:
    """Water polygons from a GeoJSON FeatureCollection of Polygon/MultiPolygon features (CRS units)."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise SurveyError(f"{path}: not a readable GeoJSON file ({e})") from e
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection" or not isinstance(doc.get("features"), list):
        raise SurveyError(f"{path}: expected a GeoJSON FeatureCollection with a 'features' list")
    out: list[Polygon] = []
    for i, feat in enumerate(doc["features"]):
        geom = feat.get("geometry") if isinstance(feat, dict) else None
        kind = geom.get("type") if isinstance(geom, dict) else None
        if kind == "Polygon":
            polys = [geom["coordinates"]]
        elif kind == "MultiPolygon":
            polys = geom["coordinates"]
        else:
            raise SurveyError(f"{path}: feature {i}: geometry type {kind!r}, expected Polygon or MultiPolygon")
        for rings in polys:
            try:
                arrs = [np.asarray(ring, np.float64)[:, :2] for ring in rings]
            except (TypeError, ValueError, IndexError) as e:
                raise SurveyError(f"{path}: feature {i}: a ring is not a list of [x, y] positions") from e
            if not arrs or any(len(a) < 3 for a in arrs):
                raise SurveyError(f"{path}: feature {i}: a polygon ring needs at least 3 positions")
            if not all(np.all(np.isfinite(a)) for a in arrs):
                raise SurveyError(f"{path}: feature {i}: a position is not a finite number")
            out.append(arrs)
    return out
