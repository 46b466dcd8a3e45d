"""``touchdownd bench terrain``: the terrain classifier on sites of a real survey, as a landing would see them.

It builds the terrain model of the survey (cached under ``$TOUCHDOWND_CACHE``,
default ``~/.cache/touchdownd/terrain``, keyed by the input files and the
build parameters), samples ``sites`` sites inside ``--area`` (survey CRS
units; default: all of it), half safe and half unsafe by the labels (a
site is safe when the whole 1 m-radius disc around it is safe; sites need
survey data in that disc), and flies for each a 10 s clip at 15 FPS toward
it: the camera from 12-20 m at 45-60 deg below the horizon to 5-10 m at
60-90 deg, the gimbal on the target with a slow random drift (<= 1.5 deg).

The classifier takes the newest frame whenever it is free, as in flight: at
``--classifier-hz`` (default 5 Hz, below what one core sustains, see
``classifier_hz``) that is every third frame of the clip, only those are
rendered. Each goes through the shipped (or ``--model``) int8 model and the
post-processing (E1 blur, E2 history, thresholds, central region); the
site's verdict is the fraction of its frames whose central region is safe
(> 0.5: safe).

JSON: ``sites``, ``safe_sites``, ``appearance`` {``accuracy``,
``false_safe`` (unsafe sites called safe), ``false_unsafe``}, ``pixel``
{``accuracy``, ``iou_unsafe``} over every evaluated frame (at the 0.6
threshold after post-processing, against the rendered label mask),
``classifier_hz`` (the int8 model, one thread, 512x512, in this process),
``failures`` (site coordinates, truth, the fraction it got) and
``per_site``. ``--oracle`` puts each frame's rendered label mask in the
model's place: the ceiling of the post-processing and the decision rule on
the same sites.

``--method geometric|combined`` adds a stereo descent per site and the
``geometric`` and ``combined`` blocks. Those are scored against the
**vehicle's truth**, not the labels: a site called safe is a false safe
when the spot the check placed its circle on (the window's last frame; the
renderer tells where that is on the ground) is not landable by the survey's
own heights (``vehicle_truth``: nothing within ``tolerance_m`` above or
below inside the contact circle, nothing above inside the propeller disc,
surveyed and dry); one called unsafe is a false unsafe when the site itself
is landable. Why: the labels' rule (a 2 m surface-variation disc around
every cell of a 1 m site disc) calls a G4S ledge unsafe, the very site the
two-radii rule is there to accept, and reaches up to 3 m, beyond what a
depth camera at the window's 3.5 m sees to either side along its short axis (1.9 m for
the D455). The scores against the labels are kept beside, as ``vs_labels``.
"""

from __future__ import annotations

import hashlib
import math
import os
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from touchdownd.config import Config, load_config
from touchdownd.perception.classifier import FrameDecider, PostProcessing, TerrainClassifier, site_safe
from touchdownd.perception.geometric import GeometricCheck, ImuAttitude
from touchdownd.sim.render import CameraPose, world_to_camera
from touchdownd.terrain.dataset import look_at, val_blocks
from touchdownd.terrain.model import BuildParams, TerrainModel, build_from_files
from touchdownd.terrain.render import TerrainRenderer
from touchdownd.terrain.survey import SurveyError
from touchdownd.terrain.truth import site_relief, vehicle_truth

CLIP_S = 10.0
CEILING_STRIDE = 2  # the ceiling's trees predict every 2nd pixel on 2 threads (classifier_hz is theirs)
FPS = 15.0
SITE_RADIUS_M = 1.0
METHODS = ("appearance", "geometric", "combined")
# the geometric descent: straight down over the site from 8 m to 3 m at 1 m/s, the camera rate
DESCENT_M = (8.0, 3.0)
DESCENT_SPEED_M_S = 1.0
# frames more than this above the window are not rendered: nothing reads them (the filters keep
# 3 frames, 0.2 s)
LEAD_IN_M = 1.0
IMU_HZ = 200.0


def cache_dir() -> Path:
    return Path(os.environ.get("TOUCHDOWND_CACHE", Path.home() / ".cache" / "touchdownd")) / "terrain"


def cached_terrain(
    survey: str,
    ortho: str | None,
    ortho_world: str | None,
    water: str | None,
    units: str | None = None,
    params: BuildParams | None = None,
) -> TerrainModel:
    """The terrain model of these inputs, built once and kept in the cache."""
    params = params or BuildParams()
    h = hashlib.sha256()
    for p in (survey, ortho, ortho_world, water):
        if p is None:
            h.update(b"-")
            continue
        st = Path(p).stat()
        h.update(f"{Path(p).resolve()}|{st.st_size}|{st.st_mtime_ns}".encode())
    # "colour": models cached before the orthophoto's colour was kept are not reused (the same grey)
    h.update(repr((units, params, "colour")).encode())
    d = cache_dir() / h.hexdigest()[:16]
    if (d / "terrain.json").is_file():
        return TerrainModel.load(d)
    model = build_from_files(survey, ortho, ortho_world, water, units, params=params)
    model.save(d)
    model.write_previews(d)
    return model


def site_masks(model: TerrainModel, radius_m: float = SITE_RADIUS_M) -> tuple[np.ndarray, np.ndarray]:
    """(safe sites, unsafe sites): cells whose whole disc is safe, and cells whose disc is not
    but holds survey data throughout."""
    r = int(math.ceil(radius_m / model.resolution_m))
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    all_safe = cv2.erode(model.safe.astype(np.uint8), k, borderValue=0).astype(bool)
    all_valid = cv2.erode(model.valid.astype(np.uint8), k, borderValue=0).astype(bool)
    return all_safe & all_valid, ~all_safe & all_valid


def _parse_area(area: str | None, model: TerrainModel) -> np.ndarray:
    """bool grid: cells inside the area (CRS xmin,ymin,xmax,ymax)."""
    h, w = model.shape
    if area is None:
        return np.ones((h, w), bool)
    try:
        xmin, ymin, xmax, ymax = (float(v) for v in area.split(","))
    except ValueError as e:
        raise ValueError(f"--area {area!r}: expected xmin,ymin,xmax,ymax in the survey's CRS units") from e
    if not (xmin < xmax and ymin < ymax):
        raise ValueError(f"--area {area!r}: expected xmin < xmax and ymin < ymax")
    cc, rr = np.meshgrid(np.arange(w), np.arange(h))
    x, y = model.crs_of(cc, rr)
    inside = (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)
    if not inside.any():
        raise ValueError(f"--area {area!r}: no part of the survey lies inside it")
    return inside


def classifier_hz(clf: TerrainClassifier, rng: np.random.Generator, n: int = 30, colour: bool = False) -> float:
    """Frames per second of the model alone on frames of its input size (512x512; BGR with
    ``colour``, else grey), after a warm-up."""
    shape = (clf.input_size[1], clf.input_size[0]) + ((3,) if colour else ())
    img = rng.integers(0, 256, shape, dtype=np.uint8)
    clf.predict(img)
    t0 = time.perf_counter()
    for _ in range(n):
        clf.predict(img)
    return n / (time.perf_counter() - t0)


def _model_used(clf: Any, colour: bool) -> Path:
    """The file that classified the clips' frames (the shipped pair: its grey model on grey frames)."""
    return clf.model_for(colour) if hasattr(clf, "model_for") else Path(clf.path)


def _score(per_site: list[dict[str, Any]], key: str, truth: str = "truth_safe") -> dict[str, Any]:
    """Accuracy and the two errors of the verdicts ``per_site[i][key]`` against ``per_site[i][truth]``
    (the labels' ``truth_safe``, or the vehicle's ``vehicle_safe``)."""
    said = [(s[truth], s[key]) for s in per_site]
    return {
        "accuracy": round(sum(t == v for t, v in said) / len(said), 4),
        "false_safe": sum(1 for t, v in said if v and not t),
        "false_unsafe": sum(1 for t, v in said if t and not v),
    }


def _score_vehicle(per_site: list[dict[str, Any]], key: str) -> dict[str, Any]:
    """The verdicts ``per_site[i][key]`` against the vehicle's truth (``vehicle_truth``): a site
    called safe is a false safe when the spot the check placed its circle on is not landable
    (``landing_point_safe``), one called unsafe a false unsafe when the site itself is
    (``vehicle_safe``)."""
    fs = sum(1 for s in per_site if s[key] and not s["landing_point_safe"])
    fu = sum(1 for s in per_site if not s[key] and s["vehicle_safe"])
    return {
        "accuracy": round(1.0 - (fs + fu) / len(per_site), 4),
        "false_safe": fs,
        "false_unsafe": fu,
    }


def _appearance_clip(
    renderer: TerrainRenderer,
    clf: TerrainClassifier,
    cam: Any,
    target: tuple[float, float, float],
    rng: np.random.Generator,
    step: int,
    oracle: bool,
    pix: list[int],
) -> tuple[bool, float, int]:
    """The approach clip of one site through the classifier: (verdict, safe-frame share, frames);
    adds the frames' pixel counts (right, total, unsafe intersection, union) to ``pix``. A colour
    model (``clf.channels == 3``) sees the colour view, a grey one the grey view (the same draws)."""
    # (the shipped pair: colour where the survey has it, else its grey model)
    colour = not oracle and getattr(clf, "channels", 1) == 3 and renderer.model.colour is not None
    pp = PostProcessing()
    az = float(rng.uniform(0, 360))
    r0, r1 = float(rng.uniform(12, 20)), float(rng.uniform(5, 10))
    e0, e1 = float(rng.uniform(45, 60)), float(rng.uniform(60, 90))
    drift = rng.normal(0, 0.15, (int(CLIP_S * FPS), 2)).cumsum(axis=0)
    drift = np.clip(drift, -1.5, 1.5)
    decide = FrameDecider(pp)
    flags = []
    for f in range(0, int(CLIP_S * FPS), step):
        a = f / (CLIP_S * FPS - 1)
        pose = look_at(target, az, min(e0 + a * (e1 - e0), 89.999), r0 + a * (r1 - r0))
        pose = type(pose)(pose.x, pose.y, pose.z, pose.yaw_deg + drift[f, 0], max(-90.0, pose.tilt_deg + drift[f, 1]))
        view = renderer.render(cam, 1.0, pose, clf.input_size, rng, colour=colour)
        p_safe = view.safety if oracle else clf.predict(view.colour if colour else view.grey)
        ok, _, safe = decide(p_safe)
        flags.append(ok)
        truth_safe = view.safe
        pix[0] += int((safe == truth_safe).sum())
        pix[1] += safe.size
        pix[2] += int((~safe & ~truth_safe).sum())
        pix[3] += int((~safe | ~truth_safe).sum())
    said, frac = site_safe(flags, pp)
    return said, frac, len(flags)


def _geometric_descent(
    cfg: Config,
    renderer: TerrainRenderer,
    stereo_name: str,
    size: tuple[int, int],
    target: tuple[float, float, float],
    rng: np.random.Generator,
    timing: list[float],
) -> dict[str, Any]:
    """The stereo descent over one site (module docstring): the window's verdict and counts; adds
    the seconds the geometric check took per frame (matching, height map, decision) to ``timing``."""
    stereo = cfg.stereo_cameras[stereo_name]
    imager = cfg.cameras[stereo.imager]
    # the matcher reaches the descent's end (3 m), not only the window's
    check = GeometricCheck(cfg.geometric, stereo, imager, size, near_m=DESCENT_M[1] * 0.8)
    imu = ImuAttitude() if stereo.attitude == "imu" else None
    n = int(round((DESCENT_M[0] - DESCENT_M[1]) / DESCENT_SPEED_M_S * FPS)) + 1
    yaw = float(rng.uniform(0, 360))
    # the airframe sways: a slow pitch/roll-like wobble of the camera's tilt (deg) and a drift (m)
    amp, period, phase = float(rng.uniform(1.0, 4.0)), float(rng.uniform(2.0, 5.0)), float(rng.uniform(0, 2 * math.pi))
    drift = np.clip(rng.normal(0, 0.01, (n, 2)).cumsum(axis=0), -0.3, 0.3)
    last_wob: float | None = None
    landing: tuple[float, float] | None = None
    for f in range(n):
        t = f / FPS
        alt = DESCENT_M[0] - (DESCENT_M[0] - DESCENT_M[1]) * f / (n - 1)
        # the optical axis swings toward the image's top (the yaw) and back past the nadir
        wob = amp * math.sin(2 * math.pi * t / period + phase)
        if alt > cfg.geometric.eval_altitude_m[1] + LEAD_IN_M:
            last_wob = wob
            continue
        pose = CameraPose(target[0] + drift[f, 0], target[1] + drift[f, 1], target[2] + alt, yaw, -90.0 + wob)
        pair = renderer.render_pair(stereo, imager, pose, size, rng)
        g_true = world_to_camera(pose) @ np.array([0.0, 0.0, -1.0])
        if imu is None:
            gravity = g_true  # the autopilot's fused attitude (a frame-fixed camera)
        else:
            # the camera's own IMU between frames: vibration on the accelerometer, gyro noise; the
            # wobble's rate about the camera's x axis (the tilt toward the image top)
            rate = 0.0 if last_wob is None else math.radians(wob - last_wob) * FPS
            last_wob = wob
            for _ in range(int(IMU_HZ / FPS)):
                accel = -9.81 * g_true + rng.normal(0, 0.5, 3)
                gyro = np.array([rate, 0.0, 0.0]) + rng.normal(0, 0.005, 3)
                imu.update(accel, gyro, 1.0 / IMU_HZ)
            gravity = imu.gravity
        counted = check.window.frames
        t0 = time.perf_counter()
        verdict, _, _ = check(pair.first.grey, pair.second, gravity)
        timing.append(time.perf_counter() - t0)
        if check.window.frames > counted:
            # where the placed circle is on the ground (the renderer's truth; the check never sees it)
            ix = min(max(int(round(verdict.centre_px[0])), 0), size[0] - 1)
            iy = min(max(int(round(verdict.centre_px[1])), 0), size[1] - 1)
            landing = (float(pair.first.east_m[iy, ix]), float(pair.first.north_m[iy, ix]))
    window = check.window
    return {
        "geometric_safe": window.safe,
        "geometric_safety": round(window.safety, 3) if window.frames else None,
        "geometric_frames": window.frames,
        # the circle of the window's last frame: where a landing would go (local east, north; m)
        "landing_point_m": landing,
    }


def _share_of_ground(per_site: list[dict[str, Any]], n_safe: int, n_unsafe: int) -> float | None:
    """The share of all the area's site cells the check would accept, from the stratified sample:
    each stratum's (label-safe, label-unsafe) acceptance rate weighted by its share of the cells."""
    rates = []
    for want in (True, False):
        said = [s["geometric_safe"] for s in per_site if s["truth_safe"] == want]
        rates.append(sum(said) / len(said) if said else None)
    if None in rates or n_safe + n_unsafe == 0:
        return None
    return round((rates[0] * n_safe + rates[1] * n_unsafe) / (n_safe + n_unsafe), 4)


def _landing_point_truth(
    model: TerrainModel, cfg: Config, point: tuple[float, float] | None, target: tuple[float, float, float]
) -> dict[str, Any]:
    """``landing_point_safe``: the vehicle's truth where the check placed its circle (False when
    no frame was evaluated or the circle sat on sky); ``landing_shift_m``: how far that is from
    the site (m)."""
    if point is None or not all(math.isfinite(v) for v in point):
        return {"landing_point_safe": False, "landing_shift_m": None}
    r = int(round(-point[1] / model.resolution_m))
    c = int(round(point[0] / model.resolution_m))
    return {
        "landing_point_safe": vehicle_truth(model, r, c),
        "landing_shift_m": round(math.hypot(point[0] - target[0], point[1] - target[1]), 3),
    }


def bench_terrain(
    survey: str,
    sites: int,
    seed: int,
    ortho: str | None = None,
    ortho_world: str | None = None,
    water: str | None = None,
    area: str | None = None,
    model_path: str | None = None,
    units: str | None = None,
    val_of: str | None = None,
    camera_name: str = "h20t-wide",
    rate_hz: float = 5.0,
    oracle: bool = False,
    method: str = "appearance",
    stereo_camera: str = "d455",
    depth_size: tuple[int, int] = (848, 480),
    grey: str = "auto",
    ceiling: str | None = None,
) -> dict[str, Any]:
    """The benchmark (see the module docstring); ``oracle``: each frame's rendered safety mask
    stands in for the model's output (what the post-processing and the decision rule reach with
    a perfect classifier). ``method``: ``appearance`` (the classifier's approach clips),
    ``geometric`` (the stereo descents) or ``combined`` (both; a site is safe when both say so:
    appearance to pick, geometry to commit)."""
    if sites < 2:
        raise ValueError("--sites must be at least 2 (half safe, half unsafe)")
    if (ortho is None) != (ortho_world is None):
        raise ValueError("--ortho and --ortho-world go together")
    if method not in METHODS:
        raise ValueError(f"--method {method!r}: expected one of {', '.join(METHODS)}")
    cfg = load_config()
    if stereo_camera not in cfg.stereo_cameras:
        raise ValueError(f"--stereo-camera {stereo_camera!r}: expected one of {', '.join(cfg.stereo_cameras)}")
    cam = cfg.cameras[camera_name]
    model = cached_terrain(survey, ortho, ortho_world, water, units, BuildParams(grey=grey))
    inside = _parse_area(area, model)
    if val_of is not None:
        inside &= val_blocks(val_of, model)
    safe_cells, unsafe_cells = site_masks(model)
    # the strata's shares of all the ground sites can be drawn from (the sample is half and half)
    n_safe, n_unsafe = int((safe_cells & inside).sum()), int((unsafe_cells & inside).sum())
    rng = np.random.default_rng(seed)
    picks = []
    for want_safe, n in ((True, sites // 2), (False, sites - sites // 2)):
        pool = np.flatnonzero((safe_cells if want_safe else unsafe_cells) & inside)
        if pool.size < n:
            raise SurveyError(f"only {pool.size} {'safe' if want_safe else 'unsafe'} sites in the area, {n} asked")
        for i in rng.choice(pool, n, replace=False):
            picks.append((int(i), want_safe))
    order = rng.permutation(len(picks))
    appearance = method in ("appearance", "combined")
    geometric = method in ("geometric", "combined")
    if ceiling is not None and (model_path is not None or not appearance):
        raise ValueError("--ceiling replaces --model, with --method appearance or combined")
    clf: Any = None
    if appearance and ceiling is not None:
        from touchdownd.train.ceiling import CeilingClassifier  # the train extra: the ceiling experiment only

        clf = CeilingClassifier(ceiling, threads=2, stride=CEILING_STRIDE)
    elif appearance:
        clf = TerrainClassifier(model_path, threads=1)
    if clf is not None and not oracle and not getattr(clf, "accepts_grey", clf.channels == 1) and model.colour is None:
        raise ValueError(
            f"{clf.path}: a colour model, and the terrain of {survey} has no colour"
            " (a grey survey, or no colour --ortho): bench a grey model here"
        )
    # the frames the clips hand the model: colour for a colour model where the survey has colour
    colour = clf is not None and not oracle and getattr(clf, "channels", 1) == 3 and model.colour is not None
    hz = classifier_hz(clf, rng, colour=colour) if clf is not None else None
    renderer = TerrainRenderer(model)
    step = max(1, int(round(FPS / rate_hz)))
    per_site = []
    pix = [0, 0, 0, 0]
    timing: list[float] = []
    if geometric:
        cv2.setNumThreads(1)  # geometric_hz is one core's
    for k in order:
        cell, truth = picks[k]
        r, c = divmod(cell, model.shape[1])
        target = (c * model.resolution_m, -r * model.resolution_m, float(model.height_m[r, c]))
        x, y = model.crs_of(c, r)
        site: dict[str, Any] = {"x": round(float(x), 2), "y": round(float(y), 2), "truth_safe": truth}
        # each method draws from its own generator, so adding one leaves the other's sites as they were
        site_rng = np.random.default_rng([seed, int(cell)])
        if appearance:
            assert clf is not None
            said, frac, frames = _appearance_clip(renderer, clf, cam, target, rng, step, oracle, pix)
            site.update({"said_safe": said, "safe_frame_fraction": round(frac, 3), "frames": frames})
            site["vehicle_safe"] = vehicle_truth(model, r, c)
        if geometric:
            site.update(_geometric_descent(cfg, renderer, stereo_camera, depth_size, target, site_rng, timing))
            site["relief_m"] = site_relief(model, r, c, cfg)
            site["vehicle_safe"] = vehicle_truth(model, r, c)
            site.update(_landing_point_truth(model, cfg, site.pop("landing_point_m"), target))
        if appearance and geometric:
            site["combined_safe"] = bool(site["said_safe"] and site["geometric_safe"])
        per_site.append(site)
    out: dict[str, Any] = {
        "bench": "terrain",
        "survey": str(Path(survey).resolve()),
        "area": area,
        "val_of": val_of,
        "seed": seed,
        "method": method,
        "grey": model.meta.get("grey_source"),
        "sites": len(per_site),
        "safe_sites": sum(1 for s in per_site if s["truth_safe"]),
    }
    if appearance:
        assert clf is not None
        out.update(
            {
                "model": "oracle (the rendered labels)" if oracle else str(_model_used(clf, colour)),
                "frames": "colour (BGR)" if colour else "grey",
                "camera": camera_name,
                "appearance": _score(per_site, "said_safe"),
                # the same verdicts against the vehicle's truth (support and sweep at the site itself)
                "appearance_vehicle": _score(per_site, "said_safe", "vehicle_safe"),
                "pixel": {
                    "accuracy": round(pix[0] / pix[1], 4) if pix[1] else None,
                    "iou_unsafe": round(pix[2] / pix[3], 4) if pix[3] else None,
                },
                "classifier_hz": round(hz, 2) if hz is not None else None,
                "classifier_rate_hz": rate_hz,
            }
        )
    if geometric:
        st = cfg.stereo_cameras[stereo_camera]
        out["geometric"] = {
            **_score_vehicle(per_site, "geometric_safe"),
            "truth": "vehicle",
            "vs_labels": _score(per_site, "geometric_safe"),
            "vehicle_safe_sites": sum(1 for s in per_site if s["vehicle_safe"]),
            "geometric_hz": round(len(timing) / sum(timing), 2) if timing else None,
            "stereo_camera": stereo_camera,
            "depth_resolution": list(depth_size),
            "rule": cfg.geometric.rule,
            "descent_m": list(DESCENT_M),
            "sites_without_window_frames": sum(1 for s in per_site if not s["geometric_frames"]),
            "accepted_fraction": round(sum(1 for s in per_site if s["geometric_safe"]) / len(per_site), 4),
            "accepted_share_of_ground": _share_of_ground(per_site, n_safe, n_unsafe),
            "arrangement": st.arrangement,
        }
    if appearance and geometric:
        out["combined"] = {
            **_score_vehicle(per_site, "combined_safe"),
            "truth": "vehicle",
            "vs_labels": _score(per_site, "combined_safe"),
        }
    key = "combined_safe" if method == "combined" else ("said_safe" if appearance else "geometric_safe")
    out["terrain"] = {k: model.meta.get(k) for k in ("points", "points_per_m2", "dsm_cell_m", "stats")}
    if method == "appearance":
        out["failures"] = [s for s in per_site if s["truth_safe"] != s[key]]
    else:
        out["failures"] = [
            s for s in per_site if (s[key] and not s["landing_point_safe"]) or (not s[key] and s["vehicle_safe"])
        ]
    out["per_site"] = per_site
    return out


def bench_render(
    survey: str,
    frames: int,
    seed: int,
    ortho: str | None = None,
    ortho_world: str | None = None,
    water: str | None = None,
    units: str | None = None,
    camera_name: str = "h20t-wide",
    size: int = 512,
) -> dict[str, Any]:
    """Frames per second of the terrain renderer on one core, at the training cameras' poses
    (half survey-style, half landing-style, as ``touchdownd terrain render`` draws them)."""
    from touchdownd.terrain.dataset import CameraSampling, sample_view

    cv2.setNumThreads(1)  # one core: OpenCV's remap would otherwise use every core
    cam = load_config().cameras[camera_name]
    model = cached_terrain(survey, ortho, ortho_world, water, units)
    renderer = TerrainRenderer(model)
    rng = np.random.default_rng(seed)
    sampling = CameraSampling()
    poses = [sample_view(model, rng, "survey" if i % 2 == 0 else "landing", sampling)[1] for i in range(frames)]
    renderer.render(cam, 1.0, poses[0], (size, size), rng)  # warm-up: the pixel rays are cached per size
    times = []
    ground = []
    for pose in poses:
        t0 = time.perf_counter()
        view = renderer.render(cam, 1.0, pose, (size, size), rng)
        times.append(time.perf_counter() - t0)
        ground.append(float(view.ground.mean()))
    return {
        "bench": "terrain-render",
        "survey": str(Path(survey).resolve()),
        "frames": frames,
        "size": [size, size],
        "seed": seed,
        "fps": round(frames / sum(times), 2),
        "ms": {
            "p50": round(1e3 * float(np.percentile(times, 50)), 1),
            "p95": round(1e3 * float(np.percentile(times, 95)), 1),
            "max": round(1e3 * max(times), 1),
        },
        "ground_fraction": round(float(np.mean(ground)), 4),
        "threads": 1,
    }
