"""Closed-loop simulation: renderer -> worker -> observe -> policy -> vehicle.

Time is simulated (s) and advances in fixed physics steps; nothing waits on
the wall clock, so runs are seeded, repeatable and faster than real time.

Clocks inside one run:
* physics at 100 Hz;
* the camera produces frames at ``frame_rate_hz`` (30 Hz); the detector takes
  the newest frame whenever it is idle and is busy for 1/``detect_rate_hz``
  (15 Hz, the order of the source's Raspberry Pi 4), so frames it never
  takes are never rendered (a dropped frame costs nothing to draw);
* a detection becomes visible to the policy ``latency_s`` after capture
  (camera-to-command latency);
* the policy runs at ``control_rate_hz`` (20 Hz).

The detector runs in the same ``DetectionWorker`` subprocess the daemon uses.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from touchdownd.config import Config, load_config
from touchdownd.flightlog import FlightLog, json_ready
from touchdownd.geometry import enu_to_heading
from touchdownd.markers.pose import wrong_solution
from touchdownd.observe import observe
from touchdownd.perception.markers import validate_frame
from touchdownd.perception.worker import DetectionWorker
from touchdownd.policy import pose as pose_policy
from touchdownd.policy.machine import Cameras, Context, PolicyState, step
from touchdownd.records import (
    Command,
    Detection,
    DropCounter,
    Frame,
    FrameDropped,
    Mode,
    ModeChange,
    PadPose,
    Telemetry,
)
from touchdownd.sim.render import CameraPose, Renderer, intrinsics, project, world_to_camera
from touchdownd.sim.scenarios import Scenario, Start
from touchdownd.sim.vehicle import Vehicle, Wind
from touchdownd.sim.world import PadPlacement, PadTextures, make_pad_textures

log_ = logging.getLogger(__name__)

PHYSICS_DT = 0.01
SUCCESS_RADIUS_M = 0.5
POLICIES = ("angles", "pose")  # the angle-only landing; the pose-based baseline (touchdownd.policy.pose)
# a control step "goes the wrong way" when it moves at least this fast horizontally (m/s) more than
# 90 deg away from the pad's true direction, the pad at least WRONG_WAY_MIN_M away (truth)
WRONG_WAY_MIN_SPEED_M_S = 0.1
WRONG_WAY_MIN_M = 0.3
# a pose's chosen solution is wrong by the ambiguity study's test (markers.pose.wrong_solution).
# Near the nadir both normals are within a degree or two of the truth, yet the camera positions
# they give are mirror images: a "wrong" solution there still mirrors the offset it steers by.


@dataclass
class RunResult:
    """Outcome of one closed-loop run (``error_m`` only if it landed)."""

    scenario: str
    seed: int
    landed: bool
    success: bool
    error_m: float | None
    time_s: float
    mode_sequence: list[str]
    reason: str
    start: dict[str, Any]
    frames_processed: int
    frames_dropped: int
    wall_s: float
    detect_ms: dict[str, float] = field(default_factory=dict)
    # per mode: [frames with the pad's centre in view, of which detected]
    in_view: dict[str, list[int]] = field(default_factory=dict)
    policy: str = "angles"
    # control steps moving (>= WRONG_WAY_MIN_SPEED_M_S, the pad >= WRONG_WAY_MIN_M away), and of
    # those, the ones more than 90 deg from the pad's true direction (truth), and of those, the
    # ones steered by a pose whose chosen solution was the wrong one (pose policy only)
    moving_steps: int = 0
    wrong_way_steps: int = 0
    wrong_way_from_flip: int = 0
    # times the vehicle started going the wrong way (a moving step wrong after one that was not),
    # and of those, the ones a wrong pose solution steered
    wrong_way_episodes: int = 0
    flip_episodes: int = 0
    # pose policy: frames with a pad pose, and how many chose the wrong solution (truth)
    pose_frames: int = 0
    pose_wrong: int = 0
    run_dir: str | None = None

    def summary(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("run_dir")
        return d


@dataclass
class _Events:
    """Antagonistic events: hide the pad, then move it, in approach and descent."""

    rng: np.random.Generator
    enabled: bool
    pending: dict[Mode, bool] = field(default_factory=lambda: {Mode.APPROACH: True, Mode.DESCENT: True})
    hide_at: float | None = None
    show_at: float | None = None
    log: list[str] = field(default_factory=list)

    def on_mode(self, t: float, mode: Mode) -> None:
        if self.enabled and self.pending.get(mode) and self.hide_at is None:
            self.pending[mode] = False
            self.hide_at = t + float(self.rng.uniform(0.5, 2.0))
            self.show_at = self.hide_at + float(self.rng.uniform(2.0, 8.0))

    def update(self, t: float, placement: PadPlacement) -> None:
        if self.hide_at is not None and t >= self.hide_at and placement.visible:
            placement.visible = False
            self.log.append(f"t={t:.1f}s pad hidden")
        if self.show_at is not None and t >= self.show_at:
            d = float(self.rng.uniform(0.0, 5.0))
            a = float(self.rng.uniform(0, 2 * math.pi))
            placement.x += d * math.sin(a)
            placement.y += d * math.cos(a)
            placement.visible = True
            self.log.append(f"t={t:.1f}s pad shown again, moved {d:.1f} m")
            self.hide_at = self.show_at = None


_TEXTURES: dict[str, PadTextures] = {}


def _textures(cfg: Config) -> PadTextures:
    pad = cfg.landing_pad
    if pad.name not in _TEXTURES:
        _TEXTURES[pad.name] = make_pad_textures(pad)
    return _TEXTURES[pad.name]


def scenario_config(cfg: Config, scenario: Scenario, seed: int = 0) -> Config:
    """``cfg`` with the scenario's pad and, if it flies several, seed's camera rig."""
    cfg = dataclasses.replace(cfg, pad=scenario.pad)
    if scenario.rigs:
        cfg = dataclasses.replace(cfg, rig=scenario.rigs[seed % len(scenario.rigs)])
    return cfg


def _letterbox(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``img`` scaled to fit ``size`` = (w, h) px with its aspect kept, centred on black."""
    w, h = size
    ih, iw = img.shape[:2]
    if (iw, ih) == (w, h) or iw * h == ih * w:
        return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    k = min(w / iw, h / ih)
    sw, sh = max(1, int(round(iw * k))), max(1, int(round(ih * k)))
    out = np.zeros((h, w, 3), np.uint8)
    y0, x0 = (h - sh) // 2, (w - sw) // 2
    out[y0 : y0 + sh, x0 : x0 + sw] = cv2.resize(img, (sw, sh), interpolation=cv2.INTER_AREA)
    return out


class Annotator:
    """Keeps annotated thumbnails for the frame strip and optionally a video."""

    def __init__(self, video_path: Path | None) -> None:
        self.thumbs: list[np.ndarray] = []
        self.last_thumb_t = -1e9
        self.video_path = video_path
        self.writer: Any = None

    def add(self, img: np.ndarray, t: float, mode: Mode, det: Detection | None, force: bool) -> None:
        vis = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        label = f"t={t:6.1f}s  {mode.value}" + (f"  S_p={det.pixel_size:.2f}" if det else "  no pad")
        self.add_bgr(vis, label, t, det, force)

    def add_bgr(self, vis: np.ndarray, label: str, t: float, det: Detection | None, force: bool) -> None:
        """One BGR frame (any size, drawn on in place) with ``det``'s circle and a label line."""
        if det is not None:
            u, v = det.center_px
            r = max(6, int(det.pixel_size * max(vis.shape[:2]) / 2))
            cv2.circle(vis, (int(u), int(v)), r, (0, 255, 0), 2)
            cv2.drawMarker(vis, (int(u), int(v)), (0, 255, 0), cv2.MARKER_CROSS, 12, 1)
        thumb = _letterbox(vis, (400, 300))
        cv2.rectangle(thumb, (0, 0), (thumb.shape[1], 18), (0, 0, 0), -1)
        cv2.putText(thumb, label, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        if self.video_path is not None:
            if self.writer is None:
                self.writer = cv2.VideoWriter(str(self.video_path), cv2.VideoWriter.fourcc(*"mp4v"), 15.0, (400, 300))
                if not self.writer.isOpened():
                    self.writer = False
            if self.writer:
                self.writer.write(thumb)
        if force or t - self.last_thumb_t >= 5.0:
            self.thumbs.append(thumb)
            self.last_thumb_t = t

    def strip(self, path: Path, max_thumbs: int = 24) -> None:
        if self.writer:
            self.writer.release()
        thumbs = self.thumbs
        if len(thumbs) > max_thumbs:
            idx = np.linspace(0, len(thumbs) - 1, max_thumbs).round().astype(int)
            thumbs = [thumbs[i] for i in idx]
        if not thumbs:
            return
        cols = 4
        rows = [thumbs[i : i + cols] for i in range(0, len(thumbs), cols)]
        rows[-1] = rows[-1] + [np.zeros_like(thumbs[0])] * (cols - len(rows[-1]))
        cv2.imwrite(str(path), np.vstack([np.hstack(r) for r in rows]))


def run(
    scenario: Scenario,
    seed: int,
    cfg: Config | None = None,
    worker: DetectionWorker | None = None,
    out_dir: Path | None = None,
    on_mode: Callable[[ModeChange], None] | None = None,
    video: bool = False,
    policy: str = "angles",
) -> RunResult:
    """Fly one seeded closed-loop landing; write a run folder if ``out_dir``.

    ``policy``: ``angles`` (the landing) or ``pose`` (the pose-based baseline,
    ``touchdownd.policy.pose``: the worker then also returns the pad's pose).
    """
    if policy not in POLICIES:
        raise ValueError(f"policy {policy!r}: expected one of {', '.join(POLICIES)}")
    wall0 = time.perf_counter()
    cfg = scenario_config(cfg or load_config(), scenario, seed)
    rng = np.random.default_rng(seed)
    start: Start = scenario.sample(rng, cfg)
    cams = Cameras.from_config(cfg)
    ctx = Context(cfg.policy, cams)
    pad = cfg.landing_pad
    own_worker = worker is None
    if worker is None:
        worker = DetectionWorker(pad, cfg.detector, dict(cfg.cameras))
    else:
        worker.reset()
    renderer = Renderer(pad, _textures(cfg), start.ground, np.random.default_rng(seed + 7_000_003), scenario.appearance)
    wind = Wind(scenario.wind, np.random.default_rng(seed + 13))
    veh = Vehicle(scenario.vehicle, wind, x=start.x, y=start.y, z=start.z, heading_deg=start.heading_deg)
    veh.gimbal.pan_deg, veh.gimbal.tilt_deg = start.gimbal_pan_deg, start.gimbal_tilt_deg
    veh.zoom = veh.zoom_target = start.zoom
    veh.source = start.source
    placement = PadPlacement(0.0, 0.0, start.pad_heading_deg)
    events = _Events(np.random.default_rng(seed + 99), scenario.antagonistic)
    jitter_rng = np.random.default_rng(seed + 5)
    bad_rng = np.random.default_rng(seed + 11)
    log: FlightLog | None = None
    annot: Annotator | None = None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        log = FlightLog(
            out_dir / "flight.jsonl",
            meta={"scenario": scenario.name, "seed": seed, "start": dataclasses.asdict(start), "pad": pad.name},
        )
        annot = Annotator(out_dir / "camera.mp4" if video else None)

    state = PolicyState.initial(0.0, start.source, start.zoom)
    if log:
        head = {"type": "policy_start", "t": 0.0, "source": start.source, "zoom": start.zoom, "rig": cfg.rig}
        log.write_raw(head if policy == "angles" else {**head, "policy": policy})
    modes = [state.mode.value]
    drops = DropCounter()
    # (visible at, detection, telemetry at capture, pad pose, its solution was the wrong one)
    pending: list[tuple[float, Detection | None, Telemetry, PadPose | None, bool]] = []
    latest: tuple[Detection, Telemetry] | None = None
    latest_pose: tuple[PadPose, Telemetry, bool] | None = None
    flips = _Flips()
    t = 0.0
    next_frame = 0.0
    next_ctrl = 0.0
    detector_free = 0.0
    frames = 0
    seq = 0
    ctrl_dt = 1.0 / cfg.policy.control_rate_hz
    last_pad_uv: tuple[float, np.ndarray] | None = None
    reason = ""
    touchdown_t: float | None = None
    detect_cost: dict[str, list[float]] = {}
    in_view: dict[str, list[int]] = {}

    def telemetry(now: float) -> Telemetry:
        return Telemetry(
            t=now,
            gimbal_pan_deg=veh.gimbal.pan_deg,
            gimbal_tilt_deg=veh.gimbal.tilt_deg,
            zoom=veh.zoom,
            source=veh.source,
            heading_deg=veh.heading_deg,
            landed=veh.landed,
            altitude_m=veh.z,
            yaw_rate_deg_s=veh.yaw_rate_deg_s,
        )

    try:
        while True:
            events.update(t, placement)
            if t >= next_frame - 1e-9:
                next_frame += 1.0 / scenario.frame_rate_hz
                if t >= detector_free - 1e-9 and not veh.landed:
                    detector_free = t + 1.0 / scenario.detect_rate_hz
                    cam = cfg.cameras[veh.source]
                    cx, cy, cz = veh.camera_position()
                    jit = scenario.vehicle.gimbal_jitter_deg
                    pose = CameraPose(
                        cx,
                        cy,
                        cz,
                        veh.heading_deg + veh.gimbal.pan_deg + float(jitter_rng.normal(0, jit)),
                        veh.gimbal.tilt_deg + float(jitter_rng.normal(0, jit)),
                    )
                    K = intrinsics(cam, veh.zoom)
                    uv, depth = project(np.array([[placement.x, placement.y, 0.0]]), pose, K)
                    vel = (0.0, 0.0)
                    if last_pad_uv is not None and depth[0] > 0 and t > last_pad_uv[0]:
                        dv = (uv[0] - last_pad_uv[1]) / (t - last_pad_uv[0])
                        if np.all(np.isfinite(dv)):
                            vel = (float(dv[0]), float(dv[1]))
                    last_pad_uv = (t, uv[0]) if depth[0] > 0 else None
                    img = renderer.render(cam, veh.zoom, pose, placement, vel)
                    seq += 1
                    if scenario.bad_frame_rate > 0 and bad_rng.random() < scenario.bad_frame_rate:
                        img = _corrupt(img, bad_rng)
                    frame = Frame(t=t, seq=seq, source=veh.source, image=img)
                    tel_frame = telemetry(t)
                    bad = validate_frame(frame.image, (cam.processing_resolution, cam.resolution))
                    if bad is not None:
                        drops.add(bad)
                        log_.warning("dropped frame %d (%s): %s [%d so far]", seq, frame.source, bad, drops.total)
                        if log:
                            log.write(FrameDropped(t, seq, frame.source, bad))
                    else:
                        if policy == "pose":
                            worker.submit_pose(frame, veh.zoom)
                        else:
                            worker.submit(frame)
                        res = worker.result(timeout=30.0)
                        if res is None:
                            raise RuntimeError("marker worker did not answer within 30 s")
                        frames += 1
                        acc = detect_cost.setdefault(state.mode.value, [0.0, 0])
                        acc[0] += res.compute_s
                        acc[1] += 1
                        w_, h_ = cam.resolution
                        if placement.visible and depth[0] > 0 and 0 <= uv[0][0] < w_ and 0 <= uv[0][1] < h_:
                            iv = in_view.setdefault(state.mode.value, [0, 0])
                            iv[0] += 1
                            iv[1] += res.detection is not None
                        wrong = False
                        if res.pose is not None:
                            wrong = _wrong_solution(res.pose, pose)
                            flips.pose_frames += 1
                            flips.pose_wrong += wrong
                        pending.append((t + scenario.latency_s, res.detection, tel_frame, res.pose, wrong))
                        if annot is not None:
                            annot.add(img, t, state.mode, res.detection, force=False)
            if t >= next_ctrl - 1e-9:
                next_ctrl += ctrl_dt
                while pending and pending[0][0] <= t + 1e-9:
                    _, det, tel_f, pad_pose, wrong = pending.pop(0)
                    if det is not None:
                        latest = (det, tel_f)
                        if log:
                            log.write(det)
                    if pad_pose is not None:
                        latest_pose = (pad_pose, tel_f, wrong)
                now_tel = telemetry(t)
                if latest is not None:
                    obs = observe(latest[0], latest[1], now_tel, cfg.cameras[latest[0].source])
                else:
                    obs = observe(None, None, now_tel, None)
                if policy == "pose":
                    inputs = None if latest_pose is None else pose_policy.pose_inputs(*latest_pose[:2], now_tel)
                    state, cmd, change = pose_policy.step(state, obs, inputs, t, ctx)
                    steered_by_flip = latest_pose is not None and latest_pose[2] and pose_policy.fresh(inputs, t, ctx)
                else:
                    inputs = None
                    state, cmd, change = step(state, obs, t, ctx)
                    steered_by_flip = False
                flips.count(cmd, veh, placement, steered_by_flip)
                if change is not None:
                    modes.append(change.mode.value)
                    events.on_mode(t, change.mode)
                    if on_mode:
                        on_mode(change)
                    if log:
                        log.write(change)
                    if annot is not None and latest is not None:
                        annot.last_thumb_t = -1e9
                veh.apply(cmd)
                if cmd.source is not None and cmd.source != veh.source:
                    veh.source = cmd.source
                    veh.zoom = veh.zoom_target = cmd.zoom if cmd.zoom is not None else 1.0
                    latest = latest_pose = None  # the old camera's pixels and poses say nothing now
                    last_pad_uv = None
                if log:
                    log.write(now_tel)
                    log.write(obs)
                    if policy == "pose":
                        log.write_raw({"type": "pose_inputs", "t": t, "pose": json_ready(inputs)})
                    log.write(cmd)
                    log.write_raw(
                        {
                            "type": "truth",
                            "t": t,
                            "x": veh.x,
                            "y": veh.y,
                            "z": veh.z,
                            "heading_deg": veh.heading_deg,
                            "pad_x": placement.x,
                            "pad_y": placement.y,
                            "pad_visible": placement.visible,
                        }
                    )
                if state.mode is Mode.LANDED:
                    break
            if veh.landed and touchdown_t is None:
                touchdown_t = t
            if touchdown_t is not None and t - touchdown_t > 1.0:
                break  # landed but the policy never saw it: report below
            if t >= scenario.time_limit_s:
                reason = f"timeout after {scenario.time_limit_s:g} s in {state.mode.value}"
                break
            if math.hypot(veh.x - placement.x, veh.y - placement.y) > 400.0:
                reason = f"flew more than 400 m from the pad (in {state.mode.value})"
                break
            veh.step(PHYSICS_DT, _zoom_limits(cfg, veh.source), cfg.cameras[veh.source].zoom_rate_per_s)
            t += PHYSICS_DT
    finally:
        if own_worker:
            worker.close()
    error = math.hypot(veh.x - placement.x, veh.y - placement.y) if veh.landed else None
    success = bool(veh.landed and error is not None and error <= SUCCESS_RADIUS_M)
    if not reason:
        if not veh.landed:
            reason = f"did not land (in {state.mode.value})"
        elif not success:
            reason = f"landed {error:.2f} m from the pad centre"
        elif state.mode is not Mode.LANDED:
            reason = "landed, policy not in landed mode"
        else:
            reason = "landed"
    result = RunResult(
        scenario=scenario.name,
        seed=seed,
        landed=veh.landed,
        success=success,
        error_m=error,
        time_s=round(touchdown_t if touchdown_t is not None else t, 3),
        mode_sequence=modes,
        reason=reason,
        start={
            "distance_m": round(start.distance_m, 2),
            "height_m": round(start.z, 2),
            "zoom": round(start.zoom, 2),
            "source": start.source,
            "ground": start.ground,
        },
        frames_processed=frames,
        frames_dropped=drops.total,
        wall_s=time.perf_counter() - wall0,
        detect_ms={k: round(1e3 * v[0] / v[1], 2) for k, v in detect_cost.items()},
        in_view=in_view,
        policy=policy,
        moving_steps=flips.moving,
        wrong_way_steps=flips.wrong_way,
        wrong_way_from_flip=flips.wrong_way_from_flip,
        wrong_way_episodes=flips.episodes,
        flip_episodes=flips.flip_episodes,
        pose_frames=flips.pose_frames,
        pose_wrong=flips.pose_wrong,
        run_dir=str(out_dir) if out_dir else None,
    )
    if log:
        for e in events.log:
            log.write_raw({"type": "event", "text": e})
        log.close()
    if annot is not None and out_dir is not None:
        annot.strip(out_dir / "frames.png")
    return result


@dataclass
class _Flips:
    """Counts what truth says of the commands and poses (RunResult's fields of the same names)."""

    moving: int = 0
    wrong_way: int = 0
    wrong_way_from_flip: int = 0
    episodes: int = 0
    flip_episodes: int = 0
    pose_frames: int = 0
    pose_wrong: int = 0
    _was_wrong: bool = False

    def count(self, cmd: Command, veh: Vehicle, placement: PadPlacement, steered_by_flip: bool) -> None:
        wrong = wrong_way(cmd, veh, placement)
        if wrong is None:
            return  # not moving (or at the pad): neither starts nor ends an episode
        self.moving += 1
        if wrong:
            self.wrong_way += 1
            self.wrong_way_from_flip += steered_by_flip
            if not self._was_wrong:
                self.episodes += 1
                self.flip_episodes += steered_by_flip
        self._was_wrong = wrong


def wrong_way(cmd: Command, veh: Vehicle, placement: PadPlacement) -> bool | None:
    """Whether ``cmd``'s horizontal velocity points more than 90 deg from the pad's true direction
    (None: too slow to count, or the pad too near: ``WRONG_WAY_MIN_SPEED_M_S``, ``WRONG_WAY_MIN_M``)."""
    speed = math.hypot(cmd.forward_m_s, cmd.right_m_s)
    dx, dy = placement.x - veh.x, placement.y - veh.y
    if speed < WRONG_WAY_MIN_SPEED_M_S or math.hypot(dx, dy) < WRONG_WAY_MIN_M:
        return None
    fwd, right = enu_to_heading(dx, dy, veh.heading_deg)  # the pad's true direction, as the command's axes
    return cmd.forward_m_s * fwd + cmd.right_m_s * right < 0.0


def _wrong_solution(pad_pose: PadPose, camera: CameraPose) -> bool:
    """Whether the pose's chosen solution is the wrong one (``markers.pose.wrong_solution``), against
    the true pad normal: the world's up in the camera frame the frame was rendered from."""
    truth = world_to_camera(camera) @ np.array([0.0, 0.0, 1.0])
    alt = pad_pose.alternative.matrix()[:, 2] if pad_pose.alternative is not None else None
    return wrong_solution(pad_pose.chosen.matrix()[:, 2], alt, truth)


def _corrupt(img: np.ndarray, rng: np.random.Generator) -> Any:
    """A broken frame of one of the kinds a real camera link delivers."""
    kind = int(rng.integers(4))
    if kind == 0:
        return np.zeros((0, 0), np.uint8)  # empty
    if kind == 1:
        return img[: img.shape[0] // 2]  # truncated: wrong size
    if kind == 2:
        return img.astype(np.float32)  # wrong pixel type
    return None  # decode failure


def _zoom_limits(cfg: Config, source: str) -> tuple[float, float]:
    c = cfg.cameras[source]
    return c.zoom_min, c.zoom_max
