"""The five systems' pose (touchdownd.markers.pose) on synthetic views with known poses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from touchdownd.markers.pose import SYSTEMS, PoseEstimator
from touchdownd.markers.scene import apriltag_image, marker_view, plane_view
from touchdownd.perception import whycode

K = np.array([[900.0, 0.0, 640.0], [0.0, 900.0, 480.0], [0.0, 0.0, 1.0]])


def facing(tilt: float, azimuth: float, spin: float) -> np.ndarray:
    def rz(d: float) -> np.ndarray:
        a = math.radians(d)
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    a = math.radians(tilt)
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    return rz(azimuth) @ rx @ rz(-azimuth) @ np.diag([1.0, -1.0, -1.0]) @ rz(spin)


def err_deg(a: np.ndarray, b: np.ndarray) -> float:
    return max(math.degrees(math.acos(min(1.0, float(a[:, k] @ b[:, k])))) for k in range(3))


def view(system: str, R: np.ndarray, t: np.ndarray, size_m: float) -> np.ndarray:
    if system.startswith("apriltag"):
        fam = {"apriltag-48h12": "tagCustom48h12", "apriltag-24h10": "tagCustom24h10"}[system]
        return plane_view(apriltag_image(fam, 3, 700), size_m, R, t, K, (1280, 960), background=255)
    if system == "whycode-multi":  # a bundle: four markers on one board, 2.5 diameters apart
        board = np.full((1400, 1400), 255, np.uint8)
        for k, (r, c) in enumerate([(100, 100), (100, 800), (800, 100), (800, 800)]):
            board[r : r + 500, c : c + 500] = whycode.marker_image(k + 1, 6, 500, margin=0.0)
        return plane_view(board, size_m * 1400 / 500, R, t, K, (1280, 960), background=255)
    return marker_view(whycode.marker_image(3, 6, 512), size_m / 2, R, t, K, (1280, 960), background=255)


@pytest.mark.parametrize("system", SYSTEMS)
def test_each_system_finds_the_true_pose_among_its_solutions(system):
    est = PoseEstimator(system, K, 0.3)
    R = facing(40.0, 25.0, 10.0)
    t = np.array([0.1, -0.05, 2.5])
    res = est.estimate(view(system, R, t, 0.3))
    assert res, system
    for r in res:
        cands = [r.chosen] + ([r.alternative] if r.alternative is not None else [])
        assert min(err_deg(c.R, R) for c in cands) < 6.0
        assert err_deg(r.chosen.R, R) < 6.0  # tilted 40 deg: the choice is right
    if system != "whycode-multi":
        (r,) = res
        assert r.marker_id == 3 and np.linalg.norm(r.chosen.t - t) < 0.05 * np.linalg.norm(t)
    else:
        assert sorted(r.marker_id for r in res) == [1, 2, 3, 4]


def test_bad_systems_and_sizes_are_named():
    with pytest.raises(ValueError, match="expected one of"):
        PoseEstimator("aruco", K, 0.3)
    with pytest.raises(ValueError, match="expected > 0"):
        PoseEstimator("whycode-orig", K, 0.0)
