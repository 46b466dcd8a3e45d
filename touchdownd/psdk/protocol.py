"""The bridge protocol, version 1 (``psdk/PROTOCOL.md``): framing and the messages' checks.

A frame is a 4-byte big-endian length, then that many bytes of UTF-8 JSON
holding one object with a string ``type``. Commands to the bridge are flat
objects (no nesting). This module is shared by the client side
(``touchdownd.psdk.vehicle``), the emulator (``touchdownd.psdk.emulator``)
and the conformance suite.
"""

from __future__ import annotations

import asyncio
import json
import math
import struct
from typing import Any

PROTOCOL = 1
MAX_FRAME = 16384
DEADMAN_MS = 200  # a setpoint older than this is zero (at the latest)
SILENCE_MS = 500  # no message this long: stop and release (at the latest)
LOOP_PERIOD_MS = 20  # the joystick loop (50 Hz)
STICK_OVERRIDE = 0.10  # share of a stick's travel ...
STICK_SAMPLES = 2  # ... for this many samples in a row: the pilot
LENSES = ("wide", "zoom", "ir")


class ProtocolError(ValueError):
    """A frame or message that breaks the protocol, with what was wrong."""


def encode(msg: dict[str, Any]) -> bytes:
    """One message as a frame."""
    body = json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()
    if not 1 <= len(body) <= MAX_FRAME:
        raise ProtocolError(f"message of {len(body)} bytes: frames carry 1..{MAX_FRAME}")
    return struct.pack(">I", len(body)) + body


def decode(body: bytes) -> dict[str, Any]:
    """A frame's body as a message (a JSON object with a string ``type``), or ProtocolError.

    Whatever the bytes, nothing else is raised: not UTF-8, not JSON, NaN/Infinity, an integer
    past Python's digit limit (a ValueError) or nesting past the recursion limit (16 KiB of
    ``[``: a RecursionError) are all a ProtocolError.
    """
    try:
        msg = json.loads(body.decode("utf-8"), parse_constant=_no_constant)
    except ProtocolError:
        raise
    except Exception as e:  # UnicodeDecodeError, JSONDecodeError, ValueError (digits), RecursionError
        raise ProtocolError(f"not a JSON object: {e}") from None
    if not isinstance(msg, dict):
        raise ProtocolError(f"not a JSON object: a {type(msg).__name__}")
    if not isinstance(msg.get("type"), str):
        raise ProtocolError("missing string field 'type'")
    return msg


def _no_constant(name: str) -> Any:
    raise ProtocolError(f"{name} is not JSON")


async def read_frame(reader: asyncio.StreamReader) -> dict[str, Any]:
    """The next message; EOFError when the peer closed, ProtocolError on a bad frame."""
    try:
        head = await reader.readexactly(4)
    except asyncio.IncompleteReadError:
        raise EOFError("the peer closed the connection") from None
    (n,) = struct.unpack(">I", head)
    if not 1 <= n <= MAX_FRAME:
        raise ProtocolError(f"frame length {n} outside 1..{MAX_FRAME}")
    try:
        body = await reader.readexactly(n)
    except asyncio.IncompleteReadError:
        raise EOFError("the peer closed the connection mid-frame") from None
    return decode(body)


class FrameReader:
    """The client's reader of a stream of frames: one bad frame costs that frame, never the stream.

    ``read()`` returns the next message, raises EOFError when the peer closed, and ProtocolError
    for a frame it could not use, having moved past it (the next ``read()`` goes on with the next
    frame): a body that is no message was consumed whole (its length said where it ends). A
    length outside 1..MAX_FRAME means the stream is out of step: the next ``read()`` first skips
    bytes (``skipped``) to the next plausible frame start: 4 bytes of a length in 1..MAX_FRAME,
    then ``{``. A body is UTF-8 JSON text, which holds no zero byte, and every valid length starts
    with two, so no frame start is ever found inside a good body. (The bridge and the emulator,
    reading commands, close the connection on a bad length instead.)
    """

    def __init__(self, reader: asyncio.StreamReader) -> None:
        self.reader = reader
        self.skipped = 0  # bytes discarded to find a frame start again
        self._tail: bytes | None = None  # after a bad length: the bytes read past its first

    async def read(self) -> dict[str, Any]:
        """The next message (the class docstring)."""
        if self._tail is not None:
            head, body = await self._resync(self._tail)
            self._tail = None
        else:
            head, body = await self._exactly(4, "the peer closed the connection"), b""
        (n,) = struct.unpack(">I", head)
        if not 1 <= n <= MAX_FRAME:
            self._tail = head[1:]
            self.skipped += 1
            raise ProtocolError(f"frame length {n} outside 1..{MAX_FRAME}: looking for the next frame")
        body += await self._exactly(n - len(body), "the peer closed the connection mid-frame")
        return decode(body)

    async def _exactly(self, n: int, why: str) -> bytes:
        try:
            return await self.reader.readexactly(n)
        except asyncio.IncompleteReadError:
            raise EOFError(why) from None

    async def _resync(self, tail: bytes) -> tuple[bytes, bytes]:
        """(a plausible frame header, the body's first byte) after discarding what precedes them."""
        win = bytearray(tail)
        while True:
            while len(win) < 5:
                win += await self._exactly(5 - len(win), "the peer closed the connection")
            if 1 <= int.from_bytes(win[:4], "big") <= MAX_FRAME and win[4] == 0x7B:  # 0x7B: "{"
                return bytes(win[:4]), bytes(win[4:])
            del win[0]
            self.skipped += 1


def finite(msg: dict[str, Any], key: str) -> float:
    """Field ``key`` of a command as a finite number, or ProtocolError naming it."""
    if key not in msg:
        raise ProtocolError(f"missing field '{key}'")
    x = number(msg[key])
    if x is None:
        raise ProtocolError(f"field '{key}' must be a finite number")
    return x


def number(v: Any) -> float | None:
    """``v`` as a finite float, or None: not a number (a bool, a string, a list, None), NaN or
    infinite (JSON's ``1e400`` parses as inf), or an integer too large for a float (``10**400``:
    ``float`` and ``math.isfinite`` raise OverflowError on it)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        x = float(v)
    except OverflowError:
        return None
    return x if math.isfinite(x) else None


def check_flat(msg: dict[str, Any]) -> None:
    """Commands are flat objects: ProtocolError on a nested value."""
    for k, v in msg.items():
        if isinstance(v, (dict, list)):
            raise ProtocolError(f"field '{k}': nested values are not accepted (flat objects only)")
