"""What every scripted run of the daemon needs: a free loopback port, a camera
video of the pad and the daemon configuration for that rig.

Shared by the fault campaign (``campaign``) and the contract tests, so both
fly the daemon the same way.
"""

from __future__ import annotations

import asyncio
import dataclasses
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

CAMERA = "h20t-wide"  # the camera model the rig's video is rendered for


def free_udp_port() -> int:
    """A free UDP port on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def render_pad_video(path: Path, cfg: Any = None) -> Path:
    """A 10-frame MJPEG AVI of the pad seen ahead-and-below by the wide camera (8 m away, 8 m up),
    as the contract tests' ``pad_video``: the daemon detects the pad and the policy steers."""
    import cv2

    from touchdownd.config import load_config
    from touchdownd.sim.render import Appearance, CameraPose, Renderer
    from touchdownd.sim.world import PadPlacement, make_pad_textures

    cfg = cfg or load_config()
    pad = cfg.pads["visual-concentric"]
    r = Renderer(pad, make_pad_textures(pad), "grass", np.random.default_rng(3), Appearance(noise_sigma=2.0))
    cam = cfg.cameras[CAMERA]
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, cam.resolution)  # as the camera streams
    for k in range(10):
        img = r.render(cam, 1.0, CameraPose(0.0, -8.0, 8.0, 0.0, -45.0 + 0.1 * k), PadPlacement(0.0, 0.0, 0.0))
        w.write(img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    w.release()
    return path


def campaign_config(base: Any, tmp: Path, port: int, video: Path) -> Any:
    """The default config on a loopback link, a socket and recorder under ``tmp``,
    ``hold_s`` 0.5 s and ``engage_timeout_s`` 3.0 s (as the contract tests)."""
    dm = base.daemon
    return dataclasses.replace(
        base,
        daemon=dataclasses.replace(
            dm,
            connection=f"udpin://127.0.0.1:{port}",
            status_socket=str(tmp / "s.sock"),
            camera=dataclasses.replace(dm.camera, source=str(video), model=CAMERA),
            recorder=dataclasses.replace(dm.recorder, dir=str(tmp / "flights")),
            safety=dataclasses.replace(dm.safety, hold_s=0.5, engage_timeout_s=3.0),
        ),
    )


def px4_modes(cfg: Any) -> Any:
    """``cfg`` with PX4's mode names for the hand-over and the fallback: OFFBOARD, HOLD."""
    safety = dataclasses.replace(cfg.daemon.safety, handover_mode="OFFBOARD", fallback_mode="HOLD")
    return dataclasses.replace(cfg, daemon=dataclasses.replace(cfg.daemon, safety=safety))


async def until(pred: Callable[[], Any], timeout: float, step: float = 0.005) -> Any:
    """Poll ``pred`` every ``step`` s on the event loop; its first truthy value, or None after ``timeout`` s."""
    end = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() >= end:
            return None
        await asyncio.sleep(step)
