"""Ground truth of the unmarked-ground work on a terrain model: can the vehicle land here?

Two truths, for two purposes:

* the **labels** (``touchdownd.terrain.labels``; ``TerrainModel.safe``): the
  source's rule, what the classifier learns, which looks at up to 2 m around
  each cell;
* the **vehicle's** (``vehicle_truth``): the two-radii rule of the geometric
  check on the survey's own heights, what the vehicle touches and sweeps,
  with the bench's own constants (``TruthRadii``, ``BENCH_TRUTH``: a DJI
  Matrice 350's, the config's shipped defaults), never the config under
  test: a config that shrank its radii must not make its own landings safe.

``footprint_label_safe`` is the labels' verdict on a whole footprint disc
(what the simulator reports at touchdown); ``site_relief`` what the survey
shows in the vehicle's discs. Cells: (row, col) of the model's grid, row 0
north; metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from touchdownd.config import Config
from touchdownd.terrain.model import TerrainModel


@dataclass(frozen=True)
class TruthRadii:
    """The vehicle's truth's constants (m): the skids' contact radius, the propellers' reach, the
    height tolerance, and the footprint disc the labels' verdict covers."""

    contact_radius_m: float = 0.55
    propeller_radius_m: float = 0.8
    tolerance_m: float = 0.10
    footprint_radius_m: float = 1.0


BENCH_TRUTH = TruthRadii()


def _around(model: TerrainModel, r: int, c: int, radius_m: float) -> tuple[tuple[slice, slice], np.ndarray] | None:
    """The grid window holding the disc of ``radius_m`` around cell (r, c) and each of its cells'
    distance from it (m); None when the disc reaches off the grid."""
    n = int(math.ceil(radius_m / model.resolution_m))
    if not (n <= r < model.shape[0] - n and n <= c < model.shape[1] - n):
        return None
    yy, xx = np.mgrid[-n : n + 1, -n : n + 1]
    return np.s_[r - n : r + n + 1, c - n : c + n + 1], np.hypot(yy, xx) * model.resolution_m


def footprint_label_safe(model: TerrainModel, r: int, c: int, radius_m: float) -> bool:
    """Every cell within ``radius_m`` of cell (r, c) is label-safe and surveyed (False off the grid)."""
    around = _around(model, r, c, radius_m)
    if around is None:
        return False
    sl, dist = around
    disc = dist <= radius_m
    return bool(model.safe[sl][disc].all() and model.valid[sl][disc].all())


def vehicle_truth(model: TerrainModel, r: int, c: int, g: TruthRadii = BENCH_TRUTH) -> bool:
    """Whether the vehicle can land with its centre on cell (r, c), by the survey's own surface
    (what the stereo check never sees): inside the contact circle no ground more than
    ``tolerance_m`` above or below the cell, inside the propeller disc none more than that above
    it, and the whole propeller disc surveyed and dry. The G4S rule on the true heights; the
    labels' rule (``truth_safe``) judges a wider neighbourhood (its 2 m surface-variation disc,
    and every cell of the 1 m site disc)."""
    around = _around(model, r, c, g.propeller_radius_m)
    if around is None:
        return False
    sl, dist = around
    prop = dist <= g.propeller_radius_m
    dh = model.height_m[sl] - model.height_m[r, c]
    if not (model.valid[sl][prop].all() and not model.water[sl][prop].any()):
        return False
    if np.abs(dh[dist <= g.contact_radius_m]).max() > g.tolerance_m:
        return False
    return bool(dh[prop].max() <= g.tolerance_m)


def site_relief(model: TerrainModel, r: int, c: int, cfg: Config) -> dict[str, float]:
    """What the survey says around a site (m, against the site's own height): the largest height
    difference inside the contact and the footprint circles, the highest rise inside the propeller
    disc: the ground truth of what the geometric rules look at (the labels' 2 m surface-variation
    disc reaches farther)."""
    g = cfg.geometric
    n = int(math.ceil(max(g.propeller_radius_m, g.footprint_radius_m) / model.resolution_m))
    r0, r1, c0, c1 = max(0, r - n), min(model.shape[0], r + n + 1), max(0, c - n), min(model.shape[1], c + n + 1)
    dh = model.height_m[r0:r1, c0:c1] - model.height_m[r, c]
    rr, cc = np.mgrid[r0:r1, c0:c1]
    dist = np.hypot(rr - r, cc - c) * model.resolution_m
    return {
        "contact_max_abs": round(float(np.abs(dh[dist <= g.contact_radius_m]).max()), 3),
        "footprint_max_abs": round(float(np.abs(dh[dist <= g.footprint_radius_m]).max()), 3),
        "propeller_max_rise": round(float(dh[dist <= g.propeller_radius_m].max()), 3),
    }
