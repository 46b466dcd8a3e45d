"""WhyCode (touchdownd.perception.whycode): the ID words, every generated marker read back (flat and
in perspective), and the two pose solutions of the circle, one of which is the truth."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from touchdownd.markers.scene import marker_view
from touchdownd.perception import whycode as w

K = np.array([[800.0, 0.0, 640.0], [0.0, 800.0, 480.0], [0.0, 0.0, 1.0]])


def rot(axis: str, deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def facing(tilt: float, azimuth: float, spin: float) -> np.ndarray:
    """The marker's axes in the camera frame: facing the camera, tilted ``tilt`` deg about an
    axis at ``azimuth``, turned ``spin`` deg in its plane."""
    return rot("z", azimuth) @ rot("x", tilt) @ rot("z", -azimuth) @ np.diag([1.0, -1.0, -1.0]) @ rot("z", spin)


def test_the_ids_are_the_aperiodic_necklaces():
    assert [w.id_count(b) for b in (6, 7, 8)] == [9, 18, 30]
    for bits in (6, 7, 8):
        for i, code in enumerate(w.codes(bits)):
            for k, r in enumerate(w.rotations(code, bits)):
                assert w.decode_word(r, bits) == (i + 1, (bits - k) % bits)  # any start reads the same ID
    assert w.decode_word(0b010101, 6)[0] is None and w.decode_word(0, 6)[0] is None  # periodic: no ID
    with pytest.raises(ValueError, match="expected one of"):
        w.codes(5)
    with pytest.raises(ValueError, match="expected 1..9"):
        w.sectors(10, 6)


@pytest.mark.parametrize("bits", [6, 7, 8])
def test_every_generated_marker_reads_back_as_its_id(bits):
    for mid in range(1, w.id_count(bits) + 1):
        canvas = np.full((480, 640), 200, np.uint8)
        canvas[100:356, 200:456] = w.marker_image(mid, bits, 256)
        found = w.WhyCodeDetector(bits=bits).detect(canvas)
        assert [m.marker_id for m in found] == [mid]
        m = found[0]
        assert m.centre_px == pytest.approx((327.5, 227.5), abs=0.2)
        assert abs(math.remainder(m.rotation_rad, 2 * math.pi)) < math.radians(3)  # its +x to the right
        svg = ET.fromstring(w.marker_svg(mid, bits))
        assert svg.get("width") == "260mm"
        assert sum(1 for e in svg if e.tag.endswith("path")) == bits  # one black tooth per bit


def test_markers_in_perspective_read_back_and_one_pose_solution_is_the_truth():
    rng = np.random.default_rng(1)
    read = poses = 0
    n = 40
    worst_normal = worst_centre = 0.0
    for _ in range(n):
        bits = int(rng.choice([6, 7, 8]))
        mid = int(rng.integers(1, w.id_count(bits) + 1))
        R = facing(rng.uniform(0, 55), rng.uniform(0, 360), rng.uniform(0, 360))
        dist = rng.uniform(1.5, 3.5)  # the 0.2 m marker 46-107 px across
        t = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), 1.0]) * dist
        img = marker_view(w.marker_image(mid, bits, 512), 0.1, R, t, K, (1280, 960))
        found = w.WhyCodeDetector(bits=bits).detect(img)
        read += [m.marker_id for m in found] == [mid]
        if found:
            sols = w.circle_poses(found[0].conic(), K, 0.1)
            normal_err = min(math.degrees(math.acos(min(1.0, float(s.normal @ R[:, 2])))) for s in sols)
            centre_err = min(float(np.linalg.norm(s.centre - t)) / dist for s in sols)
            worst_normal, worst_centre = max(worst_normal, normal_err), max(worst_centre, centre_err)
            poses += normal_err < 3.0 and centre_err < 0.02
    assert read == n and poses == n, (read, poses, worst_normal, worst_centre)


def test_the_two_solutions_of_a_tilted_circle_are_its_mirror_images():
    R = facing(40.0, 30.0, 0.0)
    t = np.array([0.1, -0.05, 2.0])
    img = marker_view(w.marker_image(3, 6, 512), 0.1, R, t, K, (1280, 960))
    (m,) = w.WhyCodeDetector(bits=6).detect(img)
    a, b = w.circle_poses(m.conic(), K, 0.1)
    # both face the camera, tilted by about the same angle from the line of sight, either side of it
    sight = t / np.linalg.norm(t)
    assert a.normal @ sight < 0 and b.normal @ sight < 0
    assert math.acos(-a.normal @ sight) == pytest.approx(math.acos(-b.normal @ sight), abs=math.radians(2))
    assert math.degrees(math.acos(a.normal @ b.normal)) > 60.0
    with pytest.raises(ValueError, match="not the image of a circle"):
        w.circle_poses(np.diag([1.0, 1.0, 1.0]), K, 0.1)


def _truth_err(p: w.MarkerPose, R: np.ndarray) -> float:
    return max(math.degrees(math.acos(min(1.0, float(p.R[:, k] @ R[:, k])))) for k in range(3))  # the worst axis (deg)


@pytest.mark.parametrize("method", ["orig", "ellipse"])
def test_the_single_marker_choices_pick_the_true_solution_of_a_tilted_marker(method):
    rng = np.random.default_rng(3)
    right = n = 0
    for _ in range(30):
        mid = int(rng.integers(1, 10))
        R = facing(rng.uniform(20, 55), rng.uniform(0, 360), rng.uniform(0, 360))
        t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), 1.0]) * rng.uniform(1.0, 2.5)
        img = marker_view(w.marker_image(mid, 6, 512), 0.1, R, t, K, (1280, 960))
        (m,) = w.WhyCodeDetector(bits=6).detect(img)
        chosen, other = w.choose(img, m, K, 0.1, method)
        n += 1
        right += _truth_err(chosen, R) < 8.0
        assert min(_truth_err(chosen, R), _truth_err(other, R)) < 8.0  # one of them is the truth
        # the camera's position in the marker frame, within what 8 deg of the axes moves it
        truth = -R.T @ t
        assert min(np.linalg.norm(p.camera_in_marker() - truth) for p in (chosen, other)) < 0.14 * np.linalg.norm(t)
    assert right >= 27, right  # measured 28-30 of 30 on these noiseless views
    with pytest.raises(ValueError, match="expected one of"):
        w.choose(img, m, K, 0.1, "multi")


def test_multi_decides_every_marker_of_a_bundle_by_their_plane():
    R = facing(35.0, 70.0, 20.0)
    centre = np.array([0.05, 0.02, 2.0])
    pairs = []
    truth = []
    for k, (dx, dy) in enumerate([(-0.3, -0.3), (0.3, -0.3), (0.0, 0.35), (0.3, 0.3)]):
        t = centre + R[:, 0] * dx + R[:, 1] * dy
        img = marker_view(w.marker_image(k + 1, 6, 512), 0.08, R, t, K, (1280, 960))
        (m,) = w.WhyCodeDetector(bits=6).detect(img)
        pairs.append(w.solutions(m, K, 0.08))
        truth.append(R)
    for (chosen, _), R_true in zip(w.choose_multi(pairs), truth, strict=True):
        assert _truth_err(chosen, R_true) < 8.0
    with pytest.raises(ValueError, match="at least 3"):
        w.choose_multi(pairs[:2])


def test_reset_forgets_the_adapted_threshold_and_the_sweep():
    """A new flight starts from the detector's first threshold, not from where the last one left
    it (a worker serves many flights: its answers must not depend on the ones before)."""
    img = w.marker_image(2, 6, 300)
    blank = np.full((300, 300), 128, np.uint8)
    det = w.WhyCodeDetector(bits=6)
    assert [m.marker_id for m in det.detect(img)] == [2] and det.threshold is not None
    for _ in range(5):
        det.detect(blank)  # misses sweep the threshold
    assert det._sweep == 5
    det.reset()
    assert det.threshold is None and det._sweep == 0
    started = w.WhyCodeDetector(bits=6, threshold=40.0)
    started.detect(blank)
    started.reset()
    assert started.threshold == 40.0
