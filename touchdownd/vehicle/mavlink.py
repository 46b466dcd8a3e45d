"""Pure MAVLink encodings of the core's records: what goes on the wire.

No I/O here: each function turns a ``Command`` (or a request) into the field
dictionary of one MAVLink message, named as in common.xml, so the MAVSDK
adapter sends exactly this (through ``MavlinkDirect``) and the contract tests
check exactly this against a scripted peer. The one decoding here,
``gimbal_from_device_status``, is shared by the adapter and the SITL bridge.

Frames and signs
----------------
* Velocity: SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED (8): x
  forward, y right, z **down** (ArduPilot and PX4 rotate x/y by the heading
  only and keep z earth-down, which is the core's heading frame). So
  vx = forward, vy = right, vz = -up (m/s). The yaw rate is in rad/s,
  positive clockwise seen from above (NED), the core's sign.
* Gimbal: GIMBAL_MANAGER_SET_PITCHYAW (protocol v2), pitch/yaw in rad and
  rad/s, pitch negative down, yaw relative to the vehicle's nose (flags 0:
  "follow"), NaN for unused fields. ArduPilot takes either both angles or
  both rates, not one of each, so a mixed command is sent as rates, the angle
  axis closed on the reported attitude (``gimbal_rates``).
* PX4 has no handler for GIMBAL_MANAGER_SET_PITCHYAW: to PX4 the same
  request goes as GIMBAL_MANAGER_SET_ATTITUDE (``gimbal_manager_attitude``),
  after DO_GIMBAL_MANAGER_CONFIGURE has given touchdownd primary control
  (``gimbal_take_control``: PX4's manager ignores everyone else).
* DO_MOUNT_CONTROL fallback (mounts without the v2 protocol): angles in deg,
  MAV_MOUNT_MODE_MAVLINK_TARGETING; rates are integrated over one control
  period onto the reported attitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from touchdownd.geometry import wrap_deg
from touchdownd.records import GimbalControl, GimbalSetpoint

# common.xml ids and enums (kept here so tests and adapter agree on one source)
MAV_FRAME_BODY_NED = 8
# ignore x, y, z (1|2|4), ax, ay, az (64|128|256) and yaw (1024): velocity + yaw rate
VELOCITY_YAWRATE_TYPE_MASK = 0x5C7
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_MOUNT_CONTROL = 205
MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE = 1001
MAV_CMD_NAV_LAND = 21
MAV_CMD_USER_1 = 31010
MAV_CMD_SET_CAMERA_ZOOM = 531
MAV_CMD_SET_MESSAGE_INTERVAL = 511
ZOOM_TYPE_RANGE = 2
MAV_MOUNT_MODE_MAVLINK_TARGETING = 2
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_RESULT_IN_PROGRESS = 5
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_COMP_ID_ONBOARD_COMPUTER = 191
GIMBAL_DEVICE_FLAGS_YAW_LOCK = 16
GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME = 32
GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME = 64
STATUSTEXT_MAX = 50  # STATUSTEXT.text length; longer texts are split by the sender

# ArduPilot Copter HEARTBEAT.custom_mode
ARDUPILOT_COPTER_MODES: dict[int, str] = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    14: "FLIP",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    19: "AVOID_ADSB",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    22: "FLOWHOLD",
    23: "FOLLOW",
    24: "ZIGZAG",
    25: "SYSTEMID",
    26: "AUTOROTATE",
    27: "AUTO_RTL",
    28: "TURTLE",
}
ARDUPILOT_MODE_IDS = {v: k for k, v in ARDUPILOT_COPTER_MODES.items()}

# PX4 custom_mode = main_mode << 16 | sub_mode << 24 (px4_custom_mode.h)
PX4_MODES: dict[tuple[int, int], str] = {
    (1, 0): "MANUAL",
    (2, 0): "ALTCTL",
    (3, 0): "POSCTL",
    (4, 2): "TAKEOFF",
    (4, 3): "HOLD",  # auto loiter
    (4, 4): "MISSION",
    (4, 5): "RTL",
    (4, 6): "LAND",
    (4, 9): "PRECLAND",  # precision landing (navigator's precland, on landing_target_estimator's target)
    (6, 0): "OFFBOARD",
    (7, 0): "STABILIZED",
}
PX4_MODE_IDS = {v: k for k, v in PX4_MODES.items()}


class UnknownMode(ValueError):
    """A flight-mode name this autopilot does not have."""


# the same role under the other autopilot's name, for the error message
_COUNTERPART = {"LOITER": "HOLD", "HOLD": "LOITER", "GUIDED": "OFFBOARD", "OFFBOARD": "GUIDED"}


def check_mode(autopilot: int, mode: str, key: str = "mode") -> None:
    """Raise UnknownMode naming ``key`` if ``autopilot`` (MAV_AUTOPILOT) has no mode ``mode``."""
    px4 = autopilot == MAV_AUTOPILOT_PX4
    names = PX4_MODE_IDS if px4 else ARDUPILOT_MODE_IDS
    if mode in names:
        return
    who = "PX4" if px4 else "ArduPilot Copter"
    hint = ""
    other = _COUNTERPART.get(mode)
    if other in names:
        hint = f" (its counterpart on {who} is {other})"
    raise UnknownMode(f"{key} = {mode!r}: {who} has no such mode{hint}; expected one of {', '.join(names)}")


def mode_name(autopilot: int, custom_mode: int) -> str:
    """HEARTBEAT.custom_mode of ``autopilot`` (MAV_AUTOPILOT) -> mode name."""
    if autopilot == MAV_AUTOPILOT_PX4:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        return PX4_MODES.get((main, sub), PX4_MODES.get((main, 0), f"PX4_{main}_{sub}"))
    return ARDUPILOT_COPTER_MODES.get(custom_mode, f"MODE_{custom_mode}")


def set_mode(autopilot: int, mode: str, armed: bool, target_system: int, target_component: int = 1) -> dict[str, Any]:
    """COMMAND_LONG MAV_CMD_DO_SET_MODE for ``mode`` (a name of ``mode_name``)."""
    check_mode(autopilot, mode)
    if autopilot == MAV_AUTOPILOT_PX4:
        main, sub = PX4_MODE_IDS[mode]
        p2, p3 = float(main), float(sub)
    else:
        p2, p3 = float(ARDUPILOT_MODE_IDS[mode]), 0.0
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return command_long(target_system, target_component, MAV_CMD_DO_SET_MODE, float(flags), p2, p3)


def command_long(target_system: int, target_component: int, command: int, *params: float) -> dict[str, Any]:
    """COMMAND_LONG fields; missing params are 0."""
    p = [*params, *([0.0] * (7 - len(params)))]
    out: dict[str, Any] = {
        "target_system": target_system,
        "target_component": target_component,
        "command": command,
        "confirmation": 0,
    }
    out.update({f"param{i + 1}": float(v) for i, v in enumerate(p)})
    return out


def velocity_fields(
    forward_m_s: float,
    right_m_s: float,
    up_m_s: float,
    yaw_rate_deg_s: float,
    target_system: int,
    time_boot_ms: int = 0,
) -> dict[str, Any]:
    """SET_POSITION_TARGET_LOCAL_NED fields for one velocity + yaw-rate setpoint."""
    for name, v in (("forward", forward_m_s), ("right", right_m_s), ("up", up_m_s), ("yaw rate", yaw_rate_deg_s)):
        if not math.isfinite(v):
            raise ValueError(f"velocity setpoint {name} = {v!r}: expected a finite number")
    return {
        "time_boot_ms": int(time_boot_ms) & 0xFFFFFFFF,
        "target_system": target_system,
        "target_component": 1,
        "coordinate_frame": MAV_FRAME_BODY_NED,
        "type_mask": VELOCITY_YAWRATE_TYPE_MASK,
        "x": 0.0,
        "y": 0.0,
        "z": 0.0,
        "vx": float(forward_m_s),
        "vy": float(right_m_s),
        "vz": float(-up_m_s),
        "afx": 0.0,
        "afy": 0.0,
        "afz": 0.0,
        "yaw": 0.0,
        "yaw_rate": math.radians(yaw_rate_deg_s),
    }


@dataclass(frozen=True)
class GimbalTarget:
    """One gimbal request in a single control form (what ArduPilot accepts).

    ``angles`` True: (pitch_deg, yaw_deg) are angles; else rates in deg/s.
    Pitch negative down, yaw clockwise from the nose.
    """

    angles: bool
    pitch: float
    yaw: float


def gimbal_target(
    pan: GimbalSetpoint | None,
    tilt: GimbalSetpoint | None,
    current_pan_deg: float,
    current_tilt_deg: float,
    angle_gain_per_s: float = 4.0,
    max_rate_deg_s: float = 60.0,
) -> GimbalTarget | None:
    """Merge the two axes of a Command into one form (None: leave the gimbal).

    Both angles -> angles; both rates -> rates. A mixed pair becomes rates,
    with the angle axis steered by ``angle_gain_per_s`` x its error from the
    reported attitude. An axis left None holds: angle = current, rate = 0.
    """
    if pan is None and tilt is None:
        return None
    kinds = {sp.control for sp in (pan, tilt) if sp is not None}
    if kinds == {GimbalControl.ANGLE}:
        return GimbalTarget(
            True,
            tilt.value if tilt is not None else current_tilt_deg,
            pan.value if pan is not None else current_pan_deg,
        )

    def rate(sp: GimbalSetpoint | None, current: float) -> float:
        if sp is None:
            return 0.0
        if sp.control is GimbalControl.RATE:
            return sp.value
        r = angle_gain_per_s * (sp.value - current)
        return max(-max_rate_deg_s, min(max_rate_deg_s, r))

    return GimbalTarget(False, rate(tilt, current_tilt_deg), rate(pan, current_pan_deg))


def gimbal_manager_pitchyaw(target: GimbalTarget, target_system: int, target_component: int = 1) -> dict[str, Any]:
    """GIMBAL_MANAGER_SET_PITCHYAW fields (rad, rad/s; NaN = unused)."""
    nan = float("nan")
    if target.angles:
        pitch, yaw, pr, yr = math.radians(target.pitch), math.radians(target.yaw), nan, nan
    else:
        pitch, yaw, pr, yr = nan, nan, math.radians(target.pitch), math.radians(target.yaw)
    return {
        "target_system": target_system,
        "target_component": target_component,
        "flags": 0,  # yaw relative to the vehicle (follow), no lock
        "gimbal_device_id": 0,  # primary gimbal
        "pitch": pitch,
        "yaw": yaw,
        "pitch_rate": pr,
        "yaw_rate": yr,
    }


GIMBAL_MANAGER_FLAGS_ROLL_LOCK = 4
GIMBAL_MANAGER_FLAGS_PITCH_LOCK = 8


def gimbal_manager_attitude(target: GimbalTarget, target_system: int, target_component: int = 1) -> dict[str, Any]:
    """GIMBAL_MANAGER_SET_ATTITUDE fields: what PX4's gimbal manager reads (it has no handler for
    GIMBAL_MANAGER_SET_PITCHYAW: PX4 main 2026-06, mavlink_receiver.cpp). Angles: the quaternion of
    (roll 0, pitch, yaw), pitch against the horizon (ROLL_LOCK | PITCH_LOCK), yaw relative to the
    vehicle's nose (no YAW_LOCK: follow); angular velocities NaN. Rates: a NaN quaternion and the
    rates (rad/s) about the gimbal's y (pitch) and z (yaw) axes, roll rate 0."""
    nan = float("nan")
    flags = GIMBAL_MANAGER_FLAGS_ROLL_LOCK | GIMBAL_MANAGER_FLAGS_PITCH_LOCK
    if target.angles:
        q, rates = quaternion_from_euler_deg(0.0, target.pitch, target.yaw), (nan, nan, nan)
    else:
        q, rates = [nan] * 4, (0.0, math.radians(target.pitch), math.radians(target.yaw))
    return {
        "target_system": target_system,
        "target_component": target_component,
        "flags": flags,
        "gimbal_device_id": 0,  # primary gimbal
        "q": q,
        "angular_velocity_x": rates[0],
        "angular_velocity_y": rates[1],
        "angular_velocity_z": rates[2],
    }


def gimbal_take_control(own_system: int, own_component: int, target_system: int, target_component: int = 1) -> dict:
    """COMMAND_LONG MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: primary control to (``own_system``,
    ``own_component``), secondary unchanged (-1), gimbal device 0 (all/primary)."""
    return command_long(
        target_system,
        target_component,
        MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
        float(own_system),
        float(own_component),
        -1.0,
        -1.0,
        0.0,
        0.0,
        0.0,
    )


def mount_control(
    target: GimbalTarget,
    current_pan_deg: float,
    current_tilt_deg: float,
    period_s: float,
    target_system: int,
    target_component: int = 1,
) -> dict[str, Any]:
    """MAV_CMD_DO_MOUNT_CONTROL (angles only, deg): rates integrated over ``period_s``."""
    if target.angles:
        pitch, yaw = target.pitch, target.yaw
    else:
        pitch, yaw = current_tilt_deg + target.pitch * period_s, current_pan_deg + target.yaw * period_s
    return command_long(
        target_system,
        target_component,
        MAV_CMD_DO_MOUNT_CONTROL,
        pitch,
        0.0,
        yaw,
        0.0,
        0.0,
        0.0,
        float(MAV_MOUNT_MODE_MAVLINK_TARGETING),
    )


def zoom_percent(zoom: float, zoom_min: float, zoom_max: float) -> float:
    """Zoom factor -> MAV_CMD_SET_CAMERA_ZOOM range percent, linear in the factor.

    The protocol leaves the mapping to the camera; linear is what servo/PWM
    and most MAVLink camera managers implement (configurable per camera later
    if a camera needs it).
    """
    if zoom_max <= zoom_min:
        return 0.0
    z = min(max(zoom, zoom_min), zoom_max)
    return 100.0 * (z - zoom_min) / (zoom_max - zoom_min)


def camera_zoom(zoom: float, zoom_min: float, zoom_max: float, target_system: int, target_component: int = 1) -> dict:
    """COMMAND_LONG MAV_CMD_SET_CAMERA_ZOOM, ZOOM_TYPE_RANGE."""
    pct = zoom_percent(zoom, zoom_min, zoom_max)
    return command_long(target_system, target_component, MAV_CMD_SET_CAMERA_ZOOM, float(ZOOM_TYPE_RANGE), pct)


def landing_target(capture_t: float, angle_x_rad: float, angle_y_rad: float) -> dict[str, Any]:
    """LANDING_TARGET fields: angle-only (position_valid 0), MAV_FRAME_BODY_FRD (12), distance 0 (unknown).

    ``time_usec`` = ``capture_t`` (s, the daemon's monotonic clock: CLOCK_MONOTONIC,
    the companion computer's time since boot) in microseconds; ArduPilot maps it
    onto its own clock by its jitter correction (``touchdownd.precland``).
    ``target_num`` 0, ``type`` 2 (LANDING_TARGET_TYPE_VISION_FIDUCIAL), size
    unknown (0), q the identity. LANDING_TARGET has no target fields (it is
    broadcast); the frame's header names the autopilot (1/1).
    """
    return {
        "time_usec": max(0, int(round(capture_t * 1e6))),
        "target_num": 0,
        "frame": 12,
        "angle_x": float(angle_x_rad),
        "angle_y": float(angle_y_rad),
        "distance": 0.0,
        "size_x": 0.0,
        "size_y": 0.0,
        "x": 0.0,
        "y": 0.0,
        "z": 0.0,
        "q": [1.0, 0.0, 0.0, 0.0],
        "type": 2,
        "position_valid": 0,
    }


def command_ack(command: int, result: int, target_system: int, target_component: int, reason: int = 0) -> dict:
    """COMMAND_ACK fields (``result_param2`` carries our numeric reason code)."""
    return {
        "command": command,
        "result": result,
        "progress": 0 if result != MAV_RESULT_IN_PROGRESS else 255,
        "result_param2": reason,
        "target_system": target_system,
        "target_component": target_component,
    }


def split_statustext(text: str) -> list[str]:
    """STATUSTEXT carries 50 characters: longer texts go as several chunks.

    A chunk shorter than 50 characters ends the text (the receiver sees its
    NUL); a text whose length is a multiple of 50 gets an empty last chunk.
    """
    text = text.encode("ascii", "replace").decode("ascii")
    chunks = [text[i : i + STATUSTEXT_MAX] for i in range(0, max(len(text), 1), STATUSTEXT_MAX)]
    if len(chunks) > 1 and len(chunks[-1]) == STATUSTEXT_MAX:
        chunks.append("")
    return chunks


def statustexts(text: str, severity: int, text_id: int) -> list[dict[str, Any]]:
    """STATUSTEXT fields for ``text``: one message with id 0 if it fits, else
    chunks sharing ``text_id`` (1..65535) with chunk_seq 0, 1, ... (MAVLink 2
    reassembly, as QGroundControl and Mission Planner do it)."""
    chunks = split_statustext(text)
    mid = 0 if len(chunks) == 1 else text_id
    return [{"severity": severity, "text": c, "id": mid, "chunk_seq": k} for k, c in enumerate(chunks)]


class StatusTextAssembler:
    """Reassembles chunked STATUSTEXTs (MAVLink 2 ``id``/``chunk_seq``), as a ground station does.

    ``add(source, text, text_id)`` returns the whole text once it is complete
    (at once for ``id`` 0; at the first chunk shorter than 50 characters
    otherwise), else None. ``source``: any hashable naming the sender.
    """

    def __init__(self) -> None:
        self._parts: dict[tuple[Any, int], list[str]] = {}

    def add(self, source: Any, text: str, text_id: int) -> str | None:
        if text_id == 0:
            return text
        chunks = self._parts.setdefault((source, text_id), [])
        chunks.append(text)
        if len(text) < STATUSTEXT_MAX:
            del self._parts[(source, text_id)]
            return "".join(chunks)
        return None


QUATERNION_MIN_NORM = 0.5  # a received attitude quaternion further than this from unit norm is no attitude
QUATERNION_MAX_NORM = 1.5


def _real(v: Any) -> bool:
    """A JSON number (int or float, not bool)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def quaternion_from_euler_deg(roll_deg: float, pitch_deg: float, yaw_deg: float) -> list[float]:
    """The Hamilton quaternion [w, x, y, z] of (roll, pitch, yaw) in deg (FRD/NED, MAVLink)."""
    r, p, y = (math.radians(a) / 2 for a in (roll_deg, pitch_deg, yaw_deg))
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def quaternion_to_euler_deg(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in deg from a Hamilton quaternion (FRD/NED, MAVLink)."""
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


def camera_pan_deg(w: float, x: float, y: float, z: float) -> float:
    """The pan (deg, the frame the quaternion is in) of a camera at attitude ``q``, well defined
    looking straight down too.

    The Euler yaw is not: at pitch -90 deg only yaw - roll is, and a servo mount commanded to the
    nadir reports yaw 0 or 180 from one message to the next (ArduPilot SITL does), which turns
    the image half round for anything that predicts it from the pan. For a pan/tilt camera the
    horizontal parts of its optical axis (cos tilt) and of its image-up axis (-sin tilt) both
    point along the pan, and their sum never vanishes for tilts from -90 to +30 deg: the pan is
    its heading."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < QUATERNION_MIN_NORM:
        raise ValueError(f"quaternion {[w, x, y, z]!r}: norm {n:g}, expected a rotation (norm 1)")
    w, x, y, z = w / n, x / n, y / n, z / n
    # the rotation's first column (camera forward) and its third column negated (camera up), x/y rows
    fx, fy = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z)
    ux, uy = -2 * (x * z + w * y), -2 * (y * z - w * x)
    return math.degrees(math.atan2(fy + uy, fx + ux))


def gimbal_from_device_status(fields: dict[str, Any], heading_deg: float) -> tuple[float, float] | None:
    """GIMBAL_DEVICE_ATTITUDE_STATUS -> (pan relative to the nose, tilt) in deg, or None.

    None for anything that is not an attitude: a ``q`` that is not four finite
    numbers, or whose norm is not within ``QUATERNION_MIN_NORM``..``QUATERNION_MAX_NORM``
    of 1 (gimbals send all zeros while they initialise; NaN means "unknown"),
    ``flags`` not a uint16, or earth-frame yaw with the heading unknown. A near-unit
    quaternion is normalised (float32 round-off)."""
    q = fields.get("q")
    if not isinstance(q, list) or len(q) != 4 or not all(_real(v) for v in q):
        return None
    if not all(math.isfinite(v) for v in q):
        return None
    n = math.sqrt(sum(float(v) * float(v) for v in q))
    if not QUATERNION_MIN_NORM <= n <= QUATERNION_MAX_NORM:
        return None
    q = [float(v) / n for v in q]
    flags = fields.get("flags", 0)
    if not _real(flags) or flags != int(flags) or not 0 <= flags <= 0xFFFF:
        return None
    flags = int(flags)
    _, pitch, _ = quaternion_to_euler_deg(*q)
    yaw = camera_pan_deg(*q)
    earth = bool(flags & GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME) or (
        not flags & (GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME | GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME)
        and bool(flags & GIMBAL_DEVICE_FLAGS_YAW_LOCK)
    )
    if earth:
        if not math.isfinite(heading_deg):
            return None
        yaw -= heading_deg
    return wrap_deg(yaw), pitch
