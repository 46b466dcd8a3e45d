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
import json
import math
import os
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from touchdownd.config import load_config
from touchdownd.psdk.emulator import EmulatedAircraft, Emulator

REPO = Path(__file__).resolve().parents[2]
FRAME = (960, 720)
CAMERA = "psdk-zoom"  # the H20T zoom camera's optics and zoom range at FRAME


def _config(path: Path, run: Path, scenario_pad: str) -> None:
    from touchdownd.sitl.fly import camera_yaml

    path.write_text(
        f"""include: [{REPO / "config" / "default.yaml"}]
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


async def fly(
    seed: int = 0, scenario: str = "demo", out: Path | None = None, timeout_s: float = 240.0
) -> dict[str, Any]:
    """One landing (module docstring); returns the summary."""
    from touchdownd.sim.scenarios import SCENARIOS
    from touchdownd.sitl.bridge import PadScene, Pose

    cfg = load_config()
    sc = SCENARIOS[scenario]
    start = sc.sample(np.random.default_rng(seed), cfg)
    run = Path(tempfile.mkdtemp(prefix="td-psdk-"))  # short: Unix socket paths are at most 107 bytes
    cfg_path = run / "touchdownd.yaml"
    _config(cfg_path, run, sc.pad)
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

    emu = Emulator(run / "c.sock", ac, video_path=run / "v.sock", frame_source=frame, video_fps=10.0)
    await emu.start()
    log_path = run / "daemon.log"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with open(log_path, "w") as log:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "touchdownd.cli", "--config", str(cfg_path), "run", stdout=log, stderr=log, env=env
        )
    modes: list[str] = []
    t_engage = math.nan
    outcome, reason = "timeout", f"not landed within {timeout_s:g} s"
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
            outcome, reason = "refused", str(reply)
        else:
            while time.monotonic() - t_engage < timeout_s:
                await asyncio.sleep(0.2)
                st = await _status(run / "status.sock", {"cmd": "status"})
                mode = st.get("mode")  # the policy's mode (daemon status snapshot)
                if mode and (not modes or modes[-1] != mode):
                    modes.append(str(mode))
                if ac.flight_status == "stopped":
                    outcome, reason = "landed", "the emulated aircraft landed"
                    break
                if proc.returncode is not None:
                    outcome, reason = "error", f"the daemon exited ({proc.returncode})"
                    break
    finally:
        if proc.returncode is None:
            proc.send_signal(signal.SIGTERM)
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(proc.wait(), 15.0)
        await emu.stop()
    summary = {
        "vehicle": "psdk-emulator",
        "scenario": scenario,
        "seed": seed,
        "outcome": outcome,
        "reason": reason,
        "landing_error_m": round(math.hypot(ac.north_m, ac.east_m), 3) if outcome == "landed" else None,
        "time_s": round(time.monotonic() - t_engage, 1) if math.isfinite(t_engage) else None,
        "start": {"distance_m": round(math.hypot(start.x, start.y), 1), "height_m": round(start.z, 1)},
        "modes": modes,
        "video_units": emu.video_units,
        "video_dropped": emu.video_dropped,
    }
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        shutil.copy(log_path, out / "daemon.log")
        if (run / "flights").exists():
            shutil.copytree(run / "flights", out / "flights", dirs_exist_ok=True)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    shutil.rmtree(run, ignore_errors=True)
    return summary


if __name__ == "__main__":
    print(
        json.dumps(asyncio.run(fly(int(sys.argv[1]) if len(sys.argv) > 1 else 0, out=Path("/tmp/psdk-demo"))), indent=2)
    )
