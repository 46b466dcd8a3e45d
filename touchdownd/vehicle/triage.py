"""What each inbound MAVLink frame is worth, decided before anything expensive is done with it.

The link's reader thread (``touchdownd.vehicle.signed_link.Link``) calls
``Triage.judge`` on every whole frame it reads (after the signature check,
when the link is signed). Pure apart from its own counters and buckets:
bytes and a time in, a verdict out; thread-confined (one reader thread).

Verdicts:

* ``COMMAND``: a COMMAND_LONG/COMMAND_INT for this system (target system 0
  or ours), CRC checked, decoded here into an ``IncomingCommand`` (whoever
  it is addressed to: the intake ignores what is not for our component, and
  counts it). It never goes to MAVSDK: the daemon's intake answers every
  command addressed to us, and MAVSDK answers none itself. Which lane it
  takes (urgent or not) is the intake's call (``CommandIntake.urgent``).
* ``NOT_OURS``: a command for another system: dropped (MAVSDK is no router).
* ``PASS``: anything else, to MAVSDK (which checks its CRC and parses it),
  unless it is a ``DUPLICATE``: more than ``BURST`` + ``RATE_HZ``/s frames of
  one message type from one sender. Telemetry repeats at 1-50 Hz; beyond
  that rate a sender is flooding, and the newest values win anyway (the
  parameter, mission, log and FTP protocols, which burst by design and never
  reach the daemon's Python handlers, get ``TRANSFER_FACTOR`` times the
  bucket: ``TRANSFER_TYPES``). A
  HEARTBEAT whose content changed (a new mode: the pilot's takeover) has a
  bucket of its own per content, so a flood of one heartbeat cannot crowd
  out a different one.
* ``MALFORMED``: no whole frame, or a command whose CRC is wrong.

Frame layout (MAVLink 2 / 1): STX, len, [incompat, compat,] seq, sysid,
compid, msgid (3 bytes / 1), payload (MAVLink 2 truncates trailing zero
bytes), CRC (2), [signature (13)].
"""

from __future__ import annotations

import struct
from collections.abc import Hashable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.generator.mavcrc import x25crc

from touchdownd.vehicle.port import IncomingCommand

STX_V1, STX_V2 = 0xFE, 0xFD
HEARTBEAT_ID, COMMAND_INT_ID, COMMAND_LONG_ID = 0, 75, 76
RATE_HZ = 200.0  # frames/s of one message type from one sender before they are duplicates
BURST = 50.0  # frames of one type from one sender passed at once (a burst after a link gap)
# transfer protocols burst by design (a parameter list, a mission, a log, FTP: MAVSDK's component
# metadata), and none reaches the daemon's Python handlers: their bucket is this many times larger
TRANSFER_TYPES = frozenset({22, 39, 44, 51, 73, 110, 118, 120, 130, 131, 322})
TRANSFER_FACTOR = 20.0
MAX_BUCKETS = 4096  # senders x types tracked; beyond, the table starts over (a flood of made-up ids)

COMMAND, NOT_OURS, PASS, DUPLICATE, MALFORMED = "command", "not_ours", "pass", "duplicate", "malformed"
# the command lanes a rank picks (``CommandIntake.rank`` answers with these; ``Link`` keeps the lanes)
URGENT, NORMAL, BULK = 0, 1, 2
# COMMAND_LONG: param1..7 (float), command (uint16), target_system, target_component, confirmation
_LONG = struct.Struct("<7fHBBB")
# COMMAND_INT: param1..4 (float), x, y (int32), z (float), command, target_system, target_component,
# frame, current, autocontinue
_INT = struct.Struct("<4fiifHBBBBB")
_CRC_EXTRA = {i: mavlink2.mavlink_map[i].crc_extra for i in (COMMAND_INT_ID, COMMAND_LONG_ID)}


def header(frame: bytes) -> tuple[int, int, int, bytes] | None:
    """(msgid, sysid, compid, payload) of one whole frame, or None if it is none."""
    n = len(frame)
    if n >= 12 and frame[0] == STX_V2:
        size = frame[1]
        if n < 10 + size + 2:
            return None
        return frame[7] | frame[8] << 8 | frame[9] << 16, frame[5], frame[6], frame[10 : 10 + size]
    if n >= 8 and frame[0] == STX_V1:
        size = frame[1]
        if n < 6 + size + 2:
            return None
        return frame[5], frame[3], frame[4], frame[6 : 6 + size]
    return None


def crc_ok(frame: bytes, msgid: int) -> bool:
    """The frame's CRC is right for ``msgid``'s definition (COMMAND_LONG/INT only)."""
    end = (10 if frame[0] == STX_V2 else 6) + frame[1]
    c = x25crc(frame[1:end])
    c.accumulate(bytes((_CRC_EXTRA[msgid],)))
    return int(c.crc) == (frame[end] | frame[end + 1] << 8)


def decode_command(msgid: int, sysid: int, compid: int, payload: bytes) -> tuple[IncomingCommand, int]:
    """(the command, its target system) from a COMMAND_LONG/INT payload (trailing zeros restored).

    COMMAND_INT's params are param1..4 and 0 for param5..7 (x, y, z are positions,
    never used by touchdownd): as MAVSDK's fields gave them."""
    if msgid == COMMAND_LONG_ID:
        p = payload.ljust(_LONG.size, b"\0")[: _LONG.size]
        *params, command, target_system, target_component, _ = _LONG.unpack(p)
        ps = tuple(float(v) for v in params)
    else:
        p = payload.ljust(_INT.size, b"\0")[: _INT.size]
        p1, p2, p3, p4, _, _, _, command, target_system, target_component, *_ = _INT.unpack(p)
        ps = (float(p1), float(p2), float(p3), float(p4), 0.0, 0.0, 0.0)
    return IncomingCommand(int(command), ps, sysid, compid, int(target_component)), int(target_system)


class Triage:
    """Per-frame verdicts for one link (see the module docstring). ``own_system``: our MAVLink
    system id (commands for another system are not ours). ``rate_hz``/``burst``: the duplicate
    bucket per sender and message type."""

    def __init__(self, own_system: int, rate_hz: float = RATE_HZ, burst: float = BURST) -> None:
        self.own_system = own_system
        self.rate_hz = rate_hz
        self.burst = burst
        self._buckets: dict[Hashable, tuple[float, float]] = {}  # key -> (tokens, time)

    def judge(self, frame: bytes, now: float) -> tuple[str, IncomingCommand | None]:
        """The verdict on one whole frame arriving at ``now`` (s, any monotonic clock)."""
        h = header(frame)
        if h is None:
            return MALFORMED, None
        msgid, sysid, compid, payload = h
        if msgid in (COMMAND_LONG_ID, COMMAND_INT_ID):
            if not crc_ok(frame, msgid):
                return MALFORMED, None
            ic, target_system = decode_command(msgid, sysid, compid, payload)
            if target_system not in (0, self.own_system):
                return NOT_OURS, None
            return COMMAND, ic
        key: Hashable = (sysid, compid, msgid, payload) if msgid == HEARTBEAT_ID else (sysid, compid, msgid)
        return (PASS if self._take(key, now) else DUPLICATE), None

    def _take(self, key: Hashable, now: float) -> bool:
        f = TRANSFER_FACTOR if key[2] in TRANSFER_TYPES else 1.0  # type: ignore[index]
        burst = self.burst * f
        tokens, t = self._buckets.get(key, (burst, now))
        tokens = min(burst, tokens + (now - t) * self.rate_hz * f)
        if len(self._buckets) >= MAX_BUCKETS and key not in self._buckets:
            self._buckets.clear()
        if tokens < 1.0:
            self._buckets[key] = (tokens, now)
            return False
        self._buckets[key] = (tokens - 1.0, now)
        return True
