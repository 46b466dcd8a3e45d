"""A pure-Python stand-in for the PSDK bridge and the aircraft behind it (``psdk/PROTOCOL.md``).

It listens on the same Unix socket, speaks the same messages and applies the
bridge's own rules (``BridgeRules``: the 50 Hz joystick loop, the 200 ms
deadman, the 500 ms silence release, the pilot-override latch, the clamps),
so touchdownd's PSDK vehicle can be developed and tested without DJI
hardware or DJI's library. The conformance suite
(``tests/test_psdk_conformance.py``) holds it and the C bridge
(``psdk/``) to the same behaviour.

Behind the rules sits ``EmulatedAircraft``: first-order velocity dynamics
(time constant ``tau_s``) in the body frame, a gimbal with pitch limits that
turns to an angle command at ``gimbal_max_deg_s``, at a speed command for
0.1 s (``GIMBAL_RATE_S``: send it every control period), its yaw counted from
the nose and turning with the aircraft (DJI's yaw-follow mode, which the
bridge sets), the zoom (moving at the lens's ``zoom_rate_per_s``) and lens,
who holds the joystick (the RC until an ``acquire``; back to the RC on a
release or a mode switch), landing (down at ``land_m_s``, stopping about
0.7 m up until ``confirm_land`` when landing protection is on). Faults to
inject: sticks moved, an RC mode switch, the
client's link dropped, stale flight-controller data (telemetry stops).

Frames: position and velocity north-east-down (m, m/s) internally,
published as the protocol's north-east-up; heading and gimbal yaw
clockwise from north (deg); gimbal pitch 0 level, -90 down.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import copy
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from touchdownd.psdk.protocol import (
    DEADMAN_MS,
    LENSES,
    LOOP_PERIOD_MS,
    PROTOCOL,
    SILENCE_MS,
    STICK_OVERRIDE,
    STICK_SAMPLES,
    ProtocolError,
    check_flat,
    encode,
    finite,
    read_frame,
)

VERSION = "0.1.0"
GIMBAL_RATE_S = 0.1  # a gimbal speed command turns it this long (the bridge's DjiGimbalManager_Rotate time)


@dataclass(frozen=True)
class Limits:
    """The bridge's clamps (m/s; deg/s): as its command-line defaults."""

    horizontal_m_s: float = 5.0
    up_m_s: float = 2.0
    down_m_s: float = 1.5
    yaw_rate_deg_s: float = 60.0


@dataclass
class EmulatedAircraft:
    """The aircraft behind the bridge (module docstring). Starts hovering ``height_m`` up."""

    height_m: float = 20.0
    heading_deg: float = 0.0
    tau_s: float = 0.4
    land_m_s: float = 0.7
    landing_protection: bool = False
    north_m: float = 0.0
    east_m: float = 0.0
    vel_ned: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    yaw_rate: float = 0.0
    command: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # forward, right, up, yaw rate
    authority: str = "rc"
    flight_status: str = "in_air"
    landing: bool = False
    gimbal_pitch: float = -45.0
    gimbal_yaw: float = 0.0  # from the nose (yaw-follow mode), clockwise
    gimbal_rate: tuple[float, float] = (0.0, 0.0)
    gimbal_target: tuple[float, float] | None = (
        None  # an angle command still being turned to (pitch, yaw from the nose)
    )
    gimbal_rate_left_s: float = 0.0  # how much longer the last speed command turns the gimbal (s)
    gimbal_max_deg_s: float = 90.0  # how fast it turns to an angle (PSDK's rotate with time 0.5 s: at most ~90 deg/s)
    zoom: float = 1.0
    zoom_target: float | None = None  # the last zoom command (None: ``zoom``); reached at ``zoom_rate_per_s``
    zoom_rate_per_s: float = 2.0  # the factor changes at most this many times per second (the H20T zoom's)
    lens: str = "wide"
    sticks: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    rc_connected: bool = True
    battery_pct: float = 90.0
    calls: list[tuple[str, Any]] = field(default_factory=list)  # PSDK calls, newest last

    def __post_init__(self) -> None:
        if self.zoom_target is None:
            self.zoom_target = self.zoom

    # what the bridge calls (td_psdk_ops): 0 is success
    def obtain(self) -> int:
        self.calls.append(("obtain", None))
        if self.flight_status != "in_air":
            return 0xE1  # not in the air: the joystick is not given
        self.authority = "psdk"
        return 0

    def release(self) -> int:
        self.calls.append(("release", None))
        if self.authority == "psdk":
            self.authority = "rc"
        self.command = (0.0, 0.0, 0.0, 0.0)
        return 0

    def joystick(self, forward: float, right: float, up: float, yaw_rate: float) -> int:
        self.calls.append(("joystick", (forward, right, up, yaw_rate)))
        if self.authority == "psdk" and not self.landing:
            self.command = (forward, right, up, yaw_rate)
        return 0

    def land(self) -> int:
        self.calls.append(("land", None))
        self.landing = True
        return 0

    def confirm_land(self) -> int:
        self.calls.append(("confirm_land", None))
        self.landing_protection = False
        return 0

    def cancel_land(self) -> int:
        self.calls.append(("cancel_land", None))
        self.landing = False
        return 0

    def gimbal_angle(self, pitch: float, yaw: float) -> int:
        self.calls.append(("gimbal_angle", (pitch, yaw)))
        yaw = ((yaw + 180.0) % 360.0) - 180.0
        self.gimbal_target, self.gimbal_rate = (max(-90.0, min(30.0, pitch)), yaw), (0.0, 0.0)
        return 0

    def gimbal_speed(self, pitch: float, yaw: float) -> int:
        self.calls.append(("gimbal_rate", (pitch, yaw)))
        self.gimbal_rate, self.gimbal_target = (pitch, yaw), None
        self.gimbal_rate_left_s = GIMBAL_RATE_S
        return 0

    def set_zoom(self, factor: float) -> int:
        self.calls.append(("zoom", factor))
        self.zoom_target = factor
        return 0

    def set_source(self, lens: str) -> int:
        self.calls.append(("source", lens))
        self.lens = lens
        return 0

    def step(self, dt: float) -> None:
        """Advance ``dt`` s. Without the joystick (or while the pilot flies) it holds still: the
        sticks' inputs are not flown, only what they mean for the authority matters here."""
        if self.flight_status != "in_air":
            self.vel_ned = [0.0, 0.0, 0.0]
            return
        f, r, u, yr = self.command if self.authority == "psdk" else (0.0, 0.0, 0.0, 0.0)
        if self.landing:
            f, r, yr = 0.0, 0.0, 0.0
            u = 0.0 if (self.landing_protection and self.height_m <= 0.7) else -self.land_m_s
        h = math.radians(self.heading_deg)
        want = (f * math.cos(h) - r * math.sin(h), f * math.sin(h) + r * math.cos(h), -u)
        a = min(1.0, dt / self.tau_s)
        self.vel_ned = [v + a * (w - v) for v, w in zip(self.vel_ned, want, strict=True)]
        self.yaw_rate += a * (yr - self.yaw_rate)
        self.north_m += self.vel_ned[0] * dt
        self.east_m += self.vel_ned[1] * dt
        self.height_m -= self.vel_ned[2] * dt
        if self.landing and self.landing_protection and self.height_m < 0.7:
            self.height_m, self.vel_ned[2] = 0.7, 0.0  # it waits there for confirm_land
        self.heading_deg = (self.heading_deg + self.yaw_rate * dt) % 360.0
        self._gimbal_step(dt)
        most, want = self.zoom_rate_per_s**dt, self.zoom_target or self.zoom  # the lens: at most x most in dt
        self.zoom = min(max(want, self.zoom / most), self.zoom * most)
        self.battery_pct = max(0.0, self.battery_pct - dt * 0.02)
        if self.height_m <= 0.0:
            self.height_m, self.vel_ned, self.flight_status, self.landing = 0.0, [0.0, 0.0, 0.0], "stopped", False
            self.authority = "rc"

    def _gimbal_step(self, dt: float) -> None:
        """The gimbal over ``dt`` s: toward an angle command at ``gimbal_max_deg_s``, or at its rates."""
        if self.gimbal_target is not None:
            step = self.gimbal_max_deg_s * dt
            tp, ty = self.gimbal_target
            dp = max(-step, min(step, tp - self.gimbal_pitch))
            dy = max(-step, min(step, ((ty - self.gimbal_yaw + 180.0) % 360.0) - 180.0))
            self.gimbal_pitch += dp
            self.gimbal_yaw = ((self.gimbal_yaw + dy + 180.0) % 360.0) - 180.0
            if abs(tp - self.gimbal_pitch) < 1e-6 and abs(((ty - self.gimbal_yaw + 180.0) % 360.0) - 180.0) < 1e-6:
                self.gimbal_target = None
            return
        run = min(dt, self.gimbal_rate_left_s)  # a speed command lasts GIMBAL_RATE_S, as the bridge asks PSDK
        self.gimbal_rate_left_s -= run
        self.gimbal_pitch = max(-90.0, min(30.0, self.gimbal_pitch + self.gimbal_rate[0] * run))
        self.gimbal_yaw = ((self.gimbal_yaw + self.gimbal_rate[1] * run + 180.0) % 360.0) - 180.0

    def quaternion(self) -> list[float]:
        """Body FRD -> NED for a level aircraft at its heading: [w, x, y, z]."""
        h = math.radians(self.heading_deg) / 2.0
        return [math.cos(h), 0.0, 0.0, math.sin(h)]


class BridgeRules:
    """The bridge's logic (``psdk/src/td_bridge.c``) over an aircraft, on the caller's clock (ms).
    ``send`` takes each outgoing message."""

    def __init__(self, aircraft: EmulatedAircraft, send: Callable[[dict[str, Any]], None], limits: Limits) -> None:
        self.ac = aircraft
        self.send = send
        self.lim = limits
        self.helloed = False
        self.state = "idle"  # idle | active | latched
        self.setpoint: tuple[float, float, float, float] | None = None
        self.sp_ms = 0.0
        self.last_msg_ms = 0.0
        self.deadman_reported = False
        self.stick_over = 0
        self.latch_reason = ""

    def connect(self, now_ms: float) -> None:
        self.helloed, self.last_msg_ms = False, now_ms

    def disconnect(self, now_ms: float) -> None:
        if self.state == "active":
            self._stop("idle", True)
        self.helloed = False

    def _stop(self, to: str, send_zero: bool) -> None:
        if self.state == "active":
            if send_zero:
                self.ac.joystick(0.0, 0.0, 0.0, 0.0)
            self.ac.release()
        self.state, self.setpoint, self.stick_over = to, None, 0

    def _ack(self, msg: dict[str, Any], cmd: str, error: str | None = None) -> None:
        out: dict[str, Any] = {"type": "ack", "id": msg.get("id"), "cmd": cmd, "ok": error is None}
        if error is not None:
            out["error"] = error
        self.send(out)

    def message(self, msg: dict[str, Any] | None, now_ms: float, bad: str | None = None) -> bool:
        """One message (or ``bad``: why it could not be read). False: close the connection."""
        self.last_msg_ms = now_ms
        if msg is None:
            self.send({"type": "error", "code": "bad_message", "message": f"not a flat JSON object: {bad}"})
            return self.helloed
        try:
            check_flat(msg)
        except ProtocolError as e:
            self.send({"type": "error", "code": "bad_message", "message": f"not a flat JSON object: {e}"})
            return self.helloed
        t = msg["type"]
        if not self.helloed:
            if t != "hello":
                self.send({"type": "error", "code": "protocol", "message": "the first message must be hello"})
                return False
            if msg.get("protocol") != PROTOCOL or isinstance(msg.get("protocol"), bool):
                self.send({"type": "error", "code": "protocol", "message": "this bridge speaks protocol 1"})
                return False
            self.helloed = True
            lim = self.lim
            self.send(
                {
                    "type": "hello",
                    "protocol": PROTOCOL,
                    "bridge": f"touchdownd-psdk-emulator {VERSION}",
                    "psdk": "emulator",
                    "aircraft": "emulated M350 RTK",
                    "camera": "emulated H20T",
                    "telemetry_hz": 1000 // LOOP_PERIOD_MS,
                    "limits": {
                        "horizontal_m_s": lim.horizontal_m_s,
                        "up_m_s": lim.up_m_s,
                        "down_m_s": lim.down_m_s,
                        "yaw_rate_deg_s": lim.yaw_rate_deg_s,
                    },
                    "deadman_ms": DEADMAN_MS,
                    "silence_ms": SILENCE_MS,
                }
            )
            return True
        try:
            self._command(t, msg, now_ms)
        except ProtocolError as e:
            self._ack(msg, t, str(e))
        return True

    def _command(self, t: str, msg: dict[str, Any], now_ms: float) -> None:
        ac = self.ac
        if t == "velocity":
            v = [finite(msg, k) for k in ("forward", "right", "up", "yaw_rate")]
            if self.state != "active":
                raise ProtocolError(
                    "latched by a pilot override: acquire again"
                    if self.state == "latched"
                    else "no joystick authority: acquire first"
                )
            lim = self.lim

            def c(x: float, lo: float, hi: float) -> float:
                return min(max(x, lo), hi)

            h = lim.horizontal_m_s
            self.setpoint = (
                c(v[0], -h, h),
                c(v[1], -h, h),
                c(v[2], -lim.down_m_s, lim.up_m_s),
                c(v[3], -lim.yaw_rate_deg_s, lim.yaw_rate_deg_s),
            )
            self.sp_ms, self.deadman_reported = now_ms, False
        elif t == "ping":
            self.send({"type": "pong", "id": msg.get("id")})
        elif t == "acquire":
            rc = ac.obtain()
            if rc:
                raise ProtocolError(f"ObtainJoystickCtrlAuthority failed (0x{rc:x})")
            self.state, self.setpoint, self.stick_over, self.latch_reason = "active", None, 0, ""
            self._ack(msg, t)
        elif t == "release":
            self._stop("idle", True)
            self._ack(msg, t)
        elif t in ("land", "confirm_land", "cancel_land"):
            {"land": ac.land, "confirm_land": ac.confirm_land, "cancel_land": ac.cancel_land}[t]()
            self._ack(msg, t)
        elif t == "gimbal":
            mode = msg.get("mode")
            if mode not in ("angle", "rate"):
                raise ProtocolError('field \'mode\' must be "angle" or "rate"')
            pitch, yaw = finite(msg, "pitch"), finite(msg, "yaw")
            (ac.gimbal_angle if mode == "angle" else ac.gimbal_speed)(pitch, yaw)
            self._ack(msg, t)
        elif t == "zoom":
            f = finite(msg, "factor")
            if not 1.0 <= f <= 200.0:
                raise ProtocolError("field 'factor' must be a number from 1 to 200")
            ac.set_zoom(f)
            self._ack(msg, t)
        elif t == "source":
            if msg.get("lens") not in LENSES:
                raise ProtocolError('field \'lens\' must be "wide", "zoom" or "ir"')
            ac.set_source(msg["lens"])
            self._ack(msg, t)
        elif t == "hello":
            self.send({"type": "error", "code": "protocol", "message": "hello was already exchanged"})
        else:
            self.send({"type": "error", "code": "bad_message", "message": f"unknown message type '{t}'"})

    def tick(self, now_ms: float) -> None:
        """The joystick loop's step (every 20 ms)."""
        if self.state != "active":
            return
        if now_ms - self.last_msg_ms > SILENCE_MS - LOOP_PERIOD_MS:
            silent = now_ms - self.last_msg_ms
            self._stop("idle", True)
            self.send({"type": "event", "event": "silence", "silent_ms": round(silent)})
            return
        if self.setpoint is not None and now_ms - self.sp_ms <= DEADMAN_MS - LOOP_PERIOD_MS:
            self.ac.joystick(*self.setpoint)
            return
        self.ac.joystick(0.0, 0.0, 0.0, 0.0)
        if self.setpoint is not None and not self.deadman_reported:
            self.send({"type": "event", "event": "deadman", "age_ms": round(now_ms - self.sp_ms)})
            self.deadman_reported = True

    def _override(self, reason: str, still_holds: bool) -> None:
        self.latch_reason = reason
        self._stop("latched", still_holds)
        self.send({"type": "event", "event": "override", "reason": reason})

    def authority(self, holder: str, why: str | None = None) -> None:
        if self.state == "active" and holder != "psdk":
            self._override(f"joystick authority went to {holder}" + (f": {why}" if why else ""), False)

    def rc(self, sticks: tuple[float, float, float, float]) -> None:
        over = any(not abs(s) <= STICK_OVERRIDE for s in sticks)
        self.stick_over = self.stick_over + 1 if over else 0
        if self.state == "active" and self.stick_over >= STICK_SAMPLES:
            names = ("roll", "pitch", "yaw", "throttle")
            k = max(range(4), key=lambda i: abs(sticks[i]))
            self._override(f"the pilot moved the {names[k]} stick ({100 * abs(sticks[k]):.0f} % of its travel)", True)

    def telemetry(self, seq: int, now_ms: float) -> dict[str, Any]:
        ac = self.ac
        return {
            "type": "telemetry",
            "seq": seq,
            "t_us": int(now_ms * 1000),
            "q": ac.quaternion(),
            "vel_neu": [ac.vel_ned[0], ac.vel_ned[1], -ac.vel_ned[2]],
            "vel_healthy": True,
            "height_agl_m": ac.height_m,
            "altitude_m": 100.0 + ac.height_m,
            "home_altitude_m": 100.0,
            "flight_status": ac.flight_status,
            "display_mode": 12 if ac.landing else (17 if ac.authority == "psdk" else 6),
            "gimbal_deg": [ac.gimbal_pitch, 0.0, (ac.heading_deg + ac.gimbal_yaw) % 360.0],  # NED, as PSDK reports
            "rc": list(ac.sticks),
            "rc_connected": ac.rc_connected,
            "authority": ac.authority,
            "battery_pct": round(ac.battery_pct),
            "zoom": ac.zoom,
            "lens": ac.lens,
            "joystick": self.state,
            "setpoint_age_ms": round(now_ms - self.sp_ms) if self.state == "active" and self.setpoint else None,
            "latched": self.state == "latched",
        }


class Emulator:
    """The emulator's server: ``await start()``, then faults by its methods, ``await stop()``."""

    def __init__(
        self,
        socket_path: str | Path,
        aircraft: EmulatedAircraft | None = None,
        limits: Limits | None = None,
        video_path: str | Path | None = None,
        frame_source: Callable[[EmulatedAircraft], Any] | None = None,
        video_fps: float = 10.0,
        record_video: str | Path | None = None,
    ):
        """``video_path`` with ``frame_source`` (the aircraft -> a grey uint8 image, or None: no
        picture) streams H.264 on the bridge's video socket at ``video_fps``; ``record_video``: also
        append every unit sent to this file (raw H.264), its capture time to ``recorded_ms``."""
        self.path = str(socket_path)
        self.video_path = str(video_path) if video_path is not None else None
        self.frame_source = frame_source
        self.video_fps = video_fps
        self._video_server: asyncio.AbstractServer | None = None
        self._video_writer: asyncio.StreamWriter | None = None
        self._encoder: Any = None
        self._video_seq = 0
        self._video_gap = False
        self._next_video = 0.0
        self.video_units = 0
        self.video_dropped = 0
        self.video_skipped = 0  # pictures not made: the last one was still being rendered
        self.video_error = ""  # the frame source's or encoder's exception, if one stopped a picture
        self._video_busy = False
        self._video_pool: concurrent.futures.ThreadPoolExecutor | None = None
        self._record = open(record_video, "wb") if record_video is not None else None  # noqa: SIM115
        self.recorded_ms: list[int] = []  # the capture time (ms) of each recorded unit
        self.aircraft = aircraft or EmulatedAircraft()
        self.limits = limits or Limits()
        self._server: asyncio.AbstractServer | None = None
        self._loop_task: asyncio.Task[None] | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._rules: BridgeRules | None = None
        self._seq = 0
        self._t0 = time.monotonic()
        self.stale = False  # stale flight-controller data: no telemetry goes out
        self.on_step: Callable[[EmulatedAircraft, float], None] | None = None  # each loop period (dt s)

    def now_ms(self) -> float:
        return (time.monotonic() - self._t0) * 1000.0

    async def start(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
        self._server = await asyncio.start_unix_server(self._client, path=self.path)
        if self.video_path is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.video_path)
            self._video_server = await asyncio.start_unix_server(self._video_client, path=self.video_path)
            self._video_pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="psdk-emulator-video")
        self._loop_task = asyncio.create_task(self._loop())

    async def stop(self) -> None:
        if self._loop_task is not None:
            self._loop_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._loop_task
        if self._rules is not None:
            self._rules.disconnect(self.now_ms())
        if self._writer is not None:
            self._writer.close()
        for srv, w in ((self._server, self._writer), (self._video_server, self._video_writer)):
            if w is not None:
                w.close()
            if srv is not None:
                srv.close()
                await srv.wait_closed()
        for p in (self.path, self.video_path):
            if p is not None:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(p)
        if self._video_pool is not None:
            self._video_pool.shutdown(wait=True)
            self._video_pool = None
        if self._record is not None:
            self._record.close()

    async def _video_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self._video_writer is not None:
            writer.close()  # one video client, as the bridge
            return
        self._video_writer, self._video_gap = writer, True  # a new client starts at a key frame
        self._encoder = None
        with contextlib.suppress(ConnectionError):
            await reader.read()  # until it goes
        self._video_writer = None
        writer.close()

    def _video(self, ac: EmulatedAircraft) -> None:
        """Start one picture of the aircraft as it is now: rendered and encoded on the video thread
        (so the 50 Hz loop keeps its period), sent when done. Its capture time is now, the instant
        of the pose it shows (an emulated PSDK without delay: the daemon's ``latency_s`` is 0). A
        picture due while the last one is still being made is skipped (a lower frame rate)."""
        w = self._video_writer
        if w is None or w.is_closing() or self.frame_source is None or self._video_pool is None:
            return
        if self._video_busy:
            self.video_skipped += 1
            return
        self._video_busy = True
        capture_ms = int(time.monotonic() * 1000.0)
        fut = asyncio.get_running_loop().run_in_executor(self._video_pool, self._picture, copy.copy(ac))
        fut.add_done_callback(lambda f: self._sent(f, w, capture_ms))

    def _picture(self, ac: EmulatedAircraft) -> list[tuple[bytes, bool]]:
        """The video thread: render ``ac`` (a snapshot) and encode it."""
        from touchdownd.psdk.video import H264Encoder

        assert self.frame_source is not None
        img = self.frame_source(ac)
        if img is None:
            return []
        if self._encoder is None or self._encoder.size != (img.shape[1], img.shape[0]):
            self._encoder = H264Encoder(img.shape[1], img.shape[0], fps=max(1, round(self.video_fps)))
            self._video_gap = True
        return self._encoder.encode(img)

    def _sent(self, fut: asyncio.Future[list[tuple[bytes, bool]]], w: asyncio.StreamWriter, capture_ms: int) -> None:
        """Back on the loop: send the picture's units (dropped, and the next one marked, when the
        client lags; discarded when it is no longer the client)."""
        from touchdownd.psdk.video import UnitHeader

        self._video_busy = False
        if fut.cancelled():
            return
        if fut.exception() is not None:
            self.video_error = repr(fut.exception())
            return
        if w is not self._video_writer or w.is_closing():
            return
        for unit, key in fut.result():
            if w.transport.get_write_buffer_size() > 4 << 20:
                self.video_dropped += 1
                self._video_gap = True
                self._encoder = None  # the next picture starts a new stream at a key frame
                continue
            self._video_seq += 1
            h = UnitHeader(len(unit), self._video_seq, capture_ms, key, self._video_gap)
            w.write(h.pack() + unit)
            self._video_gap = False
            self.video_units += 1
            if self._record is not None:
                self._record.write(unit)
                self.recorded_ms.append(capture_ms)

    def _send(self, msg: dict[str, Any]) -> None:
        if self._writer is not None and not self._writer.is_closing():
            self._writer.write(encode(msg))

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self._writer is not None:
            writer.write(encode({"type": "error", "code": "busy", "message": "another client is connected"}))
            writer.close()
            return
        self._writer = writer
        rules = self._rules = BridgeRules(self.aircraft, self._send, self.limits)
        rules.connect(self.now_ms())
        try:
            while True:
                try:
                    msg = await read_frame(reader)
                except ProtocolError as e:
                    if "frame length" in str(e):
                        self._send({"type": "error", "code": "bad_frame", "message": str(e)})
                        break
                    if not rules.message(None, self.now_ms(), str(e)):
                        break
                    continue
                if not rules.message(msg, self.now_ms()):
                    break
                await writer.drain()
        except (EOFError, ConnectionError):
            pass
        finally:
            rules.disconnect(self.now_ms())
            self._writer, self._rules = None, None
            writer.close()

    async def _loop(self) -> None:
        period = LOOP_PERIOD_MS / 1000.0
        nxt = time.monotonic()
        while True:
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
            now = self.now_ms()
            ac = self.aircraft
            ac.step(period)
            if self.on_step is not None:
                self.on_step(ac, period)
            if self.video_path is not None and time.monotonic() >= self._next_video:
                self._next_video = max(self._next_video + 1.0 / self.video_fps, time.monotonic())
                self._video(ac)
            rules = self._rules
            if rules is None:
                continue
            rules.rc(ac.sticks)
            if ac.authority != "psdk":
                rules.authority(ac.authority)
            rules.tick(now)
            if rules.helloed and not self.stale:
                self._seq += 1
                self._send(rules.telemetry(self._seq, now))

    # faults
    def move_sticks(self, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0, throttle: float = 0.0) -> None:
        """The pilot's sticks (each -1..1), held until moved again."""
        self.aircraft.sticks = (roll, pitch, yaw, throttle)

    def rc_mode_switch(self) -> None:
        """The pilot flips the flight-mode switch: the RC takes the joystick."""
        self.aircraft.authority = "rc"
        if self._rules is not None:
            self._rules.authority("rc", "RC mode switch")

    def drop_link(self) -> None:
        """The client's link goes: the connection is closed under it."""
        if self._writer is not None:
            self._writer.transport.abort()

    def stale_data(self, stale: bool = True) -> None:
        """Stale flight-controller data: telemetry stops (True) or resumes (False)."""
        self.stale = stale
