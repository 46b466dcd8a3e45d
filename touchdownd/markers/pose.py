"""One pose interface for the five marker systems of the ambiguity study (SPEC.md §3).

``PoseEstimator(system, K, size_m).estimate(grey)`` returns, per marker found, the chosen 6-DoF
solution and the alternative:

* ``apriltag-48h12``, ``apriltag-24h10``: libapriltag's detection (``tagCustom48h12``,
  ``tagCustom24h10``); the pose of its four corners by OpenCV's IPPE for a square
  (``solvePnPGeneric``, ``SOLVEPNP_IPPE_SQUARE``), which gives the two solutions of a planar
  square: the one that reprojects better is chosen, as libapriltag's own pose does;
* ``whycode-orig``, ``whycode-ellipse``: the circle's two solutions, chosen by the teeth's phase
  or by the radial edges (``touchdownd.perception.whycode``);
* ``whycode-multi``: the same markers, chosen together by the plane through their centres
  (at least 3 in view; fewer: none is reported, there being no plane).

``size_m`` is the printed size: an AprilTag's whole width (its detected border square is
``width_at_border / total_width`` of it), a WhyCode marker's black disc diameter. Frames: the
marker's x right, y up, z out of its face, in the camera frame (x right, y down, z forward).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from touchdownd.perception import whycode
from touchdownd.perception.marker_pose import square_object, square_solutions
from touchdownd.perception.whycode import MarkerPose

SYSTEMS = ("apriltag-48h12", "apriltag-24h10", "whycode-orig", "whycode-ellipse", "whycode-multi")
FAMILY = {"apriltag-48h12": "tagCustom48h12", "apriltag-24h10": "tagCustom24h10"}


@dataclass(frozen=True)
class PoseResult:
    """One marker: its ID, where its centre is in the image (px), the chosen solution and the
    other one (None where the method has no alternative)."""

    marker_id: int
    centre_px: tuple[float, float]
    chosen: MarkerPose
    alternative: MarkerPose | None


WRONG_SOLUTION_DEG = 5.0


def normal_error_deg(normal: np.ndarray, truth: np.ndarray) -> float:
    """The angle (deg) between a solution's marker normal and the true one (unit vectors)."""
    return math.degrees(math.acos(max(-1.0, min(1.0, float(np.asarray(normal) @ np.asarray(truth))))))


def wrong_solution(chosen: np.ndarray, alternative: np.ndarray | None, truth: np.ndarray) -> bool:
    """The study's test of a choice: the chosen solution's normal is more than ``WRONG_SOLUTION_DEG``
    off the true normal, or the alternative's (None: no alternative) is nearer it."""
    e = normal_error_deg(chosen, truth)
    return e > WRONG_SOLUTION_DEG or (alternative is not None and normal_error_deg(alternative, truth) < e)


class PoseEstimator:
    """Detection and pose for one system (module docstring)."""

    def __init__(self, system: str, K: np.ndarray, size_m: float, bits: int = 6, threads: int = 1) -> None:
        if system not in SYSTEMS:
            raise ValueError(f"marker system {system!r}: expected one of {', '.join(SYSTEMS)}")
        if not size_m > 0:
            raise ValueError(f"marker size {size_m!r} m: expected > 0")
        self.system, self.K, self.size_m = system, np.asarray(K, float), size_m
        self._tag = None
        self._whycode = None
        if system in FAMILY:
            from touchdownd.perception.markers import make_detector
            from touchdownd.perception.tags import family_info

            info = family_info(FAMILY[system])
            self._tag = make_detector(FAMILY[system], 1, threads)
            half = size_m * float(info["width_at_border"]) / float(info["total_width"]) / 2.0
            self._object = square_object(half)
        else:
            self._whycode = whycode.WhyCodeDetector(bits=bits)

    def estimate(self, grey: np.ndarray) -> list[PoseResult]:
        if self._tag is not None:
            return self._apriltag(grey)
        return self._whycode_poses(grey)

    def _apriltag(self, grey: np.ndarray) -> list[PoseResult]:
        out = []
        assert self._tag is not None
        for d in self._tag.detect(grey):
            found = square_solutions(d.corners, self._object, self.K)
            if found is not None:
                out.append(PoseResult(int(d.tag_id), (float(d.center[0]), float(d.center[1])), *found))
        return out

    def _whycode_poses(self, grey: np.ndarray) -> list[PoseResult]:
        assert self._whycode is not None
        radius = self.size_m / 2.0
        found = [m for m in self._whycode.detect(grey) if m.marker_id is not None]
        if self.system == "whycode-multi":
            if len(found) < 3:
                return []
            pairs = [whycode.solutions(m, self.K, radius) for m in found]
            chosen = whycode.choose_multi(pairs)
            return [PoseResult(int(m.marker_id), m.centre_px, c, a) for m, (c, a) in zip(found, chosen, strict=True)]  # type: ignore[arg-type]
        method = "orig" if self.system == "whycode-orig" else "ellipse"
        out = []
        for m in found:
            c, a = whycode.choose(grey, m, self.K, radius, method)
            out.append(PoseResult(int(m.marker_id), m.centre_px, c, a))  # type: ignore[arg-type]
        return out
