"""``touchdownd bench groundmap``: what one map update costs on one core (issue 28's budget:
<= 10 ms per classifier frame and per depth frame). Tooling: nothing here flies.

A vehicle flies a seeded random path 15-40 m up; each step it fuses one classifier frame
(a ``grid`` x ``grid`` safe-share grid over a 1920x1440 frame of the wide camera, the gimbal
at a random oblique pan/tilt) and one depth frame (``points`` ground points of a downward
depth camera, 80 x 60 by default, with its footprint), then asks for the candidates. Times
are wall seconds of this process with OpenCV held to one thread, per call; the summary
gives the median, p95 and max in ms.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from touchdownd.camera_model import CameraModel
from touchdownd.groundmap.candidates import candidates
from touchdownd.groundmap.grid import GroundMap, MapConfig, MapPose

CAMERA = CameraModel("bench-wide", "wide", 6.29, 4.71, 4.5, resolution=(1920, 1440))


def _ms(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs) * 1000.0
    return {"p50": round(float(np.median(a)), 3), "p95": round(float(np.percentile(a, 95)), 3),
            "max": round(float(a.max()), 3)}  # fmt: skip


def bench_groundmap(frames: int = 300, seed: int = 0, grid: int = 32, points: int = 4800) -> dict[str, Any]:
    """Run the bench (module docstring); returns the JSON summary."""
    import cv2

    cv2.setNumThreads(1)
    rng = np.random.default_rng(seed)
    cfg = MapConfig()
    m = GroundMap.around(0.0, 0.0, cfg)
    n = e = 0.0
    t_cls: list[float] = []
    t_depth: list[float] = []
    t_cand: list[float] = []
    for k in range(frames):
        now = 0.1 * k
        n += rng.normal(0.0, 0.8)
        e += rng.normal(0.0, 0.8)
        height = float(rng.uniform(15.0, 40.0))
        heading = float(rng.uniform(-180.0, 180.0))
        pose = MapPose(now, n, e, -height, heading, float(rng.normal(0, 3)), float(rng.normal(0, 3)),
                       float(rng.uniform(-90, 90)), float(rng.uniform(-80, -20)), 0.0)  # fmt: skip
        share = np.clip(rng.random((grid, grid)) * 1.2 - 0.1, 0.0, 1.0)
        t0 = time.perf_counter()
        m.add_classified(share, CAMERA, 1.0, CAMERA.resolution, pose, now)
        t_cls.append(time.perf_counter() - t0)
        # a downward depth frame: points on rough ground around the nadir, within its footprint
        half = 0.5 * min(height, 20.0)
        pts = np.column_stack([n + rng.uniform(-half, half, points), e + rng.uniform(-half, half, points),
                               rng.normal(0.0, 0.05, points)])  # fmt: skip
        foot = np.array([[n - half, e - half], [n - half, e + half], [n + half, e + half], [n + half, e - half]])
        t0 = time.perf_counter()
        m.add_depth(pts, foot, pose, now)
        t_depth.append(time.perf_counter() - t0)
        if k % 5 == 0:
            t0 = time.perf_counter()
            candidates(m, now, (n, e))
            t_cand.append(time.perf_counter() - t0)
    return {
        "benchmark": "groundmap",
        "seed": seed,
        "frames": frames,
        "grid": grid,
        "depth_points": points,
        "map_cells": cfg.size**2,
        "cell_m": cfg.cell_m,
        "classifier_frame_ms": _ms(t_cls),
        "depth_frame_ms": _ms(t_depth),
        "candidates_ms": _ms(t_cand),
        "budget_ms": 10.0,
        "within_budget": bool(np.percentile(t_cls, 95) <= 0.010 and np.percentile(t_depth, 95) <= 0.010),
        "map_summary": m.summary(0.1 * frames),
    }
