"""A simulated MAVLink gimbal device for PX4 SITL (SIH simulates no gimbal).

PX4's gimbal manager (``MNT_MODE_IN 4``, ``MNT_MODE_OUT 2``: MAVLink gimbal
protocol v2 in and out) drives a gimbal *device* over its gimbal-mode MAVLink
instance, which sends from UDP 13030 to 13280 (``px4-rc.mavlink``). This
device listens there as system 1, component 154 (``MNT_MAV_COMPID``'s
default, MAV_COMP_ID_GIMBAL), and behaves as a small brushless gimbal would:

* it heartbeats as MAV_TYPE_GIMBAL (26) at 1 Hz;
* it answers MAV_CMD_REQUEST_MESSAGE for GIMBAL_DEVICE_INFORMATION (PX4's
  manager asks every second until it has one) with its limits;
* it follows GIMBAL_DEVICE_SET_ATTITUDE: an attitude ``q`` (finite) is a
  target it slews to at ``SLEW_DEG_S`` per axis; a NaN ``q`` with finite
  angular velocities is a rate command (rad/s) it integrates; pitch is held
  within ``PITCH_RANGE_DEG``; yaw within ``YAW_RANGE_DEG`` of the nose
  (follow mode: the manager's yaw is relative to the vehicle unless
  GIMBAL_DEVICE_FLAGS_YAW_LOCK is set, in which case it is earth-frame and
  converted with the vehicle's heading from AUTOPILOT_STATE_FOR_GIMBAL_DEVICE);
* it reports GIMBAL_DEVICE_ATTITUDE_STATUS at ``RATE_HZ``: roll 0, pitch
  earth-frame, yaw relative to the vehicle (flags ROLL_LOCK | PITCH_LOCK |
  YAW_IN_VEHICLE_FRAME = 44, as ArduPilot's servo mount reports).

Angles: deg in the code, rad/quaternions on the wire (FRD/NED, Hamilton
``[w, x, y, z]``). PX4 forwards the status to its other MAVLink instances,
where the daemon and the camera bridge read it (from component 154).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from touchdownd.geometry import wrap_deg  # noqa: E402
from touchdownd.vehicle.mavlink import (  # noqa: E402
    camera_pan_deg,
    quaternion_from_euler_deg,
    quaternion_to_euler_deg,
)

RATE_HZ = 30.0  # attitude status rate (Hz)
SLEW_DEG_S = 90.0  # how fast an angle target is reached, per axis (deg/s)
PITCH_RANGE_DEG = (-90.0, 30.0)  # earth-frame pitch, negative down
YAW_RANGE_DEG = (-180.0, 180.0)  # relative to the nose
STATUS_FLAGS = 4 | 8 | 32  # ROLL_LOCK | PITCH_LOCK | YAW_IN_VEHICLE_FRAME
YAW_LOCK = 16  # GIMBAL_DEVICE_FLAGS_YAW_LOCK: the set attitude's yaw is earth-frame
GIMBAL_DEVICE_INFORMATION = 283
MAV_CMD_REQUEST_MESSAGE = 512
MAV_TYPE_GIMBAL = 26
CAP_FLAGS = 0x1 | 0x2 | 0x4 | 0x10 | 0x20 | 0x40 | 0x80 | 0x100  # retract, neutral, roll, pitch axis/follow/lock, yaw


def _step(current: float, target: float, max_step: float) -> float:
    """``current`` moved toward ``target`` by at most ``max_step`` (deg)."""
    return current + max(-max_step, min(max_step, target - current))


class GimbalDevice:
    """The device's state and its MAVLink handling (``run`` loops until ``stop``)."""

    def __init__(self, url: str, system: int = 1, component: int = 154) -> None:
        self.conn: Any = mavutil.mavlink_connection(url, source_system=system, source_component=component)
        self.pitch_deg = 0.0  # earth-frame, negative down
        self.yaw_deg = 0.0  # relative to the nose
        self.target: tuple[float, float] | None = None  # (pitch, yaw) deg to slew to
        self.rates = (0.0, 0.0)  # (pitch, yaw) deg/s while rate-commanded
        self.heading_deg = math.nan  # the vehicle's, from AUTOPILOT_STATE_FOR_GIMBAL_DEVICE
        self.set_count = 0
        self._t0 = time.monotonic()

    def handle(self, msg: Any) -> None:
        """One received message."""
        kind = msg.get_type()
        if kind == "GIMBAL_DEVICE_SET_ATTITUDE":
            self.set_count += 1
            q = list(msg.q)
            if all(math.isfinite(v) for v in q) and math.sqrt(sum(v * v for v in q)) > 0.5:
                pitch, yaw = quaternion_to_euler_deg(*q)[1], camera_pan_deg(*q)  # the pan: defined at the nadir too
                if msg.flags & YAW_LOCK:
                    if not math.isfinite(self.heading_deg):
                        return  # an earth-frame yaw without the heading: not yet usable
                    yaw -= self.heading_deg
                self.target, self.rates = (pitch, wrap_deg(yaw)), (0.0, 0.0)
            else:
                wy, wz = msg.angular_velocity_y, msg.angular_velocity_z
                if math.isfinite(wy) and math.isfinite(wz):
                    self.target, self.rates = None, (math.degrees(wy), math.degrees(wz))
        elif kind == "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE":
            q = list(msg.q)
            if all(math.isfinite(v) for v in q) and math.sqrt(sum(v * v for v in q)) > 0.5:
                self.heading_deg = quaternion_to_euler_deg(*q)[2] % 360.0
        elif kind == "COMMAND_LONG" and msg.command == MAV_CMD_REQUEST_MESSAGE:
            if msg.target_component not in (0, self.conn.source_component):
                return
            if int(msg.param1) == GIMBAL_DEVICE_INFORMATION:
                self._information()
                result = 0
            else:
                result = 3  # UNSUPPORTED
            self.conn.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _information(self) -> None:
        lo, hi = (math.radians(v) for v in PITCH_RANGE_DEG)
        ylo, yhi = (math.radians(v) for v in YAW_RANGE_DEG)
        self.conn.mav.gimbal_device_information_send(
            self._ms(), b"touchdownd", b"sitl-gimbal", b"", 1, 1, 0, CAP_FLAGS, 0, 0.0, 0.0, lo, hi, ylo, yhi, 0
        )

    def _ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    def step(self, dt: float) -> None:
        """Move ``dt`` s toward the target (or at the commanded rates), within the limits."""
        if self.target is not None:
            self.pitch_deg = _step(self.pitch_deg, self.target[0], SLEW_DEG_S * dt)
            self.yaw_deg = _step(self.yaw_deg, self.target[1], SLEW_DEG_S * dt)
        else:
            self.pitch_deg += self.rates[0] * dt
            self.yaw_deg += self.rates[1] * dt
        self.pitch_deg = max(PITCH_RANGE_DEG[0], min(PITCH_RANGE_DEG[1], self.pitch_deg))
        self.yaw_deg = max(YAW_RANGE_DEG[0], min(YAW_RANGE_DEG[1], self.yaw_deg))

    def status(self) -> None:
        """Send GIMBAL_DEVICE_ATTITUDE_STATUS (to everyone: target 0/0)."""
        q = quaternion_from_euler_deg(0.0, self.pitch_deg, self.yaw_deg)
        self.conn.mav.gimbal_device_attitude_status_send(
            0, 0, self._ms(), STATUS_FLAGS, q, math.nan, math.nan, math.nan, 0, math.nan, math.nan
        )

    def run(self, seconds: float = math.inf) -> None:
        """Heartbeat, status and handling until ``seconds`` pass."""
        end = time.monotonic() + seconds
        last_hb = last_status = -math.inf
        last = time.monotonic()
        while time.monotonic() < end:
            now = time.monotonic()
            if now - last_hb >= 1.0:
                self.conn.mav.heartbeat_send(MAV_TYPE_GIMBAL, 8, 0, 0, 4)  # MAV_AUTOPILOT_INVALID, ACTIVE
                last_hb = now
            self.step(now - last)
            last = now
            if now - last_status >= 1.0 / RATE_HZ:
                self.status()
                last_status = now
            msg = self.conn.recv_match(blocking=True, timeout=0.01)
            while msg is not None:
                if msg.get_type() != "BAD_DATA":
                    self.handle(msg)
                msg = self.conn.recv_match(blocking=False)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="touchdownd-sitl-gimbal", description=__doc__.splitlines()[0])
    p.add_argument("--mavlink", default="udpin:127.0.0.1:13280", help="where PX4's gimbal-mode instance sends")
    p.add_argument("--component", type=int, default=154, help="MNT_MAV_COMPID")
    a = p.parse_args(argv)
    dev = GimbalDevice(a.mavlink, component=a.component)
    print(f"gimbal device 1/{a.component} on {a.mavlink}", flush=True)
    try:
        dev.run()
    except KeyboardInterrupt:
        return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
