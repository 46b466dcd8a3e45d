"""A scripted MAVLink peer (pymavlink): a fake ArduPilot Copter (or PX4) and ground stations.

The autopilot (system 1, component 1) heartbeats with a Copter custom_mode
(or PX4's main/sub mode with ``px4=True``),
streams ATTITUDE, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, EXTENDED_SYS_STATE,
SYS_STATUS and GIMBAL_DEVICE_ATTITUDE_STATUS, obeys DO_SET_MODE and NAV_LAND
like Copter (mode changes; LAND lands after ``land_s``), moves its servo
gimbal to GIMBAL_MANAGER_SET_PITCHYAW targets, and records every message it
receives with its arrival time. Everything goes over UDP on 127.0.0.1.

Faults it can script (each a plain attribute, changeable while it runs):
``lose_commands`` {command id: n} drops the next n such COMMAND_LONGs
unanswered (a lost LAND or DO_SET_MODE); ``refuse_modes`` answers DO_SET_MODE
to those mode names DENIED; ``mode_delay_s`` applies an accepted mode change
that much later (a late GUIDED); ``gimbal_script`` (a function of
``time.monotonic()`` giving (pitch, yaw) in degrees) reports that gimbal
attitude instead of the commanded one (a servo gimbal that jumps).

Parameters: ``params`` {name: value} are answered to PARAM_REQUEST_READ by
name as ArduPilot does (PARAM_VALUE, type INT8, the value as a float; PX4:
INT32 with its bytes in the float, as PX4 sends integers); a
name not there gets no answer (ArduPilot hides PLND_TYPE and the other
PLND_* while PLND_ENABLED is 0). LANDING_TARGET (like every message) is
recorded with its arrival time.

PX4 (``px4=True``), as PX4 SITL (main 2026-06, SIH) proved it differs:
HEARTBEAT stays at 1 Hz (PX4 refuses SET_MESSAGE_INTERVAL for it) and the
mode also goes out in CURRENT_MODE (5 Hz here, and at once at each change);
a refused mode is answered TEMPORARILY_REJECTED (PX4's commander never says
DENIED to DO_SET_MODE); OFFBOARD is refused unless an offboard setpoint came
within ``offboard_loss_s`` (COM_OF_LOSS_T), and when setpoints stop for that
long in OFFBOARD it falls back to ``offboard_loss_mode`` (COM_OBL_RC_ACT);
the gimbal moves on GIMBAL_MANAGER_SET_ATTITUDE only (PX4 has no handler
for GIMBAL_MANAGER_SET_PITCHYAW), and only from the component in primary
control (MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: ``gimbal_control``). PRECLAND
(DO_SET_MODE 4/9) lands after ``land_s`` like LAND; with
``target_estimator`` (PX4's landing_target_estimator running) each angle-only
LANDING_TARGET is answered with PX4's echo of its estimate (LANDING_TARGET,
position_valid 1, MAV_FRAME_LOCAL_NED, the target's position relative to the
vehicle from the angles at the 15 m it reports), as PX4 SITL does once the
stream is asked for.

RC: ``rc_pwm`` {channel: PWM µs} is sent as RC_CHANNELS every ``rc_period_s``
(None: no RC_CHANNELS at all; channels not named read 1500); ``rc_receiver_ok``
False reports the RC receiver present but unhealthy in SYS_STATUS (failsafe).
"""

from __future__ import annotations

import math
import os
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import development as _development  # noqa: E402  (CURRENT_MODE)

from touchdownd.vehicle.mavlink import (  # noqa: E402
    StatusTextAssembler,
    quaternion_from_euler_deg,
    quaternion_to_euler_deg,
)

COPTER = {"GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17, "STABILIZE": 0, "POSHOLD": 16, "ALT_HOLD": 2}
RC_RECEIVER = 0x10000  # MAV_SYS_STATUS_SENSOR_RC_RECEIVER
COPTER_NAMES = {v: k for k, v in COPTER.items()}
# PX4 (main, sub) mode numbers as DO_SET_MODE param2/param3 carry them
PX4 = {
    "POSCTL": (3, 0),
    "HOLD": (4, 3),
    "RTL": (4, 5),
    "LAND": (4, 6),
    "PRECLAND": (4, 9),
    "OFFBOARD": (6, 0),
    "ALTCTL": (2, 0),
}
PX4_NAMES = {v: k for k, v in PX4.items()}


def poll(find: Callable[[], Any], timeout: float) -> Any:
    """Call ``find`` every 10 ms until it returns something truthy (returned) or ``timeout`` s pass (None)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        found = find()
        if found:
            return found
        time.sleep(0.01)
    return None


@dataclass
class Received:
    t: float
    type: str
    src: tuple[int, int]
    fields: dict[str, Any]


@dataclass
class FakeCopter:
    port: int
    mode: str = "LOITER"
    armed: bool = True
    in_air: bool = True
    heading_deg: float = 30.0
    battery_pct: int = 80
    land_s: float = 1.0
    send_attitude: bool = True
    send_heartbeat: bool = True
    px4: bool = False
    lose_commands: dict[int, int] = field(default_factory=dict)
    refuse_modes: set[str] = field(default_factory=set)
    mode_delay_s: float = 0.0
    gimbal_pitch_deg: float = -45.0
    gimbal_yaw_deg: float = 0.0
    signing_key: bytes | None = None  # MAVLink 2 signing: sign what it sends, drop unsigned
    params: dict[str, float] = field(default_factory=lambda: {"PLND_ENABLED": 0.0})
    gimbal_script: Callable[[float], tuple[float, float]] | None = None  # monotonic s -> reported (pitch, yaw) deg
    rc_pwm: dict[int, int] | None = None  # RC_CHANNELS {channel 1..18: µs}; None: none sent
    rc_period_s: float = 0.1
    rc_receiver_ok: bool = True
    offboard_loss_s: float = 1.0  # PX4: COM_OF_LOSS_T
    offboard_loss_mode: str = "HOLD"  # PX4: COM_OBL_RC_ACT 5
    gimbal_control: tuple[int, int] = (0, 0)  # PX4: the (system, component) in primary gimbal control
    target_estimator: bool = False  # PX4: landing_target_estimator runs (echoes LANDING_TARGET estimates)
    received: list[Received] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self.lock = threading.Lock()
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}", source_system=1, source_component=1)
        if self.signing_key is not None:
            self.conn.setup_signing(self.signing_key, sign_outgoing=True, allow_unsigned_callback=lambda m, i: False)
        self._land_at: float | None = None
        self._gimbal_rates = (0.0, 0.0)
        self._mode_at: tuple[float, str] | None = None
        self._setpoint_t = -math.inf  # PX4: the newest SET_POSITION_TARGET_LOCAL_NED (monotonic s)
        self._sent_mode = self.mode  # PX4: the mode last sent in CURRENT_MODE
        self.thread = threading.Thread(target=self._run, daemon=True, name="fake-copter")

    def start(self) -> FakeCopter:
        self.thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.conn.close()

    # -------------------------------------------------------------- queries
    def messages(self, kind: str, since: float = 0.0) -> list[Received]:
        with self.lock:
            return [r for r in self.received if r.type == kind and r.t >= since]

    def wait_for(self, kind: str, pred: Any = None, timeout: float = 10.0, since: float = 0.0) -> Received:
        def find() -> Received | None:
            return next((r for r in self.messages(kind, since) if pred is None or pred(r.fields)), None)

        found = poll(find, timeout)
        if found is None:
            raise AssertionError(f"no {kind} matching within {timeout} s")
        return found

    # -------------------------------------------------------------- the loop
    def _run(self) -> None:
        t0 = time.monotonic()
        last_hb = last_fast = last_slow = last_rc = last_mode = 0.0
        m = self.conn.mav
        while not self._stop.is_set():
            now = time.monotonic()
            if self._land_at is not None and now >= self._land_at:
                self.in_air, self.armed, self._land_at = False, False, None
            if self._mode_at is not None and now >= self._mode_at[0]:
                self.mode, self._mode_at = self._mode_at[1], None
            if self.px4 and self.mode == "OFFBOARD" and now - self._setpoint_t > self.offboard_loss_s:
                self.mode = self.offboard_loss_mode  # offboard lost: PX4's failsafe
            if self.px4 and self.send_heartbeat and (now - last_mode >= 0.2 or self.mode != self._sent_mode):
                main, sub = PX4[self.mode]
                custom = (main << 16) | (sub << 24)
                m.send(_development.MAVLink_current_mode_message(0, custom, custom))  # not in ardupilotmega
                self._sent_mode, last_mode = self.mode, now
            if self.send_heartbeat and now - last_hb >= (1.0 if self.px4 else 0.2):
                base = 1 | (128 if self.armed else 0)
                status = 4 if self.armed else 3
                if self.px4:
                    main, sub = PX4[self.mode]
                    m.heartbeat_send(2, 12, base, (main << 16) | (sub << 24), status)
                else:
                    m.heartbeat_send(2, 3, base, COPTER[self.mode], status)
                last_hb = now
            if now - last_fast >= 0.05:
                dt = now - last_fast if last_fast else 0.0
                pr, yr = self._gimbal_rates
                self.gimbal_pitch_deg = max(-90.0, min(30.0, self.gimbal_pitch_deg + pr * dt))
                self.gimbal_yaw_deg = max(-180.0, min(180.0, self.gimbal_yaw_deg + yr * dt))
                ms = int((now - t0) * 1000)
                if self.send_attitude:
                    m.attitude_send(ms, 0.0, 0.0, math.radians(self.heading_deg), 0.0, 0.0, 0.0)
                    pitch, yaw = self.gimbal_pitch_deg, self.gimbal_yaw_deg
                    if self.gimbal_script is not None:
                        pitch, yaw = self.gimbal_script(now)
                    q = quaternion_from_euler_deg(0.0, pitch, yaw)
                    m.gimbal_device_attitude_status_send(0, 0, ms, 44, q, 0.0, 0.0, 0.0, 0, math.nan, math.nan)
                last_fast = now
            if now - last_slow >= 0.2:
                m.global_position_int_send(0, 0, 0, 15000, 15000, 0, 0, 0, 0)
                m.local_position_ned_send(0, 0.0, 0.0, -15.0, 0.0, 0.0, 0.0)
                m.extended_sys_state_send(0, 2 if self.in_air else 1)
                rc = RC_RECEIVER if self.rc_pwm is not None else 0
                health = rc if self.rc_receiver_ok else 0
                m.sys_status_send(rc, rc, health, 500, 12000, 0, self.battery_pct, 0, 0, 0, 0, 0, 0)
                last_slow = now
            rc_pwm = self.rc_pwm
            if rc_pwm is not None and now - last_rc >= self.rc_period_s:
                chans = [rc_pwm.get(i, 1500) for i in range(1, 19)]
                m.rc_channels_send(int((now - t0) * 1000), 16, *chans, 255)
                last_rc = now
            msg = self.conn.recv_match(blocking=True, timeout=0.01)
            while msg is not None:
                self._handle(msg, time.monotonic())
                msg = self.conn.recv_match(blocking=False)

    def _handle(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        rec = Received(now, kind, (msg.get_srcSystem(), msg.get_srcComponent()), msg.to_dict())
        f = rec.fields
        if kind == "COMMAND_LONG" and self.lose_commands.get(f["command"], 0) > 0:
            self.lose_commands[f["command"]] -= 1
            return  # lost on the link: never arrives (not recorded), no effect, no answer
        with self.lock:
            self.received.append(rec)
        if kind == "COMMAND_LONG" and f["target_component"] in (0, 1):
            cmd = f["command"]
            result = 0
            if cmd == 176:
                if self.px4:
                    name = PX4_NAMES.get((int(f["param2"]), int(f["param3"])))
                else:
                    name = COPTER_NAMES.get(int(f["param2"]))
                if name is None or name in self.refuse_modes:
                    result = 1 if self.px4 else 2  # PX4: TEMPORARILY_REJECTED for any mode it cannot enter
                elif self.px4 and name == "OFFBOARD" and now - self._setpoint_t > self.offboard_loss_s:
                    result = 1  # no setpoint stream (offboardCheck: offboard_control_signal_lost)
                elif self.mode_delay_s > 0:
                    if self._mode_at is None or self._mode_at[1] != name:  # a repeat does not push it back
                        self._mode_at = (now + self.mode_delay_s, name)
                else:
                    self.mode = name
                    if name == "PRECLAND":
                        self._land_at = now + self.land_s
            elif cmd == 21:
                self.mode = "LAND"
                self._land_at = now + self.land_s
            elif cmd == 1001 and self.px4:
                who = (int(f["param1"]), int(f["param2"]))
                if who == (-3, -3):  # release, if in control
                    if self.gimbal_control == rec.src:
                        self.gimbal_control = (0, 0)
                elif all(0 <= v <= 255 for v in who):
                    self.gimbal_control = who
            elif cmd in (511, 512, 520, 1001, 205, 531):
                pass
            else:
                result = 3
            self.conn.mav.command_ack_send(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        elif kind == "PARAM_REQUEST_READ" and f["target_component"] in (0, 1):
            name = f["param_id"]
            if name in self.params:
                names = sorted(self.params)
                value, kind = float(self.params[name]), 2  # ArduPilot: INT8, the value as a float
                if self.px4:  # PX4: INT32, its bytes in the float's (MAVLink's bytewise encoding)
                    value, kind = struct.unpack("<f", struct.pack("<i", int(self.params[name])))[0], 6
                self.conn.mav.param_value_send(name.encode(), value, kind, len(names), names.index(name))
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint_t = now
        elif kind == "LANDING_TARGET" and self.px4 and self.target_estimator and not f["position_valid"]:
            # body ray (-angle_y, angle_x, 1) at LTEST_SENS_ROT 2, level, heading north, 15 m up
            x, y = -15.0 * f["angle_y"], 15.0 * f["angle_x"]
            m = self.conn.mav
            m.landing_target_send(int(now * 1e6), 0, 1, 0.0, 0.0, 0.0, 0.0, 0.0, x, y, 15.0, [1, 0, 0, 0], 2, 1)
        elif kind == "GIMBAL_MANAGER_SET_ATTITUDE" and self.px4:
            if rec.src != self.gimbal_control:
                return  # PX4: "Ignoring gimbal_manager_set_attitude from ..."
            q = f["q"]
            if all(math.isfinite(v) for v in q):
                _, pitch, yaw = quaternion_to_euler_deg(*q)
                self.gimbal_pitch_deg, self.gimbal_yaw_deg, self._gimbal_rates = pitch, yaw, (0.0, 0.0)
            elif math.isfinite(f["angular_velocity_y"]) and math.isfinite(f["angular_velocity_z"]):
                self._gimbal_rates = (math.degrees(f["angular_velocity_y"]), math.degrees(f["angular_velocity_z"]))
        elif kind == "GIMBAL_MANAGER_SET_PITCHYAW" and not self.px4:
            if not math.isnan(f["pitch"]) and not math.isnan(f["yaw"]):
                self.gimbal_pitch_deg, self.gimbal_yaw_deg = math.degrees(f["pitch"]), math.degrees(f["yaw"])
                self._gimbal_rates = (0.0, 0.0)
            elif not math.isnan(f["pitch_rate"]) and not math.isnan(f["yaw_rate"]):
                self._gimbal_rates = (math.degrees(f["pitch_rate"]), math.degrees(f["yaw_rate"]))


class FakeGCS:
    """A ground station (any system id) that sends COMMAND_LONG and collects answers."""

    def __init__(self, port: int, sysid: int = 255, signing_key: bytes | None = None) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=190)
        if signing_key is not None:  # MAVLink 2 signing: sign what it sends, drop unsigned
            self.conn.setup_signing(signing_key, sign_outgoing=True, allow_unsigned_callback=lambda m, i: False)
        self.received: list[Received] = []
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True, name=f"fake-gcs-{sysid}")
        self.thread.start()

    def _run(self) -> None:
        last = 0.0
        while not self._stop.is_set():
            if time.monotonic() - last > 0.5:
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)
                last = time.monotonic()
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            while msg is not None:
                if msg.get_type() != "BAD_DATA":
                    rec = Received(
                        time.monotonic(), msg.get_type(), (msg.get_srcSystem(), msg.get_srcComponent()), msg.to_dict()
                    )
                    with self.lock:
                        self.received.append(rec)
                msg = self.conn.recv_match(blocking=False)

    def command(self, command: int, *params: float, target_component: int = 191) -> float:
        p = [*params, *([0.0] * (7 - len(params)))]
        t = time.monotonic()
        self.conn.mav.command_long_send(1, target_component, command, 0, *p)
        return t

    def acks(self, command: int, since: float = 0.0) -> list[Received]:
        with self.lock:
            return [
                r for r in self.received if r.type == "COMMAND_ACK" and r.fields["command"] == command and r.t >= since
            ]

    def texts(self, since: float = 0.0) -> list[str]:
        """STATUSTEXTs received since ``since``, chunked ones reassembled (by source and id)."""
        with self.lock:
            recs = [r for r in self.received if r.type == "STATUSTEXT" and r.t >= since]
        whole = StatusTextAssembler()
        texts = (whole.add(r.src, r.fields["text"], int(r.fields.get("id", 0))) for r in recs)
        return [t for t in texts if t is not None]

    def wait_ack(self, command: int, result: int, timeout: float = 10.0, since: float = 0.0) -> Received:
        def find() -> Received | None:
            return next((r for r in self.acks(command, since) if r.fields["result"] == result), None)

        found = poll(find, timeout)
        if found is None:
            got = [r.fields["result"] for r in self.acks(command, since)]
            raise AssertionError(f"no COMMAND_ACK {command} result {result} within {timeout} s (got {got})")
        return found

    def wait_heard_from(self, component: int, timeout: float = 10.0) -> None:
        """Wait for any message from ``component`` (touchdownd: 191).

        MAVSDK sends broadcasts (STATUSTEXT, HEARTBEAT) over UDP only to the
        peers it has heard from, so a message from the daemon means it knows
        this station's address and will send it what it says from now on.
        """

        def heard() -> bool:
            with self.lock:
                return any(r.src[1] == component for r in self.received)

        if not poll(heard, timeout):
            raise AssertionError(f"nothing from component {component} within {timeout} s")

    def wait_text(self, needle: str, timeout: float = 10.0, since: float = 0.0) -> str:
        found = poll(lambda: next((txt for txt in self.texts(since) if needle in txt), None), timeout)
        if found is None:
            raise AssertionError(f"no STATUSTEXT containing {needle!r} within {timeout} s (got {self.texts(since)})")
        return found

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.conn.close()
