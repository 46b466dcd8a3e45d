"""``touchdownd bench pipeline``: the daemon's frame path on a synthetic stream.

A seeded synthetic 1920x1440 stream (the H20T's; the pad on textured
ground, seen by a slowly moving camera) is encoded once to an MJPEG file,
then:

1. **detectors on the same frames** (in this process, one thread): every
   frame through the full-resolution whole-frame detector
   (``PadDetector.detect_frame`` at quad_decimate 1) and through the
   tracking detector (``PadDetector.detect``: full-resolution windows around
   the predicted pad, whole-frame search only when it has no track).
   ``detector_hz`` = frames / compute seconds of each, ``recall`` = the
   fraction of frames in which each found the pad (it is in every frame);
2. **the live path**, played at 30 FPS through the daemon's own parts:
   ``OpenCVCamera`` (decode, newest frame only) -> ``DetectionWorker``
   (shared memory, full-resolution tracking detector) -> ``observe`` ->
   policy ``step`` -> command. Reported (JSON):

* ``fps_in``/``fps_out``: frames the camera delivered / frames that reached a
  command, per second of wall time (sustained over ``duration_s``), and
  ``processed_fraction`` = out / in (1.0: the pipeline skipped no frame);
* ``latency_ms``: frame arrival (decoded) to command, p50/p99/max;
* ``detected``: fraction of processed frames with the pad found;
* ``rss_mb``: peak resident memory (VmHWM) of the daemon process and of the
  worker, and their sum;
* ``cpu_share``: each process's CPU seconds (user + system) per second of
  stream (1.0 is one core kept busy): what a Raspberry Pi-class computer's
  cores must give, judged against this machine's speed.

``--classifier`` runs the unmarked-ground set instead: the terrain
classifier's worker on the stream, the geometric check's worker on a
synthetic D455 pair (level textured ground 4.5 m below) whenever it is idle,
both fused into a ground map in the daemon's process as the controller
does (classifier votes and depth points, with the level discs a site shift
would read), and the marker worker alive beside them, idle.

Timings are this machine's, under whatever else runs: compare within one run.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import math
import multiprocessing as mp
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from touchdownd.config import CameraModel, load_config
from touchdownd.daemon.camera import OpenCVCamera
from touchdownd.groundmap.candidates import level_discs
from touchdownd.groundmap.depth import fuse
from touchdownd.groundmap.grid import GroundMap, MapPose
from touchdownd.groundmap.votes import fuse_classified
from touchdownd.observe import observe
from touchdownd.perception.worker import (
    ClassifierWorker,
    DetectionWorker,
    FrameWorker,
    GeometricWorker,
    WorkerResult,
)
from touchdownd.policy.machine import Cameras, Context, PolicyState, step
from touchdownd.records import Frame, Telemetry

STREAM = (1920, 1440)
CAMERA = "h20t-wide"


def _cpu_s(pid: int | str) -> float:
    """CPU seconds (user + system) the process ``pid`` ("self": this one) has used; NaN when gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return math.nan


def _vm_hwm_mb(pid: int | str) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def make_stream(path: Path, config: str | None, seconds: float, fps: float, seed: int) -> int:
    """Render and encode the synthetic stream; returns the frame count.

    Runs in its own process (see ``bench_pipeline``) so the renderer's memory
    does not count toward the daemon-side peak RSS being measured.
    """
    from touchdownd.sim.render import Appearance, CameraPose, Renderer
    from touchdownd.sim.world import PadPlacement, make_pad_textures

    cfg = load_config(config)
    cam = dataclasses.replace(cfg.cameras[CAMERA], resolution=STREAM)
    pad = cfg.pads[cfg.pad]
    r = Renderer(pad, make_pad_textures(pad), "gravel", np.random.default_rng(seed), Appearance(noise_sigma=3.0))
    n = int(seconds * fps)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, STREAM)
    for k in range(n):
        s = k / fps
        # 12 m up, 10 m back, drifting and turning slowly: the pad moves in the frame
        pose = CameraPose(0.3 * math.sin(0.5 * s), -10.0 + 0.2 * s, 12.0, 4.0 * math.sin(0.3 * s), -50.0)
        img = r.render(cam, 1.0, pose, PadPlacement(0.0, 0.0, 30.0))
        w.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img)
    w.release()
    return n


def detector_rates(video: Path, config: str | None, model: CameraModel, max_frames: int = 150) -> dict[str, Any]:
    """Both detectors on the same decoded frames: rate (frames per compute second) and recall."""
    from touchdownd.perception.markers import PadDetector, to_gray

    cfg = load_config(config)
    cap = cv2.VideoCapture(str(video))
    frames = []
    while len(frames) < max_frames:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(to_gray(img).copy())
    cap.release()
    full = PadDetector(cfg.landing_pad, cfg.detector)
    track = PadDetector(cfg.landing_pad, cfg.detector)
    found = {"full_frame": 0, "tracking": 0}
    spent = {"full_frame": 0.0, "tracking": 0.0}
    for k, gray in enumerate(frames):
        t0 = time.perf_counter()
        hit = full.recognise(full.detect_frame(gray, model, 1.0), STREAM, k / 30.0, k, model.name)
        spent["full_frame"] += time.perf_counter() - t0
        found["full_frame"] += hit is not None
        t0 = time.perf_counter()
        det, _ = track.detect(gray, model, k / 30.0, k, model.name)
        spent["tracking"] += time.perf_counter() - t0
        found["tracking"] += det is not None
    n = len(frames)
    hz = {k: round(n / v, 2) if v > 0 else None for k, v in spent.items()}
    return {
        "frames": n,
        "detector_hz": hz,
        "recall": {k: round(v / n, 3) if n else None for k, v in found.items()},
        "tracking_speedup": round(hz["tracking"] / hz["full_frame"], 2) if hz["full_frame"] else None,
    }


def _live_path(
    video: Path,
    model: CameraModel,
    worker: FrameWorker,
    duration_s: float,
    handle: Callable[[Frame, WorkerResult, float], None],
    others: dict[str, int] | None = None,
) -> dict[str, Any]:
    """Play ``video`` at 30 FPS through the camera adapter into ``worker``, newest frame only;
    ``handle(frame, result, now)`` turns each result into what the daemon does with it. CPU
    shares are measured for this process, the worker and the ``others`` (name: pid)."""
    camera = OpenCVCamera(str(video), model.name, 0.5, loop_file=True)
    lat: list[float] = []
    processed = 0
    try:
        camera.start()
        t_end = time.monotonic() + 2.0
        while camera.latest() is None and time.monotonic() < t_end:
            time.sleep(0.01)
        start = time.monotonic()
        pids = {"daemon": "self", "worker": worker.pid or 0, **(others or {})}
        cpu0 = {k: _cpu_s(p) for k, p in pids.items()}
        frames0 = camera.status().frames
        last_seq = -1
        while time.monotonic() - start < duration_s:
            frame = camera.latest()
            if frame is None or frame.seq == last_seq:
                time.sleep(0.001)
                continue
            last_seq = frame.seq
            worker.submit(frame)
            res = None
            while res is None:
                res = worker.result(1.0)
            if res.error is not None:
                raise RuntimeError(f"{worker.kind} worker: {res.error}")
            handle(frame, res, time.monotonic())
            lat.append((time.monotonic() - frame.arrival_t) * 1000.0)  # arrival (decoded) to decision
            processed += 1
        wall = time.monotonic() - start
        cpu = {k: round((_cpu_s(p) - cpu0[k]) / wall, 3) for k, p in pids.items()}
        frames_in = camera.status().frames - frames0
        rss_main, rss_worker = _vm_hwm_mb("self"), _vm_hwm_mb(worker.pid or 0)
    finally:
        camera.close()
    return {
        "latency": lat,
        "processed": processed,
        "wall": wall,
        "frames_in": frames_in,
        "rss_main": rss_main,
        "rss_worker": rss_worker,
        "cpu_share": cpu,
    }


def _latency(lat: list[float]) -> dict[str, float | None]:
    q = np.percentile(lat, [50, 99]) if lat else [math.nan, math.nan]
    return {
        "p50": round(float(q[0]), 2),
        "p99": round(float(q[1]), 2),
        "max": round(max(lat), 2) if lat else None,
        "mean": round(statistics.fmean(lat), 2) if lat else None,
    }


def bench_pipeline_classifier(
    duration_s: float = 20.0, seed: int = 0, config: str | None = None, model_path: str | None = None
) -> dict[str, Any]:
    """camera -> terrain-classifier worker (model + post-processing) -> site decision, with the
    marker worker alive beside it (idle), as the daemon runs them."""
    cfg = load_config(config)
    model = dataclasses.replace(cfg.cameras[CAMERA], resolution=STREAM)
    with tempfile.TemporaryDirectory() as tmp:
        video = Path(tmp) / "stream.avi"
        with cf.ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
            frames_in_file = pool.submit(make_stream, video, config, min(duration_s, 10.0), 30.0, seed).result()
        markers = DetectionWorker(cfg.landing_pad, cfg.detector, {model.name: model})
        worker = ClassifierWorker(model_path, threads=1)
        stereo = cfg.stereo_cameras["d455"]
        geo = GeometricWorker(cfg, "d455")
        first, second = _level_pair(cfg, stereo, geo.size, 4.5, seed)
        gmap = GroundMap.around(0.0, 0.0)
        verdicts: list[bool] = []
        depth_frames = level = 0
        map_s: list[float] = []

        def decide(frame: Frame, res: WorkerResult, now: float) -> None:
            nonlocal depth_frames, level
            assert res.site is not None
            verdicts.append(res.site.central_safe)
            t0 = time.perf_counter()
            g = res.site.grid_size
            share = np.asarray(res.site.grid, np.float32).reshape(g, g) / 100.0
            pose = MapPose(now, 0.0, 0.0, -20.0, 0.0, 0.0, 0.0, 0.0, -50.0)
            fuse_classified(gmap, share, model, 1.0, model.resolution, pose, now)
            if geo.busy:
                got = geo.result(0.0)
                if got is not None and got.ground is not None:
                    fuse(gmap, got.ground, MapPose(now, 0.0, 0.0, -4.5, 0.0), 0.0, now)
                    level = len(level_discs(gmap, now, (0.0, 0.0), 4.0, min_m=1.0))
                    depth_frames += 1
            if not geo.busy:
                geo.submit_pair(now, frame.seq, stereo.name, first, second, np.array([0.0, 0.0, 1.0]))
            map_s.append(time.perf_counter() - t0)

        try:
            live = _live_path(video, model, worker, duration_s, decide,
                              {"geometric_worker": geo.pid or 0, "marker_worker_idle": markers.pid or 0})  # fmt: skip
            rss_markers = _vm_hwm_mb(markers.pid or 0)
            rss_geo = _vm_hwm_mb(geo.pid or 0)
            info = dict(worker.info)
        finally:
            worker.close()
            markers.close()
            geo.close()
    wall, processed, frames_in = live["wall"], live["processed"], live["frames_in"]
    return {
        "bench": "pipeline-classifier",
        "seed": seed,
        "stream": f"{STREAM[0]}x{STREAM[1]} MJPEG 30 FPS ({frames_in_file} frames, looped)",
        "classifier": info,
        "duration_s": round(wall, 2),
        "fps_in": round(frames_in / wall, 2),
        "fps_out": round(processed / wall, 2),
        "processed_fraction": round(processed / frames_in, 4) if frames_in else 0.0,
        "central_safe_fraction": round(float(np.mean(verdicts)), 3) if verdicts else None,
        "depth_frames_fused": depth_frames,
        "level_discs_last": level,
        "map_ms_per_frame": _latency([1000.0 * v for v in map_s]),
        "latency_ms": _latency(live["latency"]),
        "cpu_share": {
            "daemon": live["cpu_share"]["daemon"],
            "classifier_worker": live["cpu_share"]["worker"],
            "geometric_worker": live["cpu_share"]["geometric_worker"],
            "marker_worker_idle": live["cpu_share"]["marker_worker_idle"],
        },
        "rss_mb": {
            "daemon": round(live["rss_main"], 1),
            "classifier_worker": round(live["rss_worker"], 1),
            "geometric_worker": round(rss_geo, 1),
            "marker_worker_idle": round(rss_markers, 1),
            "total": round(live["rss_main"] + live["rss_worker"] + rss_geo + rss_markers, 1),
        },
    }


def _level_pair(
    cfg: Any, stereo: Any, size: tuple[int, int], drop_m: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """A rectified pair (grey, ``size``) of level, textured ground ``drop_m`` below: the second
    image the first shifted left by the disparity ``f B / Z`` (the stereo camera's baseline)."""
    from touchdownd.perception.stereo import StereoMatcher

    m = StereoMatcher(stereo, cfg.cameras[stereo.imager], size=size)
    d = int(round(m.fx * stereo.baseline_m / drop_m))
    rng = np.random.default_rng(seed)
    w, h = size
    tex = cv2.GaussianBlur(rng.integers(0, 256, (h, w + d), dtype=np.uint8), (0, 0), 1.2)
    return np.ascontiguousarray(tex[:, :w]), np.ascontiguousarray(tex[:, d:])  # left, right: x - d


def bench_pipeline(duration_s: float = 20.0, seed: int = 0, config: str | None = None) -> dict[str, Any]:
    cfg = load_config(config)
    model = dataclasses.replace(cfg.cameras[CAMERA], resolution=STREAM)
    ctx = Context(cfg.policy, Cameras.single(model))
    with tempfile.TemporaryDirectory() as tmp:
        video = Path(tmp) / "stream.avi"
        with cf.ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
            frames_in_file = pool.submit(make_stream, video, config, min(duration_s, 10.0), 30.0, seed).result()
            # in its own process too: its memory is not the daemon's
            detectors = pool.submit(detector_rates, video, config, model).result()
        worker = DetectionWorker(cfg.landing_pad, cfg.detector, {model.name: model})
        state = PolicyState.initial(time.monotonic(), model.name, 1.0)
        # the camera's fixed pose in the synthetic stream, as telemetry would report it
        tel = Telemetry(
            t=0.0,
            gimbal_pan_deg=0.0,
            gimbal_tilt_deg=-50.0,
            zoom=1.0,
            source=model.name,
            heading_deg=0.0,
            yaw_rate_deg_s=0.0,
        )
        detected = 0

        def to_command(frame: Frame, res: WorkerResult, now: float) -> None:
            nonlocal state, detected
            at = dataclasses.replace(tel, t=frame.t)
            obs = observe(res.detection, at if res.detection else None, dataclasses.replace(tel, t=now), model)
            state, _cmd, _ = step(state, obs, now, ctx)
            detected += res.detection is not None

        try:
            live = _live_path(video, model, worker, duration_s, to_command)
        finally:
            worker.close()
    lat = live["latency"]
    processed, wall, frames_in = live["processed"], live["wall"], live["frames_in"]
    rss_main, rss_worker = live["rss_main"], live["rss_worker"]
    return {
        "bench": "pipeline",
        "seed": seed,
        "stream": f"{STREAM[0]}x{STREAM[1]} MJPEG 30 FPS ({frames_in_file} frames, looped)",
        "camera": CAMERA,
        "detection": "full resolution: tracking windows, whole-frame search when lost",
        **detectors,
        "duration_s": round(wall, 2),
        "fps_in": round(frames_in / wall, 2),
        "fps_out": round(processed / wall, 2),
        # frames that reached a command / frames the camera delivered (1.0: none skipped)
        "processed_fraction": round(processed / frames_in, 4) if frames_in else 0.0,
        "detected": round(detected / processed, 3) if processed else 0.0,
        "latency_ms": _latency(lat),
        "cpu_share": {"daemon": live["cpu_share"]["daemon"], "worker": live["cpu_share"]["worker"]},
        "rss_mb": {
            "daemon": round(rss_main, 1),
            "worker": round(rss_worker, 1),
            "total": round(rss_main + rss_worker, 1),
        },
    }
