"""A DJI aircraft through the PSDK bridge: touchdownd's vehicle port (``touchdownd.vehicle.port``)
over the bridge protocol (``psdk/PROTOCOL.md``).

The daemon speaks flight modes (hand over, land, fall back, the pilot's
choice); DJI has none of them as such, so this adapter names the states the
supervisor needs:

* ``SDK``: touchdownd holds the joystick (the bridge's ``joystick`` is
  ``active``). ``set_mode("SDK")`` is an ``acquire``;
* ``P_GPS`` (and ``ATTI``, ``MANUAL``): DJI's own position hold, the pilot's
  sticks. ``set_mode("P_GPS")`` is a ``release``: the aircraft brakes and
  hovers (the fallback);
* ``LAND``: DJI's auto landing (display modes 12 and 33). ``set_mode("LAND")``
  and ``land()`` are a ``land``;
* ``RTL``: DJI's go home (display mode 15; the pilot's or the aircraft's,
  never requested here);
* ``PILOT``: the bridge latched a pilot override (sticks, an RC mode switch,
  another device took the joystick). No mode of the daemon's is called that,
  so the supervisor stops at once ("aborted: pilot").

Telemetry: each message's arrival (the daemon's monotonic clock) is the
state's ``t`` and ``heartbeat_t``; a bridge whose aircraft went quiet sends
nothing, and the supervisor's telemetry timeout holds the vehicle. Heading,
roll and pitch from the quaternion (body FRD -> NED), the yaw rate from the
heading's change (smoothed over 0.1 s); the gimbal's pan is its NED yaw (as
PSDK reports it) minus the heading, and the daemon's gimbal angles and rates
go out as they are, from the nose: the bridge runs the gimbal in DJI's
yaw-follow mode, whose yaw turns with the aircraft (DJI's OSDK documents the
absolute yaw of that mode as the body's; not yet tried on hardware); ``altitude_m`` is above the take-off point;
``north_m``/``east_m`` integrate the velocity since the connection (for the
supervisor's distance limit only).

No message ends the reader (``_read``): a frame that is no message, a length that puts the
stream out of step (``protocol.FrameReader`` finds the next frame), a message whose handling
raises anything, each is counted (``link_stats()["messages_rejected"]``), said in the log (at
most every ``REJECT_LOG_S`` per message type) and the next one is read. The state never takes a
non-finite value from a message. A telemetry field that is ``null`` or missing is not reported:
its state is NaN (as before the first report). A field that is there but unusable (a wrong type,
NaN or infinite, an integer too large for a float, outside the bounds below, an unknown enum, a
quaternion of zero norm) leaves its part of the state as it was, with that part's arrival time:
an unusable ``q`` does not renew ``t`` (the attitude is the previous one's), unusable mode
fields (``latched``, ``display_mode``, ``joystick``, ``flight_status``) do not renew
``heartbeat_t`` (yet ``latched`` true is ``PILOT`` whatever the others hold), an unusable
``gimbal_deg`` or ``zoom`` does not renew ``gimbal_t``/``zoom_t``; the message counts as
rejected. A bridge whose every attitude or mode is garbage thus trips the
supervisor's telemetry timeout, as silence does.

There is no MAVLink here: no command arrives by ``on_command``, so
engagement and abort come from the status socket (``touchdownctl``);
``status_text`` goes to the log; ``landing_target`` and ``param_int`` have
nothing to talk to.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from typing import Any

from touchdownd.geometry import wrap_deg
from touchdownd.psdk.protocol import PROTOCOL, FrameReader, ProtocolError, encode, number, read_frame
from touchdownd.vehicle.mavlink import GimbalTarget, UnknownMode
from touchdownd.vehicle.port import IncomingCommand, VehicleState

log = logging.getLogger(__name__)

MODES = ("SDK", "P_GPS", "LAND", "RTL", "ATTI", "MANUAL", "PILOT")
SETTABLE = ("SDK", "P_GPS", "LAND")
DISPLAY_MODES = {0: "MANUAL", 1: "ATTI", 6: "P_GPS", 12: "LAND", 33: "LAND", 15: "RTL"}
SCHEME = "psdk://"
FLIGHT_STATUSES = ("stopped", "on_ground", "in_air")
JOYSTICK_STATES = ("idle", "active", "latched")
# What a telemetry number may be; beyond, it is the bridge's garbage, never the aircraft's (bounds
# generous enough for any aircraft, tight enough that sums and differences of them stay finite)
SPEED_MAX_M_S = 100.0  # |each velocity component| (m/s)
ALTITUDE_MAX_M = 20000.0  # |altitude_m|, |home_altitude_m|, |height_agl_m| (m)
ANGLE_MAX_DEG = 360.0  # |each gimbal angle| (deg)
ZOOM_RANGE = (0.5, 1000.0)  # optical zoom factor (x)
Q_NORM_TOL = 0.1  # a quaternion's norm within 1 +- this is normalised; beyond, it is no attitude
DISPLAY_MODE_MAX = 255  # DJI's display mode is a uint8
REJECT_LOG_S = 5.0  # at most one warning per message type this often (s); every one is counted
EVENTS_KEPT = 100  # the bridge's events (and refusals) remembered, newest last
KINDS = ("frame", "telemetry", "event", "ack", "error", "hello")  # the rejections' log keys


def socket_path(connection: str) -> str:
    """The bridge's socket from a ``psdk:///run/touchdownd-psdk/psdk.sock`` connection string."""
    if not connection.startswith(SCHEME) or not connection[len(SCHEME) :].startswith("/"):
        raise ValueError(f"connection {connection!r}: expected psdk:///PATH/TO/BRIDGE.sock")
    return connection[len(SCHEME) :]


def euler_deg(q: Sequence[float]) -> tuple[float, float, float]:
    """(roll, pitch, heading) in degrees of a body FRD -> NED quaternion [w, x, y, z]; heading in
    [0, 360). ``q`` is normalised first; ValueError for one whose norm is zero or not finite (no
    attitude: the reader checks ``q`` before, ``quaternion``)."""
    w, x, y, z = (float(v) for v in q)
    n = math.hypot(w, x, y, z)
    if not (math.isfinite(n) and n > 0.0):
        raise ValueError(f"quaternion {[w, x, y, z]}: norm {n}, no attitude")
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.degrees(math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)))
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x)))))
    heading = math.degrees(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))) % 360.0
    return roll, pitch, heading


def quaternion(v: Any) -> list[float] | None:
    """A telemetry ``q`` as [w, x, y, z], 4 finite numbers of norm 1 +- ``Q_NORM_TOL``, or None
    (not a list of 4, a component not a finite number, a zero or far from unit norm)."""
    if not isinstance(v, list) or len(v) != 4:
        return None
    q = [number(c) for c in v]
    if any(c is None for c in q):
        return None
    qs = [c for c in q if c is not None]
    return qs if abs(math.hypot(*qs) - 1.0) <= Q_NORM_TOL else None


def _vector(v: Any, n: int, bound: float) -> tuple[float, ...] | None:
    """``v`` as ``n`` finite numbers each within +-``bound``, or None."""
    if not isinstance(v, list) or len(v) != n:
        return None
    xs = [_num(c, -bound, bound) for c in v]
    return None if any(math.isnan(x) for x in xs) else tuple(xs)


def mode_problems(tel: dict[str, Any]) -> list[str]:
    """The mode fields of a telemetry message that are there (not null) but unusable."""
    bad = []
    if tel.get("latched") is not None and not isinstance(tel.get("latched"), bool):
        bad.append("latched")
    dm = tel.get("display_mode")
    if dm is not None and (isinstance(dm, bool) or not isinstance(dm, int) or not 0 <= dm <= DISPLAY_MODE_MAX):
        bad.append("display_mode")
    for key, names in (("joystick", JOYSTICK_STATES), ("flight_status", FLIGHT_STATUSES)):
        v = tel.get(key)
        if v is not None and not (isinstance(v, str) and v in names):
            bad.append(key)
    return bad


def flight_mode(tel: dict[str, Any]) -> str:
    """The daemon's name for the aircraft's state in one telemetry message (module docstring)."""
    if tel.get("latched") is True:
        return "PILOT"
    dm = tel.get("display_mode")
    dm = dm if isinstance(dm, int) and not isinstance(dm, bool) else None
    if dm in (12, 33):
        return "LAND"
    if tel.get("joystick") == "active":
        return "SDK"
    return DISPLAY_MODES.get(dm, f"DISPLAY_{dm}") if dm is not None else ""


def _num(v: Any, lo: float = -math.inf, hi: float = math.inf) -> float:
    """``v`` as a finite float within [lo, hi], else NaN: None, a bool, a string, a list, NaN or
    infinite, an integer too large for a float, out of range."""
    x = number(v)
    return x if x is not None and lo <= x <= hi else math.nan


def _short(v: Any, n: int = 200) -> str:
    """``v`` for a log line or the status: a string as it is, anything else as its repr, at most ``n`` characters."""
    text = v if isinstance(v, str) else repr(v)
    return text if len(text) <= n else text[: n - 3] + "..."


class PsdkVehicle:
    """The vehicle port over the bridge's control socket (module docstring)."""

    def __init__(self, connection: str, clock: Callable[[], float] = time.monotonic) -> None:
        self.path = socket_path(connection)
        self.clock = clock
        self._state = VehicleState(autopilot="dji")
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task[None] | None = None
        self._id = 0
        self._handler: Callable[[IncomingCommand], None] | None = None
        self.hello: dict[str, Any] = {}
        self.events: list[dict[str, Any]] = []  # the bridge's events (deadman, silence, override), newest last
        self.refusals: list[dict[str, Any]] = []  # acks with ok false
        self.telemetry_count = 0
        self.bad_messages = 0  # messages_rejected and the bridge's error replies
        self.messages_rejected = 0  # frames and messages not used, or used in part (module docstring)
        self.last_rejected = ""  # why the newest one was
        self._said: dict[str, tuple[float, int]] = {}  # per kind: (last warning, rejections since), time.monotonic
        self._frames: FrameReader | None = None
        self._tel_t = -math.inf  # arrival of the previous telemetry message (s): the velocity's integration step

    async def connect(self, timeout_s: float, modes: Mapping[str, str] | None = None) -> None:
        """Connect and exchange hello; ``modes`` (config key -> mode name) must be ones this adapter
        can set (``SDK``, ``P_GPS``, ``LAND``; a fallback of "" stays stopped)."""
        for key, name in (modes or {}).items():
            if name and name not in SETTABLE:
                raise UnknownMode(
                    f"{key}: {name!r} is not a DJI state touchdownd can ask for (expected one of {SETTABLE})"
                )
        try:
            self._reader, self._writer = await asyncio.wait_for(asyncio.open_unix_connection(self.path), timeout_s)
        except (TimeoutError, FileNotFoundError, ConnectionRefusedError) as e:
            raise ConnectionError(
                f"no PSDK bridge at {self.path}: {e or 'timed out'} (is touchdownd-psdk running?)"
            ) from None
        self._writer.write(encode({"type": "hello", "protocol": PROTOCOL, "client": "touchdownd"}))
        await self._writer.drain()
        try:
            first = await asyncio.wait_for(read_frame(self._reader), timeout_s)
        except (TimeoutError, EOFError, ProtocolError) as e:
            await self.close()
            raise ConnectionError(f"PSDK bridge at {self.path}: no hello ({e or 'timed out'})") from None
        if first.get("type") != "hello" or first.get("protocol") != PROTOCOL or isinstance(first.get("protocol"), bool):
            await self.close()
            raise ConnectionError(f"PSDK bridge at {self.path}: refused the handshake: {first}")
        self.hello = first
        log.info("PSDK bridge %s (PSDK %s, %s)", first.get("bridge"), first.get("psdk"), first.get("aircraft"))
        self._frames = FrameReader(self._reader)
        self._task = asyncio.create_task(self._read())

    async def _read(self) -> None:
        """Read and handle messages until the connection ends; no message ends it (module docstring)."""
        assert self._reader is not None
        frames = self._frames if self._frames is not None else FrameReader(self._reader)
        self._frames = frames
        while True:
            try:
                msg = await frames.read()
            except (EOFError, OSError) as e:  # closed, or reset: nothing more will come
                log.warning("PSDK bridge closed the connection (%s)", e or type(e).__name__)
                self._state = replace(self._state, t=-math.inf, heartbeat_t=-math.inf)  # no data is stale data
                return
            except ProtocolError as e:  # the reader is past it: the next frame is read
                self._reject("frame", str(e))
                continue
            except Exception as e:  # not a frame's doing, but not a reason to stop reading either
                self._reject("frame", f"{type(e).__name__}: {e}")
                await asyncio.sleep(0.01)  # (were it to repeat, not a busy loop)
                continue
            self._handle(msg)

    def _handle(self, msg: dict[str, Any]) -> None:
        """One message: whatever it holds, nothing is raised (a message that cannot be used is
        counted and said: ``_reject``); the state is as it was before one that raised (one ``replace``)."""
        try:
            self._on(msg)
        except Exception as e:
            self._reject(msg.get("type") if isinstance(msg, dict) else None, f"{type(e).__name__}: {e}")

    def _reject(self, kind: Any, reason: str) -> None:
        """A frame or message (``kind``: its type) not used, or used in part, because of ``reason``:
        counted, and said in the log at most every ``REJECT_LOG_S`` per kind (with how many since)."""
        self.messages_rejected += 1
        self.bad_messages += 1
        key = kind if isinstance(kind, str) and kind in KINDS else "other"
        self.last_rejected = _short(f"{key}: {reason}")
        now = time.monotonic()
        last, since = self._said.get(key, (-math.inf, 0))
        if now - last >= REJECT_LOG_S:
            more = f" ({since} more since the last warning)" if since else ""
            log.warning("PSDK bridge: %s message rejected: %s%s", key, _short(reason), more)
            self._said[key] = (now, 0)
        else:
            self._said[key] = (last, since + 1)

    def _on(self, msg: dict[str, Any]) -> None:
        """One message from the bridge (``decode``'s: a dict with a string ``type``). Raises on one
        it cannot use (``_read`` counts it); the state is replaced whole or not at all."""
        t = msg.get("type")
        if t == "telemetry":
            self._telemetry(msg)
        elif t == "event":
            self.events.append(msg)
            del self.events[:-EVENTS_KEPT]
            log.warning("PSDK bridge: %s %s", _short(msg.get("event")), _short(msg.get("reason", "")))
        elif t == "ack":
            ok = msg.get("ok")
            if ok is True:
                return
            if ok is not False:
                raise ProtocolError(f"ack 'ok' is {_short(ok, 40)}, not true or false")
            self.refusals.append(msg)
            del self.refusals[:-EVENTS_KEPT]
            err = msg.get("error", "")
            self._state = replace(self._state, mode_refused_t=self.clock(), refusal=_short(err))
            log.warning("PSDK bridge refused %s: %s", _short(msg.get("cmd"), 40), _short(err))
        elif t == "error":
            self.bad_messages += 1
            log.warning("PSDK bridge error %s: %s", _short(msg.get("code"), 40), _short(msg.get("message")))

    def _telemetry(self, tel: dict[str, Any]) -> None:
        """One telemetry message into the state (module docstring: null, unusable, arrival times)."""
        now = self.clock()
        s = self._state
        bad: list[str] = []

        def num(key: str, lo: float, hi: float) -> float | None:
            """Field ``key``: NaN when null or missing (not reported), None when unusable (noted)."""
            v = tel.get(key)
            if v is None:
                return math.nan
            x = _num(v, lo, hi)
            if math.isnan(x):
                bad.append(key)
                return None
            return x

        # the attitude, and the body yaw rate from the heading (PSDK's subscription has no angular-rate topic here)
        attitude_t, roll, pitch, heading, yaw_rate = now, math.nan, math.nan, math.nan, math.nan
        attitude_kept = False  # an unusable q: the previous attitude, and its arrival
        if tel.get("q") is not None:
            q = quaternion(tel.get("q"))
            if q is None:
                bad.append("q")
                attitude_kept = True
                attitude_t, roll, pitch = s.t, s.roll_deg, s.pitch_deg
                heading, yaw_rate = s.heading_deg, s.yaw_rate_deg_s
            else:
                roll, pitch, heading = euler_deg(q)
                yaw_rate = self._yaw_rate(heading, now)
        # the mode (its freshness is heartbeat_t)
        mode_bad = mode_problems(tel)
        bad += mode_bad
        if mode_bad:  # but a pilot's override is never masked by a bad neighbour: PILOT at once
            mode = "PILOT" if tel.get("latched") is True else s.flight_mode
            armed, in_air, heartbeat_t = s.armed, s.in_air, s.heartbeat_t
        else:
            status = tel.get("flight_status")
            mode, armed, in_air = flight_mode(tel), status in ("on_ground", "in_air"), status == "in_air"
            heartbeat_t = now
        # the velocity, and the position it integrates (from the connection's start)
        ned: tuple[float, float, float] = (math.nan, math.nan, math.nan)  # null, or not healthy: not known
        fresh_velocity = False
        healthy, vel = tel.get("vel_healthy"), tel.get("vel_neu")
        if healthy is not None and not isinstance(healthy, bool):
            bad.append("vel_healthy")
            ned = s.velocity_ned_m_s
        elif healthy is True and vel is not None:
            neu = _vector(vel, 3, SPEED_MAX_M_S)
            if neu is None:
                bad.append("vel_neu")
                ned = s.velocity_ned_m_s
            else:
                ned, fresh_velocity = (neu[0], neu[1], -neu[2]), True
        north, east = (s.north_m, s.east_m) if math.isfinite(s.north_m) and math.isfinite(s.east_m) else (0.0, 0.0)
        if fresh_velocity and math.isfinite(self._tel_t):
            dt = max(0.0, min(now - self._tel_t, 0.2))  # a gap is not flown at the last speed
            north, east = north + ned[0] * dt, east + ned[1] * dt
        # altitudes, battery
        alts = [num(key, -ALTITUDE_MAX_M, ALTITUDE_MAX_M) for key in ("altitude_m", "home_altitude_m", "height_agl_m")]
        alt, home, height = alts
        altitude = s.altitude_m if alt is None or home is None else alt - home
        battery = num("battery_pct", 0.0, 100.0)
        # the gimbal: its pan is from the nose, so it needs this message's heading
        gimbal_t, tilt, pan = s.gimbal_t, math.nan, math.nan  # null: not known
        if tel.get("gimbal_deg") is not None:
            g = _vector(tel.get("gimbal_deg"), 3, ANGLE_MAX_DEG)
            if g is None:
                bad.append("gimbal_deg")
            if g is None or attitude_kept:
                gimbal_t, tilt, pan = s.gimbal_t, s.gimbal_tilt_deg, s.gimbal_pan_deg
            else:
                gimbal_t, tilt = now, g[0]
                pan = wrap_deg(g[2] - heading) if math.isfinite(heading) else math.nan
        zoom = num("zoom", *ZOOM_RANGE)
        self._state = replace(
            s,
            t=attitude_t,
            heartbeat_t=heartbeat_t,
            flight_mode=mode,
            armed=armed,
            in_air=in_air,
            heading_deg=heading,
            yaw_rate_deg_s=yaw_rate,
            roll_deg=roll,
            pitch_deg=pitch,
            altitude_m=altitude,
            height_agl_m=s.height_agl_m if height is None else height,
            north_m=north,
            east_m=east,
            battery_pct=s.battery_pct if battery is None else battery,
            velocity_ned_m_s=ned,
            gimbal_t=gimbal_t,
            gimbal_pan_deg=pan,
            gimbal_tilt_deg=tilt,
            zoom_t=s.zoom_t if zoom is None or math.isnan(zoom) else now,
            zoom=s.zoom if zoom is None else zoom,
        )
        self._tel_t = now
        self.telemetry_count += 1
        if bad:
            self._reject("telemetry", f"unusable {', '.join(bad)}: kept the previous values")

    def _yaw_rate(self, heading: float, now: float) -> float:
        """The body yaw rate (deg/s) from ``heading`` (deg) arriving at ``now`` (s) and the state's
        previous attitude (its heading and arrival ``t``): smoothed over 0.1 s, NaN after a gap."""
        s = self._state
        yaw_rate = s.yaw_rate_deg_s
        if math.isfinite(s.t) and math.isfinite(s.heading_deg) and now > s.t:
            dt = now - s.t
            r = wrap_deg(heading - s.heading_deg) / dt if dt <= 0.2 else math.nan
            if not math.isfinite(r):  # (a step of a denormal dt)
                r = math.nan
            a = min(1.0, dt / 0.1)  # 0.1 s smoothing: telemetry arrives in 20 ms steps with jitter
            yaw_rate = r if not math.isfinite(yaw_rate) or not math.isfinite(r) else yaw_rate + a * (r - yaw_rate)
        return yaw_rate

    # ------------------------------------------------------------------ the port
    def overloaded(self, now: float) -> bool:
        """The bridge's stream is TCP-like (nothing is lost unseen): never overloaded."""
        return False

    def drain_reports(self) -> list[str]:
        """Nothing to report: the reader is one task that survives every message."""
        return []

    def on_command(
        self, handler: Callable[[IncomingCommand], None], rank: Callable[[int, int, int], int] | None = None
    ) -> None:
        self._handler = handler  # no MAVLink: nothing arrives here (engage over the status socket)

    def state(self) -> VehicleState:
        return self._state

    def link_stats(self) -> dict[str, Any]:
        return {
            "bridge": self.hello.get("bridge"),
            "psdk": self.hello.get("psdk"),
            "telemetry": self.telemetry_count,
            "bad_messages": self.bad_messages,
            "messages_rejected": self.messages_rejected,
            "last_rejected": self.last_rejected,
            "bytes_skipped": self._frames.skipped if self._frames is not None else 0,
            "events": [_short(e.get("event"), 40) for e in self.events[-5:]],
        }

    async def _send(self, msg: dict[str, Any]) -> None:
        if self._writer is None or self._writer.is_closing():
            return
        self._id += 1
        self._writer.write(encode({**msg, "id": self._id}))
        with contextlib.suppress(ConnectionError):
            await self._writer.drain()

    async def send_velocity(self, forward_m_s: float, right_m_s: float, up_m_s: float, yaw_rate_deg_s: float) -> None:
        v = (forward_m_s, right_m_s, up_m_s, yaw_rate_deg_s)
        if not all(math.isfinite(x) for x in v):
            raise ValueError(f"velocity setpoint {v}: every component must be finite")
        await self._send({"type": "velocity", "forward": v[0], "right": v[1], "up": v[2], "yaw_rate": v[3]})

    async def send_gimbal(self, target: object) -> None:
        if not isinstance(target, GimbalTarget):
            raise TypeError(f"send_gimbal: expected a GimbalTarget, got {type(target).__name__}")
        # the bridge runs the gimbal in DJI's yaw-follow mode: its yaw is counted from the nose and
        # turns with the aircraft, as the daemon's pan is
        mode = "angle" if target.angles else "rate"
        await self._send({"type": "gimbal", "mode": mode, "pitch": target.pitch, "yaw": target.yaw})

    async def send_zoom(self, zoom: float) -> None:
        await self._send({"type": "zoom", "factor": max(1.0, float(zoom))})

    async def set_mode(self, mode: str) -> None:
        if mode == "SDK":
            await self._send({"type": "acquire"})
        elif mode == "P_GPS":
            await self._send({"type": "release"})
        elif mode == "LAND":
            await self._send({"type": "land"})
        else:
            raise UnknownMode(f"{mode!r}: touchdownd asks a DJI aircraft only for {SETTABLE}")

    async def land(self) -> None:
        await self._send({"type": "land"})

    async def release_gimbal(self) -> None:
        """Nothing to release: DJI's gimbal keeps its last attitude, and the pilot's app moves it."""

    async def landing_target(self, capture_t: float, angle_x_rad: float, angle_y_rad: float) -> None:
        """DJI has no precision-landing input: nothing to send (``daemon.landing: precland`` is MAVLink only)."""

    async def param_int(self, name: str) -> int | None:
        return None

    async def status_text(self, text: str, severity: int = 6) -> None:
        log.log(logging.WARNING if severity <= 4 else logging.INFO, "status: %s", text)

    async def ack(self, cmd: IncomingCommand, result: int, reason: int = 0) -> None:
        """No MAVLink commands arrive: nothing to acknowledge."""

    async def close(self) -> None:
        """Hand the joystick back (a release; the bridge would on the socket closing anyway) and close."""
        if self._writer is not None and not self._writer.is_closing():
            with contextlib.suppress(ConnectionError, RuntimeError):
                await self._send({"type": "release"})
            self._writer.close()
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
