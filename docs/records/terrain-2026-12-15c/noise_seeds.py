# The stereo check on the rendered G4S ledge across noise seeds (docs/unmarked.md, the
# limit under "Stereo geometric check"). Run from the repository root:
#   .venv/bin/python docs/records/terrain-2026-12-15c/noise_seeds.py orig 0 0     # the check as shipped
#   .venv/bin/python docs/records/terrain-2026-12-15c/noise_seeds.py B 0.08 0.001  # the stricter protrusion test tried
# Prints, per seed, each world's window safety and the frames called unsafe (of 10).
import dataclasses
import sys

sys.path.insert(0, "tests")
import math

import cv2
import numpy as np
import test_stereo_render as T

import touchdownd.perception.geometric as G
from touchdownd.config import GeometricConfig
from touchdownd.perception.geometric import SiteWindow

orig_call = G.GeometricDecider.__call__
MODE = sys.argv[1]
MIN = float(sys.argv[2])
SHARE = float(sys.argv[3])


def patched(self: G.GeometricDecider, drop_m: np.ndarray) -> tuple:
    raw = drop_m
    v, mask = orig_call(self, drop_m)
    if MODE == "orig" or not math.isfinite(v.altitude_m) or v.radius_px == 0:
        return v, mask
    h, w = raw.shape
    cy, cx = h // 2, w // 2
    sm = self._drops[-1]
    seedp = (sm[0] / np.maximum(sm[1], 1e-6))[cy - 2 : cy + 3, cx - 2 : cx + 3]
    seed = float(np.median(seedp))
    filled = np.where(np.isfinite(raw), raw, np.float32(1e6)).astype(np.float32)
    med = cv2.medianBlur(filled, 5)
    high = (med < seed - self.cfg.tolerance_m).astype(np.uint8)
    k = max(1, int(round(self.f_px * MIN / v.altitude_m)))
    high = cv2.morphologyEx(high, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0
    share = G._disc_share(high, v.centre_px, v.outer_radius_px)
    safe = v.safe and share <= SHARE
    return dataclasses.replace(v, safe=safe, protrusion_share=max(share, v.protrusion_share)), mask


G.GeometricDecider.__call__ = patched
T.GeometricDecider = G.GeometricDecider
alts = [5.4 - 0.2 * i for i in range(10)]
cfg = GeometricConfig()
for seed in (0, 2, 5):
    row = []
    for kind in ("flat", "ledge", "ledge+rock"):
        import test_stereo_render as TT

        orig_rng = np.random.default_rng
        TT.np.random.default_rng = lambda s=None, _o=orig_rng, _seed=seed: _o(_seed)
        vs = [v for v, _, _ in T._descend(T.site_world(kind), cfg, alts)]
        TT.np.random.default_rng = orig_rng
        w = SiteWindow(cfg)
        [w.add(v) for v in vs]
        row.append((kind, round(w.safety, 2), sum(not v.safe for v in vs)))
    print(MODE, MIN, SHARE, "seed", seed, row)
