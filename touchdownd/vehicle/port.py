"""The vehicle port: the few things the daemon asks of any vehicle.

MAVSDK (ArduPilot/PX4), and later the DJI PSDK shim, implement
``Vehicle``; the daemon never asks which one it has. Angles in degrees,
velocities in m/s in the heading frame (forward, right, up), yaw rate in
deg/s clockwise, times on the daemon's monotonic clock (s).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol


@dataclass(frozen=True)
class VehicleState:
    """Newest telemetry, with the arrival time of each part (-inf: never).

    ``t`` is the arrival of the newest attitude, ``heartbeat_t`` of the
    newest autopilot heartbeat (flight mode, armed) or mode report
    (CURRENT_MODE: the mode only; PX4's heartbeat is 1 Hz); ``gimbal_t`` of
    the gimbal attitude; ``zoom_t`` of a zoom report (NaN zoom: none).
    ``north_m``/``east_m``: local position (NED origin), for limits only.
    ``altitude_m``: above home. ``yaw_rate_deg_s``: body yaw rate.
    ``roll_deg``/``pitch_deg``: attitude (right wing down / nose up positive),
    from the same ATTITUDE as the heading.
    """

    t: float = -math.inf
    heartbeat_t: float = -math.inf
    flight_mode: str = ""
    armed: bool = False
    in_air: bool = False
    heading_deg: float = math.nan
    yaw_rate_deg_s: float = math.nan
    roll_deg: float = math.nan
    pitch_deg: float = math.nan
    altitude_m: float = math.nan
    height_agl_m: float = math.nan  # a downward rangefinder (DISTANCE_SENSOR), if fitted
    north_m: float = math.nan
    east_m: float = math.nan
    battery_pct: float = math.nan
    velocity_ned_m_s: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    gimbal_t: float = -math.inf
    gimbal_pan_deg: float = math.nan
    gimbal_tilt_deg: float = math.nan
    zoom_t: float = -math.inf
    zoom: float = math.nan
    autopilot: str = ""  # "ardupilot", "px4", or "" until the first heartbeat
    # the autopilot's newest refusal (COMMAND_ACK DENIED/UNSUPPORTED/FAILED) of a
    # DO_SET_MODE and of a NAV_LAND we sent: arrival times and the result's name
    mode_refused_t: float = -math.inf
    land_refused_t: float = -math.inf
    refusal: str = ""
    # PX4's landing target estimator (landing_target_estimator, fed by our LANDING_TARGETs): the
    # arrival of its newest LANDING_TARGET with a valid relative position (requested on demand)
    autopilot_target_t: float = -math.inf


@dataclass(frozen=True)
class RcSample:
    """One RC_CHANNELS from the autopilot, as it arrived (``touchdownd.daemon.rc_engage``).

    ``t``: arrival (s, daemon monotonic clock); ``pwm``: chan1_raw, chan2_raw, ... (µs; 0 or
    65535: no value); ``chancount``: the channels the receiver delivers (0: none);
    ``receiver_ok``: False when the autopilot's newest SYS_STATUS says its RC receiver is
    present but unhealthy (RC failsafe): the values are then not the pilot's.
    """

    t: float
    pwm: tuple[int, ...]
    chancount: int
    receiver_ok: bool = True


@dataclass(frozen=True)
class IncomingCommand:
    """A COMMAND_LONG/INT that reached touchdownd: ``target_component`` says
    whether it was for us (our component id), a broadcast (0) or another
    component of this system (never obeyed)."""

    command: int
    params: tuple[float, ...]
    source_system: int
    source_component: int
    target_component: int = 0


class Vehicle(Protocol):
    async def connect(self, timeout_s: float, modes: Mapping[str, str] | None = None) -> None: ...

    def on_command(
        self, handler: Callable[[IncomingCommand], None], rank: Callable[[int, int, int], int] | None = None
    ) -> None:
        """Every command for this system to ``handler`` (on the event loop); ``rank`` (pure, any
        thread: ``CommandIntake.rank``) weighs them for the link's lanes under a flood."""
        ...

    def overloaded(self, now: float) -> bool:
        """The link lost or shed inbound data within about a second of ``now`` (s, monotonic):
        a command may have been lost, so nothing may be flown on it."""
        ...

    def drain_reports(self) -> list[str]:
        """Reports since the last call (a receive task restarted), for STATUSTEXT and the flight log."""
        ...

    def state(self) -> VehicleState: ...

    def link_stats(self) -> dict[str, Any]: ...

    async def send_velocity(
        self, forward_m_s: float, right_m_s: float, up_m_s: float, yaw_rate_deg_s: float
    ) -> None: ...

    async def send_gimbal(self, target: object) -> None: ...

    async def send_zoom(self, zoom: float) -> None: ...

    async def set_mode(self, mode: str) -> None: ...

    async def land(self) -> None: ...

    async def release_gimbal(self) -> None: ...

    async def landing_target(self, capture_t: float, angle_x_rad: float, angle_y_rad: float) -> None:
        """One LANDING_TARGET (angle-only, MAV_FRAME_BODY_FRD) for ArduPilot's precision landing.

        ``capture_t``: the frame's capture time (s, daemon monotonic clock);
        ``angle_x_rad``: the target's angle to the right of the body's down
        axis, ``angle_y_rad``: behind it (rad, ArduPilot's convention).
        """
        ...

    async def param_int(self, name: str) -> int | None:
        """An integer parameter of the autopilot, or None when it does not answer (or has no such one)."""
        ...

    async def request_stream(self, name: str, hz: float) -> None:
        """Read message ``name`` (RC_CHANNELS, LANDING_TARGET) and ask the autopilot for it at ``hz``."""
        ...

    async def status_text(self, text: str, severity: int = 6) -> None: ...

    async def ack(self, cmd: IncomingCommand, result: int, reason: int = 0) -> None: ...

    async def close(self) -> None: ...


class BadConnectionUrl(ValueError):
    """A connection URL MAVSDK would not take, with what was expected."""


_NET = re.compile(r"^(udp|udpin|udpout|tcp|tcpin|tcpout)://(?P<host>[^:/]*):(?P<port>\d+)$")
_SERIAL = re.compile(r"^serial://(?P<dev>/[^:]+)(:(?P<baud>\d+))?$")


def check_connection_url(url: str) -> str:
    """Validate ``url`` as MAVSDK takes it; return it, or raise BadConnectionUrl.

    udp://HOST:PORT, udpin://HOST:PORT (listen), udpout://HOST:PORT (send),
    tcp/tcpin/tcpout://HOST:PORT, serial:///dev/NAME[:BAUD]. A serial device
    that does not exist is an error here (MAVSDK would fail at once anyway).
    """
    m = _NET.match(url)
    if m:
        port = int(m.group("port"))
        if not 1 <= port <= 65535:
            raise BadConnectionUrl(f"connection {url!r}: port {port} outside 1..65535")
        if m.group(1) in ("udpout", "tcpout", "tcp") and not m.group("host"):
            raise BadConnectionUrl(f"connection {url!r}: {m.group(1)}:// needs a host to send to")
        return url
    m = _SERIAL.match(url)
    if m:
        if not Path(m.group("dev")).exists():
            raise BadConnectionUrl(f"connection {url!r}: serial device {m.group('dev')} does not exist")
        return url
    raise BadConnectionUrl(
        f"connection {url!r}: expected udpin://HOST:PORT, udpout://HOST:PORT, udp://, tcp://, tcpin://, "
        "tcpout://HOST:PORT or serial:///dev/NAME:BAUD"
    )
