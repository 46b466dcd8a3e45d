"""``touchdownd markers study``: the source's orientation-ambiguity study (SPEC.md §3, Table 2
and 3), in simulation and with what the source lacked, the true poses.

Each system's marker, at the same printed size (``SIZE_M``, 0.30 m as in the source: an
AprilTag's whole width, a WhyCode disc's diameter; Multi's bundle is four such WhyCode markers
on one board, 0.42 m apart), is filmed by a pinhole camera (``FRAME`` px, ``FOCAL_PX``) along
three seeded trajectories of 6 s each (``PATH_S``; ``seconds`` films only their first part):

* ``descend``: from 3.0 m to 1.4 m above the marker, slightly off its axis, looking at it;
* ``orbit``: 2.2 m away at 55 deg elevation, a quarter turn around it (35 deg off its axis);
* ``orbit-high``: the same at 78 deg elevation (12 deg off its axis: where the two solutions
  of a marker are nearest, and flips come easiest);

with attitude wobble (two sines of 1.5 deg and 1 deg, and 0.2 deg of jitter), motion blur (the
exposure's 1/100 s, two sub-frames), Gaussian blur (0.8 px) and sensor noise (3 DN), at two
frame rates (30 and 10 FPS). Each frame's pose runs through ``touchdownd.markers.pose``.

Reported per system: ``r``, the discontinuity rate of Eq. 10-11 (``touchdownd.markers.ambiguity``,
on the camera's position in the marker frame and the marker's orientation) averaged over the
videos, and per frame rate; ``wrong_solution_rate``, of the frames with a pose, those whose
chosen solution's normal is more than 5 deg off the truth or nearer it than the alternative's
is not; ``detection_rate``, frames with a pose of the system's marker over all frames;
``hz``, frames per second of CPU time of detection and pose on one core (process CPU time, so
another job on the machine slows the wall clock, not this figure much). For Multi the series is
its bundle's first marker (ID 1). ``same_frames``: every system's Hz on the very same frames,
all markers on one board (``same_frames_hz``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from touchdownd.markers.ambiguity import PoseSample, quat_from_matrix, summary
from touchdownd.markers.pose import SYSTEMS, PoseEstimator, wrong_solution
from touchdownd.markers.scene import apriltag_image, plane_view
from touchdownd.perception import whycode

FRAME = (960, 720)
FOCAL_PX = 800.0
SIZE_M = 0.30
RATES = (30, 10)
TRAJECTORIES = ("descend", "orbit", "orbit-high")
EXPOSURE_S = 0.01
PATH_S = 6.0  # how long each trajectory takes (s): its speed
TAG_ID = 3  # of each AprilTag family, and the single WhyCode marker's


def K() -> np.ndarray:
    w, h = FRAME
    return np.array([[FOCAL_PX, 0.0, w / 2.0], [0.0, FOCAL_PX, h / 2.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Board:
    """What is printed: the image, its width (m), and the ID whose pose is followed."""

    image: np.ndarray
    width_m: float
    follow_id: int


def board(system: str) -> Board:
    if system == "apriltag-48h12":
        return Board(apriltag_image("tagCustom48h12", TAG_ID, 600), SIZE_M, TAG_ID)
    if system == "apriltag-24h10":
        return Board(apriltag_image("tagCustom24h10", TAG_ID, 700), SIZE_M, TAG_ID)
    if system == "whycode-multi":
        px = 400  # each marker's disc, 1.4 diameters apart edge to edge
        img = np.full((int(px * 3.4), int(px * 3.4)), 255, np.uint8)
        for k, (r, c) in enumerate([(0, 0), (0, 2), (2, 0), (2, 2)]):
            y, x = int(r * 1.2 * px), int(c * 1.2 * px)
            img[y : y + px, x : x + px] = whycode.marker_image(k + 1, 6, px, margin=0.0)
        return Board(img, SIZE_M * img.shape[1] / px, 1)
    img = whycode.marker_image(TAG_ID, 6, 512)
    return Board(img, SIZE_M * 1.3, TAG_ID)  # marker_image's margin: 15 % of the diameter each side


def camera_pose(
    traj: str, s: float, rng_phase: tuple[float, float], jitter: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The marker's axes (R) and centre (t) in the camera frame at ``s`` (0..1 of the video)."""
    if traj == "descend":
        c = np.array([0.25 - 0.2 * s, -0.15 + 0.1 * s, 3.0 - 1.6 * s])
        heading = np.array([0.0, 1.0, 0.0])
    else:
        elev = math.radians(55.0 if traj == "orbit" else 78.0)
        az = math.radians(-45.0 + 90.0 * s)
        d = 2.2
        c = d * np.array([math.cos(elev) * math.sin(az), -math.cos(elev) * math.cos(az), math.sin(elev)])
        heading = np.array([-math.sin(az), math.cos(az), 0.0])  # the image's top toward the marker's far side
    f = -c / np.linalg.norm(c)
    # wobble: two sines and jitter, about the camera's right and top axes
    p1, p2 = rng_phase
    tt = s * PATH_S
    wob = np.radians(
        [
            1.5 * math.sin(2 * math.pi * 0.9 * tt + p1) + jitter[0],
            1.0 * math.sin(2 * math.pi * 1.7 * tt + p2) + jitter[1],
        ]
    )
    up = heading - (heading @ f) * f
    up /= np.linalg.norm(up)
    right = np.cross(f, up)
    f = f + wob[0] * up + wob[1] * right
    f /= np.linalg.norm(f)
    y_c = -(up - (up @ f) * f)
    y_c /= np.linalg.norm(y_c)
    x_c = np.cross(y_c, f)
    rwc = np.stack([x_c, y_c, f])  # rows: camera axes in the marker (world) frame
    return rwc, -rwc @ c


def render(
    b: Board, R: np.ndarray, t: np.ndarray, R2: np.ndarray, t2: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """One exposure: two sub-frames (the pose at the exposure's start and end), blur, noise."""
    k = K()
    a = plane_view(b.image, b.width_m, R, t, k, FRAME, background=170).astype(np.float32)
    a += plane_view(b.image, b.width_m, R2, t2, k, FRAME, background=170).astype(np.float32)
    img = cv2.GaussianBlur(a / 2.0, (0, 0), 0.8)
    img += rng.normal(0.0, 3.0, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def same_frames_hz(seed: int = 0, frames: int = 60) -> dict[str, Any]:
    """Detection and pose Hz (one core, CPU time) of every system on the very same frames: an
    AprilTag 48h12, an AprilTag 24h10 and a bundle of four WhyCode markers (ID 1-4; the single
    WhyCode systems follow ID 1), all 0.30 m, side by side on one board, along the ``orbit``
    trajectory with its blur and noise. Each system finds its own markers in them."""
    px = 300
    img = np.full((px * 4, px * 5), 255, np.uint8)
    img[0:px, 0:px] = apriltag_image("tagCustom48h12", TAG_ID, px)
    img[3 * px : 4 * px, 0:px] = apriltag_image("tagCustom24h10", TAG_ID, px)
    for k, (r, c) in enumerate([(0, 2), (0, 4), (3, 2), (3, 4)]):
        img[r * px : (r + 1) * px, c * px : (c + 1) * px] = whycode.marker_image(k + 1, 6, px, margin=0.0)
    b = Board(img, SIZE_M * 5.0, 1)
    rng = np.random.default_rng([seed, 99])
    views = []
    for i in range(frames):
        s0 = i / max(1, frames - 1)
        R, t = camera_pose("orbit", s0, (0.0, 1.0), np.zeros(2))
        views.append(render(b, R, t, R, t, rng))
    k = K()
    hz: dict[str, float | None] = {}
    found: dict[str, float] = {}
    for system in SYSTEMS:
        est = PoseEstimator(system, k, SIZE_M)
        c0 = time.process_time()
        hits = sum(1 for v in views if est.estimate(v))
        cpu = time.process_time() - c0
        hz[system] = round(frames / cpu, 1) if cpu > 0 else None
        found[system] = round(hits / frames, 3)
    return {"frames": frames, "hz": hz, "detection_rate": found}


def run_study(seed: int = 0, seconds: float = 6.0, systems: tuple[str, ...] = SYSTEMS) -> dict[str, Any]:
    """The study (module docstring): its JSON summary. ``seconds`` (at most ``PATH_S``): how
    much of each trajectory is filmed, at the same speed."""
    if not 0.0 < seconds <= PATH_S:
        raise ValueError(f"seconds {seconds}: expected 0-{PATH_S:g} (the trajectories take {PATH_S:g} s)")
    k = K()
    out_systems = []
    px_sizes: list[float] = []
    for system in systems:
        if system not in SYSTEMS:
            raise ValueError(f"marker system {system!r}: expected one of {', '.join(SYSTEMS)}")
        b = board(system)
        est = PoseEstimator(system, k, SIZE_M)
        rs: dict[int, list[float]] = {rate: [] for rate in RATES}
        frames = detected = wrong = 0
        cpu = 0.0
        for ti, traj in enumerate(TRAJECTORIES):
            for rate in RATES:
                rng = np.random.default_rng([seed, SYSTEMS.index(system), ti, rate])  # not by what else runs
                phase = (float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(0, 2 * math.pi)))
                n = max(2, int(round(seconds * rate)))
                series: list[PoseSample] = []
                for i in range(n):
                    s0 = min(1.0, i / rate / PATH_S)  # a shorter video flies the path's first part
                    s1 = min(1.0, s0 + EXPOSURE_S / PATH_S)
                    jit = rng.normal(0.0, 0.2, 2)
                    R, t = camera_pose(traj, s0, phase, jit)
                    R2, t2 = camera_pose(traj, s1, phase, jit)
                    img = render(b, R, t, R2, t2, rng)
                    px_sizes.append(FOCAL_PX * SIZE_M / float(np.linalg.norm(t)))
                    c0 = time.process_time()
                    res = est.estimate(img)
                    cpu += time.process_time() - c0
                    frames += 1
                    mine = [r for r in res if r.marker_id == b.follow_id]
                    if not mine:
                        continue
                    r0 = mine[0]
                    detected += 1
                    alt = r0.alternative.R[:, 2] if r0.alternative is not None else None
                    wrong += wrong_solution(r0.chosen.R[:, 2], alt, R[:, 2])
                    series.append(
                        PoseSample(i / rate, tuple(r0.chosen.camera_in_marker()), quat_from_matrix(r0.chosen.R))
                    )  # type: ignore[arg-type]
                sm = summary(series)
                rs[rate].append(float(sm["r"]) if sm["r"] is not None else 0.0)
        all_r = [x for v in rs.values() for x in v]
        out_systems.append(
            {
                "name": system,
                "r": round(float(np.mean(all_r)), 4),
                "r_by_fps": {str(rate): round(float(np.mean(v)), 4) for rate, v in rs.items()},
                "wrong_solution_rate": round(wrong / detected, 4) if detected else None,
                "detection_rate": round(detected / frames, 4),
                "hz": round(frames / cpu, 1) if cpu > 0 else None,
                "frames": frames,
            }
        )
    return {
        "seed": seed,
        "seconds_per_video": seconds,
        "frame_px": list(FRAME),
        "focal_px": FOCAL_PX,
        "printed_size_m": SIZE_M,
        "fps": list(RATES),
        "trajectories": list(TRAJECTORIES),
        "marker_px": {"min": round(min(px_sizes), 1), "max": round(max(px_sizes), 1)},
        "systems": out_systems,
        "same_frames": same_frames_hz(seed, max(10, int(round(seconds * 10)))),
    }
