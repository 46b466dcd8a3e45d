"""MAVLink 2 signing on the autopilot link (touchdownd.vehicle.signed_link), against scripted signed peers.

Everything runs on 127.0.0.1 (and a pty for the serial case); MAVSDK is real
(the native binding), the autopilot and ground stations are pymavlink peers
with ``setup_signing`` that refuse unsigned frames.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import json
import os
import select
import socket
import struct
import threading
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest
from mavpeer import FakeCopter, FakeGCS
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.generator.mavcrc import x25crc

from touchdownd.faults.rig import free_udp_port
from touchdownd.vehicle.signed_link import (
    NEW_STREAM_MAX_BEHIND,
    RESTART_MARGIN,
    SignedLink,
    SigningKeyError,
    key_from_passphrase,
    load_key,
    signing_timestamp,
    split_frames,
)

KEY = hashlib.sha256(b"touchdownd test key").digest()
OTHER_KEY = hashlib.sha256(b"not the vehicle's key").digest()
NAV_LAND = 21


def mav(src_system: int, src_component: int, key: bytes | None = None, link_id: int = 7) -> Any:
    """A pymavlink encoder (no file): ``key`` given -> it signs what it packs."""
    m = mavlink2.MAVLink(None, src_system, src_component)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = link_id
        m.signing.timestamp = signing_timestamp(time.time())
    return m


def pack(m: Any, msg: Any) -> bytes:
    buf = bytes(msg.pack(m))
    m.seq = (m.seq + 1) % 256
    return buf


def heartbeat(m: Any, custom_mode: int = 5) -> bytes:
    return pack(m, m.heartbeat_encode(2, 3, 129, custom_mode, 4))


def command_long(m: Any, command: int, param1: float) -> bytes:
    return pack(m, m.command_long_encode(1, 191, command, 0, param1, 0, 0, 0, 0, 0, 0))


def run(coro: Any) -> Any:
    return asyncio.run(asyncio.wait_for(coro, 30.0))


class Rig:
    """MAVSDK (companion computer, system 1 component 191) attached through a SignedLink."""

    def __init__(self, link: SignedLink) -> None:
        self.link = link
        self.mavsdk: Any = None
        self.tasks: list[asyncio.Task[None]] = []

    async def __aenter__(self) -> Rig:
        from mavsdk import ComponentType, Configuration
        from mavsdk.asyncio import Mavsdk

        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        cfg.component_id = 191
        self.mavsdk = Mavsdk(cfg)
        await self.link.attach(self.mavsdk)
        return self

    async def __aexit__(self, *exc: object) -> None:
        for t in self.tasks:
            t.cancel()
        for t in self.tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        await self.link.close()
        self.mavsdk.destroy()

    def collect(self, stream: AsyncIterator[Any], into: list[Any]) -> None:
        async def pump() -> None:
            async with contextlib.aclosing(stream) as s:  # type: ignore[type-var]
                async for msg in s:
                    into.append(msg)

        self.tasks.append(asyncio.create_task(pump()))

    async def heartbeats(self, system: Any) -> list[Any]:
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

        got: list[Any] = []
        self.collect(MavlinkDirectAsync(system).subscribe_message("HEARTBEAT"), got)
        return got

    async def commands(self, command: int) -> list[Any]:
        from mavsdk.asyncio.plugins.mavlink_direct_server import MavlinkDirectServerAsync

        got: list[Any] = []
        server = MavlinkDirectServerAsync(await self.mavsdk.server_component())
        self.collect(server.subscribe_command(command), got)
        await asyncio.sleep(0.1)  # subscribed before anything is sent
        return got


async def until(pred: Callable[[], Any], timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError(f"{what} within {timeout} s")
        await asyncio.sleep(0.02)


def param1s(cmds: list[Any]) -> list[float]:
    return [json.loads(c.fields_json)["param1"] for c in cmds]


# ----------------------------------------------------------------------------- through MAVSDK
def test_mavsdk_discovers_the_signed_autopilot_and_what_it_sends_is_signed():
    async def go() -> None:
        port = free_udp_port()
        async with Rig(SignedLink(f"udpin://127.0.0.1:{port}", KEY)) as rig:
            copter = FakeCopter(port, signing_key=KEY).start()
            try:
                system = await rig.mavsdk.first_autopilot(5.0)
                assert system is not None, "the signed autopilot was not discovered"
                hbs = await rig.heartbeats(system)
                await until(lambda: len(hbs) >= 3, 3.0, "3 autopilot heartbeats")  # 5 Hz
                assert all(h.system_id == 1 and h.component_id == 1 for h in hbs)
                assert json.loads(hbs[-1].fields_json)["custom_mode"] == 5  # LOITER
                # MAVSDK's heartbeat (1 Hz) reaches the copter, which refuses anything unsigned
                await asyncio.to_thread(copter.wait_for, "HEARTBEAT", lambda f: f["type"] == 18, 3.0)
                ours = [r for r in copter.received if r.src == (1, 191)]
                assert ours, "nothing from MAVSDK verified at the autopilot"
                sig = copter.conn.mav.signing
                assert sig.goodsig_count >= len(ours) and sig.badsig_count == 0 and sig.reject_count == 0
                st = rig.link.stats()
                assert st["out_signed"] >= len(ours) and st["in_passed"] >= 3
                assert st["drop_unsigned"] == st["drop_bad_signature"] == st["drop_replay"] == 0
                assert st["timestamp"] >= signing_timestamp(time.time() - 5.0)
            finally:
                copter.stop()

    run(go())


def test_unsigned_forged_heartbeat_and_command_never_reach_mavsdk():
    async def go() -> None:
        port = free_udp_port()
        async with Rig(SignedLink(f"udpin://127.0.0.1:{port}", KEY)) as rig:
            copter = FakeCopter(port, signing_key=KEY).start()
            gcs = FakeGCS(port, signing_key=KEY)
            stranger = FakeGCS(port, sysid=255)  # no key, same ids as the real GCS
            forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                system = await rig.mavsdk.first_autopilot(5.0)
                assert system is not None
                hbs = await rig.heartbeats(system)
                lands = await rig.commands(NAV_LAND)
                await until(lambda: hbs, 3.0, "a genuine heartbeat")
                before = rig.link.stats()["drop_unsigned"]
                # a forged autopilot heartbeat (BRAKE) from system 1 component 1, unsigned
                fake_ap = mav(1, 1)
                for _ in range(3):
                    forger.sendto(heartbeat(fake_ap, custom_mode=17), ("127.0.0.1", port))
                stranger.command(NAV_LAND, 2.0)
                await asyncio.sleep(0.3)
                gcs.command(NAV_LAND, 1.0)
                await until(lambda: lands, 3.0, "the signed NAV_LAND at MAVSDK's server component")
                await asyncio.sleep(0.5)
                assert param1s(lands) == [1.0], "an unsigned command reached MAVSDK"
                modes = {json.loads(h.fields_json)["custom_mode"] for h in hbs}
                assert modes == {5}, f"a forged heartbeat reached MAVSDK: modes {modes}"
                assert rig.link.stats()["drop_unsigned"] >= before + 4  # 3 heartbeats + the command
                # udpin answers only addresses a frame was accepted from: the stranger hears nothing
                assert stranger.received == [] and gcs.received
            finally:
                forger.close()
                for peer in (stranger, gcs, copter):
                    peer.stop()

    run(go())


def test_a_frame_signed_with_another_key_is_dropped_and_cannot_block_the_genuine_stream():
    async def go() -> None:
        port = free_udp_port()
        async with Rig(SignedLink(f"udpin://127.0.0.1:{port}", KEY)) as rig:
            copter = FakeCopter(port, signing_key=KEY).start()
            impostor = FakeGCS(port, signing_key=OTHER_KEY)
            forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                system = await rig.mavsdk.first_autopilot(5.0)
                assert system is not None
                hbs = await rig.heartbeats(system)
                lands = await rig.commands(NAV_LAND)
                impostor.command(NAV_LAND, 3.0)
                await until(lambda: rig.link.stats()["drop_bad_signature"] >= 2, 3.0, "the impostor's frames dropped")
                # a heartbeat in the copter's own stream, wrong key, timestamp near the 48-bit end:
                # pymavlink 2.4.50 would take that timestamp as the stream's and refuse the real ones
                link_id = copter.conn.mav.signing.link_id
                fake_ap = mav(1, 1, OTHER_KEY, link_id=link_id)
                fake_ap.signing.timestamp = (1 << 48) - 1000
                forger.sendto(heartbeat(fake_ap, custom_mode=17), ("127.0.0.1", port))
                await asyncio.sleep(0.1)
                n = len(hbs)
                await until(lambda: len(hbs) >= n + 3, 3.0, "genuine heartbeats after the forgery")
                assert {json.loads(h.fields_json)["custom_mode"] for h in hbs} == {5}
                await asyncio.sleep(0.2)
                assert lands == [], "a command signed with another key reached MAVSDK"
                st = rig.link.stats()
                assert st["drop_bad_signature"] >= 3 and st["drop_replay"] == 0
                assert st["timestamp"] < signing_timestamp(time.time() + 60.0)  # not dragged to the forged one
            finally:
                forger.close()
                impostor.stop()
                copter.stop()

    run(go())


def test_a_replayed_signed_datagram_is_dropped():
    async def go() -> None:
        port = free_udp_port()
        async with Rig(SignedLink(f"udpin://127.0.0.1:{port}", KEY)) as rig:
            copter = FakeCopter(port, signing_key=KEY).start()
            sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                assert await rig.mavsdk.first_autopilot(5.0) is not None
                lands = await rig.commands(NAV_LAND)
                gcs = mav(255, 190, KEY)
                # two signed frames in one datagram: both go to MAVSDK in one piece
                datagram = heartbeat(gcs) + command_long(gcs, NAV_LAND, 4.0)
                sender.sendto(datagram, ("127.0.0.1", port))
                await until(lambda: lands, 3.0, "the signed NAV_LAND")
                sender.sendto(datagram, ("127.0.0.1", port))  # recorded and sent again
                await until(lambda: rig.link.stats()["drop_replay"] >= 2, 3.0, "both replayed frames dropped")
                await asyncio.sleep(0.3)
                assert param1s(lands) == [4.0]
                # a later frame of the same stream is fine again
                sender.sendto(command_long(gcs, NAV_LAND, 5.0), ("127.0.0.1", port))
                await until(lambda: len(lands) == 2, 3.0, "the next signed NAV_LAND")
                assert param1s(lands) == [4.0, 5.0] and rig.link.stats()["drop_replay"] == 2
            finally:
                sender.close()
                copter.stop()

    run(go())


def test_mavsdk_destroyed_before_close_is_survived():
    """The wrong order (destroy, then close): frames still read are not passed into the dead instance."""

    async def go() -> None:
        from mavsdk import ComponentType, Configuration
        from mavsdk.asyncio import Mavsdk

        port = free_udp_port()
        mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
        link = SignedLink(f"udpin://127.0.0.1:{port}", KEY)
        await link.attach(mavsdk)
        copter = FakeCopter(port, signing_key=KEY).start()
        try:
            assert await mavsdk.first_autopilot(5.0) is not None
            mavsdk.destroy()
            n = link.stats()["in_passed"]
            await until(lambda: link.stats()["in_passed"] > n + 5, 3.0, "frames read after destroy")
            await link.close()
            await link.close()  # idempotent
        finally:
            copter.stop()

    run(go())


class StreamAutopilot(threading.Thread):
    """A signed autopilot on a byte stream (pty, TCP): heartbeats at 5 Hz, verifies what it reads."""

    def __init__(self, fd: int, key: bytes) -> None:
        super().__init__(daemon=True)
        self.fd = fd
        self.tx = mav(1, 1, key, link_id=2)
        self.rx = mavlink2.MAVLink(None)
        self.rx.robust_parsing = True
        self.rx.signing.secret_key = key
        self.rx.signing.allow_unsigned_callback = lambda m, i: False
        self.got: list[tuple[str, tuple[int, int], bool]] = []
        self.bad = 0
        self.stop = threading.Event()

    def run(self) -> None:
        last = 0.0
        while not self.stop.is_set():
            if time.monotonic() - last >= 0.2:
                data = heartbeat(self.tx)
                # in two pieces, so the link has to put frames together from a stream
                os.write(self.fd, data[:7])
                os.write(self.fd, data[7:])
                last = time.monotonic()
            if select.select([self.fd], [], [], 0.02)[0]:
                try:
                    chunk = os.read(self.fd, 4096)
                except OSError:
                    return
                for m in self.rx.parse_buffer(chunk) or []:
                    if m.get_type() == "BAD_DATA":
                        self.bad += 1
                    else:
                        self.got.append((m.get_type(), (m.get_srcSystem(), m.get_srcComponent()), m._signed))


async def check_stream_link(url: str, fd_for_peer: Callable[[], int]) -> None:
    async with Rig(SignedLink(url, KEY)) as rig:
        peer = StreamAutopilot(await asyncio.to_thread(fd_for_peer), KEY)
        peer.start()
        try:
            system = await rig.mavsdk.first_autopilot(5.0)
            assert system is not None, f"no autopilot discovered over {url}"
            hbs = await rig.heartbeats(system)
            await until(lambda: len(hbs) >= 2, 3.0, "heartbeats over the stream")
            await until(lambda: any(g[1] == (1, 191) for g in peer.got), 3.0, "MAVSDK's frames at the peer")
            assert all(signed for _, _, signed in peer.got) and peer.bad == 0
        finally:
            peer.stop.set()
            peer.join(2.0)


def test_serial_link_on_a_pty():
    master, slave = os.openpty()
    try:
        run(check_stream_link(f"serial://{os.ttyname(slave)}:57600", lambda: master))
    finally:
        os.close(master)
        os.close(slave)


def test_tcpout_link():
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(5.0)
    conns: list[socket.socket] = []

    def accept() -> int:
        conn, _ = server.accept()
        conns.append(conn)
        return conn.fileno()

    try:
        run(check_stream_link(f"tcpout://127.0.0.1:{server.getsockname()[1]}", accept))
    finally:
        for c in conns:
            c.close()
        server.close()


# ----------------------------------------------------------------------------- policy, without MAVSDK
def test_policy_radio_status_allow_list_and_require_signed_off():
    radio = mav(51, 68)  # what a SiK radio injects, unsigned
    rs = pack(radio, radio.radio_status_encode(200, 190, 100, 90, 80, 0, 0))
    forged = heartbeat(mav(1, 1))
    strict = SignedLink("udpin://127.0.0.1:1", KEY)
    assert strict.screen(rs) == b"" and strict.screen(forged) == b""
    assert strict.stats()["drop_unsigned"] == 2
    sik = SignedLink("udpin://127.0.0.1:1", KEY, allow_unsigned=("RADIO_STATUS",))
    assert sik.screen(rs) == rs and sik.screen(forged) == b""
    st = sik.stats()
    assert st["in_unsigned_accepted"] == 1 and st["drop_unsigned"] == 1
    # RADIO_STATUS signed with a wrong key is still refused: the allow list is for unsigned frames only
    bad_rs = pack(mav(51, 68, OTHER_KEY), radio.radio_status_encode(200, 190, 100, 90, 80, 0, 0))
    assert sik.screen(bad_rs) == b"" and sik.stats()["drop_bad_signature"] == 1
    lax = SignedLink("udpin://127.0.0.1:1", KEY, require_signed=False)
    assert lax.screen(forged) == forged
    assert lax.screen(heartbeat(mav(1, 1, OTHER_KEY))) == b""
    assert lax.stats()["in_unsigned_accepted"] == 1 and lax.stats()["drop_bad_signature"] == 1
    with pytest.raises(ValueError, match="NO_SUCH_MESSAGE"):
        SignedLink("udpin://127.0.0.1:1", KEY, allow_unsigned=("NO_SUCH_MESSAGE",))


def test_policy_stale_new_stream_malformed_and_cut_frames():
    link = SignedLink("udpin://127.0.0.1:1", KEY)
    old = mav(1, 1, KEY)
    old.signing.timestamp = link.stats()["timestamp"] - NEW_STREAM_MAX_BEHIND - 100  # a minute and a bit ago
    assert link.screen(heartbeat(old)) == b"" and link.stats()["drop_stale"] == 1
    fresh = heartbeat(mav(1, 1, KEY, link_id=8))
    assert link.screen(fresh) == fresh
    assert link.screen(b"\x01\x02garbage") == b"" and link.stats()["drop_malformed"] >= 1
    n = link.stats()["drop_malformed"]
    assert link.screen(fresh[:-5]) == b"" and link.stats()["drop_malformed"] == n + 1
    corrupt = bytearray(heartbeat(mav(1, 1, KEY, link_id=8)))
    corrupt[12] ^= 0xFF  # a payload byte: the CRC and the signature are both wrong now
    assert link.screen(bytes(corrupt)) == b""
    assert link.stats()["in_passed"] == 1


def test_outbound_signing_matches_pymavlink_and_keeps_the_header():
    link = SignedLink("udpout://127.0.0.1:9", KEY, link_id=42)
    src = mav(1, 191)
    src.seq = 200
    frames = [heartbeat(src), pack(src, src.set_position_target_local_ned_encode(7, 1, 1, 1, 0xDC7, *[0.0] * 11))]
    # a message id no dialect here knows, CRC_EXTRA 123: its CRC_EXTRA is found from the frame itself
    body = bytearray(b"\xfd\x04\x00\x00\x05\x01\xbf" + struct.pack("<I", 60123)[:3] + b"\x01\x02\x03\x04")
    c = x25crc(body[1:])
    c.accumulate(bytes((123,)))
    frames.append(bytes(body + struct.pack("<H", c.crc)))
    sent: list[bytes] = []
    link._transport = type("T", (), {"send": staticmethod(lambda d: sent.append(d) or True)})()  # type: ignore[assignment]
    link._on_mavsdk_bytes(b"".join(frames[:2]))  # two frames in one callback
    link._on_mavsdk_bytes(frames[2])
    link._on_mavsdk_bytes(b"\xfe\x09\x00\x01\x01\x00" + bytes(11))  # MAVLink 1: cannot be signed
    assert len(sent) == 3 and link.stats()["out_unsignable"] == 1
    rx = mavlink2.MAVLink(None)
    rx.signing.secret_key = KEY
    ts = []
    for orig, out in zip(frames, sent, strict=True):
        assert out[2] & 1 and out[3:10] == orig[3:10] and out[10 : 10 + orig[1]] == orig[10 : 10 + orig[1]]
        assert out[-13] == 42
        ts.append(int.from_bytes(out[-12:-6], "little"))
        m = rx.parse_char(out)
        assert m is not None and m.get_type() != "BAD_DATA"
        if orig is not frames[2]:
            assert m._signed and m.get_seq() == orig[4] and (m.get_srcSystem(), m.get_srcComponent()) == (1, 191)
    assert ts == sorted(set(ts))
    # a receiver with our key accepts the unknown one too (its CRC was recomputed with CRC_EXTRA 123)
    peer = SignedLink("udpin://127.0.0.1:1", KEY)
    assert peer.screen(sent[2]) == sent[2]
    crc = x25crc(sent[2][1:-15])
    crc.accumulate(bytes((123,)))
    assert struct.unpack("<H", sent[2][-15:-13])[0] == crc.crc


def test_split_frames_keeps_a_partial_tail():
    src = mav(1, 191)
    a, b = heartbeat(src), heartbeat(src)
    frames, rest = split_frames(a + b[:5])
    assert frames == [a] and rest == 5


def test_timestamps_never_go_back_and_survive_a_restart(tmp_path):
    ts_file = tmp_path / "signing.timestamp"
    now = [1.8e9]  # s, Unix
    link = SignedLink("udpout://127.0.0.1:9", KEY, timestamp_file=str(ts_file), clock=lambda: now[0])
    sent: list[bytes] = []
    link._transport = type("T", (), {"send": staticmethod(lambda d: sent.append(d) or True)})()  # type: ignore[assignment]
    hb = heartbeat(mav(1, 191))
    link._on_mavsdk_bytes(hb)
    now[0] -= 3600.0  # the clock steps back an hour (NTP, a Pi without RTC)
    link._on_mavsdk_bytes(hb)
    stamps = [int.from_bytes(s[-12:-6], "little") for s in sent]
    assert stamps[0] == signing_timestamp(1.8e9) + 1 and stamps[1] == stamps[0] + 1
    link._persist(force=True)
    assert int(ts_file.read_text()) == stamps[1]
    assert oct(ts_file.stat().st_mode & 0o777) == "0o600"
    # a restart with the clock still behind starts past the stored value (+ margin)
    again = SignedLink("udpout://127.0.0.1:9", KEY, timestamp_file=str(ts_file), clock=lambda: now[0])
    assert again.stats()["timestamp"] == stamps[1] + RESTART_MARGIN
    # a clock ahead of the stored value wins
    later = SignedLink("udpout://127.0.0.1:9", KEY, timestamp_file=str(ts_file), clock=lambda: 1.9e9)
    assert later.stats()["timestamp"] == signing_timestamp(1.9e9)
    # a correctly signed frame with a newer timestamp is adopted
    ahead = mav(1, 1, KEY)
    ahead.signing.timestamp = stamps[1] + 10**9
    assert link.screen(heartbeat(ahead))
    assert link.stats()["timestamp"] == stamps[1] + 10**9


def test_urls():
    for url in ("udpin://:14540", "udp://0.0.0.0:14540", "udpout://127.0.0.1:14550", "tcpout://10.0.0.2:5760"):
        SignedLink(url, KEY)
    SignedLink("serial:///dev/ttyAMA0:921600", KEY)  # opened at attach, not here
    for url in ("tcpin://:5760", "serial_flowcontrol:///dev/ttyUSB0:57600", "udpout://:14550", "udpin://h:0", "x"):
        with pytest.raises(ValueError, match="signed link"):
            SignedLink(url, KEY)
    with pytest.raises(SigningKeyError, match="32 bytes"):
        SignedLink("udpin://:14540", b"short")
    with pytest.raises(ValueError, match="link_id"):
        SignedLink("udpin://:14540", KEY, link_id=256)


# ----------------------------------------------------------------------------- key files
def write_key(path: Any, text: str, mode: int = 0o600) -> str:
    path.write_text(text)
    os.chmod(path, mode)
    return str(path)


def test_key_file_readable_by_group_or_others_is_refused(tmp_path):
    good = write_key(tmp_path / "ok.key", KEY.hex() + "\n")
    assert load_key(good) == KEY
    for mode in (0o644, 0o640, 0o604, 0o620):
        p = write_key(tmp_path / f"k{mode:o}.key", KEY.hex() + "\n", mode)
        with pytest.raises(SigningKeyError) as e:
            load_key(p)
        assert p in str(e.value) and f"{mode:04o}" in str(e.value)
    with pytest.raises(SigningKeyError, match="No such file"):
        load_key(tmp_path / "missing.key")
    if os.geteuid() == 0:
        other = write_key(tmp_path / "theirs.key", KEY.hex())
        os.chown(other, 12345, -1)
        with pytest.raises(SigningKeyError, match="owned by uid 12345"):
            load_key(other)


def _set_acl(path: str, named_uid: int) -> bool:
    """0400 + a POSIX ACL entry user:named_uid:r-- (what systemd gives a credential); False: no ACLs here."""
    entries = [(0x01, 4, 0xFFFFFFFF), (0x02, 4, named_uid), (0x04, 0, 0xFFFFFFFF), (0x10, 4, 0xFFFFFFFF)]
    entries.append((0x20, 0, 0xFFFFFFFF))
    blob = struct.pack("<I", 2) + b"".join(struct.pack("<HHI", *e) for e in entries)
    try:
        os.setxattr(path, "system.posix_acl_access", blob)
    except OSError:
        return False
    return True


def test_key_file_systemd_credential_acl(tmp_path, monkeypatch):
    cred = tmp_path / "credentials"
    cred.mkdir()
    p = write_key(cred / "signing.key", KEY.hex() + "\n", 0o400)
    if not _set_acl(p, os.geteuid()):
        pytest.skip("no POSIX ACLs on the test file system")
    assert os.stat(p).st_mode & 0o777 == 0o440  # the ACL mask shows in the group bits
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(cred))
    assert load_key("${CREDENTIALS_DIRECTORY}/signing.key") == KEY
    stranger = write_key(tmp_path / "acl.key", KEY.hex(), 0o400)
    assert _set_acl(stranger, 12345)
    with pytest.raises(SigningKeyError, match="user 12345"):
        load_key(stranger)
    monkeypatch.delenv("CREDENTIALS_DIRECTORY")
    with pytest.raises(SigningKeyError, match="LoadCredential"):
        load_key("$CREDENTIALS_DIRECTORY/signing.key")


def test_key_file_formats_hex_and_passphrase(tmp_path):
    assert load_key(write_key(tmp_path / "a", KEY.hex().upper())) == KEY
    assert load_key(write_key(tmp_path / "b", f"\n  {KEY.hex()}  \r\n\n")) == KEY
    # MAVProxy: `signing setup correct horse` -> sha256(b"correct horse")
    want = hashlib.sha256(b"correct horse battery staple").digest()
    assert load_key(write_key(tmp_path / "c", "passphrase:correct horse battery staple\n")) == want
    assert key_from_passphrase("correct horse battery staple") == want
    assert load_key(write_key(tmp_path / "d", "passphrase: spaced \n")) == hashlib.sha256(b" spaced ").digest()
    for text, match in (
        ("deadbeef", "64 hex digits"),
        (KEY.hex() + "\n" + KEY.hex(), "one line"),
        ("0" * 64, "all-zero"),
        ("passphrase:", "empty"),
        ("", "one line"),
    ):
        with pytest.raises(SigningKeyError, match=match):
            load_key(write_key(tmp_path / "bad", text))
    (tmp_path / "bin").write_bytes(b"\xff" * 32)
    os.chmod(tmp_path / "bin", 0o600)
    with pytest.raises(SigningKeyError, match="not text"):
        load_key(tmp_path / "bin")
