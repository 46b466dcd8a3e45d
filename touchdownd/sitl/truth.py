"""PX4 SIH's ground truth over MAVLink: where the simulated vehicle really is.

PX4's estimate (LOCAL_POSITION_NED, EKF2 fusing SIH's simulated GPS) wanders
around SIH's own state by the GPS noise: measured on a landing (seed 59),
0.2 to 0.3 m horizontally, changing within seconds, and it keeps moving after
touchdown while the vehicle stands still. A camera rendered from the estimate
shows the world moving with that noise, and a landing judged by it is judged
by where the EKF thinks the vehicle is. So on PX4 the camera bridge renders
from the truth and ``touchdownd.sitl.fly`` judges the landing by it: what the
vehicle touches, as a real camera and a tape measure would.

PX4 streams SIH's truth as HIL_STATE_QUATERNION (id 115: latitude, longitude
in 1e-7 deg, altitude in mm, attitude quaternion from
``vehicle_*_groundtruth``) once asked (MAV_CMD_SET_MESSAGE_INTERVAL). Local
NED (m) here is relative to SIH's origin, the parameters SIH_LOC_LAT0,
SIH_LOC_LON0 (deg) and SIH_LOC_H0 (m above MSL), read as the float32 values
SIH itself projects with: the frame of SIH's ``vehicle_local_position_groundtruth``
(the vehicle spawns at its origin; the EKF's origin is its first GPS fix
there, within the GPS noise).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

HIL_STATE_QUATERNION = 115
ORIGIN_PARAMS = ("SIH_LOC_LAT0", "SIH_LOC_LON0", "SIH_LOC_H0")
EARTH_RADIUS_M = 6371000.0  # the sphere PX4's map projection uses


@dataclass(frozen=True)
class Origin:
    """SIH's local frame origin: latitude, longitude (deg), altitude (m MSL)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """North, east, down (m) of a point from this origin: the azimuthal
        equidistant projection on a sphere, as PX4's MapProjection (to well
        under a millimetre within a few hundred metres)."""
        la0, lo0 = math.radians(self.lat_deg), math.radians(self.lon_deg)
        la, dlo = math.radians(lat_deg), math.radians(lon_deg) - lo0
        cos_c = math.sin(la0) * math.sin(la) + math.cos(la0) * math.cos(la) * math.cos(dlo)
        c = math.acos(max(-1.0, min(1.0, cos_c)))
        k = 1.0 if abs(c) < 1e-12 else c / math.sin(c)
        north = k * (math.cos(la0) * math.sin(la) - math.sin(la0) * math.cos(la) * math.cos(dlo)) * EARTH_RADIUS_M
        east = k * math.cos(la) * math.sin(dlo) * EARTH_RADIUS_M
        return north, east, self.alt_m - alt_m


def read_origin(conn: Any, timeout_s: float = 10.0, target: tuple[int, int] = (1, 1)) -> Origin:
    """SIH's origin from its parameters over a pymavlink connection (PARAM_REQUEST_READ, retried
    every second). Raises TimeoutError naming the parameters still unanswered: without them there
    is no truth (a PX4 that is not SIH has none)."""
    got: dict[str, float] = {}
    end = time.monotonic() + timeout_s
    last_ask = -math.inf
    while len(got) < len(ORIGIN_PARAMS):
        now = time.monotonic()
        if now > end:
            missing = ", ".join(n for n in ORIGIN_PARAMS if n not in got)
            raise TimeoutError(f"no answer for {missing} within {timeout_s:g} s: is this PX4 SIH (simulator_sih)?")
        if now - last_ask >= 1.0:
            for name in ORIGIN_PARAMS:
                if name not in got:
                    conn.mav.param_request_read_send(target[0], target[1], name.encode(), -1)
            last_ask = now
        msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if msg is not None:
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            name = name.rstrip("\x00")
            if name in ORIGIN_PARAMS:
                got[name] = float(msg.param_value)
    return Origin(got["SIH_LOC_LAT0"], got["SIH_LOC_LON0"], got["SIH_LOC_H0"])


def truth_pose(msg: Any, origin: Origin) -> tuple[float, float, float, float]:
    """North, east, down (m, SIH's local frame) and heading (deg, 0..360, from north, clockwise)
    of a HIL_STATE_QUATERNION message (pymavlink)."""
    n, e, d = origin.ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
    w, x, y, z = msg.attitude_quaternion
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return n, e, d, math.degrees(yaw) % 360.0
