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
  ArduPilot never sends; GIMBAL_MANAGER_SET_PITCHYAW to device 0 works at once.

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

Commands: every COMMAND_LONG/COMMAND_INT that reaches the server component
is handed, as it arrives and without a queue, to the handler the daemon set
with ``on_command`` (its source is checked before anything is queued, so a
flood from another system cannot push an abort out). MAVSDK answers none of
them itself, so every one addressed to our component is ours to ACK.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

from touchdownd.geometry import wrap_deg
from touchdownd.vehicle import mavlink as mv
from touchdownd.vehicle.port import IncomingCommand, VehicleState, check_connection_url

log = logging.getLogger(__name__)

# messages we read, and the rate (Hz) we ask the autopilot for
STREAMS: dict[str, tuple[int, float]] = {
    "HEARTBEAT": (0, 5.0),  # pilot mode changes within 0.2 s (default 1 Hz)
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
AUTOPILOT_COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1
GIMBAL_COMPONENTS = frozenset({AUTOPILOT_COMPONENT, 154, 171, 172, 173, 174, 175})
CAMERA_COMPONENTS = frozenset({AUTOPILOT_COMPONENT, 100, 101, 102, 103, 104, 105})
# COMMAND_ACK results that mean "no": DENIED, UNSUPPORTED, FAILED (not TEMPORARILY_REJECTED: retried)
REFUSALS = {2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED"}
MAV_SENSOR_ROTATION_PITCH_270 = 25  # facing down
MAV_LANDED_STATE_ON_GROUND = 1
MAV_STATE_ACTIVE = 4


def _json(fields: dict[str, Any]) -> str:
    """MAVSDK's JSON parser rejects NaN; null goes on the wire as NaN (checked)."""
    return json.dumps({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in fields.items()})


def _param(v: Any) -> float:
    if v is None:
        return math.nan
    if isinstance(v, str) and v.lower() in ("nan", "-nan"):
        return math.nan
    return float(v)


class MavsdkVehicle:
    """The ``Vehicle`` port over one MAVSDK connection.

    ``zoom_range``: the camera's (min, max) zoom factor for the percent
    mapping of MAV_CMD_SET_CAMERA_ZOOM; None = no zoom control.
    ``gimbal_protocol``: "v2" (GIMBAL_MANAGER_SET_PITCHYAW) or "mount"
    (MAV_CMD_DO_MOUNT_CONTROL, angles only). ``signing``: a
    ``signed_link.SignedLink`` for the same URL, which then owns the link
    (MAVLink 2 signing; MAVSDK gets a ``raw://`` connection); None: MAVSDK
    opens ``url`` itself, unsigned.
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
        self._own_system = 1  # MAVSDK's system id for us (read at connect)
        self.commands_seen = 0  # every COMMAND_LONG/INT that reached us, whoever it was for
        self._text_id = 0  # STATUSTEXT.id of the last chunked text
        self._boot = clock()
        self.sent_count = 0
        self.landing_targets_sent = 0
        self._param: Any = None  # MAVSDK's param plugin, made at the first parameter read
        self._landed_known = False  # EXTENDED_SYS_STATE seen: trust its landed_state

    # ---------------------------------------------------------------- link
    def on_command(self, handler: Callable[[IncomingCommand], None]) -> None:
        """Hand every command addressed to this system to ``handler`` (called on
        the event loop as each arrives; it must not block)."""
        self._on_command = handler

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
        self._mavsdk = Mavsdk(cfg)
        if self.signing is not None:
            await self.signing.attach(self._mavsdk)
        else:
            await self._mavsdk.add_any_connection(self.url)
        system = await self._mavsdk.first_autopilot(timeout_s)
        if system is None:
            raise ConnectionError(f"no autopilot heartbeat on {self.url} within {timeout_s:g} s")
        self._system = system
        self._target_system = await system.get_system_id()
        self._direct = MavlinkDirectAsync(system)
        self._msg_cls = MavlinkMessage
        self._own_system = int(cfg.system_id)
        server = await self._mavsdk.server_component()
        self._server = MavlinkDirectServerAsync(server)
        self._srv_msg_cls = ServerMessage
        for name in STREAMS:
            self._tasks.append(asyncio.create_task(self._subscribe(name), name=f"mavlink-{name}"))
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
        self._tasks.append(asyncio.create_task(self._listen(), name="commands"))
        await self._request_streams()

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
        if self.signing is not None:
            with contextlib.suppress(Exception):
                await self.signing.close()
        if self._mavsdk is not None:
            with contextlib.suppress(Exception):
                self._mavsdk.destroy()  # not a coroutine (awaiting it raised, and hid that nothing was destroyed)
            self._mavsdk = None

    def state(self) -> VehicleState:
        return self._state

    def link_stats(self) -> dict[str, Any]:
        """For the status socket: commands seen and, with signing, its counters."""
        out: dict[str, Any] = {"commands_seen": self.commands_seen, "signing": None}
        if self.signing is not None:
            out["signing"] = self.signing.stats()
        return out

    # ---------------------------------------------------------------- receiving
    async def _subscribe(self, name: str) -> None:
        """Parse one message type into the state; a malformed message is logged and skipped."""
        async with contextlib.aclosing(self._direct.subscribe_message(name)) as stream:
            async for msg in stream:
                try:
                    if msg.system_id != self._target_system:
                        continue
                    fields = json.loads(msg.fields_json)
                    self._apply(name, msg.component_id, fields, self._clock())
                except (ValueError, TypeError, KeyError) as e:
                    log.warning("ignoring malformed %s: %s", name, e)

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
            if int(f["type"]) in (6, 18, 26, 27, 30):  # GCS, companion, gimbal, camera...
                return
            ap = int(f["autopilot"])
            self._autopilot_id = ap
            mode = mv.mode_name(ap, int(f["custom_mode"]))
            armed = bool(int(f["base_mode"]) & mv.MAV_MODE_FLAG_SAFETY_ARMED)
            s = replace(
                s,
                heartbeat_t=now,
                flight_mode=mode,
                armed=armed,
                autopilot="px4" if ap == mv.MAV_AUTOPILOT_PX4 else "ardupilot",
            )
            if not self._landed_known:
                s = replace(s, in_air=armed and int(f["system_status"]) == MAV_STATE_ACTIVE)
        elif name == "ATTITUDE":
            yaw = math.degrees(float(f["yaw"])) % 360.0
            s = replace(
                s,
                t=now,
                heading_deg=yaw,
                yaw_rate_deg_s=math.degrees(float(f["yawspeed"])),
                roll_deg=math.degrees(float(f["roll"])),
                pitch_deg=math.degrees(float(f["pitch"])),
            )
        elif name == "GLOBAL_POSITION_INT":
            s = replace(s, altitude_m=float(f["relative_alt"]) / 1000.0)
        elif name == "LOCAL_POSITION_NED":
            vel = (float(f["vx"]), float(f["vy"]), float(f["vz"]))
            s = replace(s, north_m=float(f["x"]), east_m=float(f["y"]), velocity_ned_m_s=vel)
        elif name == "EXTENDED_SYS_STATE":
            self._landed_known = True
            s = replace(s, in_air=int(f["landed_state"]) not in (0, MAV_LANDED_STATE_ON_GROUND))
        elif name == "SYS_STATUS":
            b = int(f["battery_remaining"])
            s = replace(s, battery_pct=float(b) if b >= 0 else math.nan)
        elif name == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            g = mv.gimbal_from_device_status(f, s.heading_deg)
            if g is not None:
                s = replace(s, gimbal_t=now, gimbal_pan_deg=g[0], gimbal_tilt_deg=g[1])
        elif name == "MOUNT_ORIENTATION":
            s = replace(s, gimbal_t=now, gimbal_pan_deg=wrap_deg(float(f["yaw"])), gimbal_tilt_deg=float(f["pitch"]))
        elif name == "DISTANCE_SENSOR":
            if int(f["orientation"]) == MAV_SENSOR_ROTATION_PITCH_270:
                s = replace(s, height_agl_m=float(f["current_distance"]) / 100.0)
        elif name == "COMMAND_ACK":
            if int(f.get("target_component", self.component_id)) not in (0, self.component_id):
                return
            cmd, result = int(f["command"]), int(f["result"])
            if result in REFUSALS and cmd == mv.MAV_CMD_DO_SET_MODE:
                s = replace(s, mode_refused_t=now, refusal=REFUSALS[result])
            elif result in REFUSALS and cmd == mv.MAV_CMD_NAV_LAND:
                s = replace(s, land_refused_t=now, refusal=REFUSALS[result])
        elif name == "CAMERA_SETTINGS":
            if not math.isfinite(s.zoom_t):
                log.info("zoom reports (CAMERA_SETTINGS) from component %d: %s", component, f)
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
                except (ValueError, TypeError, KeyError) as e:
                    log.warning("ignoring malformed command from %d: %s", msg.system_id, e)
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
            await self._send("GIMBAL_MANAGER_SET_PITCHYAW", mv.gimbal_manager_pitchyaw(target, self._target_system))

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
