"""ArduPilot / PX4 through MAVSDK 4 (the native binding, ``mavsdk.asyncio``).

Why MavlinkDirect rather than MAVSDK's Offboard, Action and Gimbal plugins
(all checked in ../shared/MAVLINK-NOTES.md):

* Offboard re-sends the last velocity setpoint every 50 ms on its own, so a
  stale command would keep flying the vehicle as long as the process lives;
  and ``offboard.stop()``/``action.hold()`` switch ArduPilot to BRAKE, which
  would override a mode the pilot just chose. Here every setpoint is one
  SET_POSITION_TARGET_LOCAL_NED that the daemon sends on its own tick, and
  nothing is sent once the supervisor says stop.
* MAVSDK's flight-mode enum folds BRAKE, GUIDED_NOGPS, SMART_RTL... into
  UNKNOWN; the supervisor needs the exact mode, so HEARTBEAT.custom_mode is
  read from the autopilot (component 1).
* The gimbal plugin waits ~5 s for GIMBAL_DEVICE_INFORMATION, which
  ArduPilot never sends; GIMBAL_MANAGER_SET_PITCHYAW to device 0 works at once
  (PX4: GIMBAL_MANAGER_SET_ATTITUDE, after taking primary control: ``take_gimbal``).
* PX4's HEARTBEAT is 1 Hz whatever we ask; its CURRENT_MODE keeps the mode fresh.

So MAVSDK does the link (every URL kind, heartbeats as component 191, the
server component that receives commands addressed to us) and raw messages
go through its MavlinkDirect plugins; pymavlink is not needed on the link.

Whom we believe:

* vehicle telemetry (HEARTBEAT, ATTITUDE, positions, SYS_STATUS, landed
  state, rangefinder, MOUNT_ORIENTATION, COMMAND_ACK) only from the
  autopilot's own component (1): an ATTITUDE from a gimbal or a SYS_STATUS
  from a camera on the same system is not the vehicle's;
* gimbal attitude from the autopilot or a gimbal component (154, 171-175);
  zoom reports from the configured zoom component or a camera (100-105).

The link: MAVSDK gets a ``raw://`` connection and ``signed_link.Link`` owns
the real one (udpin/udpout/tcpout/serial; signed when ``signing`` is given):
its reader thread judges every frame before MAVSDK or the event loop sees it
(``touchdownd.vehicle.triage``). Commands (COMMAND_LONG/COMMAND_INT for this
system) never go through MAVSDK: they are decoded there and handed to the
handler the daemon set with ``on_command``, through lanes ranked by the
intake (``CommandIntake.rank``): an abort from an allowed station first and
never shed; a flood from anyone else (or not for us) is counted and shed in
the reader, a sample reaching the intake to be denied. So the fault bench's
64,000 commands/s flood costs the loop ~120 handler calls a second. When the
link loses datagrams (the kernel's buffer overflowed: an abort may have been
among them) ``overloaded`` says so and the supervisor holds. MAVSDK answers
no command itself, so every one addressed to our component is ours to ACK.
``tcpin://`` is the one URL the link does not carry: MAVSDK opens it and the
commands come from its server component, unranked (a warning says so).

Receiving: every message type is validated field by field (finite, in range,
non-degenerate: ``handle``); a message that cannot be used, or whose handling
raises anything, is counted in ``rejected`` and logged at most every 10 s per
type; the state never takes a non-finite value from a message. A receive
task that ends anyway is restarted and reported (``drain_reports``: the
daemon says it in a STATUSTEXT and writes it to the flight log).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import MISSING, replace
from dataclasses import fields as dc_fields
from typing import Any

from touchdownd.geometry import wrap_deg
from touchdownd.records import DropCounter
from touchdownd.vehicle import mavlink as mv
from touchdownd.vehicle.port import IncomingCommand, RcSample, VehicleState, check_connection_url
from touchdownd.vehicle.signed_link import Link, parse_url
from touchdownd.vehicle.triage import NORMAL

log = logging.getLogger(__name__)

# messages we read, and the rate (Hz) we ask the autopilot for
STREAMS: dict[str, tuple[int, float]] = {
    "HEARTBEAT": (0, 5.0),  # pilot mode changes within 0.2 s (default 1 Hz; PX4 refuses: stays 1 Hz)
    # the mode again, as PX4 sends it at each vehicle_status (2 Hz and at every change; our request
    # caps it at 5 Hz): its heartbeat stays at 1 Hz (its set_message_interval refuses HEARTBEAT), too
    # slow for telemetry_timeout_s 1 s and a takeover seen within 0.5 s
    "CURRENT_MODE": (436, 5.0),
    "ATTITUDE": (30, 20.0),
    "GLOBAL_POSITION_INT": (33, 5.0),
    "LOCAL_POSITION_NED": (32, 5.0),
    "EXTENDED_SYS_STATE": (245, 2.0),
    "SYS_STATUS": (1, 1.0),
    "GIMBAL_DEVICE_ATTITUDE_STATUS": (285, 20.0),
    "MOUNT_ORIENTATION": (265, 0.0),  # read when present; not requested
    "CAMERA_SETTINGS": (260, 0.0),
    "DISTANCE_SENSOR": (132, 0.0),
    "COMMAND_ACK": (77, 0.0),  # the autopilot's answers to our mode and LAND requests
}
# read only when asked for (``request_stream``): the RC engage switch (daemon.engage.rc_channel)
# and PX4's landing target estimate (daemon.commit: precland on PX4), which it streams when asked
ON_DEMAND: dict[str, int] = {"RC_CHANNELS": 65, "LANDING_TARGET": 149}
MAV_SYS_STATUS_SENSOR_RC_RECEIVER = 0x10000
AUTOPILOT_COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1
GIMBAL_COMPONENTS = frozenset({AUTOPILOT_COMPONENT, 154, 171, 172, 173, 174, 175})
CAMERA_COMPONENTS = frozenset({AUTOPILOT_COMPONENT, 100, 101, 102, 103, 104, 105})
# COMMAND_ACK results that mean "no": DENIED, UNSUPPORTED, FAILED (not TEMPORARILY_REJECTED: retried)
REFUSALS = {2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED"}
MAV_SENSOR_ROTATION_PITCH_270 = 25  # facing down
MAV_LANDED_STATE_ON_GROUND = 1
MAV_STATE_ACTIVE = 4


def _json(fields: dict[str, Any]) -> str:
    """MAVSDK's JSON parser rejects NaN; null goes on the wire as NaN (checked, in arrays too:
    GIMBAL_MANAGER_SET_ATTITUDE's q)."""

    def clean(v: Any) -> Any:
        if isinstance(v, list):
            return [clean(x) for x in v]
        return None if isinstance(v, float) and math.isnan(v) else v

    return json.dumps({k: clean(v) for k, v in fields.items()})


def _link_kind(url: str) -> bool:
    """``Link`` carries this URL (all but tcpin://)."""
    try:
        parse_url(url)
    except ValueError:
        return False
    return True


def _param(v: Any) -> float:
    """A COMMAND_LONG param or CAMERA_SETTINGS float as MAVSDK's JSON has it (null = NaN);
    NaN for anything that is not a number."""
    if v is None or isinstance(v, bool):
        return math.nan
    if isinstance(v, str):
        return math.nan  # "nan", "-nan", or anything else that is not a number
    if isinstance(v, int):
        return float(v) if abs(v) <= FLOAT_INT_MAX else math.nan
    if isinstance(v, float):
        return v
    return math.nan


FLOAT_INT_MAX = 2**127  # beyond this an int is no float32 value (float() of 10**400 raises)
RESTART_S = 0.1  # s before a receive task that ended is started again
REJECT_LOG_S = 10.0  # a rejected message type is logged at most this often (all are counted)
# what a received field may hold (beyond: the message is rejected, the state kept)
ANGLE_MAX_RAD = 4.0 * math.pi
RATE_MAX_RAD_S = 100.0
POSITION_MAX_M = 1e6
SPEED_MAX_M_S = 1000.0


def _num(f: dict[str, Any], key: str, lo: float, hi: float) -> float:
    """Field ``key`` as a finite float in [lo, hi]; ValueError/KeyError naming it otherwise."""
    v = f[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{key} = {v!r}: not a number")
    if isinstance(v, int) and abs(v) > FLOAT_INT_MAX:
        raise ValueError(f"{key} = {v!r}: out of range")
    x = float(v)
    if not math.isfinite(x) or not lo <= x <= hi:
        raise ValueError(f"{key} = {x!r}: expected a finite number in [{lo:g}, {hi:g}]")
    return x


def _int(f: dict[str, Any], key: str, lo: int, hi: int) -> int:
    """Field ``key`` as an integer in [lo, hi]; ValueError/KeyError naming it otherwise."""
    v = f[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"{key} = {v!r}: not an integer")
    if not lo <= v <= hi:
        raise ValueError(f"{key} = {v!r}: outside [{lo}, {hi}]")
    return v


def _non_finite_change(old: VehicleState, new: VehicleState) -> list[str]:
    """The float fields (and velocity parts) that a message changed to a non-finite value,
    other than back to their own "never reported" default."""
    out = []
    for fld in dc_fields(VehicleState):
        a, b = getattr(old, fld.name), getattr(new, fld.name)
        if a is b or a == b:
            continue
        vals = b if isinstance(b, tuple) else (b,)
        if any(isinstance(v, float) and not math.isfinite(v) for v in vals):
            if isinstance(b, float) and math.isnan(b) and fld.default is not MISSING and _is_nan(fld.default):
                continue  # NaN is this field's "not reported" (e.g. battery_remaining -1)
            out.append(fld.name)
    return out


def _is_nan(v: Any) -> bool:
    return isinstance(v, float) and math.isnan(v)


class MavsdkVehicle:
    """The ``Vehicle`` port over one MAVSDK connection.

    ``zoom_range``: the camera's (min, max) zoom factor for the percent
    mapping of MAV_CMD_SET_CAMERA_ZOOM; None = no zoom control.
    ``gimbal_protocol``: "v2" (GIMBAL_MANAGER_SET_PITCHYAW) or "mount"
    (MAV_CMD_DO_MOUNT_CONTROL, angles only). ``signing``: a
    ``signed_link.SignedLink`` for the same URL (MAVLink 2 signing); None: an
    unsigned ``signed_link.Link`` is made at connect (``tcpin://``: MAVSDK
    opens it itself). Either owns the link; MAVSDK gets ``raw://``.
    """

    def __init__(
        self,
        url: str,
        component_id: int = mv.MAV_COMP_ID_ONBOARD_COMPUTER,
        gimbal_protocol: str = "v2",
        zoom_range: tuple[float, float] | None = None,
        control_period_s: float = 0.05,
        zoom_component: int = 1,
        clock: Any = time.monotonic,
        signing: Any = None,
    ) -> None:
        self.url = check_connection_url(url)
        self.signing = signing
        self.link: Link | None = signing  # the link front; made unsigned at connect when not given
        self.component_id = component_id
        self.gimbal_protocol = gimbal_protocol
        self.zoom_range = zoom_range
        self.zoom_component = zoom_component
        self.period_s = control_period_s
        self._clock = clock
        self._state = VehicleState()
        self._mavsdk: Any = None
        self._system: Any = None
        self._direct: Any = None
        self._server: Any = None
        self._srv_msg_cls: Any = None
        self._msg_cls: Any = None
        self._target_system = 1
        self._autopilot_id = mv.MAV_AUTOPILOT_ARDUPILOTMEGA
        self._tasks: list[asyncio.Task[None]] = []
        self._on_command: Callable[[IncomingCommand], None] | None = None
        self._rank: Callable[[int, int, int], int] = lambda source, command, target: NORMAL
        self._own_system = 1  # MAVSDK's system id for us (read at connect)
        self.commands_seen = 0  # every COMMAND_LONG/INT that reached us, whoever it was for
        self._text_id = 0  # STATUSTEXT.id of the last chunked text
        self._boot = clock()
        self.sent_count = 0
        self.landing_targets_sent = 0
        self._param: Any = None  # MAVSDK's param plugin, made at the first parameter read
        self._landed_known = False  # EXTENDED_SYS_STATE seen: trust its landed_state
        self.rejected = DropCounter()  # received messages not used, by type (``handle``)
        self._reject_logged: dict[str, float] = {}
        self.restarts: dict[str, int] = {}  # receive tasks restarted after they ended (``_supervised``)
        self.reports: deque[str] = deque(maxlen=32)  # for the daemon to say and log (``drain_reports``)
        self._rc_listeners: list[Callable[[RcSample], None]] = []  # ``on_rc_channels``
        self._rc_receiver_ok = True  # the newest SYS_STATUS: the RC receiver is not present-and-unhealthy
        self._on_demand: set[str] = set()  # ``ON_DEMAND`` messages subscribed to
        self._gimbal_taken = False  # primary gimbal control asked for since the last release (``send_gimbal``)

    # ---------------------------------------------------------------- link
    def on_command(
        self, handler: Callable[[IncomingCommand], None], rank: Callable[[int, int, int], int] | None = None
    ) -> None:
        """Hand every command addressed to this system to ``handler`` (called on
        the event loop as each arrives; it must not block). ``rank(source system,
        command, target component)`` (``CommandIntake.rank``; called on the link's
        reader thread: pure and quick) weighs them for the link's lanes under a
        flood: 0 urgent (aborts), 1 normal, 2 bulk (sampled)."""
        self._on_command = handler
        if rank is not None:
            self._rank = rank

    def on_rc_channels(self, handler: Callable[[RcSample], None]) -> None:
        """Hand every RC_CHANNELS from the autopilot to ``handler`` (on the event loop, as each
        arrives; it must not block). Ask for the stream with ``request_stream``."""
        self._rc_listeners.append(handler)

    async def request_stream(self, name: str, hz: float) -> None:
        """Read ``name`` (one of ``ON_DEMAND``; subscribed at the first call) and ask the autopilot
        for it every 1/``hz`` s (SET_MESSAGE_INTERVAL; again at each call)."""
        msg_id = ON_DEMAND[name]
        log.info("asking the autopilot for %s (%d) at %g Hz", name, msg_id, hz)
        if name not in self._on_demand:
            self._on_demand.add(name)
            self._start_task(f"mavlink-{name}", lambda: self._subscribe(name))
        f = mv.command_long(self._target_system, 1, mv.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / hz)
        await self._send("COMMAND_LONG", f)

    def _rank_of(self, source_system: int, command: int, target_component: int) -> int:
        """The handler's ``rank`` as it is now (``on_command`` may come after ``connect``)."""
        return self._rank(source_system, command, target_component)

    def _command_in(self, ic: IncomingCommand) -> None:
        """A command from the link's lanes (on the event loop): counted, then to the handler."""
        self.commands_seen += 1
        if self._on_command is not None:
            try:
                self._on_command(ic)
            except Exception:  # a handler bug must not end the delivery
                log.exception("command handler failed on %s", ic)

    def overloaded(self, now: float) -> bool:
        """The link lost or shed inbound frames within the last second (``Link.overloaded``):
        an abort may have been among them. ``now``: time.monotonic() s."""
        return self.link is not None and self.link.overloaded(now)

    async def connect(self, timeout_s: float = 10.0, modes: Mapping[str, str] | None = None) -> None:
        """Open the link, wait for the autopilot's first heartbeat, check
        ``modes`` ({config key: mode name}) exist on this autopilot, then ask for
        the telemetry streams and listen for commands.

        Raises ConnectionError (no autopilot within ``timeout_s``) or
        mv.UnknownMode naming the config key (before anything but our own
        heartbeat has been sent).
        """
        from mavsdk import ComponentType, Configuration
        from mavsdk.asyncio import Mavsdk
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.asyncio.plugins.mavlink_direct_server import MavlinkDirectServerAsync
        from mavsdk.plugins.mavlink_direct import MavlinkMessage
        from mavsdk.plugins.mavlink_direct_server import MavlinkMessage as ServerMessage

        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        cfg.component_id = self.component_id
        self._own_system = int(cfg.system_id)
        self._mavsdk = Mavsdk(cfg)
        if self.link is None and _link_kind(self.url):
            self.link = Link(self.url)  # unsigned, but triaged: commands first (module docstring)
        if self.link is not None:
            self.link.route_commands(self._command_in, self._own_system, self._rank_of)
            await self.link.attach(self._mavsdk)
        else:
            log.warning(
                "connection %s: MAVSDK opens it itself, without the link's triage (an abort can wait behind "
                "a flood); prefer udpin://, udpout://, tcpout:// or serial://",
                self.url,
            )
            await self._mavsdk.add_any_connection(self.url)
        system = await self._mavsdk.first_autopilot(timeout_s)
        if system is None:
            raise ConnectionError(f"no autopilot heartbeat on {self.url} within {timeout_s:g} s")
        self._system = system
        self._target_system = await system.get_system_id()
        self._direct = MavlinkDirectAsync(system)
        self._msg_cls = MavlinkMessage
        server = await self._mavsdk.server_component()
        self._server = MavlinkDirectServerAsync(server)
        self._srv_msg_cls = ServerMessage
        for name in STREAMS:
            self._start_task(f"mavlink-{name}", lambda name=name: self._subscribe(name))
        end = self._clock() + timeout_s
        while not self._state.autopilot:
            if self._clock() > end:
                raise ConnectionError(
                    f"no heartbeat from the autopilot's component 1 on {self.url} within {timeout_s:g} s"
                )
            await asyncio.sleep(0.02)
        for key, mode in (modes or {}).items():
            if mode:
                mv.check_mode(self._autopilot_id, mode, key)
        if self.link is None:
            self._start_task("commands", self._listen)
        await self._request_streams()

    def _start_task(self, name: str, body: Callable[[], Awaitable[None]]) -> None:
        self._tasks.append(asyncio.create_task(self._supervised(name, body), name=name))

    async def _supervised(self, name: str, body: Callable[[], Awaitable[None]]) -> None:
        """Run the receive task ``body`` for as long as the link is open: when it ends (it should
        not: each message's errors are caught inside it) or raises, it is restarted after
        ``RESTART_S``, counted in ``restarts`` and reported (the log, and ``drain_reports``
        for the daemon's STATUSTEXT and flight log)."""
        while True:
            try:
                await body()
                why = "ended"
            except asyncio.CancelledError:
                raise
            except Exception as e:
                why = f"failed: {type(e).__name__}: {e}"
            n = self.restarts[name] = self.restarts.get(name, 0) + 1
            text = f"receive task {name} {why}; restarted ({n}x)"
            log.error("%s", text)
            self.reports.append(text)
            await asyncio.sleep(RESTART_S)

    def drain_reports(self) -> list[str]:
        """What the link has to report since the last call (a receive task restarted), oldest first."""
        out = list(self.reports)
        self.reports.clear()
        return out

    async def _request_streams(self) -> None:
        for msg_id, hz in STREAMS.values():
            if hz > 0:
                f = mv.command_long(self._target_system, 1, mv.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / hz)
                await self._send("COMMAND_LONG", f)

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks.clear()
        if self.link is not None:
            with contextlib.suppress(Exception):
                await self.link.close()
        if self._mavsdk is not None:
            with contextlib.suppress(Exception):
                self._mavsdk.destroy()  # not a coroutine (awaiting it raised, and hid that nothing was destroyed)
            self._mavsdk = None

    def state(self) -> VehicleState:
        return self._state

    def link_stats(self) -> dict[str, Any]:
        """For the status socket: commands seen and, with signing, its counters."""
        out: dict[str, Any] = {
            "commands_seen": self.commands_seen,
            "rejected": dict(self.rejected.counts),
            "task_restarts": dict(self.restarts),
            "signing": None,
            "link": None,
        }
        if self.link is not None:
            st = self.link.stats()
            out["link"] = st
            if self.link.signed:
                out["signing"] = st
        return out

    # ---------------------------------------------------------------- receiving
    async def _subscribe(self, name: str) -> None:
        """Parse one message type into the state. A message that cannot be used (malformed, out of
        range, non-finite, degenerate) or whose handling raises anything is logged (at most every
        ``REJECT_LOG_S`` per type) and counted in ``rejected``; the subscription goes on."""
        async with contextlib.aclosing(self._direct.subscribe_message(name)) as stream:
            async for msg in stream:
                try:
                    if msg.system_id != self._target_system:
                        continue
                    fields = json.loads(msg.fields_json)
                    if not isinstance(fields, dict):
                        raise ValueError(f"fields are a {type(fields).__name__}, not an object")
                    self.handle(name, int(msg.component_id), fields, self._clock())
                except Exception as e:  # one message must never end the subscription
                    self._reject(name, e)

    def handle(self, name: str, component: int, fields: dict[str, Any], now: float) -> bool:
        """Apply one received message (``name`` as in common.xml, from ``component`` of the
        autopilot's system, arriving at ``now`` s) to the state; False if it was rejected.

        Never raises: a rejected message leaves the state as it was and is counted in ``rejected``.
        The state never takes a non-finite value from a message."""
        try:
            before = self._state
            self._apply(name, component, fields, now)
            bad = _non_finite_change(before, self._state)
            if bad:
                self._state = before
                raise ValueError(f"non-finite {', '.join(bad)}")
            return True
        except Exception as e:
            self._reject(name, e)
            return False

    def _reject(self, name: str, e: BaseException) -> None:
        n = self.rejected.add(name)
        now = time.monotonic()
        if now - self._reject_logged.get(name, -math.inf) >= REJECT_LOG_S:
            self._reject_logged[name] = now
            log.warning("ignoring %s (%d so far): %s: %s", name, n, type(e).__name__, e)

    def _apply(self, name: str, component: int, f: dict[str, Any], now: float) -> None:
        if name == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            if component not in GIMBAL_COMPONENTS:
                return
        elif name == "CAMERA_SETTINGS":
            if component not in CAMERA_COMPONENTS and component != self.zoom_component:
                return
        elif component != AUTOPILOT_COMPONENT:
            return  # the vehicle's state comes from the autopilot only
        s = self._state
        if name == "HEARTBEAT":
            if _int(f, "type", 0, 255) in (6, 18, 26, 27, 30):  # GCS, companion, gimbal, camera...
                return
            ap = _int(f, "autopilot", 0, 255)
            custom = _int(f, "custom_mode", 0, 0xFFFFFFFF)
            base = _int(f, "base_mode", 0, 255)
            status = _int(f, "system_status", 0, 255)
            self._autopilot_id = ap
            mode = mv.mode_name(ap, custom)
            armed = bool(base & mv.MAV_MODE_FLAG_SAFETY_ARMED)
            s = replace(
                s,
                heartbeat_t=now,
                flight_mode=mode,
                armed=armed,
                autopilot="px4" if ap == mv.MAV_AUTOPILOT_PX4 else "ardupilot",
            )
            if not self._landed_known:
                s = replace(s, in_air=armed and status == MAV_STATE_ACTIVE)
        elif name == "CURRENT_MODE":
            # the autopilot's mode, as its heartbeat's custom_mode (PX4: main << 16 | sub << 24); the
            # heartbeat's freshness too (``heartbeat_t`` is how fresh the mode is), once the heartbeat
            # has said which autopilot this is. Armed state: from the heartbeat only
            if not s.autopilot:
                return
            custom = _int(f, "custom_mode", 0, 0xFFFFFFFF)
            s = replace(s, heartbeat_t=now, flight_mode=mv.mode_name(self._autopilot_id, custom))
        elif name == "ATTITUDE":
            roll, pitch, yaw = (_num(f, k, -ANGLE_MAX_RAD, ANGLE_MAX_RAD) for k in ("roll", "pitch", "yaw"))
            rate = _num(f, "yawspeed", -RATE_MAX_RAD_S, RATE_MAX_RAD_S)
            s = replace(
                s,
                t=now,
                heading_deg=math.degrees(yaw) % 360.0,
                yaw_rate_deg_s=math.degrees(rate),
                roll_deg=math.degrees(roll),
                pitch_deg=math.degrees(pitch),
            )
        elif name == "GLOBAL_POSITION_INT":
            s = replace(s, altitude_m=_int(f, "relative_alt", -(2**31), 2**31 - 1) / 1000.0)
        elif name == "LOCAL_POSITION_NED":
            north, east = _num(f, "x", -POSITION_MAX_M, POSITION_MAX_M), _num(f, "y", -POSITION_MAX_M, POSITION_MAX_M)
            _num(f, "z", -POSITION_MAX_M, POSITION_MAX_M)
            vel = tuple(_num(f, k, -SPEED_MAX_M_S, SPEED_MAX_M_S) for k in ("vx", "vy", "vz"))
            s = replace(s, north_m=north, east_m=east, velocity_ned_m_s=vel)  # type: ignore[arg-type]
        elif name == "EXTENDED_SYS_STATE":
            landed = _int(f, "landed_state", 0, 4)  # MAV_LANDED_STATE
            self._landed_known = True
            s = replace(s, in_air=landed not in (0, MAV_LANDED_STATE_ON_GROUND))
        elif name == "SYS_STATUS":
            b = _int(f, "battery_remaining", -1, 100)
            s = replace(s, battery_pct=float(b) if b >= 0 else math.nan)
            bit = MAV_SYS_STATUS_SENSOR_RC_RECEIVER
            present = f.get("onboard_control_sensors_present", 0)
            health = f.get("onboard_control_sensors_health", bit)
            if isinstance(present, int) and isinstance(health, int):
                self._rc_receiver_ok = not (present & bit and not health & bit)
        elif name == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            g = mv.gimbal_from_device_status(f, s.heading_deg)
            if g is None:
                raise ValueError(f"no usable attitude (q {f.get('q')!r}, flags {f.get('flags')!r})")
            s = replace(s, gimbal_t=now, gimbal_pan_deg=g[0], gimbal_tilt_deg=g[1])
        elif name == "MOUNT_ORIENTATION":
            pitch, yaw = _num(f, "pitch", -180.0, 180.0), _num(f, "yaw", -720.0, 720.0)
            s = replace(s, gimbal_t=now, gimbal_pan_deg=wrap_deg(yaw), gimbal_tilt_deg=pitch)
        elif name == "DISTANCE_SENSOR":
            if _int(f, "orientation", 0, 255) == MAV_SENSOR_ROTATION_PITCH_270:
                s = replace(s, height_agl_m=_int(f, "current_distance", 0, 0xFFFF) / 100.0)
        elif name == "COMMAND_ACK":
            tc = f.get("target_component", self.component_id)
            if not isinstance(tc, int) or tc not in (0, self.component_id):
                return
            cmd, result = _int(f, "command", 0, 0xFFFF), _int(f, "result", 0, 255)
            if result in REFUSALS and cmd == mv.MAV_CMD_DO_SET_MODE:
                s = replace(s, mode_refused_t=now, refusal=REFUSALS[result])
            elif result in REFUSALS and cmd == mv.MAV_CMD_NAV_LAND:
                s = replace(s, land_refused_t=now, refusal=REFUSALS[result])
        elif name == "LANDING_TARGET":
            # PX4's echo of its target estimate: position_valid 1 in MAV_FRAME_LOCAL_NED (1), relative (m)
            rel = [_param(f.get(k)) for k in ("x", "y", "z")]
            if _int(f, "position_valid", 0, 255) == 1 and all(math.isfinite(v) and abs(v) < 1e4 for v in rel):
                if not math.isfinite(s.autopilot_target_t):
                    log.info("the autopilot's landing target estimate: first LANDING_TARGET, %s m", rel)
                s = replace(s, autopilot_target_t=now)
        elif name == "RC_CHANNELS":
            count = _int(f, "chancount", 0, 255)
            pwm = tuple(_int(f, f"chan{i}_raw", 0, 0xFFFF) for i in range(1, 19))
            sample = RcSample(now, pwm, count, self._rc_receiver_ok)
            for listener in self._rc_listeners:
                try:
                    listener(sample)
                except Exception:  # a listener's bug must not reject the message or end the subscription
                    log.exception("RC_CHANNELS listener failed")
        elif name == "CAMERA_SETTINGS":
            if not math.isfinite(s.zoom_t):
                log.info("zoom reports (CAMERA_SETTINGS) from component %d: %s", component, str(f)[:200])
            lvl = _param(f.get("zoomLevel"))
            if self.zoom_range is not None and math.isfinite(lvl) and 0.0 <= lvl <= 100.0:
                lo, hi = self.zoom_range
                s = replace(s, zoom_t=now, zoom=lo + (hi - lo) * lvl / 100.0)
        self._state = s

    async def _listen(self) -> None:
        """Every COMMAND_LONG/INT for this system -> the daemon's handler, at once.

        MAVSDK's per-command subscription would leave commands nobody
        subscribed to unanswered; the server component's all-message stream
        lets every command addressed to us be answered (UNSUPPORTED included).
        """
        async with contextlib.aclosing(self._server.subscribe_message("")) as stream:
            async for msg in stream:
                if msg.message_name not in ("COMMAND_LONG", "COMMAND_INT"):
                    continue
                if msg.target_system_id not in (0, self._own_system):
                    continue  # for another system
                self.commands_seen += 1
                try:
                    f = json.loads(msg.fields_json)
                    # NaN arrives as null: keep it as NaN so the daemon answers DENIED with a reason
                    params = tuple(_param(f.get(f"param{i}", 0.0)) for i in range(1, 8))
                    ic = IncomingCommand(
                        int(f["command"]), params, msg.system_id, msg.component_id, int(msg.target_component_id)
                    )
                except Exception as e:  # one malformed command must never end the listener
                    self._reject("COMMAND_LONG", e)
                    continue
                if self._on_command is not None:
                    try:
                        self._on_command(ic)
                    except Exception:  # a handler bug must not end the listener
                        log.exception("command handler failed on %s", ic)

    # ---------------------------------------------------------------- sending
    async def _send(self, name: str, fields: dict[str, Any]) -> None:
        # the header's target decides where MAVSDK routes it: take the fields' own
        # (a zoom command for camera component 100 must not go to the autopilot)
        tc = int(fields.get("target_component", 1))
        msg = self._msg_cls(name, 0, 0, self._target_system, tc, _json(fields))
        await self._direct.send_message(msg)

    async def _send_server(self, name: str, fields: dict[str, Any], ts: int, tc: int) -> None:
        msg = self._srv_msg_cls(name, 0, 0, ts, tc, _json(fields))
        await self._server.send_message(msg)

    def _ms(self) -> int:
        return int((self._clock() - self._boot) * 1000.0)

    async def send_velocity(self, forward_m_s: float, right_m_s: float, up_m_s: float, yaw_rate_deg_s: float) -> None:
        f = mv.velocity_fields(forward_m_s, right_m_s, up_m_s, yaw_rate_deg_s, self._target_system, self._ms())
        await self._send("SET_POSITION_TARGET_LOCAL_NED", f)
        self.sent_count += 1

    async def send_gimbal(self, target: mv.GimbalTarget) -> None:
        s = self._state
        if self.gimbal_protocol == "mount":
            pan = s.gimbal_pan_deg if math.isfinite(s.gimbal_pan_deg) else 0.0
            tilt = s.gimbal_tilt_deg if math.isfinite(s.gimbal_tilt_deg) else 0.0
            f = mv.mount_control(target, pan, tilt, self.period_s, self._target_system)
            await self._send("COMMAND_LONG", f)
        else:
            if not self._gimbal_taken:
                await self.take_gimbal()
            if self._autopilot_id == mv.MAV_AUTOPILOT_PX4:  # PX4 reads only GIMBAL_MANAGER_SET_ATTITUDE
                await self._send("GIMBAL_MANAGER_SET_ATTITUDE", mv.gimbal_manager_attitude(target, self._target_system))
            else:
                f = mv.gimbal_manager_pitchyaw(target, self._target_system)
                await self._send("GIMBAL_MANAGER_SET_PITCHYAW", f)

    async def take_gimbal(self) -> None:
        """Ask for primary control of the gimbal: MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE with our own system and
        component (``mv.gimbal_take_control``). PX4's gimbal manager (MNT_MODE_IN 4) ignores
        GIMBAL_MANAGER_SET_PITCHYAW from anyone else; ArduPilot records it. Sent once before the first
        gimbal setpoint after each release, never again on its own: a pilot who takes the gimbal keeps it."""
        f = mv.gimbal_take_control(self._own_system, self.component_id, self._target_system)
        await self._send("COMMAND_LONG", f)
        self._gimbal_taken = True

    async def send_zoom(self, zoom: float) -> None:
        if self.zoom_range is None:
            return
        lo, hi = self.zoom_range
        await self._send("COMMAND_LONG", mv.camera_zoom(zoom, lo, hi, self._target_system, self.zoom_component))

    async def set_mode(self, mode: str) -> None:
        f = mv.set_mode(self._autopilot_id, mode, self._state.armed, self._target_system)
        await self._send("COMMAND_LONG", f)

    async def land(self) -> None:
        await self._send("COMMAND_LONG", mv.command_long(self._target_system, 1, mv.MAV_CMD_NAV_LAND))

    async def release_gimbal(self) -> None:
        """Give the gimbal back: MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE with -3 (release) for primary control."""
        await self._send("COMMAND_LONG", mv.command_long(self._target_system, 1, 1001, -3.0, -3.0, -1.0, -1.0))
        self._gimbal_taken = False

    async def landing_target(self, capture_t: float, angle_x_rad: float, angle_y_rad: float) -> None:
        """LANDING_TARGET through MavlinkDirect (the same raw path as every setpoint): see ``mv.landing_target``."""
        await self._send("LANDING_TARGET", mv.landing_target(capture_t, angle_x_rad, angle_y_rad))
        self.landing_targets_sent += 1

    async def param_int(self, name: str) -> int | None:
        """The autopilot's integer parameter ``name`` through MAVSDK's param plugin (PARAM_REQUEST_READ;
        MAVSDK decodes ArduPilot's and PX4's encodings); None when it does not answer or has no such one.

        Blocks one executor thread for MAVSDK's own timeout and retries at most: call it off the control tick.
        """
        from mavsdk.asyncio.plugins.param import ParamAsync

        if self._system is None:
            return None
        if self._param is None:
            self._param = ParamAsync(self._system)
        try:
            return int(await self._param.get_param_int(name))
        except Exception as e:  # ParamError (timeout, no such parameter, wrong type): not known
            log.warning("parameter %s: %s", name, e)
            return None

    async def status_text(self, text: str, severity: int = 6) -> None:
        self._text_id = self._text_id % 65535 + 1
        for fields in mv.statustexts(text, severity, self._text_id):
            await self._send("STATUSTEXT", fields)

    async def ack(self, cmd: IncomingCommand, result: int, reason: int = 0) -> None:
        f = mv.command_ack(cmd.command, result, cmd.source_system, cmd.source_component, reason)
        await self._send_server("COMMAND_ACK", f, cmd.source_system, cmd.source_component)
