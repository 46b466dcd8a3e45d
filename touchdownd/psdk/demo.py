"""One marked-pad landing through the whole DJI shim: ``touchdownd demo --vehicle psdk-emulator``.

The real daemon (``touchdownd run``, a subprocess, configured as for a DJI aircraft:
``daemon.vehicle: psdk``) talks the bridge protocol to the emulator
(``touchdownd.psdk.emulator``), whose live view is the simulator's pad scene
(``touchdownd.sitl.bridge.PadScene``) rendered from the emulated aircraft's pose and gimbal,
encoded to H.264 and decoded by the daemon. It is engaged over its status socket, as an operator
would with ``touchdownctl engage``; the run ends when the emulated aircraft has landed (or at the
time limit). Everything runs in real time.

The start is the simulator scenario's (``touchdownd.sim.scenarios``) for the seed, its zoom the
operator's hand-over zoom there; the camera is the H20T zoom camera's optics and zoom range at
``FRAME`` (what this machine renders and encodes in time), its lens moving at the camera's
``zoom_rate_per_s``. Not modelled (the emulator's limits): wind and attitude.
Output (``--out``): ``summary.json`` (landing error, time, modes), the daemon's log and flight log.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math
import os
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from touchdownd.config import DEFAULT_CONFIG, load_config
from touchdownd.psdk.emulator import EmulatedAircraft, Emulator

FRAME = (960, 720)
CAMERA = "psdk-zoom"  # the H20T zoom camera's optics and zoom range at FRAME


def _config(path: Path, run: Path, scenario_pad: str, base: str | None = None) -> None:
    """The daemon's config (``base``, default the packaged ``default.yaml``, with what a DJI aircraft
    behind the emulator needs on top)."""
    from touchdownd.sitl.fly import camera_yaml

    path.write_text(
        f"""include: [{Path(base).resolve() if base else DEFAULT_CONFIG}]
cameras:
{camera_yaml(CAMERA, FRAME, "h20t-zoom")}daemon:
  vehicle: psdk
  connection: psdk://{run / "c.sock"}
  connect_timeout_s: 10
  status_socket: {run / "status.sock"}
  camera: {{source: "psdk://{run / "v.sock"}", model: {CAMERA}, zoom_control: true, latency_s: 0.0}}
  recorder: {{dir: {run / "flights"}}}
  safety: {{handover_mode: SDK, fallback_mode: P_GPS, land_mode: LAND, max_distance_m: 100, max_altitude_m: 60}}
pad: {scenario_pad}
"""
    )


async def _status(sock: Path, msg: dict[str, Any]) -> dict[str, Any]:
    r, w = await asyncio.open_unix_connection(str(sock))
    w.write((json.dumps(msg) + "\n").encode())
    await w.drain()
    line = await asyncio.wait_for(r.readline(), 5.0)
    w.close()
    return json.loads(line)


def _modes(flight_log: Path | None) -> list[str]:
    """The policy's mode sequence, from the daemon's flight log."""
    seq: list[str] = []
    if flight_log is None:
        return seq
    for line in flight_log.read_text().splitlines():
        r = json.loads(line)
        if r.get("type") == "mode_change":
            if not seq:
                seq.append(str(r["previous"]))
            seq.append(str(r["mode"]))
    return seq


async def fly(
    seed: int = 1,
    scenario: str = "demo",
    out: Path | None = None,
    video: bool = True,
    timeout_s: float | None = None,
    on_mode: Callable[[float, str], None] | None = None,
    config: str | None = None,
) -> dict[str, Any]:
    """One landing (module docstring): the summary, and with ``out`` the run folder
    (``summary.json``, ``flight.jsonl``: the daemon's flight log, ``plot.png``, ``daemon.log`` and,
    with ``video``, ``camera.mp4``: the live view as the emulator streamed it). ``timeout_s``: from
    the engagement (default: the scenario's time limit). ``on_mode(t, mode)``: each new policy mode
    (s since the engagement). ``config``: the daemon's base configuration (default
    the packaged defaults, as ``load_config``)."""
    from touchdownd.sim.runner import SUCCESS_RADIUS_M, scenario_config
    from touchdownd.sim.scenarios import get_scenario
    from touchdownd.sitl.bridge import PadScene, Pose

    sc = get_scenario(scenario)
    if sc.night:
        raise ValueError(f"--scenario {scenario}: the emulator streams the visual zoom camera only (no IR)")
    limit = float(sc.time_limit_s if timeout_s is None else timeout_s)
    try:
        import av  # noqa: F401  (the daemon's decoder; the emulator's encoder)
    except ImportError:
        raise RuntimeError("the PSDK emulator's video needs PyAV: pip install 'touchdownd[psdk]'") from None
    cfg = scenario_config(load_config(config), sc, seed)
    start = sc.sample(np.random.default_rng(seed), cfg)  # the simulator's start for this seed
    run = Path(tempfile.mkdtemp(prefix="td-psdk-"))  # short: Unix socket paths are at most 107 bytes
    cfg_path = run / "touchdownd.yaml"
    _config(cfg_path, run, sc.pad, config)
    dcfg = load_config(str(cfg_path))
    scene = PadScene(dcfg, CAMERA, sc.pad, (0.0, 0.0), start.pad_heading_deg, start.ground, seed)
    ac = EmulatedAircraft(
        height_m=start.z,
        heading_deg=start.heading_deg % 360.0,
        north_m=start.y,
        east_m=start.x,
        gimbal_pitch=start.gimbal_tilt_deg,
        gimbal_yaw=start.gimbal_pan_deg,
        zoom=start.zoom,
        zoom_rate_per_s=dcfg.cameras[CAMERA].zoom_rate_per_s,
    )

    def frame(a: EmulatedAircraft) -> np.ndarray:
        pose = Pose(
            t=time.monotonic(),
            north=a.north_m,
            east=a.east_m,
            down=-a.height_m,
            heading_deg=a.heading_deg,
            pan_deg=a.gimbal_yaw,
            tilt_deg=a.gimbal_pitch,
        )
        img = scene(pose, a.zoom)
        return img if img.ndim == 2 else img[..., 1]

    record = run / "camera.h264" if video and out is not None else None
    emu = Emulator(
        run / "c.sock", ac, video_path=run / "v.sock", frame_source=frame, video_fps=10.0, record_video=record
    )
    await emu.start()
    log_path = run / "daemon.log"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with open(log_path, "w") as log:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "touchdownd.cli", "--config", str(cfg_path), "run", stdout=log, stderr=log, env=env
        )
    t_engage = math.nan
    t_down: float | None = None
    mode: str | None = None
    frames = 0
    reason = f"timeout after {limit:g} s"
    try:
        end = time.monotonic() + 30.0
        while not (run / "status.sock").exists():
            if time.monotonic() > end or proc.returncode is not None:
                raise RuntimeError(f"the daemon did not start: see {log_path}")
            await asyncio.sleep(0.1)
        await asyncio.sleep(1.0)  # telemetry and frames flowing
        reply = await _status(run / "status.sock", {"cmd": "engage"})
        t_engage = time.monotonic()
        if not reply.get("ok", False):
            reason = f"engage refused: {reply}"
        else:
            while time.monotonic() - t_engage < limit:
                await asyncio.sleep(0.2)
                st = await _status(run / "status.sock", {"cmd": "status"})
                frames = int((st.get("camera") or {}).get("frames") or frames)
                if st.get("mode") and st["mode"] != mode:
                    mode = str(st["mode"])
                    if on_mode is not None:
                        on_mode(time.monotonic() - t_engage, mode)
                if ac.flight_status == "stopped":
                    t_down, reason = time.monotonic() - t_engage, "the emulated aircraft landed"
                    break
                if proc.returncode is not None:
                    reason = f"the daemon exited ({proc.returncode}): see daemon.log"
                    break
    finally:
        if proc.returncode is None:
            proc.send_signal(signal.SIGTERM)
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(proc.wait(), 15.0)
        await emu.stop()
    logs = sorted((run / "flights").glob("*.jsonl")) if (run / "flights").exists() else []
    flight_log = logs[-1] if logs else None
    modes = _modes(flight_log)
    landed = t_down is not None
    error = math.hypot(ac.north_m, ac.east_m) if landed else None  # the pad is at the origin
    summary: dict[str, Any] = {
        "landed": landed,
        "success": bool(landed and error is not None and error <= SUCCESS_RADIUS_M),
        "error_m": None if error is None else round(error, 4),
        "time_s": round(t_down if t_down is not None else time.monotonic() - t_engage, 1)
        if math.isfinite(t_engage)
        else None,
        "mode_sequence": modes,
        "reason": reason,
        "scenario": sc.name,
        "seed": seed,
        "start": dataclasses.asdict(start),
        "vehicle": "psdk-emulator",
        "frames_decoded": frames,
        "video_units": emu.video_units,
        "video_dropped": emu.video_dropped,
        "video_skipped": emu.video_skipped,
        "deadman_events": sum(1 for line in log_path.read_text().splitlines() if "PSDK bridge: deadman" in line),
    }
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        shutil.copy(log_path, out / "daemon.log")
        if flight_log is not None:
            shutil.copy(flight_log, out / "flight.jsonl")
            from touchdownd.plot import plot_run

            plot_run(out)  # plot.png; without the plot extra, a note instead
        if record is not None and emu.recorded_ms:
            from touchdownd.psdk.video import write_mp4

            write_mp4(record, emu.recorded_ms, out / "camera.mp4")
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    shutil.rmtree(run, ignore_errors=True)
    return summary


def bench_landing_psdk(
    scenario: str, runs: int, seed: int, config: str | None = None, jobs: int | None = None
) -> dict[str, Any]:
    """``touchdownd bench landing --vehicle psdk-emulator``: ``runs`` seeded landings through the
    shim, one after another in real time (each a ``fly`` without the video file), then the same
    seeds flown directly in the simulator (``touchdownd.bench.bench_landing``, ``jobs``
    processes, after the shim runs so that they do not share the machine). JSON: each side's
    successes, error and time, and the shim's mean error over the simulator's (the acceptance's
    "within 2x")."""
    from touchdownd.bench import bench_landing, landing_stats

    wall0 = time.perf_counter()
    shim = []
    for s in range(seed, seed + runs):
        r = asyncio.run(fly(s, scenario, None, video=False, config=config))
        print(
            f"  shim seed {s}: {'landed' if r['landed'] else 'did not land'}, error {r['error_m']} m, "
            f"{r['time_s']} s ({r['reason']})",
            file=sys.stderr,
            flush=True,
        )
        shim.append(r)
    shim_wall = time.perf_counter() - wall0
    direct = bench_landing(scenario, runs, seed, jobs, config)
    st = landing_stats(shim)
    ratio = None
    if st["error_m"]["mean"] is not None and direct["error_m"]["mean"]:
        ratio = round(st["error_m"]["mean"] / direct["error_m"]["mean"], 2)
    return {
        "scenario": scenario,
        "runs": runs,
        "seed": seed,
        "vehicle": "psdk-emulator",
        "shim": {
            **st,
            "wall_s": round(shim_wall, 1),
            "deadman_events": sum(r["deadman_events"] for r in shim),
            "video_dropped": sum(r["video_dropped"] for r in shim),
            "video_skipped": sum(r["video_skipped"] for r in shim),
        },
        "direct": {k: direct[k] for k in ("successes", "error_m", "time_s", "failures", "per_run", "wall_s")},
        "error_ratio": ratio,
        "within_2x": ratio is not None and ratio <= 2.0 and st["successes"] == runs,
    }
