"""The ambiguity study (touchdownd.markers.study): its JSON, on short videos."""

from __future__ import annotations

import math

import numpy as np

from touchdownd.markers.study import TRAJECTORIES, camera_pose, run_study


def test_the_study_reports_every_asked_system_with_sane_rates():
    out = run_study(seed=1, seconds=0.5, systems=("apriltag-24h10", "whycode-ellipse"))
    assert [s["name"] for s in out["systems"]] == ["apriltag-24h10", "whycode-ellipse"]
    for s in out["systems"]:
        assert set(s) == {"name", "r", "r_by_fps", "wrong_solution_rate", "detection_rate", "hz", "frames"}
        assert s["frames"] == 3 * (15 + 5)  # three trajectories at 30 and 10 FPS
        assert s["detection_rate"] > 0.8 and 0.0 <= s["r"] <= 1.0 and s["hz"] > 0
        assert 0.0 <= s["wrong_solution_rate"] <= 1.0
    assert out["marker_px"]["min"] > 50  # the 0.3 m marker is never tiny here
    same = out["same_frames"]
    assert set(same["hz"]) == {"apriltag-48h12", "apriltag-24h10", "whycode-orig", "whycode-ellipse", "whycode-multi"}
    assert min(same["detection_rate"].values()) > 0.8 and same["frames"] == 10
    assert run_study(seed=1, seconds=0.5, systems=("whycode-ellipse",))["systems"][0]["r"] == out["systems"][1]["r"]


def test_the_trajectories_look_at_the_marker_from_where_they_say():
    for traj in TRAJECTORIES:
        for s in (0.0, 0.5, 1.0):
            R, t = camera_pose(traj, s, (0.0, 0.0), np.zeros(2))
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
            off_axis = math.degrees(math.acos(-t @ R[:, 2] / np.linalg.norm(t)))  # the line of sight vs the normal
            lo, hi = {"descend": (0, 12), "orbit": (30, 40), "orbit-high": (8, 16)}[traj]
            assert lo <= off_axis <= hi, (traj, s, off_axis)
            assert t[2] > 1.0  # in front of the camera
