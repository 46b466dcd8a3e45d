"""Issue 27: no function lost to one bad message, and aborts first at any rate.

* the MAVLink receive path (``MavsdkVehicle.handle``, ``_subscribe``, ``_supervised``):
  every message type the daemon reads, with arbitrary field values (Hypothesis), never
  raises, never puts a non-finite value into the vehicle state, and a good message
  afterwards still applies; the zero quaternion a gimbal sends while it initialises is the
  regression that ended the gimbal subscription (fault bench, seed 4711);
* the link's triage (``touchdownd.vehicle.triage``) and lanes (``Link``): commands decoded
  from the wire as pymavlink packs them, a flood of bulk commands shed in the reader while
  an abort from an allowed station goes through first, overload seen when the kernel drops.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import socket
import time
from dataclasses import fields
from types import SimpleNamespace
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from touchdownd.daemon.commands import BULK, NORMAL, URGENT, CommandIntake  # noqa: E402
from touchdownd.vehicle import mavlink as mv  # noqa: E402
from touchdownd.vehicle.mavsdk_vehicle import STREAMS, MavsdkVehicle  # noqa: E402
from touchdownd.vehicle.port import IncomingCommand, VehicleState  # noqa: E402
from touchdownd.vehicle.signed_link import Link, _Udp  # noqa: E402
from touchdownd.vehicle.triage import (  # noqa: E402
    COMMAND,
    DUPLICATE,
    MALFORMED,
    NOT_OURS,
    PASS,
    Triage,
    header,
)

NOW = 100.0
COMPONENTS = (1, 2, 100, 154, 171, 191)


def vehicle() -> MavsdkVehicle:
    return MavsdkVehicle("udpin://127.0.0.1:14540", zoom_range=(1.0, 10.0))


def good(name: str) -> dict[str, Any]:
    """A plausible message of each type the daemon reads, as MAVSDK's JSON has it."""
    q = mv.quaternion_from_euler_deg(0.0, -45.0, 10.0)
    return {
        "HEARTBEAT": {"type": 2, "autopilot": 3, "base_mode": 129, "custom_mode": 4, "system_status": 4},
        "ATTITUDE": {"roll": 0.01, "pitch": -0.02, "yaw": 0.5, "rollspeed": 0, "pitchspeed": 0, "yawspeed": 0.1},
        "GLOBAL_POSITION_INT": {"relative_alt": 15000, "lat": 0, "lon": 0, "alt": 0},
        "LOCAL_POSITION_NED": {"x": 1.0, "y": 2.0, "z": -15.0, "vx": 0.1, "vy": 0.0, "vz": 0.0},
        "EXTENDED_SYS_STATE": {"landed_state": 2, "vtol_state": 0},
        "SYS_STATUS": {"battery_remaining": 80},
        "GIMBAL_DEVICE_ATTITUDE_STATUS": {"q": q, "flags": 0},
        "MOUNT_ORIENTATION": {"pitch": -45.0, "yaw": 10.0, "roll": 0.0},
        "CAMERA_SETTINGS": {"zoomLevel": 50.0, "mode_id": 0},
        "DISTANCE_SENSOR": {"orientation": 25, "current_distance": 1500},
        "COMMAND_ACK": {"command": 176, "result": 2, "target_component": 191},
        "CURRENT_MODE": {"standard_mode": 0, "custom_mode": 4, "intended_custom_mode": 4},
    }[name]


def source(name: str) -> int:
    return {"GIMBAL_DEVICE_ATTITUDE_STATUS": 154, "CAMERA_SETTINGS": 100}.get(name, 1)


def state_is_finite_or_default(s: VehicleState) -> list[str]:
    """Float fields that are neither finite nor their "never reported" default."""
    bad = []
    for f in fields(VehicleState):
        v = getattr(s, f.name)
        vals = v if isinstance(v, tuple) else (v,)
        for x in vals:
            if isinstance(x, float) and not math.isfinite(x):
                d = f.default
                ds = d if isinstance(d, tuple) else (d,)
                if not any(isinstance(y, float) and (math.isnan(y) and math.isnan(x) or y == x) for y in ds):
                    bad.append(f.name)
    return bad


# ------------------------------------------------------------------ the zero quaternion (seed 4711)
def test_a_zero_quaternion_is_no_attitude_and_the_next_good_one_is_used():
    assert mv.gimbal_from_device_status({"q": [0.0, 0.0, 0.0, 0.0], "flags": 0}, 30.0) is None
    with pytest.raises(ValueError, match="norm"):
        mv.camera_pan_deg(0.0, 0.0, 0.0, 0.0)
    v = vehicle()
    assert not v.handle("GIMBAL_DEVICE_ATTITUDE_STATUS", 154, {"q": [0.0, 0.0, 0.0, 0.0], "flags": 0}, NOW)
    assert v.state().gimbal_t == -math.inf and v.rejected.counts == {"GIMBAL_DEVICE_ATTITUDE_STATUS": 1}
    assert v.handle("GIMBAL_DEVICE_ATTITUDE_STATUS", 154, good("GIMBAL_DEVICE_ATTITUDE_STATUS"), NOW + 0.05)
    s = v.state()
    assert s.gimbal_t == NOW + 0.05 and s.gimbal_tilt_deg == pytest.approx(-45.0, abs=1e-6)
    assert s.gimbal_pan_deg == pytest.approx(10.0, abs=1e-6)


@pytest.mark.parametrize(
    "q",
    [[0.1, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0], [math.nan, 0, 0, 1], [1e300, 0, 0, 0], [True, 0, 0, 0], [1, 0, 0]],
)
def test_degenerate_quaternions_are_rejected(q):
    assert mv.gimbal_from_device_status({"q": q, "flags": 0}, 0.0) is None


def test_a_near_unit_quaternion_is_normalised():
    q = [x * 1.01 for x in mv.quaternion_from_euler_deg(0.0, -30.0, 0.0)]
    pan, tilt = mv.gimbal_from_device_status({"q": q, "flags": 0}, 0.0)
    assert tilt == pytest.approx(-30.0, abs=1e-6) and pan == pytest.approx(0.0, abs=1e-6)


# ------------------------------------------------------------------ every message type, any values
JSON_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-45, 3.4e38, -3.4e38, 1e300, 10**400]),
    st.text(max_size=8),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


@st.composite
def message(draw: Any) -> tuple[str, int, dict[str, Any]]:
    name = draw(st.sampled_from(sorted(STREAMS)))
    base = good(name)
    f = dict(base)
    for key in list(base):
        r = draw(st.integers(0, 3))
        if r == 0:
            f[key] = draw(JSON_VALUES)
        elif r == 1 and draw(st.booleans()):
            del f[key]
    if name == "GIMBAL_DEVICE_ATTITUDE_STATUS" and draw(st.booleans()):
        f["q"] = draw(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers()), max_size=5))
    return name, draw(st.sampled_from((source(name), *COMPONENTS))), f


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(message(), min_size=1, max_size=12))
def test_any_field_values_never_raise_nor_reach_the_state_as_non_finite(msgs):
    v = vehicle()
    for k, (name, comp, f) in enumerate(msgs):
        v.handle(name, comp, f, NOW + 0.01 * k)  # never raises
        bad = state_is_finite_or_default(v.state())
        assert not bad, (name, f, bad)
    # a good message afterwards still applies
    for name in ("HEARTBEAT", "ATTITUDE", "GIMBAL_DEVICE_ATTITUDE_STATUS"):
        assert v.handle(name, source(name), good(name), NOW + 1.0), name
    s = v.state()
    assert s.heartbeat_t == s.t == s.gimbal_t == NOW + 1.0 and s.flight_mode == "GUIDED"


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from(sorted(STREAMS)), st.sampled_from(COMPONENTS), st.dictionaries(st.text(max_size=12), JSON_VALUES)
)
def test_arbitrary_objects_of_each_type_never_raise(name, comp, f):
    v = vehicle()
    v.handle(name, comp, f, NOW)
    assert not state_is_finite_or_default(v.state())


def test_px4s_current_mode_keeps_the_mode_fresh_between_its_1_hz_heartbeats():
    """PX4 refuses SET_MESSAGE_INTERVAL for HEARTBEAT (1 Hz, always) but sends CURRENT_MODE at every
    vehicle_status: the mode and its freshness come from either; the armed flag from the heartbeat only."""
    v = vehicle()
    offboard, hold = (6 << 16), (4 << 16) | (3 << 24)  # main << 16 | sub << 24
    assert v.handle("CURRENT_MODE", 1, {"custom_mode": offboard}, NOW)  # before any heartbeat: not applied
    assert v.state().flight_mode == "" and v.state().heartbeat_t == -math.inf
    hb = {"type": 2, "autopilot": 12, "base_mode": 129, "custom_mode": offboard, "system_status": 4}
    assert v.handle("HEARTBEAT", 1, hb, NOW)
    assert v.handle("CURRENT_MODE", 1, {"custom_mode": hold}, NOW + 0.4)  # a pilot's HOLD, 0.6 s before the next
    s = v.state()
    assert (s.flight_mode, s.heartbeat_t, s.armed) == ("HOLD", NOW + 0.4, True)
    v.handle("CURRENT_MODE", 154, {"custom_mode": offboard}, NOW + 0.5)  # not the autopilot's
    assert v.state().flight_mode == "HOLD"
    assert not v.handle("CURRENT_MODE", 1, {"custom_mode": -1}, NOW + 0.6)  # malformed: rejected, state kept
    assert v.state().heartbeat_t == NOW + 0.4
    assert STREAMS["CURRENT_MODE"] == (436, 5.0)


# ------------------------------------------------------------------ the subscription and its supervisor
class FakeDirect:
    """MAVSDK's MavlinkDirect: ``subscribe_message`` yields what the test queued, then raises once."""

    def __init__(self, msgs: list[Any], fail: bool = False) -> None:
        self.msgs = msgs
        self.fail = fail

    async def subscribe_message(self, name: str) -> Any:
        for m in self.msgs:
            yield m
        if self.fail:
            self.fail = False
            raise RuntimeError("MAVSDK stream broke")


def frame(fields_json: str, component: int = 154, system: int = 1) -> Any:
    return SimpleNamespace(system_id=system, component_id=component, fields_json=fields_json)


def test_the_gimbal_subscription_survives_bad_messages():
    v = vehicle()
    q = json.dumps(good("GIMBAL_DEVICE_ATTITUDE_STATUS"))
    v._direct = FakeDirect(
        [frame("{not json"), frame("[1, 2]"), frame('{"q": [0, 0, 0, 0], "flags": 0}'), frame('{"q": null}'), frame(q)]
    )
    asyncio.run(v._subscribe("GIMBAL_DEVICE_ATTITUDE_STATUS"))  # ends only because the fake stream ends
    assert v.rejected.counts["GIMBAL_DEVICE_ATTITUDE_STATUS"] == 4
    assert v.state().gimbal_tilt_deg == pytest.approx(-45.0, abs=1e-6)


def test_a_receive_task_that_ends_is_restarted_and_reported():
    v = vehicle()
    runs = []

    async def body() -> None:
        runs.append(1)
        if len(runs) == 1:
            raise RuntimeError("boom")
        if len(runs) == 2:
            return
        await asyncio.sleep(10)

    async def go() -> None:
        t = asyncio.create_task(v._supervised("mavlink-X", body))
        await asyncio.sleep(0.5)
        t.cancel()
        with pytest.raises(asyncio.CancelledError):
            await t

    asyncio.run(go())
    assert len(runs) == 3 and v.restarts == {"mavlink-X": 2}
    texts = v.drain_reports()
    assert len(texts) == 2 and "failed: RuntimeError: boom" in texts[0] and "ended" in texts[1]
    assert v.drain_reports() == [] and v.link_stats()["task_restarts"] == {"mavlink-X": 2}


# ------------------------------------------------------------------ triage: commands off the wire
def packed(msg: Any, system: int = 255, component: int = 190) -> bytes:
    m = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
    m.robust_parsing = True
    return bytes(msg.pack(m))


def test_commands_are_decoded_as_pymavlink_packs_them():
    long_ = packed(mavlink2.MAVLink_command_long_message(1, 191, 21, 0, 1.5, 0, 2, 0, 0, 0, -7.25))
    verdict, ic = Triage(1).judge(long_, NOW)
    assert verdict == COMMAND and ic == IncomingCommand(21, (1.5, 0.0, 2.0, 0.0, 0.0, 0.0, -7.25), 255, 190, 191)
    int_ = packed(mavlink2.MAVLink_command_int_message(0, 191, 3, 31010, 0, 0, 4.0, 0, 0, 0, 123, 456, 7.0), 42, 1)
    verdict, ic = Triage(1).judge(int_, NOW)
    assert verdict == COMMAND and ic == IncomingCommand(31010, (4.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 42, 1, 191)
    # MAVLink 2 cuts trailing zeros: a command with all-zero params and confirmation is short on the wire
    short = packed(mavlink2.MAVLink_command_long_message(1, 191, 21, 0, 0, 0, 0, 0, 0, 0, 0))
    assert len(short) < 12 + 33
    assert Triage(1).judge(short, NOW) == (COMMAND, IncomingCommand(21, (0.0,) * 7, 255, 190, 191))
    assert Triage(1).judge(packed(mavlink2.MAVLink_command_long_message(7, 191, 21, 0, 0, 0, 0, 0, 0, 0, 0)), NOW)[
        0
    ] == (NOT_OURS)
    bad = bytearray(long_)
    bad[-1] ^= 0xFF
    assert Triage(1).judge(bytes(bad), NOW) == (MALFORMED, None)
    assert header(b"\xfd\x05") is None and Triage(1).judge(b"garbage", NOW) == (MALFORMED, None)


def test_a_telemetry_flood_is_cut_but_a_changed_heartbeat_always_passes():
    tr = Triage(1, rate_hz=10.0, burst=5.0)
    att = packed(mavlink2.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0), 1, 1)
    verdicts = [tr.judge(att, NOW)[0] for _ in range(20)]
    assert verdicts.count(PASS) == 5 and verdicts.count(DUPLICATE) == 15
    assert tr.judge(att, NOW + 1.0)[0] == PASS  # refilled at 10/s
    # a parameter list or an FTP transfer bursts by design: a bucket 20 times larger
    pv = packed(mavlink2.MAVLink_param_value_message(b"X", 1.0, 9, 900, 1), 1, 1)
    verdicts = [tr.judge(pv, NOW)[0] for _ in range(150)]
    assert verdicts.count(PASS) == 100 and verdicts.count(DUPLICATE) == 50
    guided = packed(mavlink2.MAVLink_heartbeat_message(2, 3, 129, 4, 4, 3), 1, 1)
    loiter = packed(mavlink2.MAVLink_heartbeat_message(2, 3, 129, 5, 4, 3), 1, 1)
    for _ in range(20):
        tr.judge(guided, NOW)
    assert tr.judge(guided, NOW)[0] == DUPLICATE and tr.judge(loiter, NOW)[0] == PASS


# ------------------------------------------------------------------ the link's lanes
def intake() -> CommandIntake:
    async def noop(*a: Any) -> None:
        return None

    return CommandIntake(191, (255,), lambda n: ("pad", ""), noop, noop, time.monotonic)


def test_rank_puts_aborts_first_and_strangers_last():
    i = intake()
    assert i.rank(255, mv.MAV_CMD_USER_1, 191) == URGENT
    assert i.rank(255, mv.MAV_CMD_NAV_LAND, 191) == NORMAL
    assert i.rank(42, mv.MAV_CMD_USER_1, 191) == BULK  # not allowed
    assert i.rank(255, mv.MAV_CMD_USER_1, 0) == BULK  # a broadcast: not ours


def test_an_abort_overtakes_queued_commands_and_a_flood_is_shed():
    got: list[IncomingCommand] = []
    link = Link("udpin://127.0.0.1:14540")
    link.route_commands(got.append, 1, intake().rank)

    async def go() -> None:
        link._loop = asyncio.get_running_loop()
        flood = packed(mavlink2.MAVLink_command_long_message(1, 191, 21, 0, 0, 0, 0, 0, 0, 0, 0), 42)
        for _ in range(1000):
            assert link._inbound_datagram(flood, ("127.0.0.1", 9)) == b""
        for k in range(5):  # engages from the allowed station, queued ...
            link._inbound_datagram(packed(mavlink2.MAVLink_command_long_message(1, 191, 21, 0, k, 0, 0, 0, 0, 0, 0)), 0)
        abort = packed(mavlink2.MAVLink_command_long_message(1, 191, 31010, 0, 0, 0, 0, 0, 0, 0, 0))
        link._inbound_datagram(abort, ("127.0.0.1", 9))  # ... then the abort
        await asyncio.sleep(0.05)

    asyncio.run(go())
    assert got[0].command == mv.MAV_CMD_USER_1 and got[0].source_system == 255
    st = link.stats()
    assert st["commands"] == 1006 and st["commands_urgent"] == 1
    # the bulk lane hands on a sample (the intake denies and counts those), the rest is shed
    assert st["commands_bulk_shed"] >= 900 and len(got) == 1 + 5 + (1000 - st["commands_bulk_shed"])


def test_the_shedding_loop_reads_a_flood_and_returns_the_first_datagram_that_matters():
    asyncio.run(_shedding())


async def _shedding() -> None:
    link = Link("udpin://127.0.0.1:14540")
    link.route_commands(lambda ic: None, 1, intake().rank)
    link._loop = asyncio.get_running_loop()
    rx = _Udp("127.0.0.1", 0, listen=True)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.connect(rx.sock.getsockname())
        flood = packed(mavlink2.MAVLink_command_long_message(1, 191, 21, 0, 0, 0, 0, 0, 0, 0, 0), 42)
        abort = packed(mavlink2.MAVLink_command_long_message(1, 191, 31010, 0, 0, 0, 0, 0, 0, 0, 0))
        for _ in range(500):
            tx.send(flood)
        tx.send(abort)
        time.sleep(0.05)
        got = link._shed_bulk(rx)
        returned = 0
        while got is not None and got[0] != abort:  # bulk with a token comes back: the reader's normal path
            returned += 1
            link._inbound_datagram(*got)  # takes the token (the bulk lane's sample)
            got = link._shed_bulk(rx)
        assert got is not None and got[0] == abort
        assert returned <= 60  # the bucket's burst, and what refilled meanwhile
        assert link.stats()["commands_bulk_shed"] >= 500 - 60
        assert link._shed_bulk(rx) is None  # empty now
    finally:
        tx.close()
        rx.close()


def test_kernel_drops_make_the_link_overloaded():
    rx = _Udp("127.0.0.1", 0, listen=True)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a tiny buffer: it overflows at once
        tx.connect(rx.sock.getsockname())
        for _ in range(2000):
            tx.send(b"x" * 64)
        n = 0
        while rx.recv(0.1) is not None:
            n += 1
        assert 0 < n < 2000 and rx.kernel_drops == 0
        tx.send(b"y")  # the count comes with each datagram queued after a drop
        assert rx.recv(0.5) is not None and rx.kernel_drops == 2000 - n
    finally:
        tx.close()
        rx.close()
    link = Link("udpin://127.0.0.1:14540")
    assert not link.overloaded(time.monotonic())
    link._overload("kernel_drops", "test")
    assert link.overloaded(time.monotonic()) and not link.overloaded(time.monotonic() + 5.0)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_any_datagram_is_judged_without_raising(data):
    link = Link("udpin://127.0.0.1:14540")
    link.route_commands(lambda ic: None, 1, intake().rank)

    async def go() -> None:
        link._loop = asyncio.get_running_loop()
        out = link._inbound_datagram(data, ("127.0.0.1", 9))
        assert isinstance(out, bytes)

    asyncio.run(go())


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(st.lists(message(), min_size=1, max_size=10))
def test_the_control_tick_reads_any_state_the_messages_leave(cfg, msgs):
    """What the tick does with the state (telemetry, health, the supervisor) never raises, whatever
    arrived, and the supervisor's decision never moves the vehicle on it unless the state is sane."""
    from collections import deque

    from touchdownd.daemon.control import Controller
    from touchdownd.daemon.supervisor import Action, Request, SupervisorState, supervise

    v = vehicle()
    detect = SimpleNamespace(alive=True, last_valid_frame_t=NOW + 1.0, detection=None, detection_at=None, pad=cfg.pad)
    c = Controller(cfg, v, detect, None, None, lambda: NOW, None, deque())  # type: ignore[arg-type]
    for k, (name, comp, f) in enumerate(msgs):
        v.handle(name, comp, f, NOW + 0.01 * k)
    now = NOW + 0.5
    vs = v.state()
    c.telemetry(vs, now)
    h = c.health(vs, now)
    s, d = supervise(SupervisorState(), h, now, c.limits, Request("engage"))
    if d.action is Action.POLICY:  # engaged at once: only on a fresh, armed, airborne, GUIDED vehicle
        assert vs.flight_mode == c.limits.handover_mode and vs.armed and vs.in_air
        assert math.isfinite(vs.t) and math.isfinite(vs.heartbeat_t)
