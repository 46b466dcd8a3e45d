"""Contract tests: the real daemon (MAVSDK adapter, worker, camera, socket)
against a scripted MAVLink peer (pymavlink) on 127.0.0.1.

They check what goes on the wire: setpoint frame, type mask and yaw-rate
sign; gimbal messages; the engage/abort ACK flow; source-id filtering;
pilot override; stale telemetry; worker crash and restart; SIGTERM.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from mavpeer import FakeCopter, FakeGCS, poll

from touchdownd.config import CONFIG_DIR
from touchdownd.daemon.app import Daemon
from touchdownd.daemon.build import build_daemon
from touchdownd.daemon.camera import OpenCVCamera
from touchdownd.daemon.status import request
from touchdownd.faults.rig import CAMERA, campaign_config, free_udp_port, px4_modes, render_pad_video
from touchdownd.perception.worker import DetectionWorker
from touchdownd.vehicle import mavlink as mv
from touchdownd.vehicle.mavsdk_vehicle import MavsdkVehicle

NAV_LAND, USER_1 = 21, 31010
ACCEPTED, DENIED, FAILED, IN_PROGRESS = 0, 2, 4, 5


@pytest.fixture(scope="module")
def pad_video(tmp_path_factory, cfg) -> Path:
    """A short MJPEG file of the pad seen ahead-and-below by the wide camera (8 m, 8 m up)."""
    path = render_pad_video(tmp_path_factory.mktemp("video") / "pad.avi", cfg)
    assert path.stat().st_size > 0
    return path


class Rig:
    """Daemon + fake copter + ground station, all live."""

    stereo: OpenCVCamera | None = None  # a stereo pair source (daemon.geometric); a class default for Rig.__new__ users

    def __init__(self, cfg, tmp_path: Path, video: Path, mode: str = "LOITER", px4: bool = False) -> None:
        self.port = free_udp_port()
        self.cfg = campaign_config(cfg, tmp_path, self.port, video)
        self.copter = FakeCopter(self.port, mode=mode, px4=px4).start()
        self.gcs = FakeGCS(self.port, 255)
        model = self.cfg.cameras[CAMERA]
        self.camera = OpenCVCamera(str(video), CAMERA, 0.5, loop_file=True)
        self.vehicle = MavsdkVehicle(self.cfg.daemon.connection)
        self.daemon: Daemon | None = None
        self.task: asyncio.Task[int] | None = None
        self.model = model
        self.fail_starts = 0  # the next this many worker starts raise, as a broken install would

    async def start(self, valid_frames: bool = True) -> Daemon:
        await self.vehicle.connect(10.0)
        self.camera.start()
        cfg, model = self.cfg, self.model

        def worker(pad: str) -> DetectionWorker:
            if self.fail_starts > 0:
                self.fail_starts -= 1
                raise RuntimeError("marker worker exited during start-up (test)")
            return DetectionWorker(cfg.pads[pad], cfg.detector, {model.name: model})

        if self.stereo is not None:
            self.stereo.start()
        self.daemon = build_daemon(cfg, self.vehicle, self.camera, stereo_source=self.stereo, worker=worker)
        self.task = asyncio.create_task(self.daemon.run())
        await until(lambda: self.daemon.status_server is not None and Path(cfg.daemon.status_socket).exists())
        await until(lambda: math.isfinite(self.vehicle.state().heartbeat_t) and self.camera.latest() is not None)
        # an engage needs a frame the detect loop has taken (a loaded machine takes a while)
        if valid_frames:
            await until(lambda: math.isfinite(self.daemon.detect.last_valid_frame_t), 15.0, "a valid frame")
        # the daemon must know the GCS's address before a test expects its STATUSTEXTs there
        await asyncio.to_thread(self.gcs.wait_heard_from, 191, 10.0)
        return self.daemon

    async def close(self) -> None:
        if self.daemon is not None:
            self.daemon.stop_event.set()
        if self.task is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self.task, 15.0)
        self.camera.close()
        if self.stereo is not None:
            self.stereo.close()
        await self.vehicle.close()
        self.gcs.stop()
        self.copter.stop()

    async def engage(self) -> float:
        t = self.gcs.command(NAV_LAND)
        await asyncio.to_thread(self.gcs.wait_ack, NAV_LAND, ACCEPTED, 10.0, t)
        return t


async def until(pred, timeout: float = 15.0, what: str = "condition") -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        await asyncio.sleep(0.02)
    raise AssertionError(f"{what} not reached within {timeout} s")


def run(coro):
    return asyncio.run(coro)


def setpoints(copter: FakeCopter, since: float = 0.0):
    return copter.messages("SET_POSITION_TARGET_LOCAL_NED", since)


# ------------------------------------------------------------------ the wire
def test_setpoint_and_gimbal_messages_on_the_wire(cfg):
    async def go():
        port = free_udp_port()
        copter = FakeCopter(port).start()
        v = MavsdkVehicle(f"udpin://127.0.0.1:{port}")
        try:
            await v.connect(10.0)
            t = time.monotonic()
            await v.send_velocity(1.5, -0.5, -0.25, 10.0)
            sp = await asyncio.to_thread(copter.wait_for, "SET_POSITION_TARGET_LOCAL_NED", None, 5.0, t)
            f = sp.fields
            assert sp.src == (1, 191)  # touchdownd is the onboard computer, component 191
            assert f["coordinate_frame"] == 8 and f["type_mask"] == 0x5C7
            assert (f["target_system"], f["target_component"]) == (1, 1)
            assert f["vx"] == pytest.approx(1.5) and f["vy"] == pytest.approx(-0.5)
            assert f["vz"] == pytest.approx(0.25)  # up -0.25 m/s = down +0.25 (NED)
            assert f["yaw_rate"] == pytest.approx(math.radians(10.0), rel=1e-6)  # clockwise positive, rad/s
            # gimbal: angles
            await v.send_gimbal(mv.GimbalTarget(True, -90.0, 15.0))
            g = await asyncio.to_thread(copter.wait_for, "GIMBAL_MANAGER_SET_PITCHYAW", None, 5.0, t)
            assert g.fields["pitch"] == pytest.approx(math.radians(-90.0)) and g.fields["yaw"] == pytest.approx(
                math.radians(15.0)
            )
            assert math.isnan(g.fields["pitch_rate"]) and math.isnan(g.fields["yaw_rate"])
            assert g.fields["flags"] == 0 and g.fields["gimbal_device_id"] == 0
            # primary gimbal control asked for before it (PX4's manager obeys only the one in control), once:
            # DO_GIMBAL_MANAGER_CONFIGURE with touchdownd's own system and component
            take = copter.wait_for("COMMAND_LONG", lambda f: f["command"] == 1001, 0.1, t)
            assert take.t <= g.t and (take.fields["param1"], take.fields["param2"]) == (1.0, 191.0)
            assert (take.fields["param3"], take.fields["param4"]) == (-1.0, -1.0)  # secondary control unchanged
            # gimbal: rates (NaN angles), deg/s -> rad/s
            t2 = time.monotonic()
            await v.send_gimbal(mv.GimbalTarget(False, -10.0, 5.0))
            g = await asyncio.to_thread(copter.wait_for, "GIMBAL_MANAGER_SET_PITCHYAW", None, 5.0, t2)
            assert math.isnan(g.fields["pitch"]) and math.isnan(g.fields["yaw"])
            assert g.fields["pitch_rate"] == pytest.approx(math.radians(-10.0))
            assert g.fields["yaw_rate"] == pytest.approx(math.radians(5.0))
            assert len([m for m in copter.messages("COMMAND_LONG", t) if m.fields["command"] == 1001]) == 1
            # mode change, by number, with the armed flag as the heartbeat says
            await until(lambda: v.state().armed)
            await v.set_mode("GUIDED")
            c = await asyncio.to_thread(copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == 176, 5.0, t)
            assert c.fields["param1"] == 1 | 128 and c.fields["param2"] == 4
            # telemetry came in: heading, gimbal (vehicle-relative yaw), mode, in-air
            await until(lambda: v.state().flight_mode == "GUIDED")
            s = v.state()
            assert s.heading_deg == pytest.approx(30.0, abs=1e-3) and s.in_air and s.armed
            assert s.gimbal_tilt_deg == pytest.approx(-90.0, abs=0.5)
        finally:
            await v.close()
            copter.stop()

    run(go())


def test_mount_control_fallback_sends_angles_only(cfg):
    async def go():
        port = free_udp_port()
        copter = FakeCopter(port).start()
        v = MavsdkVehicle(f"udpin://127.0.0.1:{port}", gimbal_protocol="mount", control_period_s=0.05)
        try:
            await v.connect(10.0)
            await until(lambda: math.isfinite(v.state().gimbal_tilt_deg))
            t = time.monotonic()
            await v.send_gimbal(mv.GimbalTarget(False, -20.0, 10.0))  # rates: integrated one period
            c = await asyncio.to_thread(copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == 205, 5.0, t)
            tilt0 = v.state().gimbal_tilt_deg
            assert c.fields["param1"] == pytest.approx(tilt0 - 1.0, abs=0.2)
            assert c.fields["param7"] == 2  # MAVLINK_TARGETING
        finally:
            await v.close()
            copter.stop()

    run(go())


# ------------------------------------------------------------------ engage / abort
def test_engage_ack_flow_setpoint_stream_and_abort(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="LOITER")
        try:
            await rig.start()
            assert not setpoints(rig.copter)  # nothing before an engage
            t = rig.gcs.command(NAV_LAND)
            await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, IN_PROGRESS, 5.0, t)
            c = await asyncio.to_thread(rig.copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == 176, 5.0, t)
            assert c.fields["param2"] == 4  # asked for GUIDED
            await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, ACCEPTED, 5.0, t)
            await asyncio.to_thread(rig.gcs.wait_text, "engaged", 5.0, t)
            # setpoints stream at the control rate while engaged
            t1 = time.monotonic()
            await asyncio.sleep(1.0)
            sps = setpoints(rig.copter, t1)
            assert len(sps) >= 10, f"{len(sps)} setpoints in 1 s"
            assert all(s.fields["coordinate_frame"] == 8 and s.fields["type_mask"] == 0x5C7 for s in sps)
            assert all(max(abs(s.fields[k]) for k in ("vx", "vy", "vz")) <= 2.0 for s in sps)
            # the pad is in the video: detected, the policy leaves search and steers the gimbal
            await until(lambda: rig.daemon.detection is not None, 10.0, "a detection")
            await asyncio.to_thread(rig.copter.wait_for, "GIMBAL_MANAGER_SET_PITCHYAW", None, 5.0, t)
            await asyncio.to_thread(rig.gcs.wait_text, "aim_camera", 10.0, t)
            st = await request(rig.cfg.daemon.status_socket, {"cmd": "status"})
            assert st["engaged"] and st["vehicle"]["flight_mode"] == "GUIDED" and st["worker"]["alive"]
            # abort: ACCEPTED, zero velocity, then the fallback (LOITER) and no more setpoints
            ta = rig.gcs.command(USER_1)
            await asyncio.to_thread(rig.gcs.wait_ack, USER_1, ACCEPTED, 5.0, ta)
            c = await asyncio.to_thread(
                rig.copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == 176 and f["param2"] == 5, 5.0, ta
            )
            zeros = [s for s in setpoints(rig.copter, ta + 0.1) if s.t < c.t]
            assert zeros and all(s.fields["vx"] == s.fields["vy"] == s.fields["vz"] == 0.0 for s in zeros)
            await asyncio.to_thread(rig.gcs.wait_text, "aborted: operator", 5.0, ta)
            await asyncio.sleep(0.5)
            t2 = time.monotonic()
            await asyncio.sleep(0.5)
            assert not setpoints(rig.copter, t2)
            # a flight log was written for the engagement
            logs = list(Path(rig.cfg.daemon.recorder.dir).glob("flight-*.jsonl"))
            assert len(logs) == 1 and logs[0].stat().st_size > 0
        finally:
            await rig.close()

    run(go())


def test_commands_from_other_systems_and_unknown_pads_are_denied(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        stranger = FakeGCS(rig.port, 42)
        try:
            await rig.start()
            t = stranger.command(NAV_LAND)
            await asyncio.to_thread(stranger.wait_ack, NAV_LAND, DENIED, 5.0, t)
            await asyncio.to_thread(rig.gcs.wait_text, "system 42", 5.0, t)
            t = rig.gcs.command(NAV_LAND, 0, 0, 9)  # param3 = pad 9: not configured
            await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, DENIED, 5.0, t)
            await asyncio.to_thread(rig.gcs.wait_text, "unknown pad 9", 5.0, t)
            t = rig.gcs.command(USER_1)  # abort while idle
            await asyncio.to_thread(rig.gcs.wait_ack, USER_1, DENIED, 5.0, t)
            await asyncio.sleep(0.3)
            assert not setpoints(rig.copter)
            assert rig.daemon.sup.engagement.value == "idle"
        finally:
            stranger.stop()
            await rig.close()

    run(go())


def test_engage_refused_on_the_ground_never_arms_or_takes_off(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        rig.copter.in_air = False
        rig.copter.armed = False
        try:
            await rig.start()
            await until(lambda: not rig.vehicle.state().in_air)
            t = rig.gcs.command(NAV_LAND)
            await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, DENIED, 5.0, t)
            await asyncio.to_thread(rig.gcs.wait_text, "not armed", 5.0, t)
            await asyncio.sleep(0.3)
            cmds = [m.fields["command"] for m in rig.copter.messages("COMMAND_LONG")]
            assert 400 not in cmds and 22 not in cmds and 176 not in cmds  # no arm, takeoff or mode change
            assert not setpoints(rig.copter)
        finally:
            await rig.close()

    run(go())


# ------------------------------------------------------------------ safety paths
def test_pilot_mode_change_stops_setpoints_within_half_a_second(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        try:
            await rig.start()
            await rig.engage()
            await asyncio.sleep(0.5)
            t = time.monotonic()
            rig.copter.mode = "LOITER"  # the pilot flips the mode switch
            await asyncio.to_thread(rig.gcs.wait_text, "aborted: pilot", 5.0, t)
            await asyncio.sleep(1.0)
            late = [s for s in setpoints(rig.copter, t) if s.t > t + 0.5]
            assert not late, f"{len(late)} setpoints more than 0.5 s after the pilot's mode change"
            modes = [m for m in rig.copter.messages("COMMAND_LONG", t) if m.fields["command"] == 176]
            assert not modes, "touchdownd changed the mode after the pilot took over"
            assert rig.copter.mode == "LOITER"
            st = await request(rig.cfg.daemon.status_socket, {"cmd": "status"})
            assert not st["engaged"] and st["reason"] == "aborted: pilot"
        finally:
            await rig.close()

    run(go())


def test_stale_telemetry_holds_still_then_falls_back(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        try:
            await rig.start()
            await rig.engage()
            await asyncio.sleep(0.3)
            t = time.monotonic()
            rig.copter.send_attitude = False  # attitude stops; heartbeats go on
            c = await asyncio.to_thread(
                rig.copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == 176 and f["param2"] == 5, 6.0, t
            )
            held = [s for s in setpoints(rig.copter, t + 1.2) if s.t < c.t]
            assert held and all(
                s.fields["vx"] == s.fields["vy"] == s.fields["vz"] == s.fields["yaw_rate"] == 0.0 for s in held
            )
            await asyncio.to_thread(rig.gcs.wait_text, "stale telemetry", 5.0, t)
        finally:
            await rig.close()

    run(go())


def test_worker_crash_holds_falls_back_and_the_worker_restarts(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        try:
            d = await rig.start()
            await rig.engage()
            pid = d.worker.pid
            rig.fail_starts = 2  # the first two replacements fail too: the daemon must keep trying
            t = time.monotonic()
            d.worker.crash_for_test()
            await asyncio.to_thread(rig.gcs.wait_text, "worker", 5.0, t)
            await asyncio.to_thread(
                rig.copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == 176 and f["param2"] == 5, 6.0, t
            )
            await until(lambda: d.worker is not None and d.worker_alive and d.worker.pid != pid, 30.0, "restart")
            assert rig.fail_starts == 0 and d.worker_restarts >= 1
            assert any("worker start failed" in e for e in d.errors)
            assert not rig.task.done(), "the daemon stopped"
        finally:
            await rig.close()

    run(go())


def test_malformed_socket_requests_get_errors_and_the_connection_stays(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        try:
            await rig.start()
            reader, writer = await asyncio.open_unix_connection(rig.cfg.daemon.status_socket)
            for bad, needle in [
                (b"not json\n", "not a JSON object"),
                (b"[1, 2]\n", "expected a JSON object"),
                (b'{"cmd": "fly"}\n', "expected status, watch, engage or abort"),
                (b'{"cmd": "watch", "rate_hz": 1000}\n', "rate_hz"),
                (b"x" * 5000 + b"\n", "longer than"),
            ]:
                writer.write(bad)
                await writer.drain()
                ans = await asyncio.wait_for(reader.readline(), 5.0)
                assert needle in ans.decode(), ans
            writer.write(b'{"cmd": "status"}\n')
            await writer.drain()
            assert b'"class":"STATUS"' in await asyncio.wait_for(reader.readline(), 5.0)
            # a client that never reads does not stall the daemon
            _, slow_w = await asyncio.open_unix_connection(rig.cfg.daemon.status_socket)
            slow_w.write(b'{"cmd": "watch", "rate_hz": 50}\n')
            await slow_w.drain()
            ticks = rig.daemon.ticks
            await asyncio.sleep(1.0)
            assert rig.daemon.ticks - ticks >= 10
            assert oct(os.stat(rig.cfg.daemon.status_socket).st_mode & 0o777) == "0o660"
            writer.close()
            slow_w.close()
        finally:
            await rig.close()

    run(go())


# ------------------------------------------------------------------ the process
def _write_config(cfg, tmp_path: Path, port: int, video: Path) -> Path:
    data = yaml.safe_load((CONFIG_DIR / "default.yaml").read_text())
    data["include"] = [str(CONFIG_DIR / f) for f in data["include"]]
    data["daemon"] = {
        "connection": f"udpin://127.0.0.1:{port}",
        "connect_timeout_s": 10.0,
        "status_socket": str(tmp_path / "s.sock"),
        "camera": {"source": str(video), "model": CAMERA},
        "recorder": {"dir": str(tmp_path / "flights")},
        "safety": {"hold_s": 0.5},
    }
    p = tmp_path / "daemon.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_sigterm_stops_setpoints_hands_back_and_exits_0(cfg, tmp_path, pad_video):
    port = free_udp_port()
    path = _write_config(cfg, tmp_path, port, pad_video)
    copter = FakeCopter(port, mode="GUIDED").start()
    gcs = FakeGCS(port)
    # systemd's side of Type=notify + WatchdogSec: a datagram socket
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify"))
    notify.settimeout(0.1)
    env = dict(os.environ, NOTIFY_SOCKET=str(tmp_path / "notify"), WATCHDOG_USEC="1000000")
    proc = subprocess.Popen(
        [sys.executable, "-m", "touchdownd.cli", "--config", str(path), "run", "--loop-camera-file"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env=env,
    )
    failed = True
    notes: list[str] = []
    try:
        # READY=1, not the "ready" STATUSTEXT: a STATUSTEXT reaches only the peers
        # MAVSDK has heard from, and the GCS heartbeats every 0.5 s; a daemon
        # ready sooner than that after binding says "ready" to the copter alone
        # (this failed CI once; a GCS heartbeating every 20 s makes it fail always)
        end = time.monotonic() + 60.0
        while "READY=1" not in notes and time.monotonic() < end:
            with contextlib.suppress(TimeoutError):
                notes.append(notify.recv(256).decode())
        assert "READY=1" in notes, f"no READY=1 within 60 s (got {notes})"
        # ready is not "has a camera frame": an engage before the first frame is refused
        sock = str(tmp_path / "s.sock")
        assert poll(lambda: asyncio.run(request(sock, {"cmd": "status"}))["camera"]["valid_frame_age_s"], 20.0)
        t = gcs.command(NAV_LAND)
        gcs.wait_ack(NAV_LAND, ACCEPTED, 10.0, t)
        copter.wait_for("SET_POSITION_TARGET_LOCAL_NED", None, 5.0, t)
        time.sleep(1.2)  # a few watchdog periods (0.5 s with WATCHDOG_USEC = 1 s)
        ts = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20.0) == 0
        c = copter.wait_for("COMMAND_LONG", lambda f: f["command"] == 176 and f["param2"] == 5, 5.0, ts)
        gcs.wait_text("handed back (LOITER confirmed)", 5.0, ts)
        time.sleep(0.3)
        # held still until the heartbeat showed LOITER (at 5 Hz: within ~0.25 s), then nothing
        after = setpoints(copter, c.t)
        assert all(s.fields["vx"] == s.fields["vy"] == s.fields["vz"] == 0.0 for s in after)
        assert not [s for s in after if s.t > c.t + 0.5]
        with contextlib.suppress(TimeoutError, OSError):
            while True:
                notes.append(notify.recv(256).decode())
        assert "READY=1" in notes and "STOPPING=1" in notes and notes.count("WATCHDOG=1") >= 2
        failed = False
    finally:
        notify.close()
        if proc.poll() is None:
            proc.kill()
        out = proc.stdout.read().decode() if proc.stdout else ""
        gcs.stop()
        copter.stop()
        if failed:  # the daemon's own account of what went wrong
            print(f"daemon output (exit {proc.poll()}):\n{out}")
    assert "Traceback" not in out, out


@pytest.mark.parametrize(
    "override,needle",
    [
        ({"daemon": {"connection": "udp:/nowhere"}}, "connection 'udp:/nowhere'"),
        ({"daemon": {"camera": {"source": "/dev/video99"}}}, "/dev/video99"),
        ({"pad": "nowhere"}, "unknown pad"),
        ({"daemon": {"safety": {"fallback_mode": "HOVER"}}}, "fallback_mode = 'HOVER'"),
    ],
)
def test_bad_input_fails_before_anything_is_commanded(tmp_path, pad_video, cfg, override, needle):
    port = free_udp_port()
    path = _write_config(cfg, tmp_path, port, pad_video)
    data = yaml.safe_load(path.read_text())
    for k, v in override.items():
        if isinstance(v, dict):
            for k2, v2 in v.items():
                if isinstance(v2, dict):
                    data[k].setdefault(k2, {}).update(v2)
                else:
                    data[k][k2] = v2
        else:
            data[k] = v
    path.write_text(yaml.safe_dump(data))
    copter = FakeCopter(port, mode="GUIDED").start()
    try:
        r = subprocess.run(
            [sys.executable, "-m", "touchdownd.cli", "--config", str(path), "run"], capture_output=True, timeout=60
        )
        assert r.returncode != 0
        assert needle in r.stderr.decode(), r.stderr.decode()

        # nothing but heartbeats and MAVSDK's own discovery (REQUEST_MESSAGE AUTOPILOT_VERSION):
        # mode names are checked at the autopilot's first heartbeat, before any stream request
        def harmless(m) -> bool:
            return m.type == "HEARTBEAT" or (m.type == "COMMAND_LONG" and m.fields["command"] in (512, 520))

        assert all(harmless(m) for m in copter.received), [m for m in copter.received if not harmless(m)]
    finally:
        copter.stop()


def test_unreadable_config_is_an_error(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "touchdownd.cli", "--config", str(tmp_path / "missing.yaml"), "run"],
        capture_output=True,
        timeout=60,
    )
    assert r.returncode == 2 and "cannot read config file" in r.stderr.decode()


def test_malformed_mavlink_is_ignored_and_the_daemon_keeps_going(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        try:
            d = await rig.start()
            m = rig.copter.conn.mav
            # a gimbal attitude with a NaN quaternion, an unknown flight mode number,
            # garbage bytes, and an engage whose pad number is NaN
            m.gimbal_device_attitude_status_send(0, 0, 0, 44, [math.nan] * 4, 0, 0, 0, 0, math.nan, math.nan)
            rig.copter.conn.write(b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00garbage!!")
            await asyncio.sleep(0.3)  # the parser resynchronises on the next frames
            t = rig.gcs.command(NAV_LAND, 0, 0, math.nan)
            await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, DENIED, 5.0, t)
            await asyncio.to_thread(rig.gcs.wait_text, "not a whole number", 5.0, t)
            ticks = d.ticks
            await asyncio.sleep(0.5)
            assert d.ticks > ticks and not rig.task.done()
            assert math.isfinite(rig.vehicle.state().gimbal_tilt_deg)  # the NaN status was skipped
            # and it still engages afterwards
            await rig.engage()
            st = await request(rig.cfg.daemon.status_socket, {"cmd": "status"})
            assert st["engaged"] and st["vehicle"]["battery_pct"] == 80
        finally:
            await rig.close()

    run(go())


class _WedgedWorker:
    """Takes frames and never answers (a detector stuck in a library call)."""

    pid = -1

    def submit(self, frame) -> None:
        pass

    def result(self, timeout: float):
        time.sleep(timeout)
        return None

    def reset(self) -> None:
        pass

    def close(self) -> None:
        pass


def test_a_wedged_worker_is_replaced_after_the_worker_timeout(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        await rig.vehicle.connect(10.0)
        rig.camera.start()
        model = rig.model
        made: list[object] = []

        def worker(pad: str):
            w = (
                _WedgedWorker()
                if not made
                else DetectionWorker(rig.cfg.pads[pad], rig.cfg.detector, {model.name: model})
            )
            made.append(w)
            return w

        rig.daemon = build_daemon(rig.cfg, rig.vehicle, rig.camera, worker=worker)
        rig.task = asyncio.create_task(rig.daemon.run())
        try:
            await until(lambda: len(made) >= 2 and rig.daemon.worker_alive, 20.0, "worker replaced")
            assert any("wedged" in e for e in rig.daemon.errors)
            await until(lambda: rig.daemon.detection is not None, 15.0, "detections from the new worker")
        finally:
            await rig.close()

    run(go())


def test_zoom_command_and_readback_on_the_wire(cfg):
    async def go():
        port = free_udp_port()
        copter = FakeCopter(port).start()
        v = MavsdkVehicle(f"udpin://127.0.0.1:{port}", zoom_range=(1.0, 10.0))
        try:
            await v.connect(10.0)
            t = time.monotonic()
            await v.send_zoom(5.5)
            c = await asyncio.to_thread(copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == 531, 5.0, t)
            assert c.fields["param1"] == 2 and c.fields["param2"] == pytest.approx(50.0)  # range type, percent
            assert c.fields["target_component"] == 1 and c.src == (1, 191)
            # a MAVLink camera component: the command is addressed (and routed) to it
            v.zoom_component = 100
            t = time.monotonic()
            await v.send_zoom(3.0)
            c = await asyncio.to_thread(copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == 531, 5.0, t)
            assert c.fields["target_component"] == 100
            copter.conn.mav.camera_settings_send(0, 0, 25.0, math.nan)
            await until(lambda: math.isfinite(v.state().zoom))
            assert v.state().zoom == pytest.approx(1.0 + 9.0 * 0.25)
        finally:
            await v.close()
            copter.stop()

    run(go())


def test_a_camera_sending_only_bad_frames_counts_as_no_camera(cfg, tmp_path):
    path = tmp_path / "small.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240))
    for _ in range(10):
        w.write(np.zeros((240, 320, 3), np.uint8))
    w.release()

    async def go():
        rig = Rig(cfg, tmp_path, path, mode="GUIDED")
        try:
            d = await rig.start(valid_frames=False)
            await until(lambda: d.drops.total > 5, 10.0, "frames dropped")
            t = rig.gcs.command(NAV_LAND)
            await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, DENIED, 5.0, t)
            await asyncio.to_thread(rig.gcs.wait_text, "no camera frames", 5.0, t)
            st = await request(rig.cfg.daemon.status_socket, {"cmd": "status"})
            assert st["frames_dropped"] > 5 and any("wrong size 320x240" in e for e in st["errors"])
        finally:
            await rig.close()

    run(go())


def test_touchdownctl_status_engage_and_abort_over_the_socket(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        sock = rig.cfg.daemon.status_socket

        def ctl(*args: str) -> tuple[int, dict]:
            r = subprocess.run(
                [sys.executable, "-m", "touchdownd.ctl", "--socket", sock, *args],
                capture_output=True,
                text=True,
                timeout=30,
            )
            return r.returncode, json.loads(r.stdout) if r.stdout.strip() else {}

        try:
            await rig.start()
            rc, st = await asyncio.to_thread(ctl, "status")
            assert rc == 0 and st["class"] == "STATUS" and st["engagement"] == "idle"
            rc, ans = await asyncio.to_thread(ctl, "engage", "--pad", "7")
            assert rc == 1 and not ans["ok"] and "unknown pad 7" in ans["reason"]
            rc, ans = await asyncio.to_thread(ctl, "engage")
            assert rc == 0 and ans == {"ok": True, "reason": "engaged"}
            await until(lambda: len(setpoints(rig.copter)) > 5, 5.0, "setpoints")
            rc, ans = await asyncio.to_thread(ctl, "abort")
            assert rc == 0 and ans["ok"]
            await asyncio.to_thread(
                rig.copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == 176 and f["param2"] == 5, 5.0
            )
        finally:
            await rig.close()

    run(go())


def test_touchdownctl_without_a_daemon_says_so(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "touchdownd.ctl", "--socket", str(tmp_path / "none.sock"), "status"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 2 and "cannot reach touchdownd" in r.stderr


# ------------------------------------------------------------------ daemon.commit: precland
PLND_OK = {"PLND_ENABLED": 1.0, "PLND_TYPE": 1.0}


def _precland(cfg):
    return dataclasses.replace(cfg, daemon=dataclasses.replace(cfg.daemon, commit="precland"))


async def _forced_commit(rig: Rig) -> float:
    """Engage, force the policy's commit (as the fault campaign's lost_land row does), then fix the
    copter's gimbal 45 deg down, straight ahead: the pose the pad video was rendered from (the pad
    45 deg ahead of the nadir, in the middle of the frame). Returns when the gimbal was fixed."""
    from touchdownd.records import Mode

    rig.copter.land_s = 30.0  # stays in the air (in LAND) for the test
    await rig.engage()
    await asyncio.sleep(0.5)
    d = rig.daemon
    d.controller.policy = dataclasses.replace(d.controller.policy, mode=Mode.COMMIT, mode_since=time.monotonic())
    await asyncio.to_thread(rig.copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == NAV_LAND, 5.0)
    await asyncio.sleep(0.2)  # gimbal commands from before the commit have arrived
    c = rig.copter
    c._gimbal_rates = (0.0, 0.0)
    c.gimbal_pitch_deg, c.gimbal_yaw_deg = -45.0, 0.0
    return time.monotonic()


def _targets(copter: FakeCopter, captured_after: float):
    """LANDING_TARGETs whose frame was captured after ``captured_after`` (time_usec is the daemon's monotonic clock)."""
    return [m for m in copter.messages("LANDING_TARGET") if m.fields["time_usec"] / 1e6 > captured_after]


def test_precland_streams_landing_target_after_commit_pointing_at_the_pad(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(_precland(cfg), tmp_path, pad_video, mode="GUIDED")
        rig.copter.params = dict(PLND_OK)
        try:
            await rig.start()
            assert not rig.copter.messages("LANDING_TARGET")  # nothing before an engage
            t_fix = await _forced_commit(rig)
            await asyncio.to_thread(rig.gcs.wait_text, "precision landing", 5.0)
            await asyncio.sleep(0.5)  # the fixed gimbal reaches telemetry and frames
            t0 = time.monotonic()
            await asyncio.sleep(2.0)
            lts = [m for m in _targets(rig.copter, t_fix + 0.3) if t0 <= m.t < t0 + 2.0]
            assert len(lts) >= 20, f"{len(lts)} LANDING_TARGET in 2 s (< 10 Hz)"
            gaps = np.diff([m.t for m in lts])
            assert gaps.max() < 0.5, f"a {gaps.max():.2f} s gap in the stream"
            for m in lts:
                f = m.fields
                assert m.src == (1, 191) and f["frame"] == 12 and f["position_valid"] == 0 and f["distance"] == 0.0
                # the pad 45 deg ahead of the nadir, straight ahead (roll and pitch 0): in front, not to the side
                assert math.degrees(f["angle_y"]) == pytest.approx(-45.0, abs=2.0), f
                assert abs(math.degrees(f["angle_x"])) < 2.0, f
            # each frame once; time_usec is the frame's capture time, before it was sent
            stamps = [m.fields["time_usec"] for m in lts]
            assert len(set(stamps)) == len(stamps)
            assert all(0.0 < m.t - m.fields["time_usec"] / 1e6 < 0.5 for m in lts)
            st = await request(rig.cfg.daemon.status_socket, {"cmd": "status"})
            assert st["precland"]["ready"] and st["precland"]["landing_targets_sent"] >= len(lts)
        finally:
            await rig.close()

    run(go())


def test_precland_stops_within_half_a_second_of_a_pilot_takeover(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(_precland(cfg), tmp_path, pad_video, mode="GUIDED")
        rig.copter.params = dict(PLND_OK)
        try:
            await rig.start()
            t_fix = await _forced_commit(rig)
            await until(lambda: len(_targets(rig.copter, t_fix)) >= 5, 5.0, "LANDING_TARGET streaming")
            t = time.monotonic()
            rig.copter.mode = "LOITER"  # the pilot takes over during the precision landing
            await asyncio.to_thread(rig.gcs.wait_text, "aborted: pilot", 5.0, t)
            await asyncio.sleep(1.0)
            late = [m for m in rig.copter.messages("LANDING_TARGET", t) if m.t > t + 0.5]
            assert not late, f"{len(late)} LANDING_TARGET more than 0.5 s after the pilot's mode change"
            assert not [s for s in setpoints(rig.copter, t) if s.t > t + 0.5]
            assert rig.copter.mode == "LOITER"
        finally:
            await rig.close()

    run(go())


def test_commit_touchdownd_sends_no_landing_target(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        rig.copter.params = dict(PLND_OK)  # even with the autopilot set up for it
        try:
            await rig.start()
            await _forced_commit(rig)
            await asyncio.sleep(1.5)
            assert rig.copter.mode == "LAND"
            assert not rig.copter.messages("LANDING_TARGET")
            assert not rig.copter.messages("PARAM_REQUEST_READ")  # and never asks for PLND_*
        finally:
            await rig.close()

    run(go())


def test_precland_on_an_autopilot_without_it_commits_with_a_plain_land_and_says_so(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(_precland(cfg), tmp_path, pad_video, mode="GUIDED")
        rig.copter.params = {"PLND_ENABLED": 0.0}  # ArduPilot's default (PLND_TYPE then hidden)
        try:
            await rig.start()
            t = time.monotonic()
            await _forced_commit(rig)
            await asyncio.to_thread(rig.gcs.wait_text, "precland: autopilot not set up (PLND_ENABLED=0", 5.0, t)
            await asyncio.to_thread(rig.gcs.wait_text, "commit: plain LAND, precland not set up", 5.0, t)
            await asyncio.sleep(1.0)
            assert rig.copter.mode == "LAND"
            assert not rig.copter.messages("LANDING_TARGET")
        finally:
            await rig.close()

    run(go())


# ------------------------------------------------------------------ daemon.commit: precland on PX4
def _px4_precland(rig: Rig, sens_rot: float = 2.0, estimator: bool = True) -> None:
    rig.cfg = px4_modes(_precland(rig.cfg))
    rig.copter.params = {"LTEST_SENS_ROT": sens_rot}
    rig.copter.target_estimator = estimator


async def _px4_commit_after_descent(rig: Rig, echo_first: bool) -> float:
    """Engage; the policy forced into its descent with the gimbal fixed at the pad video's pose (the
    LANDING_TARGETs stream); with ``echo_first`` wait for PX4's first echoed estimate; then force the
    commit. Returns the time of the commit."""
    from touchdownd.records import Mode

    rig.copter.land_s = 30.0
    await rig.engage()
    c = rig.copter
    c._gimbal_rates = (0.0, 0.0)
    c.gimbal_pitch_deg, c.gimbal_yaw_deg = -45.0, 0.0
    d = rig.daemon
    d.controller.policy = dataclasses.replace(d.controller.policy, mode=Mode.DESCENT, mode_since=time.monotonic())
    await until(lambda: len(rig.copter.messages("LANDING_TARGET")) >= 3, 5.0, "LANDING_TARGETs in the descent")
    if echo_first:
        await until(lambda: math.isfinite(rig.vehicle.state().autopilot_target_t), 5.0, "PX4's echoed estimate")
    else:
        await asyncio.sleep(1.5)
    t = time.monotonic()
    d.controller.policy = dataclasses.replace(d.controller.policy, mode=Mode.COMMIT, mode_since=t)
    return t


def test_px4_precland_commits_with_precland_on_its_echoed_estimate(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="HOLD", px4=True)
        _px4_precland(rig)
        try:
            await rig.start()
            t = await _px4_commit_after_descent(rig, echo_first=True)
            text = await asyncio.to_thread(rig.gcs.wait_text, "commit: PRECLAND", 5.0, t - 0.1)
            assert "estimate" in text
            m = await asyncio.to_thread(
                rig.copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == 176 and f["param2"] == 4, 5.0, t
            )
            assert m.fields["param3"] == 9  # AUTO / PRECLAND, not NAV_LAND
            assert not [x for x in rig.copter.messages("COMMAND_LONG", t) if x.fields["command"] == NAV_LAND]
            await until(lambda: rig.copter.mode == "PRECLAND", 5.0, "PRECLAND")
            await asyncio.sleep(1.0)
            assert rig.daemon.sup.engagement.value == "engaged" and rig.daemon.sup.request is None  # confirmed
            assert rig.copter.mode == "PRECLAND"
            n = len(rig.copter.messages("LANDING_TARGET", t + 0.5))
            assert n >= 5, f"{n} LANDING_TARGETs after the commit"  # still feeding PX4's estimator
            ask = [x for x in rig.copter.messages("COMMAND_LONG") if x.fields["command"] == 511]
            assert any(x.fields["param1"] == 149 for x in ask)  # it asked for PX4's estimate
            t_pilot = time.monotonic()
            rig.copter.mode = "POSCTL"  # the pilot takes over during PX4's precision landing
            await asyncio.to_thread(rig.gcs.wait_text, "aborted: pilot", 5.0, t_pilot)
            await asyncio.sleep(1.0)
            late = [x for x in rig.copter.messages("LANDING_TARGET", t_pilot) if x.t > t_pilot + 0.5]
            assert not late and not [s for s in setpoints(rig.copter, t_pilot) if s.t > t_pilot + 0.5]
            assert rig.copter.mode == "POSCTL"
        finally:
            await rig.close()

    run(go())


def test_px4_precland_without_an_echoed_estimate_commits_with_a_plain_land_and_says_why(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="HOLD", px4=True)
        _px4_precland(rig, estimator=False)  # landing_target_estimator not started
        try:
            await rig.start()
            t = await _px4_commit_after_descent(rig, echo_first=False)
            text = await asyncio.to_thread(rig.gcs.wait_text, "commit: plain LAND", 5.0, t - 0.1)
            assert "landing_target_estimator" in text, text
            await asyncio.to_thread(rig.copter.wait_for, "COMMAND_LONG", lambda f: f["command"] == NAV_LAND, 5.0, t)
            await until(lambda: rig.copter.mode == "LAND", 5.0, "LAND")
            modes = [x for x in rig.copter.messages("COMMAND_LONG", t) if x.fields["command"] == 176]
            assert not [x for x in modes if (x.fields["param2"], x.fields["param3"]) == (4, 9)]
        finally:
            await rig.close()

    run(go())


def test_px4_with_another_target_sensor_rotation_never_streams_and_says_so(cfg, tmp_path, pad_video):
    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="HOLD", px4=True)
        _px4_precland(rig, sens_rot=0.0)  # PX4 would read our angles turned by 90 deg
        try:
            await rig.start()
            t = time.monotonic()
            await rig.engage()
            await asyncio.to_thread(rig.gcs.wait_text, "precland: PX4 not set up (LTEST_SENS_ROT=0", 8.0, t)
            d = rig.daemon
            from touchdownd.records import Mode

            d.controller.policy = dataclasses.replace(
                d.controller.policy, mode=Mode.DESCENT, mode_since=time.monotonic()
            )
            await asyncio.sleep(1.5)
            assert not rig.copter.messages("LANDING_TARGET")
        finally:
            await rig.close()

    run(go())


# ------------------------------------------------------------------ frame timing
class _DelayedStream:
    """A ``cv2.VideoCapture`` stand-in for a network camera whose frames arrive ``delay_s``
    after capture, at 20 Hz: each shows the pad as the gimbal's pan at its *capture* time saw it."""

    def __init__(self, images: dict[float, np.ndarray], pan_at, delay_s: float) -> None:
        self.images, self.pan_at, self.delay_s = images, pan_at, delay_s
        self.due = time.monotonic()

    def isOpened(self) -> bool:  # noqa: N802 (OpenCV's name)
        return True

    def read(self) -> tuple[bool, np.ndarray]:
        self.due += 0.05
        time.sleep(max(0.0, self.due - time.monotonic()))
        captured = time.monotonic() - self.delay_s
        return True, self.images[self.pan_at(captured)].copy()

    def get(self, prop: int) -> float:
        return 20.0 if prop == cv2.CAP_PROP_FPS else 0.0

    def set(self, prop: int, value: float) -> bool:
        return False

    def release(self) -> None:
        pass


def test_a_frame_captured_before_a_gimbal_jump_is_not_paired_with_the_attitude_after_it(cfg, tmp_path, pad_video):
    """Issue 9 item 4, as seen on SITL: the servo gimbal jumps 0 -> 40 deg pan between two telemetry
    ticks while frames arrive 0.3 s after capture. The pad stays 20 deg right of the nose throughout,
    so every observation the policy gets must say so; pairing a frame rendered before the jump with
    the attitude after it (arrival time, nearest-before) said ~60 deg."""
    from touchdownd.sim.render import Appearance, CameraPose, Renderer
    from touchdownd.sim.world import PadPlacement, make_pad_textures

    heading, bearing, delay = 30.0, 20.0, 0.3
    pad = cfg.pads["visual-concentric"]
    r = Renderer(pad, make_pad_textures(pad), "grass", np.random.default_rng(5), Appearance(noise_sigma=2.0))
    world = math.radians(heading + bearing)  # the pad 8 m away (and 8 m below) at this compass bearing
    x, y = -8.0 * math.sin(world), -8.0 * math.cos(world)
    images = {}
    for pan in (0.0, 40.0):
        img = r.render(cfg.cameras[CAMERA], 1.0, CameraPose(x, y, 8.0, heading + pan, -45.0), PadPlacement(0, 0, 0))
        images[pan] = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    jump_t = [math.inf]

    def pan_at(t: float) -> float:
        return 0.0 if t < jump_t[0] else 40.0

    class DelayedCamera(OpenCVCamera):
        def _capture(self):
            return _DelayedStream(images, pan_at, delay)

    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        rig.copter.gimbal_script = lambda now: (-45.0, pan_at(now))
        rig.camera = DelayedCamera("http://127.0.0.1:9/delayed.mjpg", CAMERA, 0.5, latency_s=delay, jitter_s=0.15)
        try:
            await rig.start()
            await rig.engage()
            await until(lambda: rig.daemon.detection is not None, 15.0, "a detection")
            await asyncio.sleep(1.0)
            jump_t[0] = time.monotonic() + 0.1
            await asyncio.sleep(2.5)
            st = await request(rig.cfg.daemon.status_socket, {"cmd": "status"})
            assert st["camera"]["timing"] == "configured latency 0.3 s" and st["camera"]["jitter_s"] == 0.15
            assert st["detections_discarded"] >= 1
        finally:
            await rig.close()
        return jump_t[0]

    jump = run(go())
    (log,) = Path(tmp_path / "flights").glob("flight-*.jsonl")
    recs = [json.loads(line) for line in log.read_text().splitlines()]
    seen = [(o["detection_t"], o["pad_pan_deg"]) for o in recs if o["type"] == "observation" and o["detected"]]
    before = [p for t, p in seen if t < jump - 0.2]
    after = [p for t, p in seen if t > jump + 0.5]
    assert before and after, f"{len(before)} observations from before the jump, {len(after)} from after"
    wrong = [(round(t - jump, 2), round(p, 1)) for t, p in seen if abs(p - bearing) > 6.0]
    assert not wrong, f"pad bearing off by more than 6 deg (s after the jump, deg): {wrong[:10]}"
    # the frames around the jump were refused for it (others only while the telemetry began)
    moved = [d for d in recs if d["type"] == "detection_discarded" and "gimbal pan moved" in d["reason"]]
    assert moved and all(abs(d["t"] - jump) < 0.5 for d in moved), [(round(d["t"] - jump, 2)) for d in moved]


# ------------------------------------------------------------------ terrain classifier
async def engaged_then_crashed(rig: Rig, loop) -> None:
    """Engage; the advisory ``loop`` (a WorkerLoop) goes on while engaged; kill its worker: it is
    replaced, setpoints go on meanwhile, and it processes frames again."""
    await rig.engage()
    n0 = loop.frames
    await until(lambda: loop.frames >= n0 + 3, 30.0, f"{loop.name} frames while engaged")
    restarts = loop.restarts
    loop.worker.crash_for_test()
    await until(lambda: loop.restarts > restarts and loop.alive, 30.0, f"{loop.name} restart")
    t_crash = time.monotonic()
    await until(lambda: len(setpoints(rig.copter, t_crash)) > 5, 5.0, "setpoints after the crash")
    await until(lambda: loop.frames >= n0 + 6, 30.0, f"{loop.name} frames after the restart")


def test_the_classifier_worker_logs_site_estimates_shows_them_and_survives_a_crash(cfg, tmp_path, pad_video):
    """daemon.classifier.enabled: estimates reach the status socket and the flight log; a killed
    classifier worker is replaced while the marker landing goes on commanding."""
    from touchdownd.perception.classifier import DEFAULT_MODEL

    if not DEFAULT_MODEL.is_file():
        pytest.skip(f"no shipped classifier model at {DEFAULT_MODEL}")

    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        dm = rig.cfg.daemon
        rig.cfg = dataclasses.replace(
            rig.cfg, daemon=dataclasses.replace(dm, classifier=dataclasses.replace(dm.classifier, enabled=True))
        )
        try:
            d = await rig.start()
            assert d.classify is not None
            await until(lambda: d.classify.frames >= 3, 30.0, "three classified frames")
            st = d.snapshot()["classifier"]
            assert st["alive"] and st["device"] == "cpu" and st["model"] == DEFAULT_MODEL.name
            assert st["last"] is not None and 0.0 <= st["last"]["safe_share"] <= 1.0
            await engaged_then_crashed(rig, d.classify)
            assert any("classifier" in e for e in d.errors)
        finally:
            await rig.close()
        logs = sorted(Path(rig.cfg.daemon.recorder.dir).rglob("flight-*.jsonl"))
        assert logs, "no flight log"
        kinds = [json.loads(line)["type"] for line in logs[-1].read_text().splitlines()]
        assert "site_estimate" in kinds and "command" in kinds

    run(go())


# ------------------------------------------------------------------ stereo geometric check
def _level_floor_pairs(path: Path, cfg, depth_m: float = 4.5, frames: int = 30) -> Path:
    """An MJPEG file of the Matrice's downward pair (stacked, first on top) over a level textured
    floor ``depth_m`` below: the second image is the first moved up by the disparity f B / Z."""
    stereo = cfg.stereo_cameras["m350-down"]
    imager = cfg.cameras[stereo.imager]
    w, h = imager.resolution
    f_px = imager.focal_length_mm / imager.sensor_height_mm * h
    d = f_px * stereo.baseline_m / depth_m
    rng = np.random.default_rng(0)
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (w, 2 * h))
    for _ in range(frames):
        tex = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 1.2)
        first = cv2.normalize(tex, None, 10, 245, cv2.NORM_MINMAX).astype(np.uint8)
        second = cv2.warpAffine(first, np.float32([[1, 0, 0], [0, 1, -d]]), (w, h), borderMode=cv2.BORDER_REFLECT)
        out.write(cv2.cvtColor(np.vstack([first, second]), cv2.COLOR_GRAY2BGR))
    out.release()
    return path


def test_the_geometric_worker_reports_a_level_floor_refuses_stale_attitude_and_survives_a_crash(
    cfg, tmp_path, pad_video
):
    """daemon.geometric.enabled with the Matrice's pair over a level floor 4.5 m down: each pair's
    verdict (safe, the placed circle, the running site safety) reaches the status socket and the
    flight log; when the autopilot stops reporting its attitude the pairs are counted as skipped,
    never checked; a killed worker is replaced while the marker landing goes on commanding."""
    pairs = _level_floor_pairs(tmp_path / "pairs.avi", cfg)

    async def go():
        rig = Rig(cfg, tmp_path, pad_video, mode="GUIDED")
        dm = rig.cfg.daemon
        gs = dataclasses.replace(dm.geometric, enabled=True, stereo_camera="m350-down", source=str(pairs))
        rig.cfg = dataclasses.replace(rig.cfg, daemon=dataclasses.replace(dm, geometric=gs))
        rig.stereo = OpenCVCamera(str(pairs), "m350-down", 0.5, loop_file=True)
        try:
            d = await rig.start()
            assert d.geometric is not None
            await until(lambda: d.geometric.frames >= 5, 60.0, "five checked pairs")
            st = (await request(rig.cfg.daemon.status_socket, {"cmd": "status"}))["geometric"]
            assert st["alive"] and st["stereo_camera"] == "m350-down" and st["size"] == [480, 640]
            last = st["last"]
            assert last["safe"], last
            assert last["altitude_m"] == pytest.approx(4.5, abs=0.3)
            assert last["site_frames"] >= 1 and last["site_safety"] > 0.5
            assert 0 <= last["centre_px"][0] < 480 and 0 <= last["centre_px"][1] < 640 and last["radius_px"] > 0
            await engaged_then_crashed(rig, d.geometric)
            # the attitude stops: no pair is checked on an old one
            rig.copter.send_attitude = False
            await until(lambda: d.geometric.skipped.get("stale attitude", 0) >= 3, 10.0, "pairs skipped as stale")
            n1 = d.geometric.frames
            await asyncio.sleep(1.0)
            assert d.geometric.frames <= n1 + 1  # at most the one pair already in the worker
            assert any("stale attitude" in e for e in d.errors) and any("geometric" in e for e in d.errors)
            rig.copter.send_attitude = True
        finally:
            await rig.close()
        logs = sorted(Path(rig.cfg.daemon.recorder.dir).rglob("flight-*.jsonl"))
        assert logs, "no flight log"
        recs = [json.loads(line) for line in logs[-1].read_text().splitlines()]
        geo = [r for r in recs if r["type"] == "geometric_estimate"]
        assert geo and any(r["verdict"]["safe"] for r in geo) and "command" in {r["type"] for r in recs}

    run(go())


# ------------------------------------------------------------------ unmarked ground
def test_an_unmarked_engage_over_mavlink_is_denied_without_its_workers_and_flies_with_them(cfg, tmp_path, pad_video):
    """NAV_LAND param3 -1 on the wire: DENIED (reason 5) and said when the daemon has no
    classifier or depth source; with both, ACCEPTED: the status shows the unmarked landing, the
    classifier takes frames with their view and finds candidates, setpoints stream, and an abort
    holds still as for a pad."""
    from touchdownd.daemon.commands import REASON_TERRAIN
    from touchdownd.perception.classifier import DEFAULT_MODEL

    if not DEFAULT_MODEL.is_file():
        pytest.skip(f"no shipped classifier model at {DEFAULT_MODEL}")
    pairs = _level_floor_pairs(tmp_path / "pairs.avi", cfg)

    async def denied():
        rig = Rig(cfg, tmp_path / "a", pad_video, mode="GUIDED")
        try:
            await rig.start()
            t = rig.gcs.command(NAV_LAND, 0.0, 0.0, -1.0)
            ack = await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, DENIED, 10.0, t)
            assert ack.fields["result_param2"] == REASON_TERRAIN
            text = await asyncio.to_thread(rig.gcs.wait_text, "unmarked ground", 5.0, t)
            assert "no classifier configured" in text
            await asyncio.sleep(0.5)
            assert not setpoints(rig.copter, t), "commanded on a denied engage"
        finally:
            await rig.close()

    async def flies():
        rig = Rig(cfg, tmp_path / "b", pad_video, mode="GUIDED")
        dm = rig.cfg.daemon
        gs = dataclasses.replace(dm.geometric, enabled=True, stereo_camera="m350-down", source=str(pairs))
        cl = dataclasses.replace(dm.classifier, enabled=True)
        rig.cfg = dataclasses.replace(rig.cfg, daemon=dataclasses.replace(dm, geometric=gs, classifier=cl))
        rig.stereo = OpenCVCamera(str(pairs), "m350-down", 0.5, loop_file=True)
        try:
            d = await rig.start()
            await until(lambda: d.classify.alive and d.geometric.alive and d.geometric.frames > 0, 60.0, "workers")
            t = rig.gcs.command(NAV_LAND, 0.0, 0.0, -1.0)
            await asyncio.to_thread(rig.gcs.wait_ack, NAV_LAND, ACCEPTED, 10.0, t)
            st = await request(rig.cfg.daemon.status_socket, {"cmd": "status"})
            assert st["terrain"] and st["pad"] is None and st["unmarked"]["candidate"] == 0, st
            assert st["unmarked"]["holding_ne_m"] is None, st  # nothing held while searching
            assert st["mode"] in ("static_search", "search_down", "search_up"), st
            n0 = d.classify.frames
            await until(lambda: d.classify.frames >= n0 + 3, 30.0, "classified frames with their view")
            site = d.snapshot()["classifier"]["site"]
            assert site["active"] and site["candidates_age_s"] is not None, site
            await until(lambda: len(setpoints(rig.copter, t)) > 10, 5.0, "setpoints")
            ta = rig.gcs.command(USER_1)
            await asyncio.to_thread(rig.gcs.wait_ack, USER_1, ACCEPTED, 5.0, ta)
            await until(lambda: d.sup.engagement.value != "engaged", 2.0, "holding after the abort")
        finally:
            await rig.close()
        logs = sorted(Path(rig.cfg.daemon.recorder.dir).rglob("flight-*.jsonl"))
        recs = [json.loads(line) for line in logs[-1].read_text().splitlines()]
        start = next(r for r in recs if r["type"] == "policy_start")
        assert start["policy"] == "unmarked"
        assert any(r["type"] == "terrain_inputs" for r in recs)

    run(denied())
    run(flies())
