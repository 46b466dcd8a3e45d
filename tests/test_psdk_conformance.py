"""One conformance suite for the PSDK bridge protocol (psdk/PROTOCOL.md), run against the Python
emulator (touchdownd.psdk.emulator) and the C bridge built on its stub aircraft
(`make -C psdk stub`): the handshake, bad input, acquire/release, the deadman, silence, the
pilot-override latch (sticks and an RC mode switch), stale flight-controller data and the
camera/gimbal/landing commands. The timing bounds themselves (zero within 200 ms of the last
setpoint, release within 500 ms of silence) are measured on a simulated clock, over every phase of
the 50 Hz loop, in psdk/tests/test_bridge.c (C) and tests/test_psdk_emulator.py (Python): here only
what happens, and in what order, is asserted. Against the bridge linked with DJI's PSDK the suite
needs an aircraft, which CI has not."""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from touchdownd.psdk.emulator import Emulator
from touchdownd.psdk.protocol import encode, read_frame

ROOT = Path(__file__).resolve().parents[1]
WAIT_S = 5.0  # how long a test waits for a message before failing (not a bound being tested)


class EmulatorTarget:
    name = "emulator"

    def __init__(self, path: Path) -> None:
        self.path = path
        self.emu = Emulator(path)

    async def start(self) -> None:
        await self.emu.start()

    async def stop(self) -> None:
        await self.emu.stop()

    async def sticks(self, *s: float) -> None:
        self.emu.move_sticks(*s)

    async def mode_switch(self) -> None:
        self.emu.rc_mode_switch()

    async def stale(self, on: bool) -> None:
        self.emu.stale_data(on)


class StubBridgeTarget:
    name = "stub-bridge"

    def __init__(self, path: Path) -> None:
        self.path = path
        self.proc: asyncio.subprocess.Process | None = None

    async def start(self) -> None:
        exe = ROOT / "psdk" / "build" / "touchdownd-psdk-stub"
        self.proc = await asyncio.create_subprocess_exec(
            str(exe),
            "--socket",
            str(self.path),
            "--video-socket",
            str(self.path.with_name("video.sock")),
            stdin=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        assert self.proc.stderr is not None
        line = await asyncio.wait_for(self.proc.stderr.readline(), WAIT_S)
        assert b"listening on" in line, line

    async def _inject(self, line: str) -> None:
        assert self.proc is not None and self.proc.stdin is not None
        self.proc.stdin.write(line.encode() + b"\n")
        await self.proc.stdin.drain()

    async def stop(self) -> None:
        if self.proc is not None and self.proc.returncode is None:
            self.proc.terminate()
            await asyncio.wait_for(self.proc.wait(), WAIT_S)

    async def sticks(self, *s: float) -> None:
        await self._inject("rc " + " ".join(f"{v:g}" for v in s))

    async def mode_switch(self) -> None:
        await self._inject("authority rc RC mode switch")

    async def stale(self, on: bool) -> None:
        await self._inject(f"freeze {int(on)}")


@pytest.fixture(scope="module")
def stub_bridge() -> Path:
    if shutil.which("make") is None or shutil.which(os.environ.get("CC", "cc")) is None:
        pytest.skip("no make or C compiler: the C bridge cannot be built here")
    import fcntl

    build = ROOT / "psdk" / "build"
    build.mkdir(exist_ok=True)
    with open(build / ".lock", "w") as lock:  # pytest-xdist workers: one builds, the others wait
        fcntl.flock(lock, fcntl.LOCK_EX)
        subprocess.run(["make", "-s", "-C", str(ROOT / "psdk"), "stub"], check=True)
    return build / "touchdownd-psdk-stub"


class Client:
    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer

    async def send(self, msg: dict[str, Any]) -> None:
        self.writer.write(encode(msg))
        await self.writer.drain()

    async def send_raw(self, data: bytes) -> None:
        self.writer.write(data)
        await self.writer.drain()

    async def next(self, *types: str, where: Any = None) -> dict[str, Any]:
        """The next message of one of ``types`` (and for which ``where`` holds), skipping others."""

        async def find() -> dict[str, Any]:
            while True:
                m = await read_frame(self.reader)
                if (not types or m["type"] in types) and (where is None or where(m)):
                    return m

        return await asyncio.wait_for(find(), WAIT_S)

    async def closed(self) -> bool:
        """True once the peer closes (messages before that are skipped)."""
        try:
            while True:
                await asyncio.wait_for(read_frame(self.reader), WAIT_S)
        except EOFError:
            return True

    def close(self) -> None:
        self.writer.close()


async def connect(target: Any, hello: bool = True) -> Client:
    r, w = await asyncio.open_unix_connection(str(target.path))
    c = Client(r, w)
    if hello:
        await c.send({"type": "hello", "protocol": 1, "client": "conformance"})
        m = await c.next("hello", "error")
        assert m["type"] == "hello", m
    return c


def run(target_cls: type, tmp_path: Path, body: Any) -> None:
    async def main() -> None:
        t = target_cls(tmp_path / "psdk.sock")
        await t.start()
        try:
            await body(t)
        finally:
            await t.stop()

    asyncio.run(main())


TARGETS = ["emulator", "stub-bridge"]


@pytest.fixture(params=TARGETS)
def target(request: pytest.FixtureRequest) -> type:
    if request.param == "stub-bridge":
        request.getfixturevalue("stub_bridge")
        return StubBridgeTarget
    return EmulatorTarget


VEL = {"type": "velocity", "forward": 1.0, "right": 0.0, "up": 0.0, "yaw_rate": 0.0}


def test_the_handshake_and_one_client_at_a_time(target, tmp_path):
    async def body(t: Any) -> None:
        r, w = await asyncio.open_unix_connection(str(t.path))
        c = Client(r, w)
        await c.send({"type": "hello", "protocol": 1, "client": "conformance"})
        h = await c.next("hello")
        assert h["protocol"] == 1 and h["deadman_ms"] == 200 and h["silence_ms"] == 500
        assert set(h["limits"]) == {"horizontal_m_s", "up_m_s", "down_m_s", "yaw_rate_deg_s"}
        tel = await c.next("telemetry")
        assert tel["joystick"] == "idle" and tel["latched"] is False and len(tel["q"]) == 4
        second = await connect(t, hello=False)
        m = await second.next("error")
        assert m["code"] == "busy" and await second.closed()
        c.close()

    run(target, tmp_path, body)


@pytest.mark.parametrize(
    "first,needle",
    [
        ({"type": "acquire"}, "the first message must be hello"),
        ({"type": "hello", "protocol": 2}, "protocol 1"),
        ({"type": "hello", "protocol": True}, "protocol 1"),
    ],
)
def test_a_wrong_start_is_refused_and_closed(target, tmp_path, first, needle):
    async def body(t: Any) -> None:
        c = await connect(t, hello=False)
        await c.send(first)
        m = await c.next("error")
        assert m["code"] == "protocol" and needle in m["message"]
        assert await c.closed()

    run(target, tmp_path, body)


def test_bad_messages_are_errors_and_the_connection_stays(target, tmp_path):
    async def body(t: Any) -> None:
        c = await connect(t)
        for raw, needle in (
            (b"[1,2]", "not a flat JSON object"),
            (b'{"type":"velocity","forward":{"x":1}}', "nested"),
            (b'{"type":"warp"}', "unknown message type 'warp'"),
            (b'{"type":7}', "type"),
            (b'{"type":"ping","id":1', "not a flat JSON object"),
        ):
            await c.send_raw(len(raw).to_bytes(4, "big") + raw)
            m = await c.next("error")
            assert m["code"] == "bad_message" and needle in m["message"], (raw, m)
        await c.send({"type": "ping", "id": 5})
        assert (await c.next("pong"))["id"] == 5
        # refused commands say which field
        await c.send({"type": "velocity", "id": 6, "forward": 1, "right": 0, "up": 0})
        a = await c.next("ack")
        assert a["ok"] is False and "yaw_rate" in a["error"] and a["id"] == 6
        await c.send({**VEL, "id": 7})
        a = await c.next("ack")
        assert a["ok"] is False and "acquire first" in a["error"]
        for cmd, needle in (
            ({"type": "zoom", "factor": 0.2}, "factor"),
            ({"type": "source", "lens": "tele"}, "lens"),
            ({"type": "gimbal", "mode": "spin", "pitch": 0, "yaw": 0}, "mode"),
        ):
            await c.send(cmd)
            a = await c.next("ack")
            assert a["ok"] is False and needle in a["error"], (cmd, a)
        # an oversized frame cannot be resynchronised: an error, then closed
        await c.send_raw((70000).to_bytes(4, "big"))
        m = await c.next("error")
        assert m["code"] == "bad_frame" and await c.closed()

    run(target, tmp_path, body)


def test_acquire_fly_release(target, tmp_path):
    async def body(t: Any) -> None:
        c = await connect(t)
        await c.send({"type": "acquire", "id": 1})
        a = await c.next("ack")
        assert a == {"type": "ack", "id": 1, "cmd": "acquire", "ok": True}
        await c.send(VEL)
        tel = await c.next("telemetry", where=lambda m: m["setpoint_age_ms"] is not None)
        assert tel["joystick"] == "active" and tel["authority"] == "psdk"
        for cmd in (
            {"type": "gimbal", "mode": "angle", "pitch": -60.0, "yaw": 30.0},
            {"type": "gimbal", "mode": "rate", "pitch": 5.0, "yaw": 0.0},
            {"type": "zoom", "factor": 4.0},
            {"type": "source", "lens": "ir"},
        ):
            await c.send({**cmd, "id": 2})
            a = await c.next("ack")
            assert a["ok"] and a["cmd"] == cmd["type"], a
        tel = await c.next("telemetry", where=lambda m: m["lens"] == "ir")
        await c.send({"type": "release", "id": 3})
        assert (await c.next("ack"))["cmd"] == "release"
        tel = await c.next("telemetry", where=lambda m: m["joystick"] == "idle")
        assert tel["authority"] != "psdk"

    run(target, tmp_path, body)


def test_the_deadman_zeroes_a_stale_setpoint_and_keeps_the_joystick(target, tmp_path):
    async def body(t: Any) -> None:
        c = await connect(t)
        await c.send({"type": "acquire"})
        await c.next("ack")
        await c.send(VEL)

        async def keep_alive() -> None:
            while True:
                await asyncio.sleep(0.1)
                await c.send({"type": "ping"})

        pinger = asyncio.create_task(keep_alive())
        try:
            ev = await c.next("event")
            assert ev["event"] == "deadman" and ev["age_ms"] > 0
            tel = await c.next("telemetry")
            assert tel["joystick"] == "active"  # alive: it hovers, it does not let go
        finally:
            pinger.cancel()

    run(target, tmp_path, body)


def test_silence_stops_and_releases_and_never_reacquires(target, tmp_path):
    async def body(t: Any) -> None:
        c = await connect(t)
        await c.send({"type": "acquire"})
        await c.next("ack")
        await c.send(VEL)
        ev = await c.next("event", where=lambda m: m["event"] == "silence")
        assert ev["silent_ms"] >= 400
        # the aircraft reports the authority back in its own time (the stub on its next sample)
        tel = await c.next("telemetry", where=lambda m: m["authority"] != "psdk")
        assert tel["joystick"] == "idle"
        # closing the socket is silence too: a new client finds it released
        await c.send({"type": "acquire"})
        await c.next("ack")
        c.close()
        await asyncio.sleep(0.2)
        c2 = await connect(t)
        tel = await c2.next("telemetry")
        assert tel["joystick"] == "idle" and tel["authority"] != "psdk"

    run(target, tmp_path, body)


@pytest.mark.parametrize("how", ["sticks", "mode_switch"])
def test_a_pilot_override_latches_until_a_fresh_acquire(target, tmp_path, how):
    async def body(t: Any) -> None:
        c = await connect(t)
        await c.send({"type": "acquire"})
        await c.next("ack")
        await c.send(VEL)
        await c.next("telemetry", where=lambda m: m["setpoint_age_ms"] is not None)
        if how == "sticks":
            await t.sticks(0.0, 0.3, 0.0, 0.0)
        else:
            await t.mode_switch()
        ev = await c.next("event", where=lambda m: m["event"] == "override")
        assert ("pitch stick (30 %" if how == "sticks" else "authority went to rc") in ev["reason"], ev
        tel = await c.next("telemetry")
        assert tel["latched"] is True and tel["joystick"] == "latched"
        await c.send({**VEL, "id": 9})
        a = await c.next("ack")
        assert a["ok"] is False and "latched" in a["error"]
        await t.sticks(0.0, 0.0, 0.0, 0.0)
        await asyncio.sleep(0.1)
        await c.send({"type": "acquire", "id": 10})
        a = await c.next("ack")
        assert a["ok"] is True
        tel = await c.next("telemetry", where=lambda m: m["joystick"] == "active")
        assert tel["latched"] is False

    run(target, tmp_path, body)


def test_stale_flight_controller_data_stops_the_telemetry(target, tmp_path):
    async def body(t: Any) -> None:
        c = await connect(t)
        first = await c.next("telemetry")
        await t.stale(True)
        await asyncio.sleep(0.3)
        # drain what was on its way, then nothing comes while stale
        with contextlib.suppress(asyncio.TimeoutError):
            while True:
                await asyncio.wait_for(read_frame(c.reader), 0.3)
        await c.send({"type": "ping", "id": 1})
        m = await c.next()
        assert m["type"] == "pong"  # the bridge answers; the aircraft is what is silent
        await t.stale(False)
        later = await c.next("telemetry")
        assert later["seq"] > first["seq"]

    run(target, tmp_path, body)


def test_the_stub_bridge_rejects_bad_options(stub_bridge, tmp_path):
    for args, needle in (
        (["--max-horizontal", "40"], "expected a number from 0 to 15"),
        (["--socket"], "needs a value"),
        (["--bogus", "1"], "unknown option"),
        (["--socket", "/" + "x" * 200], "longer than"),
        (["--video-socket", "/" + "x" * 200], "longer than"),
    ):
        r = subprocess.run([str(stub_bridge), *args], capture_output=True, text=True, timeout=10)
        assert r.returncode == 2 and needle in r.stderr, (args, r.stderr)


def test_the_bridge_linked_with_psdk_fails_cleanly_without_an_aircraft(tmp_path):
    """With PSDK_ROOT (the user's DJI Payload-SDK checkout) the real bridge is built; on a machine
    with no aircraft on its UART the start-up must stop with a message naming the step, exit 1,
    and leave no socket behind."""
    root = os.environ.get("PSDK_ROOT")
    if not root:
        pytest.skip("PSDK_ROOT is not set: the bridge is not linked with DJI's PSDK here (only its stubbed build)")
    subprocess.run(["make", "-s", "-C", str(ROOT / "psdk"), f"PSDK_ROOT={root}"], check=True)
    info = tmp_path / "app-info"
    info.write_text(
        "app_name = touchdownd-test\napp_id = 123456\napp_key = 0123456789abcdef0123456789abcdef\n"
        "app_license = AAAA\ndeveloper_account = test@example.com\n"
        f"uart0 = {tmp_path / 'no-uart0'}\nuart1 = {tmp_path / 'no-uart1'}\n"
    )
    sock = tmp_path / "psdk.sock"
    exe = str(ROOT / "psdk" / "build" / "touchdownd-psdk")
    r = subprocess.run(
        [exe, "--socket", str(sock), "--platform-option", str(info)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 1 and "DjiCore_Init" in r.stderr and "did not start" in r.stderr, r.stderr
    assert not sock.exists()
    r = subprocess.run([exe, "--socket", str(sock)], capture_output=True, text=True, timeout=10)
    assert r.returncode == 1 and "no app-info file" in r.stderr
    bad = tmp_path / "bad-info"
    bad.write_text("app_name = x\nbogus = 1\n")
    r = subprocess.run(
        [exe, "--socket", str(sock), "--platform-option", str(bad)], capture_output=True, text=True, timeout=10
    )
    assert r.returncode == 1 and "unknown key 'bogus'" in r.stderr
    # the network link (live view's high-speed link): its handler registers, start-up goes on to
    # DjiCore_Init; a half-given adapter ID is named
    net = tmp_path / "net-info"
    net.write_text(info.read_text() + "network_interface = lo\nnetwork_usb_vid = 0b95\nnetwork_usb_pid = 1790\n")
    r = subprocess.run(
        [exe, "--socket", str(sock), "--platform-option", str(net)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 1 and "DjiCore_Init" in r.stderr and "RegHalNetwork" not in r.stderr, r.stderr
    half = tmp_path / "half-info"
    half.write_text(info.read_text() + "network_interface = lo\nnetwork_usb_vid = 0b95\n")
    r = subprocess.run(
        [exe, "--socket", str(sock), "--platform-option", str(half)], capture_output=True, text=True, timeout=10
    )
    assert r.returncode == 1 and "both or neither" in r.stderr, r.stderr
    bad_id = tmp_path / "bad-id-info"
    bad_id.write_text(info.read_text() + "network_usb_vid = 0bz5\n")
    r = subprocess.run(
        [exe, "--socket", str(sock), "--platform-option", str(bad_id)], capture_output=True, text=True, timeout=10
    )
    assert r.returncode == 1 and "network_usb_vid = '0bz5'" in r.stderr, r.stderr


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
