"""Contract tests for the defects the adversarial campaign found (issue 8).

The real daemon against the scripted peers (touchdownd.faults.peers), as in
test_daemon_contract.py: floods, broadcasts, lost and refused mode changes,
late hand-overs, telemetry from the wrong component, mode names the autopilot
does not have, pad changes off the tick.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import os
import subprocess
import sys
import threading
import time

import pytest
import yaml
from mavpeer import FakeCopter, FakeGCS
from test_daemon_contract import (
    ACCEPTED,
    CAMERA,
    DENIED,
    FAILED,
    IN_PROGRESS,
    NAV_LAND,
    USER_1,
    Rig,
    _write_config,
    free_udp_port,
    run,
    setpoints,
    until,
)
from test_daemon_contract import pad_video as pad_video  # noqa: F401  (the fixture)

from touchdownd.daemon.camera import OpenCVCamera
from touchdownd.daemon.status import request
from touchdownd.faults.rig import campaign_config, px4_modes
from touchdownd.records import Mode

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

UNSUPPORTED, TEMPORARILY_REJECTED = 3, 1


def is_zero(s) -> bool:
    return s.fields["vx"] == s.fields["vy"] == s.fields["vz"] == s.fields["yaw_rate"] == 0.0


def mode_requests(copter: FakeCopter, mode_number: int, since: float = 0.0):
    return [
        m
        for m in copter.messages("COMMAND_LONG", since)
        if m.fields["command"] == 176 and m.fields["param2"] == mode_number
    ]


def acks_from_us(gcs: FakeGCS, command: int, since: float = 0.0):
    return [r for r in gcs.acks(command, since) if r.src[1] == 191]


class Flood(threading.Thread):
    """Another system sending NAV_LAND to touchdownd at ``rate_hz`` for ``duration_s``."""

    def __init__(self, port: int, rate_hz: float, duration_s: float, sysid: int = 42) -> None:
        super().__init__(daemon=True, name="flood")
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=190)
        self.rate_hz, self.duration_s = rate_hz, duration_s
        self.sent = 0

    def run(self) -> None:
        t0 = time.monotonic()
        while (now := time.monotonic()) - t0 < self.duration_s:
            due = int((now - t0) * self.rate_hz)
            while self.sent < due:
                self.conn.mav.command_long_send(1, 191, NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
                self.sent += 1
            time.sleep(0.001)
        self.conn.close()


# ------------------------------------------------------------------ the command path
def test_an_abort_is_acknowledged_within_half_a_second_under_a_2000_hz_flood(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        try:
            await rig.start()
            await rig.engage()
            flood = Flood(rig.port, 2000.0, 3.0)
            flood.start()
            await asyncio.sleep(1.0)
            ta = rig.gcs.command(USER_1)
            ack = await asyncio.to_thread(rig.gcs.wait_ack, USER_1, ACCEPTED, 5.0, ta)
            assert ack.t - ta < 0.5, f"abort ACKed {ack.t - ta:.3f} s after it was sent"
            c = await asyncio.to_thread(rig.copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == 176, 5.0, ta)
            assert c.fields["param2"] == 5  # the fallback, LOITER
            late = [s for s in setpoints(rig.copter, ta + 0.5) if not is_zero(s)]
            assert not late, "moving setpoints after the abort"
            await asyncio.to_thread(flood.join, 10.0)
            assert flood.sent >= 4000
            st = await request(rig.cfg.daemon.status_socket, {"cmd": "status"})
            # the flood arrived and was shed by the link (a sample denied by the intake), never queued
            link = st["link"]["link"]
            assert link["commands"] > 4000 and link["commands_bulk_shed"] > 3000
            assert st["commands"]["denied_source"] + link["commands_bulk_shed"] >= link["commands"] - 5
            assert rig.daemon.sup.engagement.value == "idle"
        finally:
            await rig.close()

    run(go())


def test_a_broadcast_land_is_not_an_engage(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="LOITER")
        try:
            await rig.start()
            t = rig.gcs.command(NAV_LAND, target_component=0)  # "land now" to the whole vehicle
            await asyncio.sleep(1.0)
            assert not acks_from_us(rig.gcs, NAV_LAND, t)
            assert not [m for m in rig.copter.messages("COMMAND_LONG", t) if m.fields["command"] == 176]
            assert not setpoints(rig.copter) and rig.daemon.sup.engagement.value == "idle"
            st = await request(rig.cfg.daemon.status_socket, {"cmd": "status"})
            assert st["commands"]["ignored_not_ours"] >= 1
        finally:
            await rig.close()

    run(go())


def test_unknown_commands_addressed_to_us_are_answered_unsupported(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        try:
            await rig.start()
            t = rig.gcs.command(31011)
            ack = await asyncio.to_thread(rig.gcs.wait_ack, 31011, UNSUPPORTED, 5.0, t)
            assert ack.src == (1, 191)
        finally:
            await rig.close()

    run(go())


# ------------------------------------------------------------------ mode changes, confirmed
def test_a_refused_guided_fails_the_engage_at_once(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="LOITER")
        rig.copter.refuse_modes = {"GUIDED"}
        try:
            await rig.start()
            t = rig.gcs.command(NAV_LAND)
            await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, IN_PROGRESS, 5.0, t)
            ack = await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, FAILED, 5.0, t)
            assert ack.t - t < rig.cfg.daemon.safety.engage_timeout_s  # on the refusal, not the timeout
            await asyncio.to_thread(rig.gcs.wait_text, "refused GUIDED (DENIED)", 5.0, t)
            assert not setpoints(rig.copter)
        finally:
            await rig.close()

    run(go())


def test_a_late_guided_is_held_still_and_handed_back(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="LOITER")
        rig.copter.mode_delay_s = 4.0  # GUIDED shows after the 3 s engage timeout
        try:
            await rig.start()
            t = rig.gcs.command(NAV_LAND)
            await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, FAILED, 8.0, t)
            await until(lambda: rig.copter.mode == "GUIDED", 5.0, "the late GUIDED")
            tg = time.monotonic()
            rig.copter.mode_delay_s = 0.0
            await asyncio.to_thread(rig.gcs.wait_text, "arrived after the engage had failed", 5.0, t)
            c = await asyncio.to_thread(
                rig.copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == 176 and f["param2"] == 5, 5.0, tg
            )
            held = [s for s in setpoints(rig.copter, tg) if s.t < c.t]
            assert held and all(is_zero(s) for s in held)
            await until(lambda: rig.copter.mode == "LOITER", 5.0, "handed back")
            await asyncio.to_thread(rig.gcs.wait_text, "LOITER confirmed", 5.0, tg)
        finally:
            await rig.close()

    run(go())


def test_a_lost_fallback_is_sent_again_and_released_only_when_confirmed(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        try:
            await rig.start()
            await rig.engage()
            rig.copter.lose_commands = {176: 2}  # the first two DO_SET_MODE LOITER never arrive
            ta = rig.gcs.command(USER_1)
            await asyncio.to_thread(rig.gcs.wait_ack, USER_1, ACCEPTED, 5.0, ta)
            await until(lambda: rig.copter.mode == "LOITER", 10.0, "LOITER")
            t_loiter = time.monotonic()
            await asyncio.to_thread(rig.gcs.wait_text, "released (LOITER confirmed)", 5.0, ta)
            asked = mode_requests(rig.copter, 5, ta)  # the one that arrived (the lost two were never recorded)
            assert len(asked) == 1 and rig.copter.lose_commands[176] == 0
            held = [s for s in setpoints(rig.copter, ta + 0.1) if s.t < t_loiter - 0.1]
            assert len(held) >= 15 and all(is_zero(s) for s in held)  # still held when the first LOITER was lost
            assert not [txt for txt in rig.gcs.texts(ta) if "released" in txt and "confirmed" not in txt]
        finally:
            await rig.close()

    run(go())


def test_a_refused_fallback_keeps_the_vehicle_stopped_and_says_so(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        try:
            await rig.start()
            await rig.engage()
            rig.copter.refuse_modes = {"LOITER"}
            ta = rig.gcs.command(USER_1)
            await asyncio.to_thread(rig.gcs.wait_text, "fallback LOITER refused (DENIED)", 5.0, ta)
            t1 = time.monotonic()
            await asyncio.sleep(1.0)
            held = setpoints(rig.copter, t1)
            assert len(held) >= 10 and all(is_zero(s) for s in held)  # still held, still ours
            st = await request(rig.cfg.daemon.status_socket, {"cmd": "status"})
            assert st["engagement"] == "holding" and "refused" in st["mode_failure"]
            assert not [txt for txt in rig.gcs.texts(ta) if "released" in txt]
            # the pilot takes over: setpoints stop at once
            tp = time.monotonic()
            rig.copter.mode = "POSHOLD"
            await asyncio.to_thread(rig.gcs.wait_text, "aborted: pilot", 5.0, tp)
            await asyncio.sleep(0.6)
            assert not setpoints(rig.copter, tp + 0.5)
        finally:
            await rig.close()

    run(go())


def test_a_lost_land_is_sent_again_and_the_vehicle_lands(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        try:
            d = await rig.start()
            await rig.engage()
            rig.copter.lose_commands = {21: 1}  # the commit's LAND is lost once
            tc = time.monotonic()
            # the policy reaches commit (injected: the pad video cannot be descended onto)
            d.controller.policy = dataclasses.replace(d.controller.policy, mode=Mode.COMMIT)
            await until(lambda: rig.copter.mode == "LAND", 5.0, "LAND")
            lands = [m for m in rig.copter.messages("COMMAND_LONG", tc) if m.fields["command"] == 21]
            assert len(lands) == 1 and rig.copter.lose_commands[21] == 0  # the second one arrived
            held = [s for s in setpoints(rig.copter, tc + 0.1) if s.t < lands[0].t]
            assert held and all(is_zero(s) for s in held)  # held still in GUIDED meanwhile
            await asyncio.to_thread(rig.gcs.wait_text, "landed", 5.0, tc)
        finally:
            await rig.close()

    run(go())


# ------------------------------------------------------------------ whom we believe
def test_vehicle_telemetry_is_taken_from_the_autopilot_component_only(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        other = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rig.port}", source_system=1, source_component=154)
        try:
            await rig.start()
            await rig.engage()
            for _ in range(20):  # a gimbal's ATTITUDE and a camera-like SYS_STATUS on the same system
                other.mav.attitude_send(0, 0.0, 0.0, math.radians(200.0), 0.0, 0.0, 0.0)
                other.mav.sys_status_send(0, 0, 0, 500, 12000, 0, 5, 0, 0, 0, 0, 0, 0)
                await asyncio.sleep(0.02)
            s = rig.vehicle.state()
            assert s.heading_deg == pytest.approx(30.0, abs=1e-3) and s.battery_pct == 80
            assert rig.daemon.sup.engagement.value == "engaged"
            # the autopilot's attitude stops while the gimbal's goes on: stale, held, fallback
            t = time.monotonic()
            rig.copter.send_attitude = False
            stop = asyncio.Event()

            async def gimbal_attitude() -> None:
                while not stop.is_set():
                    other.mav.attitude_send(0, 0.0, 0.0, math.radians(30.0), 0.0, 0.0, 0.0)
                    await asyncio.sleep(0.05)

            task = asyncio.create_task(gimbal_attitude())
            await asyncio.to_thread(rig.gcs.wait_text, "stale telemetry", 5.0, t)
            stop.set()
            await task
        finally:
            other.close()
            await rig.close()

    run(go())


# ------------------------------------------------------------------ mode names vs the autopilot
@pytest.mark.parametrize(
    "px4,safety,needle",
    [
        (True, {}, "daemon.safety.handover_mode = 'GUIDED': PX4 has no such mode (its counterpart on PX4 is OFFBOARD)"),
        (
            True,
            {"handover_mode": "OFFBOARD"},
            "fallback_mode = 'LOITER': PX4 has no such mode (its counterpart on PX4 is HOLD)",
        ),
        (
            False,
            {"fallback_mode": "HOLD"},
            "fallback_mode = 'HOLD': ArduPilot Copter has no such mode (its counterpart",
        ),
        (False, {"handover_mode": "OFFBOARD"}, "handover_mode = 'OFFBOARD': ArduPilot Copter has no such mode"),
    ],
)
def test_mode_names_the_autopilot_lacks_refuse_to_start(cfg, tmp_path, pad_video, px4, safety, needle):
    port = free_udp_port()
    path = _write_config(cfg, tmp_path, port, pad_video)
    data = yaml.safe_load(path.read_text())
    data["daemon"]["safety"].update(safety)
    path.write_text(yaml.safe_dump(data))
    copter = FakeCopter(port, mode="POSCTL" if px4 else "LOITER", px4=px4).start()
    try:
        r = subprocess.run(
            [sys.executable, "-m", "touchdownd.cli", "--config", str(path), "run"], capture_output=True, timeout=60
        )
        err = r.stderr.decode()
        assert r.returncode == 2 and needle in err and "Traceback" not in err, err
        assert not [m for m in copter.received if m.type not in ("HEARTBEAT", "PING", "COMMAND_LONG")]
        assert not [m for m in copter.received if m.type == "COMMAND_LONG" and m.fields["command"] not in (512, 520)]
    finally:
        copter.stop()


# ------------------------------------------------------------------ pad changes off the tick
def test_an_engage_naming_another_pad_loads_it_off_the_tick_and_a_refused_one_loads_nothing(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        rig.copter.armed = False
        try:
            d = await rig.start()
            await until(lambda: not rig.vehicle.state().armed)
            restarts = d.worker_restarts
            t = rig.gcs.command(NAV_LAND, 0, 0, 2)  # pad 2, while not armed
            await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, DENIED, 5.0, t)
            await asyncio.sleep(0.3)
            assert d.worker_restarts == restarts and d.detect.pad == cfg.pad  # nothing reloaded
            rig.copter.armed = True
            await until(lambda: rig.vehicle.state().armed)
            t = rig.gcs.command(NAV_LAND, 0, 0, 2)
            await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, IN_PROGRESS, 5.0, t)
            ticks = d.ticks
            await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, ACCEPTED, 15.0, t)
            assert d.detect.pad == cfg.daemon.pads[1] and d.worker_restarts == restarts + 1
            assert d.ticks - ticks >= 3  # the tick went on while the worker started
        finally:
            await rig.close()

    run(go())


# ------------------------------------------------------------------ MAVLink 2 signing
def test_with_signing_forged_unsigned_heartbeats_and_commands_never_reach_the_daemon(cfg, tmp_path, pad_video):
    from touchdownd.vehicle.mavsdk_vehicle import MavsdkVehicle
    from touchdownd.vehicle.signed_link import SignedLink

    key = bytes(range(32))

    async def go():
        port = free_udp_port()
        rig = Rig.__new__(Rig)
        rig.port = port
        rig.cfg = campaign_config(cfg, tmp_path, port, pad_video)
        rig.copter = FakeCopter(port, mode="GUIDED", signing_key=key).start()
        rig.gcs = FakeGCS(port, 255, signing_key=key)
        rig.model = rig.cfg.cameras[CAMERA]
        rig.camera = OpenCVCamera(str(pad_video), CAMERA, 0.5, loop_file=True)
        url = rig.cfg.daemon.connection
        rig.vehicle = MavsdkVehicle(url, signing=SignedLink(url, key, 1))
        rig.daemon, rig.task, rig.fail_starts = None, None, 0
        forger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        stranger = FakeGCS(port, 255)  # the allowed system id, but no key
        try:
            await rig.start()
            # an unsigned engage from a station claiming the allowed id: never seen, never answered
            t = stranger.command(NAV_LAND)
            await asyncio.sleep(1.0)
            assert not acks_from_us(stranger, NAV_LAND, t) and rig.daemon.sup.engagement.value == "idle"
            # the signed station engages
            await rig.engage()
            # a forged autopilot heartbeat (LOITER) while engaged: dropped, no "pilot" abort
            t = time.monotonic()
            for _ in range(10):
                forger.mav.heartbeat_send(2, 3, 1 | 128, 5, 4)
                await asyncio.sleep(0.05)
            await asyncio.sleep(0.3)
            assert rig.daemon.sup.engagement.value == "engaged"
            assert not [x for x in rig.gcs.texts(t) if "aborted" in x]
            st = await request(rig.cfg.daemon.status_socket, {"cmd": "status"})
            sg = st["link"]["signing"]
            assert sg["drop_unsigned"] >= 10, sg
        finally:
            forger.close()
            stranger.stop()
            await rig.close()

    run(go())


# ------------------------------------------------------------------ PX4 (scripted peer only: no PX4 SITL here)
def test_px4_offboard_handover_and_hold_fallback_against_the_scripted_peer(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="POSCTL", px4=True)
        rig.cfg = px4_modes(rig.cfg)
        try:
            await rig.start()
            assert rig.vehicle.state().autopilot == "px4"
            t = rig.gcs.command(NAV_LAND)
            c = await asyncio.to_thread(rig.copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == 176, 5.0, t)
            assert (c.fields["param2"], c.fields["param3"]) == (6, 0)  # OFFBOARD
            before = [s for s in setpoints(rig.copter, t) if s.t < c.t + 0.01]
            assert before and all(is_zero(s) for s in before)  # PX4 takes OFFBOARD only while setpoints stream
            await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, ACCEPTED, 5.0, t)
            # the gimbal through PX4's manager: primary control first, then GIMBAL_MANAGER_SET_ATTITUDE
            # (PX4 has no handler for GIMBAL_MANAGER_SET_PITCHYAW), which the peer obeys only from 1/191
            g = await asyncio.to_thread(rig.copter.wait_for, "GIMBAL_MANAGER_SET_ATTITUDE", None, 5.0, t)
            assert g.src == (1, 191) and rig.copter.gimbal_control == (1, 191)
            assert not rig.copter.messages("GIMBAL_MANAGER_SET_PITCHYAW", t)
            ta = rig.gcs.command(USER_1)
            await asyncio.to_thread(rig.gcs.wait_ack, USER_1, ACCEPTED, 5.0, ta)
            h = await asyncio.to_thread(
                rig.copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == 176 and f["param2"] == 4, 5.0, ta
            )
            assert h.fields["param3"] == 3  # AUTO.LOITER: PX4's HOLD
            await asyncio.to_thread(rig.gcs.wait_text, "released (HOLD confirmed)", 5.0, ta)
            assert rig.copter.mode == "HOLD"
            assert rig.copter.gimbal_control == (0, 0)  # given back
        finally:
            await rig.close()

    run(go())


def test_px4_refusing_offboard_fails_the_engage_without_flying(cfg, tmp_path, pad_video):
    """PX4 answers a mode it cannot enter TEMPORARILY_REJECTED (not DENIED): touchdownd asks again
    every mode_retry_s, streaming zeros (PX4 needs the stream), and fails the engage after
    engage_timeout_s with the vehicle still in the pilot's mode, having flown nothing but zeros."""

    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="HOLD", px4=True)
        rig.copter.refuse_modes = {"OFFBOARD"}
        rig.cfg = px4_modes(rig.cfg)
        try:
            await rig.start()
            t = rig.gcs.command(NAV_LAND)
            text = await asyncio.to_thread(rig.gcs.wait_text, "engage failed", 10.0, t)
            assert "still in HOLD" in text, text
            asks = [m for m in rig.copter.messages("COMMAND_LONG", t) if m.fields["command"] == 176]
            assert len(asks) >= 3  # asked again (TEMPORARILY_REJECTED is no refusal)
            assert all(is_zero(sp) for sp in setpoints(rig.copter, t))
            await asyncio.sleep(0.5)
            assert not setpoints(rig.copter, time.monotonic() - 0.3)  # and nothing after the failure
            assert rig.copter.mode == "HOLD"
        finally:
            await rig.close()

    run(go())
