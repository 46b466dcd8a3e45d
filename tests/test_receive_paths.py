"""Issue 27, "no function lost to one bad message": every receive path survives every input.

The DJI bridge client (``touchdownd.psdk.vehicle``): arbitrary messages of each type it reads, the
real shapes with any value in any field (NaN, inf, integers past a float, wrong types, missing
fields, zero quaternions), never raise out of the handler, never put a non-finite number in the
state, keep the part of the state a bad field belongs to (and its arrival time), and a good
telemetry message after them is read as usual; arbitrary frames (random bytes, bad lengths, bodies
that are no message) over a real socket never end the reader, and the good frames after them are
applied. The camera thread and the worker-answer readers (the worker's pipe, the worker loops, the
detect loop): a bad item is counted and the next good one used.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import pickle
import socket
import struct
import threading
import time
from collections import deque
from multiprocessing import Pipe
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from touchdownd.daemon.camera import OpenCVCamera
from touchdownd.daemon.classify import ClassifyLoop
from touchdownd.daemon.detection import DetectLoop
from touchdownd.observe import telemetry_at
from touchdownd.perception.worker import FrameWorker, WorkerResult, result_problem
from touchdownd.psdk.protocol import MAX_FRAME, FrameReader, ProtocolError, decode, encode
from touchdownd.psdk.vehicle import (
    ALTITUDE_MAX_M,
    ANGLE_MAX_DEG,
    FLIGHT_STATUSES,
    JOYSTICK_STATES,
    SPEED_MAX_M_S,
    ZOOM_RANGE,
    PsdkVehicle,
    euler_deg,
)
from touchdownd.records import Detection, Frame, SiteEstimate, Telemetry
from touchdownd.vehicle.port import VehicleState

FAST = settings(max_examples=200, deadline=None)


# ------------------------------------------------------------------ message shapes (psdk/PROTOCOL.md)
def good_telemetry(heading_deg: float = 90.0, alt: float = 20.0, battery: float = 50.0) -> dict[str, Any]:
    """A telemetry message as the bridge sends it: level, facing ``heading_deg``, ``alt`` m above
    take-off, in P-GPS with the joystick idle, the gimbal 30 deg down and 10 deg right of the nose."""
    h = math.radians(heading_deg) / 2.0
    return {
        "type": "telemetry",
        "seq": 1,
        "t_us": 1000,
        "q": [math.cos(h), 0.0, 0.0, math.sin(h)],
        "vel_neu": [1.0, 2.0, 0.5],
        "vel_healthy": True,
        "height_agl_m": alt,
        "altitude_m": 100.0 + alt,
        "home_altitude_m": 100.0,
        "flight_status": "in_air",
        "display_mode": 6,
        "gimbal_deg": [-30.0, 0.0, (heading_deg + 10.0) % 360.0],
        "rc": [0.0, 0.0, 0.0, 0.0],
        "rc_connected": True,
        "authority": "rc",
        "battery_pct": battery,
        "zoom": 2.0,
        "lens": "zoom",
        "joystick": "idle",
        "setpoint_age_ms": None,
        "latched": False,
    }


def assert_reads(s: VehicleState, msg: dict[str, Any], t: float) -> None:
    """The state is ``good_telemetry``'s ``msg``, arrived at ``t``."""
    _, _, heading = euler_deg(msg["q"])
    assert s.t == t and s.heartbeat_t == t and s.gimbal_t == t and s.zoom_t == t
    assert s.heading_deg == pytest.approx(heading) and s.roll_deg == pytest.approx(0.0, abs=1e-9)
    assert s.altitude_m == pytest.approx(msg["altitude_m"] - msg["home_altitude_m"])
    assert s.height_agl_m == msg["height_agl_m"] and s.battery_pct == msg["battery_pct"]
    assert s.velocity_ned_m_s == (1.0, 2.0, -0.5)
    assert s.gimbal_tilt_deg == -30.0 and s.gimbal_pan_deg == pytest.approx(10.0)
    assert s.zoom == 2.0 and s.flight_mode == "P_GPS" and s.armed and s.in_air


HUGE = st.sampled_from([10**400, -(10**400), 2**1024, 10**4000])
NUMBERS = st.one_of(st.integers(), HUGE, st.floats(allow_nan=True, allow_infinity=True))
SCALARS = st.one_of(st.none(), st.booleans(), NUMBERS, st.text(max_size=8))
JUNK = st.recursive(
    SCALARS,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
    max_leaves=8,
)


def near(n: int, element: st.SearchStrategy[Any]) -> st.SearchStrategy[list[Any]]:
    """Lists around length ``n`` of ``element`` or junk: the right shape with a bad part, or the wrong length."""
    return st.lists(element | JUNK, min_size=max(0, n - 1), max_size=n + 1)


def unit_quaternion() -> st.SearchStrategy[list[float]]:
    q = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(lambda v: math.hypot(*v) > 0.1)
    return q.map(lambda v: [c / math.hypot(*v) for c in v])


QUATERNIONS = st.one_of(
    unit_quaternion(),
    st.sampled_from([[0.0, 0.0, 0.0, 0.0], [0, 0, 0, 0], [1e-200] * 4, [1e200] * 4, [2.0, 0.0, 0.0, 0.0]]),
    near(4, st.floats(allow_nan=True, allow_infinity=True)),
)


def field(good: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    return st.one_of(good, JUNK)


TELEMETRY_FIELDS: dict[str, st.SearchStrategy[Any]] = {
    "seq": field(st.integers(0, 2**32)),
    "t_us": field(st.integers(0, 2**63)),
    "q": field(QUATERNIONS),
    "vel_neu": field(st.lists(st.floats(-30, 30), min_size=3, max_size=3) | near(3, NUMBERS)),
    "vel_healthy": field(st.booleans()),
    "height_agl_m": field(st.floats(-5, 500)),
    "altitude_m": field(st.floats(-500, 9000)),
    "home_altitude_m": field(st.floats(-500, 9000)),
    "flight_status": field(st.sampled_from(FLIGHT_STATUSES)),
    "display_mode": field(st.integers(0, 255) | st.integers(-(2**70), 2**70)),
    "gimbal_deg": field(st.lists(st.floats(-180, 360), min_size=3, max_size=3) | near(3, NUMBERS)),
    "rc": field(st.lists(st.floats(-1, 1), min_size=4, max_size=4)),
    "rc_connected": field(st.booleans()),
    "authority": field(st.sampled_from(["rc", "msdk", "psdk", "internal", "dock", "unknown"])),
    "battery_pct": field(st.integers(0, 100) | st.floats(0, 100)),
    "zoom": field(st.floats(1.0, 200.0)),
    "lens": field(st.sampled_from(["wide", "zoom", "ir"])),
    "joystick": field(st.sampled_from(JOYSTICK_STATES)),
    "setpoint_age_ms": field(st.integers(0, 10_000)),
    "latched": field(st.booleans()),
}


def message(kind: str, fields: dict[str, st.SearchStrategy[Any]]) -> st.SearchStrategy[dict[str, Any]]:
    """A message of type ``kind`` with any subset of ``fields`` (a missing field: not sent)."""
    return st.fixed_dictionaries({"type": st.just(kind)}, optional=fields)


MESSAGES = st.one_of(
    message("telemetry", TELEMETRY_FIELDS),
    message(
        "event", {"event": field(st.sampled_from(["deadman", "silence", "override"])), "reason": JUNK, "age_ms": JUNK}
    ),
    message(
        "ack",
        {
            "id": field(st.integers()),
            "cmd": field(st.sampled_from(["acquire", "release", "land", "velocity"])),
            "ok": field(st.booleans()),
            "error": JUNK,
        },
    ),
    message("error", {"code": field(st.sampled_from(["bad_message", "busy", "protocol"])), "message": JUNK}),
    message("hello", {"protocol": JUNK, "bridge": JUNK}),
    st.text(max_size=10).map(lambda t: {"type": t}),
)


def counter_clock(start: float = 100.0, step: float = 0.02):
    """A clock (s) that moves ``step`` per reading: every message arrives later than the one before."""
    ticks = itertools.count()
    return lambda: start + step * next(ticks)


def vehicle(clock=None) -> PsdkVehicle:
    return PsdkVehicle("psdk:///nonexistent/psdk.sock", clock=clock or counter_clock())


def assert_sane(s: VehicleState) -> None:
    """No non-finite number from a message: values finite or NaN (not reported), times finite or
    -inf (never), everything within what an aircraft can report."""
    values = ("heading_deg", "yaw_rate_deg_s", "roll_deg", "pitch_deg", "altitude_m", "height_agl_m")
    values += ("north_m", "east_m", "battery_pct", "gimbal_pan_deg", "gimbal_tilt_deg", "zoom")
    for name in values:
        v = getattr(s, name)
        assert isinstance(v, float) and (math.isfinite(v) or math.isnan(v)), (name, v)
    assert len(s.velocity_ned_m_s) == 3
    for v in s.velocity_ned_m_s:
        assert isinstance(v, float) and (math.isnan(v) or abs(v) <= SPEED_MAX_M_S), s.velocity_ned_m_s
    for name in ("t", "heartbeat_t", "gimbal_t", "zoom_t", "mode_refused_t", "land_refused_t"):
        v = getattr(s, name)
        assert math.isfinite(v) or v == -math.inf, (name, v)
    nan_or = {
        "heading_deg": (0.0, 360.0),
        "roll_deg": (-180.0, 180.0),
        "pitch_deg": (-90.0, 90.0),
        "battery_pct": (0.0, 100.0),
        "zoom": ZOOM_RANGE,
        "gimbal_pan_deg": (-180.0, 180.0),
        "gimbal_tilt_deg": (-ANGLE_MAX_DEG, ANGLE_MAX_DEG),
        "altitude_m": (-2 * ALTITUDE_MAX_M, 2 * ALTITUDE_MAX_M),
        "height_agl_m": (-ALTITUDE_MAX_M, ALTITUDE_MAX_M),
    }
    for name, (lo, hi) in nan_or.items():
        v = getattr(s, name)
        assert math.isnan(v) or lo <= v <= hi, (name, v)
    assert isinstance(s.flight_mode, str) and len(s.flight_mode) <= 12, s.flight_mode
    assert isinstance(s.armed, bool) and isinstance(s.in_air, bool) and isinstance(s.refusal, str)
    assert len(s.refusal) <= 200


# ------------------------------------------------------------------ the bridge client's handler
@given(msgs=st.lists(MESSAGES, min_size=1, max_size=8))
@FAST
def test_any_message_is_handled_the_state_stays_finite_and_good_telemetry_still_reads(msgs):
    v = vehicle()
    for m in msgs:
        v._handle(m)  # raises nothing, whatever the message
        assert_sane(v.state())
        if m["type"] == "telemetry":
            v._on(m)  # and telemetry is never an exception at all: its bad fields are rejected one by one
            assert_sane(v.state())
    rejected = v.messages_rejected
    good = good_telemetry(heading_deg=135.0, alt=12.5, battery=42)
    v._handle(good)
    assert v.messages_rejected == rejected  # a good message is not counted
    assert_reads(v.state(), good, v.state().t)
    assert v.telemetry_count == 1 + 2 * sum(m["type"] == "telemetry" for m in msgs)
    stats = v.link_stats()
    assert stats["messages_rejected"] == rejected and isinstance(stats["last_rejected"], str)
    assert len(v.events) <= 100 and len(v.refusals) <= 100


def bad_for(key: str) -> st.SearchStrategy[Any]:
    """Values that are there (not null) but unusable for telemetry field ``key``."""
    not_number = st.one_of(
        st.booleans(),
        st.text(max_size=5),
        st.lists(st.text(max_size=2), max_size=3),
        HUGE,
        st.sampled_from([math.nan, math.inf, -math.inf, {"x": 1}]),
    )
    if key == "q":
        one_bad = st.tuples(unit_quaternion(), st.integers(0, 3), not_number).map(
            lambda t: [*t[0][: t[1]], t[2], *t[0][t[1] + 1 :]]
        )
        zero_or_far = st.sampled_from(
            [[0.0, 0.0, 0.0, 0.0], [0, 0, 0, 0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0], [1e-200] * 4, [1e200] * 4]
        )
        return st.one_of(not_number, zero_or_far, one_bad)
    if key in ("vel_neu", "gimbal_deg"):
        bound = SPEED_MAX_M_S if key == "vel_neu" else ANGLE_MAX_DEG
        return st.one_of(
            not_number,
            st.lists(st.floats(-10, 10), min_size=4, max_size=5),
            st.lists(st.floats(-10, 10), max_size=2),
            st.sampled_from(
                [[1.0, 2.0, math.nan], [1.0, 10**400, 0.0], [0.0, 2 * bound, 0.0], [True, 0.0, 0.0], ["1", 0.0, 0.0]]
            ),
        )
    if key in ("flight_status", "joystick"):
        names = FLIGHT_STATUSES if key == "flight_status" else JOYSTICK_STATES
        return st.one_of(
            st.booleans(),
            NUMBERS,
            st.lists(st.text(max_size=3), max_size=2),
            st.text(max_size=10).filter(lambda t: t not in names),
        )
    if key in ("latched", "vel_healthy"):
        return st.one_of(NUMBERS, st.text(max_size=5), st.lists(st.booleans(), max_size=2))
    if key == "display_mode":
        return st.one_of(
            st.booleans(),
            st.floats(allow_nan=True),
            st.text(max_size=3),
            HUGE,
            st.integers(256, 2**80),
            st.integers(max_value=-1),
        )
    lo, hi = {"battery_pct": (0.0, 100.0), "zoom": ZOOM_RANGE}.get(key, (-ALTITUDE_MAX_M, ALTITUDE_MAX_M))
    return st.one_of(not_number, st.floats(hi * 1.01 + 1, 1e300), st.floats(-1e300, lo - 1.0 - abs(lo) * 0.01))


def same(a: Any, b: Any) -> bool:
    """Equal, NaN counting as equal to NaN (a part not reported, kept as it was)."""
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


# which parts of the state each field is (with its arrival time)
PARTS = {
    "q": (
        "t",
        "heading_deg",
        "roll_deg",
        "pitch_deg",
        "yaw_rate_deg_s",
        "gimbal_t",
        "gimbal_pan_deg",
        "gimbal_tilt_deg",
    ),
    "vel_neu": ("velocity_ned_m_s",),
    "vel_healthy": ("velocity_ned_m_s",),
    "altitude_m": ("altitude_m",),
    "home_altitude_m": ("altitude_m",),
    "height_agl_m": ("height_agl_m",),
    "battery_pct": ("battery_pct",),
    "gimbal_deg": ("gimbal_t", "gimbal_tilt_deg", "gimbal_pan_deg"),
    "zoom": ("zoom", "zoom_t"),
    "latched": ("heartbeat_t", "flight_mode", "armed", "in_air"),
    "display_mode": ("heartbeat_t", "flight_mode", "armed", "in_air"),
    "joystick": ("heartbeat_t", "flight_mode", "armed", "in_air"),
    "flight_status": ("heartbeat_t", "flight_mode", "armed", "in_air"),
}


@given(data=st.data(), key=st.sampled_from(sorted(PARTS)))
@FAST
def test_one_unusable_field_keeps_its_part_of_the_state_and_the_rest_is_read(data, key):
    v = vehicle()
    first = good_telemetry(heading_deg=90.0, alt=20.0, battery=50)
    v._handle(first)
    before = v.state()
    second = {**good_telemetry(heading_deg=100.0, alt=25.0, battery=49), "flight_status": "on_ground"}
    second.update(vel_neu=[3.0, 4.0, 1.0], zoom=3.0, gimbal_deg=[-40.0, 0.0, 120.0])
    second[key] = data.draw(bad_for(key), label=key)
    v._handle(second)
    after = v.state()
    assert v.messages_rejected == 1 and key in v.last_rejected
    assert_sane(after)
    kept = PARTS[key]
    for name in kept:
        assert same(getattr(after, name), getattr(before, name)), name
    # the other parts are the second message's
    if "battery_pct" not in kept:
        assert after.battery_pct == 49
    if "altitude_m" not in kept:
        assert after.altitude_m == pytest.approx(25.0)
    if "t" not in kept:
        assert after.t > before.t and after.heading_deg == pytest.approx(100.0)
    if "heartbeat_t" not in kept:
        assert after.heartbeat_t > before.heartbeat_t and not after.in_air
    if "velocity_ned_m_s" not in kept:
        assert after.velocity_ned_m_s == (3.0, 4.0, -1.0)
    if "zoom" not in kept:
        assert after.zoom == 3.0 and after.zoom_t > before.zoom_t
    if "gimbal_t" not in kept:
        assert after.gimbal_tilt_deg == -40.0 and after.gimbal_pan_deg == pytest.approx(20.0)


def test_null_fields_are_not_reported_and_an_empty_message_is_no_rejection():
    v = vehicle()
    v._handle(good_telemetry())
    v._handle({"type": "telemetry", "q": None, "gimbal_deg": None, "zoom": None, "battery_pct": None})
    s = v.state()
    assert v.messages_rejected == 0
    assert (
        math.isnan(s.heading_deg) and math.isnan(s.battery_pct) and math.isnan(s.zoom) and math.isnan(s.gimbal_tilt_deg)
    )
    assert all(math.isnan(x) for x in s.velocity_ned_m_s)
    assert s.flight_mode == "" and not s.armed
    assert_sane(s)


def test_a_zero_quaternion_is_no_attitude_anywhere():
    with pytest.raises(ValueError, match="no attitude"):
        euler_deg([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="no attitude"):
        euler_deg([math.nan, 0.0, 0.0, 1.0])
    assert euler_deg([0.0, 0.0, 0.0, 2.0])[2] == pytest.approx(180.0)  # normalised
    v = vehicle()
    v._handle(good_telemetry(heading_deg=45.0))
    t0 = v.state().t
    v._handle({**good_telemetry(heading_deg=45.0), "q": [0, 0, 0, 0], "battery_pct": 10})
    s = v.state()
    assert (
        s.t == t0 and s.heading_deg == pytest.approx(45.0) and s.battery_pct == 10
    )  # the attitude is the last good one


def test_a_pilot_override_is_never_masked_by_a_bad_mode_field():
    v = vehicle()
    v._handle({**good_telemetry(), "joystick": "active", "display_mode": 17})
    assert v.state().flight_mode == "SDK"
    hb = v.state().heartbeat_t
    v._handle({**good_telemetry(), "joystick": "latched", "latched": True, "display_mode": "17"})
    assert v.state().flight_mode == "PILOT" and v.state().heartbeat_t == hb and v.messages_rejected == 1


def test_a_malformed_ack_is_no_refusal_and_a_refusal_is_read():
    v = vehicle()
    v._handle({"type": "ack", "cmd": "acquire"})  # no "ok": not a refusal by default
    v._handle({"type": "ack", "cmd": "acquire", "ok": "false"})
    assert v.state().mode_refused_t == -math.inf and v.messages_rejected == 2 and not v.refusals
    v._handle({"type": "ack", "cmd": "acquire", "ok": False, "error": "x" * 5000})
    assert math.isfinite(v.state().mode_refused_t) and len(v.state().refusal) <= 200


# ------------------------------------------------------------------ the protocol's decoding
@given(
    body=st.binary(max_size=300)
    | st.sampled_from(
        [b"[" * 16000, b"{" * 9000, b"1" * 5000, b'{"type":1e400}', b'{"type":"x","v":NaN}', b"\xff\xfe", b'"type"']
    )
)
@FAST
def test_decode_raises_only_protocol_errors(body):
    try:
        msg = decode(body)
    except ProtocolError:
        return
    assert isinstance(msg, dict) and isinstance(msg["type"], str)


# ------------------------------------------------------------------ the reader, over a real socket
def frame(body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + body


def junk_frame() -> st.SearchStrategy[bytes]:
    """Bytes that are not one good message: random bytes, a bad length with anything after it, a
    good length with a body that is no message, or a message of a read type with junk fields."""
    bad_length = st.tuples(st.sampled_from([0, MAX_FRAME + 1, 70000, 2**32 - 1]), st.binary(max_size=200)).map(
        lambda t: struct.pack(">I", t[0]) + t[1]
    )
    bad_body = st.one_of(
        st.binary(min_size=1, max_size=200),
        st.sampled_from([b"[" * 16000, b"1" * 5000, b"[1,2]", b'{"type":7}', b'{"type":"x"']),
    )
    junk_msg = MESSAGES.map(lambda m: frame(encode_any(m)))
    return st.one_of(st.binary(min_size=1, max_size=64), bad_length, bad_body.map(frame), junk_msg)


def encode_any(m: dict[str, Any]) -> bytes:
    """A message as the bytes a buggy peer might send: JSON (NaN and inf as Python writes them,
    huge integers in full), cut at MAX_FRAME."""
    import json

    try:
        text = json.dumps(m)
    except (ValueError, TypeError):
        text = repr(m)
    return text.encode()[:MAX_FRAME] or b"{}"


async def _socket_pair() -> tuple[asyncio.StreamReader, asyncio.StreamWriter, asyncio.StreamWriter]:
    a, b = socket.socketpair()
    reader, writer_a = await asyncio.open_unix_connection(sock=a)
    _, writer = await asyncio.open_unix_connection(sock=b)
    return reader, writer, writer_a


async def until(cond, timeout_s: float = 5.0) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("condition not met")
        await asyncio.sleep(0.002)


async def run_loop_until(loop, cond) -> None:
    """Run a worker loop's ``run()`` until ``cond`` holds; it must still be running then."""
    task = asyncio.create_task(loop.run())
    try:
        await until(cond)
        assert not task.done()
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


@given(junk=st.lists(junk_frame(), min_size=1, max_size=6))
@settings(max_examples=120, deadline=None)
def test_arbitrary_frames_never_end_the_reader_and_later_good_frames_are_applied(junk):
    async def main() -> None:
        reader, writer, other = await _socket_pair()
        v = vehicle(clock=time.monotonic)
        v._reader, v._frames = reader, FrameReader(reader)
        task = asyncio.create_task(v._read())
        try:
            for chunk in junk:
                writer.write(chunk)
            # enough good frames that a bogus length in the junk (at most MAX_FRAME) cannot swallow them all
            goods = [good_telemetry(heading_deg=60.0, alt=float(k), battery=50) for k in range(80)]
            for g in goods:
                writer.write(encode(g))
            await writer.drain()
            await until(lambda: v.state().altitude_m == goods[-1]["altitude_m"] - 100.0)
            assert not task.done()
            assert_reads(v.state(), goods[-1], v.state().t)
            assert v.messages_rejected >= 1 or all(_is_message(c) for c in junk)
            writer.close()
            await until(task.done)
            assert task.exception() is None and v.state().t == -math.inf  # closed: no data is stale data
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
            writer.close()
            other.close()

    asyncio.run(main())


def _is_message(chunk: bytes) -> bool:
    """(For the count's check) a chunk that is one whole, well-formed frame of a message."""
    if len(chunk) < 5 or struct.unpack(">I", chunk[:4])[0] != len(chunk) - 4:
        return False
    try:
        decode(chunk[4:])
    except ProtocolError:
        return False
    return True


def test_a_handler_that_raises_anything_is_counted_and_the_reader_reads_on():
    """Whatever a handler raises (here the clock, once: an ArithmeticError, no ValueError), the
    message is counted, the state is as it was, and the next message is read."""

    class Boom(ArithmeticError):
        pass

    calls = itertools.count()

    def clock() -> float:
        if next(calls) == 1:
            raise Boom("the clock")
        return time.monotonic()

    async def main() -> None:
        reader, writer, other = await _socket_pair()
        v = vehicle(clock=clock)
        v._reader, v._frames = reader, FrameReader(reader)
        task = asyncio.create_task(v._read())
        first, second, third = (good_telemetry(alt=float(k)) for k in (1, 2, 3))
        writer.write(encode(first) + encode(second))
        await writer.drain()
        await until(lambda: v.messages_rejected == 1)
        assert v.state().altitude_m == 1.0 and "Boom" in v.last_rejected  # the second's handling raised
        writer.write(encode(third))
        await writer.drain()
        await until(lambda: v.state().altitude_m == 3.0)
        assert not task.done()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        writer.close()
        other.close()

    asyncio.run(main())


def test_the_reader_resynchronises_after_a_bad_length_and_skips_only_the_junk():
    async def main() -> None:
        reader, writer, other = await _socket_pair()
        frames = FrameReader(reader)
        writer.write(struct.pack(">I", 70000) + b"\x01\x02junk" + encode({"type": "ping", "id": 1}))
        writer.write(frame(b"[" * 16000) + encode({"type": "ping", "id": 2}))
        await writer.drain()
        with pytest.raises(ProtocolError, match="frame length 70000"):
            await frames.read()
        assert (await frames.read())["id"] == 1 and frames.skipped == 1 + 3 + 6  # the header's first byte, the rest
        with pytest.raises(ProtocolError, match="not a JSON object"):
            await frames.read()
        assert (await frames.read())["id"] == 2
        writer.close()
        with pytest.raises(EOFError):
            await frames.read()
        other.close()

    asyncio.run(main())


# ------------------------------------------------------------------ the camera thread
class _Capture:
    """A source whose reads are, in turn, the items of ``script``: an exception to raise, or a frame."""

    def __init__(self, script: list[Any]) -> None:
        self.script = list(script)

    def isOpened(self) -> bool:  # noqa: N802 (OpenCV's name)
        return True

    def get(self, prop: int) -> float:
        return 30.0 if prop == cv2.CAP_PROP_FPS else 0.0

    def read(self) -> tuple[bool, Any]:
        if not self.script:
            time.sleep(0.01)
            return True, np.full((4, 6, 3), 7, np.uint8)
        item = self.script.pop(0)
        if isinstance(item, BaseException):
            raise item
        return True, item


def test_the_camera_thread_counts_bad_reads_and_frames_and_uses_the_next_good_one():
    good = np.full((4, 6, 3), 200, np.uint8)
    script = [
        cv2.error("corrupt JPEG data"),
        np.zeros((0, 6, 3), np.uint8),
        np.zeros((4, 6), np.float32),
        np.zeros((4, 6, 2), np.uint8),
        "not an image",
        RuntimeError("driver"),
        good,
    ]
    opened: list[int] = []
    published: list[np.ndarray] = []

    class Cam(OpenCVCamera):
        def _capture(self) -> Any:
            opened.append(1)
            if len(opened) == 1:
                raise cv2.error("cannot build the pipeline")  # the first open raises: retried
            return _Capture(script) if len(opened) == 2 else _Capture([])

        def _publish(self, img: np.ndarray, buffer_ms: float = math.nan) -> None:
            published.append(img)
            super()._publish(img, buffer_ms)

    cam = Cam("videotestsrc ! appsink", "test", retry_s=0.01)
    cam.start()
    try:
        end = time.monotonic() + 5
        while cam.status().frames < 1 and time.monotonic() < end:
            time.sleep(0.005)
        st_ = cam.status()
        assert published and (published[0] == 200).all()  # the good frame: the first published
        assert st_.rejected == 4 and st_.read_errors == 3 and st_.open  # 1 open + 2 reads raised; 4 no images
        assert len(opened) == 2  # one failed open, then the session that read on past every bad read
        assert cam._thread.is_alive()
        while cam.status().error and time.monotonic() < end:
            time.sleep(0.005)
        assert cam.status().error == ""  # cleared by the good frames
    finally:
        cam.close()


def test_the_camera_reopens_after_reads_that_keep_failing():
    class Cam(OpenCVCamera):
        def _capture(self) -> Any:
            return _Capture([RuntimeError("gone")] * 5 + [np.full((4, 6), 9, np.uint8)])

    cam = Cam("videotestsrc ! appsink", "test", retry_s=0.01)
    cam.start()
    try:
        end = time.monotonic() + 5
        while cam.status().read_errors < 10 and time.monotonic() < end:
            time.sleep(0.005)
        assert cam.status().read_errors >= 10 and cam._thread.is_alive()  # reopened, and failing again
    finally:
        cam.close()


# ------------------------------------------------------------------ the workers' answers
def _detection(seq: int, center: tuple[float, float] = (400.0, 300.0), t: float = 1.0) -> Detection:
    return Detection(t, seq, "h20t-wide", (800, 600), "visual-concentric", center, 0.05, 0.0, (0,), 50.0)


def test_result_problem_names_what_cannot_be_used():
    ok = WorkerResult(3, _detection(3), 1, 0.01)
    assert result_problem(ok) is None and result_problem(ok, 3) is None
    assert "frame" in (result_problem(ok, 4) or "")
    bad = [
        ("result", ok),
        None,
        WorkerResult(True, None, 0, 0.0),  # type: ignore[arg-type]
        WorkerResult(3, None, 0, math.nan),
        WorkerResult(3, None, -1, 0.0),
        WorkerResult(3, _detection(3, (math.nan, 1.0)), 1, 0.0),
        WorkerResult(3, _detection(3, (1.0,)), 1, 0.0),  # type: ignore[arg-type]
        WorkerResult(3, _detection(3, t=math.inf), 1, 0.0),
        WorkerResult(3, "pad", 1, 0.0),  # type: ignore[arg-type]
        WorkerResult(3, None, 0, 0.0, error=7),  # type: ignore[arg-type]
        WorkerResult(3, None, 0, 0.0, candidates=[1]),  # type: ignore[arg-type]
        WorkerResult(3, None, 0, 0.0, site=_site(3, share=math.nan)),
    ]
    for res in bad:
        assert result_problem(res) is not None, res


def test_the_workers_pipe_turns_an_unreadable_answer_into_an_error_answer():
    parent, child = Pipe()
    w = FrameWorker.__new__(FrameWorker)  # the reading side only: no subprocess
    w.kind, w._conn, w._proc, w.busy, w.unreadable, w._seq = "markers", parent, None, True, 0, 5
    good = WorkerResult(5, _detection(5), 1, 0.01)
    child.send_bytes(b"not a pickle")
    child.send_bytes(pickle.dumps(("result",)))
    child.send(("result", "a detection"))
    child.send(("result", WorkerResult(4, None, 0, 0.0)))  # another frame's
    child.send(("result", good))
    answers = [w.result(1.0) for _ in range(5)]
    assert [a.error is not None for a in answers] == [True, True, True, True, False] and w.unreadable == 4
    assert all(a.seq == 5 for a in answers) and answers[-1] == good and not w.busy
    assert all("unreadable answer" in a.error for a in answers[:4])
    parent.close()
    child.close()


class _FakeWorker:
    """A worker whose answers are, in turn, the items of ``answers`` (then good ones)."""

    def __init__(self, answers: list[Any], good) -> None:
        self.answers = list(answers)
        self.good = good
        self.seq = -1
        self.info: dict[str, Any] = {}

    def submit(self, frame: Frame, *extra: Any) -> None:
        self.seq = frame.seq

    def submit_site(self, frame: Frame, *extra: Any) -> None:
        self.seq = frame.seq

    def result(self, timeout: float) -> Any:
        return self.answers.pop(0)(self.seq) if self.answers else self.good(self.seq)

    def reset(self) -> None:
        pass

    def close(self) -> None:
        pass


class _Frames:
    """A camera whose newest frame is a new one every time it is asked (``image`` of the stream's size)."""

    def __init__(self, image: np.ndarray) -> None:
        self.image = image
        self.n = 0
        self.lock = threading.Lock()

    def latest(self) -> Frame:
        with self.lock:
            self.n += 1
            return Frame(float(self.n), self.n, "h20t-wide", self.image)

    def status(self) -> Any:
        from touchdownd.daemon.camera import CameraStatus

        return CameraStatus(True, self.n, 0.0, 30.0, "", "configured latency 0.1 s", 0.0)


def _site(seq: int, share: float = 0.7) -> SiteEstimate:
    return SiteEstimate(float(seq), seq, "h20t-wide", (800, 600), "m", True, share, 0.5, 1, (50,))


def test_the_classify_loop_counts_a_malformed_answer_and_uses_the_next_good_one(cfg):
    model = cfg.cameras[cfg.daemon.camera.model]
    w, h = model.resolution
    records: list[Any] = []

    def record(rec: Any) -> None:
        if not records:
            records.append("raised")
            raise OSError("flight log: disk full")  # the first good answer's record fails: take raises
        records.append(rec)

    answers = [
        lambda seq: ("result", WorkerResult(seq, None, 0, 0.0)),  # not a WorkerResult
        lambda seq: WorkerResult(seq, None, 0, 0.0, site=_site(seq, share=math.nan)),  # a NaN share
        lambda seq: WorkerResult(seq, None, 0, math.inf, site=_site(seq)),  # an infinite compute time
        lambda seq: WorkerResult(seq, None, 0, 0.0, site=_site(seq)),  # good, but its record raises
    ]
    worker = _FakeWorker(answers, lambda seq: WorkerResult(seq, None, 0, 0.01, site=_site(seq)))
    loop = ClassifyLoop(
        cfg, _Frames(np.zeros((h, w), np.uint8)), time.monotonic, record, deque(maxlen=50), factory=lambda: worker
    )
    loop.classify_period_s = 0.0

    async def main() -> None:
        await run_loop_until(loop, lambda: len(records) >= 3)

    asyncio.run(main())
    assert loop.rejections.n == 4 and loop.status(0.0)["rejected"] == 4  # three malformed answers, one failed take
    assert isinstance(records[1], SiteEstimate) and records[1].central_share == 0.7
    assert loop.estimate is not None and math.isfinite(loop.estimate.central_share)
    assert loop.alive and loop.restarts == 1  # the worker was kept: a bad answer is not its death
    assert any("rejected so far" in e for e in loop.errors)
    assert "answer not used: OSError" in loop.rejections.last  # the take's failure, said as the answer's


def test_the_detect_loop_counts_a_malformed_answer_and_uses_the_next_good_detection(cfg):
    model = cfg.cameras[cfg.daemon.camera.model]
    w, h = model.resolution
    hist = [
        Telemetry(t=0.05 * k, gimbal_pan_deg=0.0, gimbal_tilt_deg=-45.0, zoom=1.0, source="h20t-wide", heading_deg=30.0)
        for k in range(2000)
    ]
    records: list[Any] = []
    answers = [
        lambda seq: ("result", None),  # not a WorkerResult: `res.detection` would have ended the loop
        lambda seq: WorkerResult(seq, _detection(seq, (math.nan, 300.0), t=float(seq)), 1, 0.0),
        lambda seq: WorkerResult(seq, _detection(seq, (400.0,), t=float(seq)), 1, 0.0),  # type: ignore[arg-type]
        lambda seq: WorkerResult(seq, None, 0, 0.0, error="ValueError: bad frame"),
    ]
    worker = _FakeWorker(answers, lambda seq: WorkerResult(seq, _detection(seq, t=float(seq)), 1, 0.01))
    loop = DetectLoop(
        cfg,
        _Frames(np.zeros((h, w), np.uint8)),
        lambda pad: worker,
        time.monotonic,
        lambda t: telemetry_at(hist, t),
        records.append,
        deque(maxlen=50),
        lambda: hist,
    )

    async def main() -> None:
        await loop.start()
        await run_loop_until(loop, lambda: loop.detection is not None)

    asyncio.run(main())
    assert loop.rejections.n >= 4 and loop.detection is not None
    assert all(math.isfinite(c) for c in loop.detection.center_px) and loop.detection.seq >= 5
    assert all(all(math.isfinite(c) for c in r.center_px) for r in records if isinstance(r, Detection))
    assert loop.restarts == 0 and loop.alive  # started once, never replaced
