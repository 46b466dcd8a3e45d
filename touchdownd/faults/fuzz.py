"""Fuzz generators for the fault campaign (``touchdownd bench faults``).

Three kinds, each driven by a ``numpy.random.Generator`` (same seed, same
inputs):

* **MAVLink** (``MavlinkFuzzer``): whole frames ready for the wire.
  Valid-looking messages of the types the daemon reads (HEARTBEAT, ATTITUDE,
  positions, SYS_STATUS, gimbal and camera reports, COMMAND_ACK...) with
  random field values (NaN, +-inf, float32 extremes, integer extremes),
  from the autopilot's own ids and from others; COMMAND_LONG/COMMAND_INT
  addressed to touchdownd (component 191) with random commands and params,
  broadcast (component 0 / system 0) or to other components; payloads
  mutated byte-wise with the CRC recomputed (so the parser accepts them);
  truncated frames; garbage bytes; a few messages of random other types.
  No frame from an allowed system addressed to touchdownd is a valid engage
  or an abort: anything that engages during a fuzz row is a defect.
* **Status socket** (``socket_request``): request lines: random JSON,
  deep nesting, over-long lines, bad UTF-8, NUL and control bytes, wrong
  types, and partial lines (no newline). Never a valid engage.
* **Configuration** (``mutate_config``): the merged packaged ``default.yaml``
  mapping with keys deleted, renamed or added, values replaced by other
  types, non-finite or huge numbers, swapped pairs; ``check_config`` says
  whether it loaded, raised ``ConfigError`` (both fine) or raised anything
  else (a crash).

Units: bytes, counts; no clocks here (pacing is the caller's).
"""

from __future__ import annotations

import copy
import math
import os
import struct
import tempfile
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

NAV_LAND, USER_1, DO_SET_MODE = 21, 31010, 176
TOUCHDOWND = 191
ALLOWED = 255  # daemon.allowed_systems' default

# the types MavsdkVehicle subscribes to (touchdownd.vehicle.mavsdk_vehicle.STREAMS)
READ_TYPES: tuple[str, ...] = (
    "HEARTBEAT",
    "ATTITUDE",
    "GLOBAL_POSITION_INT",
    "LOCAL_POSITION_NED",
    "EXTENDED_SYS_STATE",
    "SYS_STATUS",
    "GIMBAL_DEVICE_ATTITUDE_STATUS",
    "MOUNT_ORIENTATION",
    "CAMERA_SETTINGS",
    "DISTANCE_SENSOR",
    "COMMAND_ACK",
)
# (system, component) a fuzzed telemetry message claims: mostly the autopilot
# (whose messages the daemon believes), then a gimbal, a camera, another
# component of the vehicle, another vehicle, a ground station, ourselves
TELEMETRY_SOURCES: tuple[tuple[int, int], ...] = ((1, 1), (1, 154), (1, 100), (1, 2), (2, 1), (255, 190), (1, 191))
TELEMETRY_SOURCE_P = (0.55, 0.1, 0.08, 0.07, 0.08, 0.07, 0.05)

FLOAT32_MAX = 3.4028234663852886e38
SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, FLOAT32_MAX, -FLOAT32_MAX, 1e-45, 1.0, -1.0, 1e30, -1e30)
INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}


def _classes() -> dict[str, Any]:
    return {cls.msgname: cls for cls in mavlink2.mavlink_map.values()}


MESSAGE_CLASSES = _classes()
# random "other" types: everything but the big/odd transport ones (the point
# is the daemon's readers, not MAVSDK's FTP or mission engines)
OTHER_TYPES: tuple[str, ...] = tuple(
    sorted(
        n
        for n in MESSAGE_CLASSES
        if n not in READ_TYPES and not n.startswith(("FILE_TRANSFER", "MISSION", "LOG_", "PARAM", "SERIAL", "V2_EXT"))
    )
)


# ---------------------------------------------------------------------- values
def fuzz_float(rng: np.random.Generator, double: bool = False) -> float:
    """A float for a MAVLink field: special values 40 %, wide magnitudes 30 %, plausible 30 %."""
    u = rng.random()
    if u < 0.4:
        v = SPECIAL_FLOATS[int(rng.integers(len(SPECIAL_FLOATS)))]
        if double and rng.random() < 0.3 and math.isfinite(v) and abs(v) > 1e29:
            v = math.copysign(1e300, v)
        return v
    if u < 0.7:
        mag = 10.0 ** rng.uniform(-8, 38 if not double else 300)
        return float(min(mag, FLOAT32_MAX) if not double else mag) * (1 if rng.random() < 0.5 else -1)
    return float(rng.uniform(-1000.0, 1000.0))


def fuzz_int(rng: np.random.Generator, ctype: str) -> int:
    """An integer in ``ctype``'s range: its extremes and small values 50 %, uniform 50 %."""
    lo, hi = INT_RANGES[ctype]
    if rng.random() < 0.5:
        pool = [lo, hi, 0, 1, 2, hi - 1] + ([-1] if lo < 0 else [])
        return int(pool[int(rng.integers(len(pool)))])
    return int(rng.integers(lo, hi, endpoint=True, dtype=np.uint64 if ctype == "uint64_t" else np.int64))


def fuzz_chars(rng: np.random.Generator, n: int) -> bytes:
    """``n`` bytes or fewer for a char[n] field: text, binary, empty or full."""
    k = int(rng.integers(0, n + 1))
    if rng.random() < 0.5:
        return bytes(rng.integers(32, 127, k, dtype=np.uint8))
    return bytes(rng.integers(0, 256, k, dtype=np.uint8))


def _field(rng: np.random.Generator, ctype: str, length: int) -> Any:
    def one() -> Any:
        if ctype == "float":
            return fuzz_float(rng)
        if ctype == "double":
            return fuzz_float(rng, double=True)
        return fuzz_int(rng, ctype)

    if ctype == "char":
        return fuzz_chars(rng, max(1, length))
    if length:
        return [one() for _ in range(length)]
    return one()


# ---------------------------------------------------------------------- frames
def _mav(system: int, component: int, seq: int = 0) -> Any:
    mav = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.seq = seq % 256
    return mav


def pack(msg: Any, system: int, component: int, seq: int = 0) -> bytes:
    """One MAVLink 2 frame of ``msg`` from (``system``, ``component``)."""
    return bytes(msg.pack(_mav(system, component, seq)))


def _fields(cls: Any) -> list[tuple[str, str, int]]:
    """(name, C type, array length or 0) of each field in constructor order.

    pymavlink lists ``fieldtypes`` in that order but ``array_lengths`` in wire order.
    """
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return [(n, t, lengths[n]) for n, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)]


def random_message(rng: np.random.Generator, name: str) -> Any:
    """A message of type ``name`` with every field random (see ``fuzz_float``/``fuzz_int``)."""
    cls = MESSAGE_CLASSES[name]
    return cls(*[_field(rng, t, n) for _, t, n in _fields(cls)])


def plausible_message(rng: np.random.Generator, name: str) -> Any:
    """A message of type ``name`` as a flying Copter would send it, with one field made random."""
    m = mavlink2
    mode = int(rng.choice([0, 3, 4, 5, 6, 9, 17, 16, 2, 99, 2**31]))
    base = {
        "HEARTBEAT": lambda: m.MAVLink_heartbeat_message(2, 3, 129, mode, 4, 3),
        "ATTITUDE": lambda: m.MAVLink_attitude_message(1000, 0.01, -0.02, 0.5, 0.0, 0.0, 0.1),
        "GLOBAL_POSITION_INT": lambda: m.MAVLink_global_position_int_message(0, 0, 0, 15000, 15000, 0, 0, 0, 0),
        "LOCAL_POSITION_NED": lambda: m.MAVLink_local_position_ned_message(0, 0.0, 0.0, -15.0, 0.0, 0.0, 0.0),
        "EXTENDED_SYS_STATE": lambda: m.MAVLink_extended_sys_state_message(0, 2),
        "SYS_STATUS": lambda: m.MAVLink_sys_status_message(0, 0, 0, 500, 12000, 0, 80, 0, 0, 0, 0, 0, 0),
        "GIMBAL_DEVICE_ATTITUDE_STATUS": lambda: m.MAVLink_gimbal_device_attitude_status_message(
            0, 0, 0, 44, [0.92, 0.0, -0.38, 0.0], 0.0, 0.0, 0.0, 0, math.nan, math.nan, 0
        ),
        "MOUNT_ORIENTATION": lambda: m.MAVLink_mount_orientation_message(0, 0.0, -45.0, 10.0, 10.0),
        "CAMERA_SETTINGS": lambda: m.MAVLink_camera_settings_message(0, 0, 25.0, math.nan),
        "DISTANCE_SENSOR": lambda: m.MAVLink_distance_sensor_message(0, 10, 4000, 1500, 0, 0, 25, 0),
        "COMMAND_ACK": lambda: m.MAVLink_command_ack_message(
            int(rng.choice([176, 21, 511, 31010])), int(rng.integers(0, 7)), 0, 0, 1, TOUCHDOWND
        ),
    }[name]
    msg = base()
    fields = _fields(MESSAGE_CLASSES[name])
    field_name, ctype, length = fields[int(rng.integers(len(fields)))]
    setattr(msg, field_name, _field(rng, ctype, length))
    return msg


def _crc(frame: bytes, crc_extra: int) -> bytes:
    c = mavlink2.x25crc(frame[1:])
    c.accumulate(bytes([crc_extra]))
    return struct.pack("<H", c.crc)


def mutate_payload(rng: np.random.Generator, frame: bytes) -> bytes:
    """Flip/replace payload bytes (and maybe shorten the payload) of a MAVLink 2 frame, CRC recomputed.

    The parser accepts the result: random bit patterns (NaN payloads,
    denormals, absurd enums) reach the reader; a shortened payload is a
    legal MAVLink 2 truncation (missing bytes read as zeros).
    """
    if len(frame) < 12 or frame[0] != 0xFD:
        return frame
    n = frame[1]
    header, payload = bytearray(frame[:10]), bytearray(frame[10 : 10 + n])
    msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    cls = mavlink2.mavlink_map.get(msgid)
    if cls is None or not payload:
        return frame
    for _ in range(int(rng.integers(1, 5))):
        i = int(rng.integers(len(payload)))
        payload[i] = int(rng.integers(256)) if rng.random() < 0.7 else payload[i] ^ (1 << int(rng.integers(8)))
    if rng.random() < 0.25:
        payload = payload[: int(rng.integers(1, len(payload) + 1))]
    header[1] = len(payload)
    body = bytes(header) + bytes(payload)
    return body + _crc(body, cls.crc_extra)


def garbage(rng: np.random.Generator) -> bytes:
    """Bytes that are not a frame: random, or starting like one (0xFD/0xFE, a length) and then wrong."""
    k = int(rng.integers(1, 300))
    raw = bytes(rng.integers(0, 256, k, dtype=np.uint8))
    u = rng.random()
    if u < 0.3:
        return b"\xfd" + raw  # a v2 start byte then noise (declared length from the noise)
    if u < 0.45:
        return b"\xfe" + raw  # v1
    if u < 0.55:
        return b"\xfd\xff\x00\x00\x00\x01\x01" + raw[:20]  # declares 255 bytes, gives far fewer
    return raw


def truncate(rng: np.random.Generator, frame: bytes) -> bytes:
    """A frame cut short (no CRC fix): the parser must resynchronise on later frames."""
    return frame[: int(rng.integers(1, max(2, len(frame))))]


# ---------------------------------------------------------------------- commands
@dataclass(frozen=True)
class Fuzzed:
    """One fuzz datagram: ``data`` for the wire, ``kind`` of generator, and for commands
    whether it comes from a disallowed system or is not addressed to touchdownd."""

    data: bytes
    kind: str
    disallowed_or_broadcast: bool = False


def _params(rng: np.random.Generator) -> list[float]:
    return [fuzz_float(rng) if rng.random() < 0.7 else float(rng.integers(-3, 10)) for _ in range(7)]


def fuzz_command(rng: np.random.Generator, seq: int = 0) -> Fuzzed:
    """A COMMAND_LONG or COMMAND_INT that must not engage (or abort) touchdownd.

    From a disallowed system (any target), or broadcast / to another
    component or system from anyone, or from the allowed system (255) to
    touchdownd but with a command or pad number that is invalid.
    """
    u = rng.random()
    command = int(rng.choice([NAV_LAND, NAV_LAND, USER_1, DO_SET_MODE, 400, 22, 0, 65535, int(rng.integers(65536))]))
    params = _params(rng)
    if u < 0.45:  # a stranger, to us or anywhere
        src = int(rng.choice([42, 1, 2, 254, 0, 191, int(rng.integers(0, 255))]))
        ts = int(rng.choice([1, 1, 0, 2, int(rng.integers(256))]))
        tc = int(rng.choice([TOUCHDOWND, TOUCHDOWND, 0, 1, 190, int(rng.integers(256))]))
        kind, bad = "command_disallowed", True
    elif u < 0.8:  # anyone (the allowed station too), not addressed to touchdownd
        src = int(rng.choice([ALLOWED, ALLOWED, 42, int(rng.integers(0, 256))]))
        ts = int(rng.choice([1, 0, 2]))
        tc = int(rng.choice([0, 0, 1, 190, 154, int(rng.integers(192, 256))]))
        kind, bad = "command_not_ours", True
    else:  # the allowed station to touchdownd: no abort, no valid engage
        src, ts, tc = ALLOWED, int(rng.choice([1, 0])), TOUCHDOWND
        if command == USER_1:
            command = int(rng.choice([31011, 31012, 31000, 0]))
        if command == NAV_LAND:
            p3 = params[2]
            if math.isfinite(p3) and p3 == int(p3) and 0 <= p3 <= 3:
                params[2] = float(rng.choice([4.0, -1.0, 0.5, math.nan, math.inf, 1e30]))
        kind, bad = "command_allowed_invalid", False
    src_comp = int(rng.choice([190, 0, 1, 191, int(rng.integers(256))]))
    if rng.random() < 0.7:
        msg = mavlink2.MAVLink_command_long_message(ts, tc, command, int(rng.integers(256)), *params)
    else:
        x, y = (fuzz_int(rng, "int32_t") for _ in range(2))
        frame = int(rng.choice([0, 3, 6, int(rng.integers(256))]))
        msg = mavlink2.MAVLink_command_int_message(
            ts, tc, frame, command, 0, int(rng.integers(2)), *params[:4], x, y, params[6]
        )
    return Fuzzed(pack(msg, src, src_comp, seq), kind, bad)


class MavlinkFuzzer:
    """Seeded stream of MAVLink fuzz datagrams (see the module docstring).

    ``telemetry``: include messages of the read types from the autopilot's
    own ids (1, 1), which the daemon believes: they may legitimately end an
    engagement (a heartbeat in LOITER is a pilot's mode change).
    """

    KINDS = ("telemetry_random", "telemetry_plausible", "mutated", "command", "garbage", "truncated", "other_type")

    def __init__(self, rng: np.random.Generator, telemetry: bool = True) -> None:
        self.rng = rng
        self.telemetry = telemetry
        self.seq = 0
        self.counts: dict[str, int] = {}

    def _source(self) -> tuple[int, int]:
        i = int(self.rng.choice(len(TELEMETRY_SOURCES), p=TELEMETRY_SOURCE_P))
        src = TELEMETRY_SOURCES[i]
        if not self.telemetry and src == (1, 1):
            return (1, 154) if self.rng.random() < 0.5 else (2, 1)
        return src

    def _telemetry(self, plausible: bool) -> bytes:
        name = READ_TYPES[int(self.rng.integers(len(READ_TYPES)))]
        msg = plausible_message(self.rng, name) if plausible else random_message(self.rng, name)
        return pack(msg, *self._source(), self.seq)

    def next(self) -> Fuzzed:
        """The next datagram (``kind`` one of ``KINDS``, counted in ``counts``)."""
        self.seq += 1
        rng = self.rng
        kind = str(rng.choice(self.KINDS, p=(0.22, 0.2, 0.14, 0.22, 0.08, 0.08, 0.06)))
        try:
            if kind == "telemetry_random":
                out = Fuzzed(self._telemetry(False), kind)
            elif kind == "telemetry_plausible":
                out = Fuzzed(self._telemetry(True), kind)
            elif kind == "mutated":
                out = Fuzzed(mutate_payload(rng, self._telemetry(bool(rng.random() < 0.5))), kind)
            elif kind == "command":
                out = fuzz_command(rng, self.seq)
            elif kind == "garbage":
                out = Fuzzed(garbage(rng), kind)
            elif kind == "truncated":
                out = Fuzzed(truncate(rng, self._telemetry(True)), kind)
            else:
                name = OTHER_TYPES[int(rng.integers(len(OTHER_TYPES)))]
                src = (1, 1) if self.telemetry and rng.random() < 0.5 else (42, 1)
                out = Fuzzed(pack(random_message(rng, name), *src, self.seq), kind)
        except (struct.error, OverflowError, ValueError, TypeError):
            out = Fuzzed(garbage(rng), "garbage")  # a value pymavlink cannot pack: send noise instead
        self.counts[out.kind] = self.counts.get(out.kind, 0) + 1
        return out


# ---------------------------------------------------------------------- status socket
def _random_json(rng: np.random.Generator, depth: int = 0) -> Any:
    u = rng.random()
    if depth > 3 or u < 0.5:
        pool: list[Any] = [
            None,
            True,
            False,
            0,
            -1,
            10**30,
            1.5,
            -0.0,
            1e308,
            "",
            "status",
            "x" * int(rng.integers(0, 50)),
            "\u00e9\u2603\U0001f681",
            int(rng.integers(-1000, 1000)),
        ]
        return pool[int(rng.integers(len(pool)))]
    if u < 0.75:
        return [_random_json(rng, depth + 1) for _ in range(int(rng.integers(0, 4)))]
    return {str(_random_json(rng, 4)): _random_json(rng, depth + 1) for _ in range(int(rng.integers(0, 4)))}


def _obj_line(obj: Any) -> bytes:
    import json

    return json.dumps(obj, allow_nan=True).encode() + b"\n"


@dataclass(frozen=True)
class SocketRequest:
    """One status-socket fuzz input: ``data`` to write; ``answers`` how many lines the
    server owes (0 for blank lines and partial lines); ``close`` the client hangs up
    after writing (a partial line); ``watch`` a valid watch (a stream follows)."""

    data: bytes
    kind: str
    answers: int = 1
    close: bool = False
    watch: bool = False


def socket_request(rng: np.random.Generator, max_line: int = 4096) -> SocketRequest:
    """A seeded status-socket request (never a valid engage)."""
    u = rng.random()
    if u < 0.3:
        obj = _random_json(rng)
        if isinstance(obj, dict) and obj.get("cmd") == "engage":
            obj["pad"] = -1
        return SocketRequest(_obj_line(obj), "random_json", 1 if _obj_line(obj).strip() else 0)
    if u < 0.45:
        cmd = str(rng.choice(["status", "watch", "engage", "abort", "fly", "STATUS", ""]))
        req: dict[str, Any] = {"cmd": cmd}
        if cmd == "watch":
            req["rate_hz"] = [0.0, -1, 1e308, math.nan, "2", True, None, 51, 0.09][int(rng.integers(9))]
        if cmd == "engage":
            req["pad"] = [-1, 4, 10**40, 1.0, "0", True, None, [], {}, math.inf][int(rng.integers(10))]
        if rng.random() < 0.3:
            req["extra"] = _random_json(rng)
        return SocketRequest(_obj_line(req), "typed")
    if u < 0.55:
        n = int(rng.integers(100, 200_000))
        opener = [b"[", b'{"a":', b'{"cmd":['][int(rng.integers(3))]
        line = (opener * n)[: int(rng.integers(500, 3 * max_line))] + b"\n"
        return SocketRequest(line, "deep_nesting")
    if u < 0.65:
        n = int(rng.integers(max_line + 1, 1_000_000))
        body = b'{"cmd": "status", "pad": "' + b"x" * n + b'"}'
        return SocketRequest(body + b"\n", "long_line")
    if u < 0.77:
        bad = [b"\xff\xfe", b"\xc0\xaf", b"\xed\xa0\x80", b"\xf8\x88\x80\x80\x80", b"\x80", b"\xe2\x82"]
        b = bad[int(rng.integers(len(bad)))]
        lines = [b'{"cmd": "status"' + b + b"}", b + b'{"cmd": "status"}', b'{"cmd": "' + b + b'"}']
        return SocketRequest(lines[int(rng.integers(3))] + b"\n", "bad_utf8")
    if u < 0.85:
        raw = bytes(rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8)).replace(b"\n", b"")
        if not raw.strip():
            raw = b"\x00"
        return SocketRequest(raw + b"\n", "binary")
    if u < 0.9:
        return SocketRequest(b" \t\r\n", "blank", answers=0)
    if u < 0.95:
        return SocketRequest(b'{"cmd": "stat', "partial_line", answers=0, close=True)
    if u < 0.97:
        rate = float(rng.choice([0.1, 2.0, 50.0]))
        return SocketRequest(_obj_line({"cmd": "watch", "rate_hz": rate}), "watch", watch=True)
    return SocketRequest(_obj_line({"cmd": "abort"}), "abort")


# ---------------------------------------------------------------------- configuration
def closing_notice(obj: Any) -> bool:
    """The status socket's last line before it closes a connection ("too many clients" to a refused
    client, "closed: idle ..." to an evicted one, a timeout's "...: closing"): it answers no request."""
    err = obj.get("error") if isinstance(obj, dict) else None
    return isinstance(err, str) and (err.startswith(("too many clients", "closed:")) or err.endswith(": closing"))


async def drive_socket_fuzz(path: str, rng: np.random.Generator, n: int, timeout_s: float = 5.0) -> dict[str, Any]:
    """Send ``n`` ``socket_request``s to the status socket at ``path`` as a client would (one
    connection, a new one after a partial line or a drop; each watch on a connection of its own)
    and count how they were answered: ``answered`` (one JSON object per complete line, a watch's
    first snapshots), ``expected`` (the complete lines), ``missing`` (no answer within
    ``timeout_s``, or no STATUS on the connection after a blank line), ``malformed``, ``dropped``
    (the daemon closed the connection, or said it would: ``closing_notice``), ``reconnects`` and
    ``kinds`` (requests per kind). The fault bench's ``socket_fuzz`` row and the socket's tests."""
    import asyncio
    import json

    c: dict[str, Any] = {"answered": 0, "expected": 0, "missing": 0, "malformed": 0, "dropped": 0, "reconnects": 0}
    kinds: dict[str, int] = {}
    reader, writer = await asyncio.open_unix_connection(path)

    async def reconnect() -> None:
        nonlocal reader, writer
        writer.close()
        reader, writer = await asyncio.open_unix_connection(path)
        c["reconnects"] += 1

    for _ in range(n):
        req = socket_request(rng)
        kinds[req.kind] = kinds.get(req.kind, 0) + 1
        c["expected"] += req.kind not in ("blank", "partial_line")
        if req.watch:
            r2, w2 = await asyncio.open_unix_connection(path)
            w2.write(req.data)
            await w2.drain()
            # the first snapshot comes at once, the next after 1/rate_hz (read only when that is short)
            reads = 2 if b"0.1" not in req.data else 1
            lines = [await asyncio.wait_for(r2.readline(), timeout_s) for _ in range(reads)]
            c["answered" if all(b'"class":"STATUS"' in x for x in lines) else "missing"] += 1
            w2.close()
            continue
        try:
            writer.write(req.data)
            await writer.drain()
        except (ConnectionError, BrokenPipeError):
            c["dropped"] += 1
            await reconnect()
            continue
        if req.close:
            await reconnect()
            continue
        for _ in range(req.answers):
            try:
                line = await asyncio.wait_for(reader.readline(), timeout_s)
            except TimeoutError:
                c["missing"] += 1
                continue
            try:
                obj = json.loads(line) if line else None
            except ValueError:
                obj = line  # not JSON: malformed, below
            if not line or closing_notice(obj):
                c["dropped"] += 1
                await reconnect()
                break
            good = isinstance(obj, dict) and bool({"error", "class", "ok"} & obj.keys())
            c["answered" if good else "malformed"] += 1
        if req.answers == 0:  # a blank line: nothing owed; check the connection still answers
            writer.write(b'{"cmd": "status"}\n')
            await writer.drain()
            line = await asyncio.wait_for(reader.readline(), timeout_s)
            if b'"class":"STATUS"' not in line:
                c["missing"] += 1
    writer.close()
    c["kinds"] = kinds
    return c


def _paths(d: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key path (dict keys and list indices) in ``d``."""
    out: list[tuple[Any, ...]] = []
    if isinstance(d, dict):
        for k, v in d.items():
            out.append((*prefix, k))
            out.extend(_paths(v, (*prefix, k)))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out.append((*prefix, i))
            out.extend(_paths(v, (*prefix, i)))
    return out


def _get(d: Any, path: tuple[Any, ...]) -> Any:
    for k in path:
        d = d[k]
    return d


def _random_value(rng: np.random.Generator, old: Any) -> Any:
    """A replacement for ``old``: another type, a non-finite or extreme number, or a nearby number."""
    pool: list[Callable[[], Any]] = [
        lambda: None,
        lambda: True,
        lambda: "fast",
        lambda: "",
        lambda: [],
        lambda: {},
        lambda: [1, 2, 3],
        lambda: {"x": 1},
        lambda: math.nan,
        lambda: math.inf,
        lambda: -math.inf,
        lambda: 1e300,
        lambda: -1e300,
        lambda: 10**40,
        lambda: -1,
        lambda: 0,
        lambda: "\u2603" * int(rng.integers(1, 5)),
    ]
    if isinstance(old, bool):
        pool += [lambda: not old, lambda: 1, lambda: "yes"]
    elif isinstance(old, int | float):
        pool += [
            lambda: old * -1,
            lambda: old * 1e6,
            lambda: old + 1e-9,
            lambda: float(old) * float(rng.uniform(0.0, 3.0)),
            lambda: str(old),
            lambda: int(old) if isinstance(old, float) else float(old) + 0.5,
        ]
    elif isinstance(old, list):
        pool += [lambda: list(reversed(old)), lambda: old[:-1], lambda: [*old, old[-1] if old else 0], lambda: old * 3]
    elif isinstance(old, str):
        pool += [lambda: old.upper(), lambda: old + "x", lambda: old[:-1], lambda: 0]
    return pool[int(rng.integers(len(pool)))]()


def mutate_config(rng: np.random.Generator, base: dict[str, Any], n_mutations: int | None = None) -> tuple[dict, list]:
    """A deep copy of ``base`` with 1-3 random mutations; returns (mapping, what was done)."""
    d = copy.deepcopy(base)
    done: list[str] = []
    for _ in range(n_mutations or int(rng.integers(1, 4))):
        paths = _paths(d)
        if not paths:
            break
        path = paths[int(rng.integers(len(paths)))]
        parent = _get(d, path[:-1])
        key = path[-1]
        op = str(rng.choice(["value", "value", "value", "delete", "rename", "add", "container"]))
        name = ".".join(map(str, path))
        if op == "value":
            new = _random_value(rng, parent[key])
            parent[key] = new
            done.append(f"{name} = {new!r}")
        elif op == "delete":
            del parent[key]
            done.append(f"del {name}")
        elif op == "rename" and isinstance(parent, dict):
            parent[f"{key}_typo"] = parent.pop(key)
            done.append(f"rename {name}")
        elif op == "add":
            target = parent[key] if isinstance(parent[key], dict) else parent
            if isinstance(target, dict):
                target[str(rng.choice(["unknown_key", "hold_s", "pads", "1", "include"]))] = _random_value(rng, 1.0)
                done.append(f"add under {name}")
            elif isinstance(target, list):
                target.append(_random_value(rng, target[0] if target else 0))
                done.append(f"append to {name}")
        else:
            parent[key] = [parent[key]] if rng.random() < 0.5 else {"value": parent[key]}
            done.append(f"wrap {name}")
    return d, done


@dataclass(frozen=True)
class ConfigOutcome:
    """``result``: "loaded", "config_error" (both fine) or "crash" (``error``: the traceback's last line)."""

    result: str
    error: str = ""
    mutations: tuple[str, ...] = ()


def check_config(data: dict[str, Any], via_yaml: bool = False) -> ConfigOutcome:
    """Validate a mutated mapping with ``config_from_dict`` (or written as YAML and read by
    ``load_config``): loading or ``ConfigError`` is fine; any other exception is a crash."""
    import yaml

    from touchdownd.config import CONFIG_DIR, ConfigError, config_from_dict, load_config

    try:
        if via_yaml:
            with tempfile.TemporaryDirectory() as tmp:
                p = Path(tmp) / "mutated.yaml"
                try:
                    text = yaml.safe_dump(data, allow_unicode=True)
                except yaml.YAMLError as e:  # a value YAML cannot write: the mapping path instead
                    return ConfigOutcome("unwritable", str(e))
                p.write_text(f"# from {CONFIG_DIR}\n{text}")
                load_config(p)
        else:
            config_from_dict(data, "<mutated>")
    except ConfigError as e:
        return ConfigOutcome("config_error", str(e)[:200])
    except Exception as e:  # anything else is a crash
        tb = traceback.format_exception(e)
        return ConfigOutcome("crash", f"{type(e).__name__}: {e}"[:300] + " | " + "".join(tb[-3:])[:600])
    return ConfigOutcome("loaded")


YAML_SPECIALS = ":[]{}&*!|>'\"%@`#,-?\t"


def mutate_yaml_text(rng: np.random.Generator, text: str) -> tuple[str, str]:
    """One textual mutation of a YAML file: (new text, what was done). ASCII only."""
    lines = text.splitlines(keepends=True)
    op = str(rng.choice(["truncate", "delete_line", "duplicate_line", "tab", "special_char", "indent", "nul"]))
    i = int(rng.integers(len(lines))) if lines else 0
    if op == "truncate":
        k = int(rng.integers(len(text) + 1))
        return text[:k], f"truncated at byte {k}"
    if not lines:
        return text, "empty"
    if op == "delete_line":
        return "".join(lines[:i] + lines[i + 1 :]), f"deleted line {i + 1}"
    if op == "duplicate_line":
        return "".join(lines[: i + 1] + lines[i:]), f"duplicated line {i + 1}"
    if op == "tab":
        return "".join(lines[:i] + ["\t" + lines[i]] + lines[i + 1 :]), f"tab before line {i + 1}"
    if op == "indent":
        return "".join(lines[:i] + ["   " + lines[i]] + lines[i + 1 :]), f"indented line {i + 1}"
    if op == "nul":
        return "".join(lines[:i] + ["\x00" + lines[i]] + lines[i + 1 :]), f"NUL before line {i + 1}"
    line = lines[i]
    j = int(rng.integers(max(1, len(line))))
    c = YAML_SPECIALS[int(rng.integers(len(YAML_SPECIALS)))]
    return "".join(lines[:i] + [line[:j] + c + line[j + 1 :]] + lines[i + 1 :]), f"{c!r} at line {i + 1} col {j + 1}"


def check_yaml_file(path: Path) -> ConfigOutcome:
    """``load_config(path)``: loading or ``ConfigError`` is fine; anything else is a crash."""
    from touchdownd.config import ConfigError, load_config

    try:
        load_config(path)
    except ConfigError as e:
        return ConfigOutcome("config_error", str(e)[:200])
    except Exception as e:  # anything else is a crash
        tb = traceback.format_exception(e)
        return ConfigOutcome("crash", f"{type(e).__name__}: {e}"[:300] + " | " + "".join(tb[-3:])[:600])
    return ConfigOutcome("loaded")


def default_config_dict() -> dict[str, Any]:
    """The packaged ``default.yaml`` read and merged with its includes (``touchdownd.config._read_yaml``)."""
    from touchdownd.config import DEFAULT_CONFIG, _read_yaml

    return _read_yaml(DEFAULT_CONFIG.resolve())
