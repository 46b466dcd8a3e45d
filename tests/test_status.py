"""The status socket on its own: bad requests, client limits and timeouts, the socket path.

Every server here is a StatusServer on a Unix socket in tmp_path with a
canned snapshot; each test is bounded by ``run`` and stops by itself.
"""

from __future__ import annotations

import asyncio
import grp
import json
import os
import socket
from pathlib import Path
from typing import Any

import pytest
import yaml

from touchdownd import cli
from touchdownd.config import CONFIG_DIR
from touchdownd.daemon import status
from touchdownd.daemon.status import StatusServer, parse_request, request

SNAPSHOT = {"class": "STATUS", "engagement": "idle"}


def run(coro: Any, timeout_s: float = 60.0) -> Any:
    async def bounded() -> Any:
        return await asyncio.wait_for(coro, timeout_s)

    return asyncio.run(bounded())


async def control(cmd: str, req: dict[str, Any]) -> dict[str, Any]:
    return {"ok": False, "reason": f"{cmd}: not in this test"}


def server(path: Path, **kw: Any) -> StatusServer:
    return StatusServer(str(path), lambda: dict(SNAPSHOT), control, **kw)


async def ask(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, line: bytes) -> dict[str, Any]:
    writer.write(line)
    await writer.drain()
    return dict(json.loads(await asyncio.wait_for(reader.readline(), 5.0)))


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


# ------------------------------------------------ A: deeply nested JSON (item 12)
@pytest.mark.parametrize(
    "line",
    [b"[" * 1000 + b"]" * 1000, b'{"a": ' * 1000 + b"1" + b"}" * 1000, b'{"cmd": "status", "x": ' + b"[" * 2000],
)
def test_deeply_nested_json_is_a_bad_request_not_a_crash(line):
    with pytest.raises(ValueError, match="nested too deeply|not a JSON object"):
        parse_request(line)


def test_a_deeply_nested_request_gets_an_error_and_the_connection_stays(tmp_path):
    async def go() -> None:
        srv = server(tmp_path / "s.sock")
        await srv.start()
        try:
            reader, writer = await asyncio.open_unix_connection(str(srv.path))
            # within MAX_LINE: 2,000 levels of arrays, 1,100 of objects and arrays
            for deep in (b"[" * 2000 + b"]" * 2000, b'{"":[' * 550 + b"1" + b"]}" * 550):
                ans = await ask(reader, writer, deep + b"\n")
                assert "nested too deeply" in ans["error"], ans
            assert await ask(reader, writer, b'{"cmd": "status"}\n') == SNAPSHOT
            writer.close()
        finally:
            await srv.close()

    run(go())


# ------------------------------------- B: client limit and timeouts (item 7)
@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="counts descriptors in /proc/self/fd")
def test_hundreds_of_idle_clients_are_capped_dropped_and_a_new_request_is_answered(tmp_path):
    n, cap = 300, 16

    async def go() -> None:
        srv = server(tmp_path / "s.sock", max_clients=cap, line_timeout_s=1.0, idle_timeout_s=2.0)
        await srv.start()
        try:
            # a watcher, in first: it is one of the cap and must outlive every timeout
            w_reader, w_writer = await asyncio.open_unix_connection(str(srv.path))
            w_writer.write(b'{"cmd": "watch", "rate_hz": 20}\n')
            await w_writer.drain()
            watched = 0

            async def watch() -> None:
                nonlocal watched
                while await w_reader.readline():
                    watched += 1

            watcher = asyncio.create_task(watch())
            await asyncio.sleep(0.2)
            fds0 = open_fds()
            conns = []
            peak = 0
            for i in range(n):  # half send a partial line, half nothing at all; none ever ends a line
                r, w = await asyncio.open_unix_connection(str(srv.path))
                if i % 2:
                    w.write(b'{"cmd": "sta')
                conns.append((r, w))
                peak = max(peak, srv.clients)
            await asyncio.sleep(0.2)
            peak = max(peak, srv.clients)
            assert peak <= cap, f"{peak} clients served at once"
            # the server side holds at most cap connections: the test's own n ends plus <= cap
            assert open_fds() - fds0 <= n + cap + 4, open_fds() - fds0

            async def first_line_then_eof(r: asyncio.StreamReader) -> tuple[bytes, bool]:
                line = await asyncio.wait_for(r.readline(), 10.0)
                return line, await asyncio.wait_for(r.read(), 10.0) == b""

            answers = await asyncio.gather(*(first_line_then_eof(r) for r, _ in conns))
            refused = [a for a, eof in answers if b"too many clients" in a and eof]
            timed_out = [a for a, eof in answers if b"incomplete" in a or b"no request" in a]
            evicted = [a for a, eof in answers if b"idle while all" in a and eof]
            # every one was turned away at once, closed (idle) to make room for a later one, or
            # served and then timed out (a slot freed by a timeout was taken by a later one)
            assert len(refused) == srv.refused >= n - 2 * cap and len(evicted) == srv.evicted
            assert len(refused) + len(timed_out) + len(evicted) == n
            assert all(eof for _, eof in answers)
            assert srv.clients == 1  # the watcher only
            # a new client is served, and the watcher still gets snapshots after all of that
            seen = watched
            assert await request(str(srv.path), {"cmd": "status"}) == SNAPSHOT
            await asyncio.sleep(0.3)
            assert watched > seen and not watcher.done()
            for _, w in conns:
                w.close()
            w_writer.close()
            watcher.cancel()
        finally:
            await srv.close()

    run(go())


def test_an_incomplete_line_is_dropped_after_the_line_timeout_even_as_a_slow_drip(tmp_path):
    async def go() -> None:
        srv = server(tmp_path / "s.sock", line_timeout_s=0.5, idle_timeout_s=30.0)
        await srv.start()
        try:
            loop = asyncio.get_running_loop()
            reader, writer = await asyncio.open_unix_connection(str(srv.path))
            t0 = loop.time()

            async def answer() -> tuple[bytes, bytes, float]:
                line = await reader.readline()
                try:
                    rest = await reader.read()
                except (ConnectionResetError, BrokenPipeError):
                    # the server closed with drip bytes it had not read (the kernel resets the
                    # connection instead of closing it), or a drip byte hit the closed socket
                    # (the transport hands the reader that error): the close, either way
                    rest = b""
                return line, rest, loop.time() - t0

            answered = asyncio.create_task(answer())
            for ch in b'{"cmd": "status"' * 4:  # one byte every 0.1 s, never the newline
                if answered.done():
                    break
                try:
                    writer.write(bytes([ch]))
                    await writer.drain()
                except (BrokenPipeError, ConnectionResetError):
                    break  # the server closed the connection: what it is to do (the answer says why)
                await asyncio.sleep(0.1)
            line, rest, after_s = await asyncio.wait_for(answered, 5.0)
            assert b"request line incomplete for 0.5 s" in line and rest == b""
            assert 0.4 < after_s < 3.0, after_s
            assert srv.clients == 0
        finally:
            await srv.close()

    run(go())


def test_a_client_asking_more_often_than_the_idle_timeout_stays_connected(tmp_path):
    async def go() -> None:
        srv = server(tmp_path / "s.sock", line_timeout_s=0.5, idle_timeout_s=1.0)
        await srv.start()
        try:
            reader, writer = await asyncio.open_unix_connection(str(srv.path))
            for _ in range(8):  # 2.4 s in all, over twice the idle timeout
                assert await ask(reader, writer, b'{"cmd": "status"}\n') == SNAPSHOT
                await asyncio.sleep(0.3)
            # then silence: dropped, with the reason
            assert b"no request for 1 s" in await asyncio.wait_for(reader.readline(), 5.0)
            assert await asyncio.wait_for(reader.read(), 5.0) == b""
        finally:
            await srv.close()

    run(go())


# ------------------------------------------------- D: the socket path
def test_a_regular_file_at_the_socket_path_is_an_error_and_is_kept(tmp_path):
    f = tmp_path / "status.sock"
    f.write_text("precious\n")

    async def go() -> None:
        srv = server(f)
        with pytest.raises(ValueError, match=r"status.sock'?: a regular file is there; expected a socket path"):
            await srv.start()
        await srv.close()

    run(go())
    assert f.read_text() == "precious\n"
    with pytest.raises(ValueError, match="a directory is there"):
        status.check_socket_path(tmp_path)


def test_a_socket_a_live_daemon_serves_is_not_stolen(tmp_path):
    path = tmp_path / "s.sock"

    async def go() -> None:
        first = server(path)
        await first.start()
        try:
            second = server(path)
            with pytest.raises(ValueError, match="another touchdownd is running on it"):
                await second.start()
            await second.close()
            assert await request(str(path), {"cmd": "status"}) == SNAPSHOT  # the first still serves
        finally:
            await first.close()

    run(go())


def test_a_stale_socket_is_replaced(tmp_path):
    path = tmp_path / "s.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.bind(str(path))  # bound, never listening: a daemon that died
    status.check_socket_path(path)

    async def go() -> None:
        srv = server(path)
        await srv.start()
        try:
            assert await request(str(path), {"cmd": "status"}) == SNAPSHOT
        finally:
            await srv.close()

    run(go())


def test_socket_group_and_parent_are_checked(tmp_path):
    with pytest.raises(ValueError, match="daemon.socket_group = 'no-such-group-td8': no such group"):
        status.check_socket_path(tmp_path / "s.sock", "no-such-group-td8")
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="is not a directory"):
        status.check_socket_path(tmp_path / "file" / "s.sock")
    with pytest.raises(ValueError, match="expected at most 107"):
        status.check_socket_path(tmp_path / ("x" * 120) / "s.sock")
    status.check_socket_path(tmp_path / "new" / "dir" / "s.sock")  # created by start()


def test_an_unwritable_parent_or_a_group_not_ours_is_an_error(tmp_path, monkeypatch):
    # as a non-root daemon would see it (the tests may run as root, who may do both)
    group = grp.getgrgid(os.getegid()).gr_name
    monkeypatch.setattr(status.os, "geteuid", lambda: 1000)
    monkeypatch.setattr(status.os, "getegid", lambda: 424242)
    monkeypatch.setattr(status.os, "getgroups", lambda: [424243])
    with pytest.raises(ValueError, match=f"daemon.socket_group = '{group}': this process .* is not in that group"):
        status.check_socket_path(tmp_path / "s.sock", group)
    monkeypatch.setattr(status.os, "access", lambda p, mode: Path(p) != tmp_path)
    with pytest.raises(ValueError, match="cannot write in"):
        status.check_socket_path(tmp_path / "s.sock")
    with pytest.raises(ValueError, match="cannot create the directory in"):
        status.check_socket_path(tmp_path / "run" / "s.sock")


# ------------------------- D: `touchdownd run` checks the socket before the vehicle
class _Untouchable:
    made = 0

    def __init__(self, *a: object, **kw: object) -> None:
        type(self).made += 1
        raise AssertionError("constructed before the socket was checked")


@pytest.mark.parametrize("bad", ["group", "file"])
def test_run_refuses_a_bad_socket_before_anything_talks_to_the_vehicle(tmp_path, monkeypatch, capsys, bad):
    import touchdownd.daemon.camera
    import touchdownd.vehicle.mavsdk_vehicle

    monkeypatch.setattr(touchdownd.vehicle.mavsdk_vehicle, "MavsdkVehicle", _Untouchable)
    monkeypatch.setattr(touchdownd.daemon.camera, "OpenCVCamera", _Untouchable)
    _Untouchable.made = 0
    sock = tmp_path / "s.sock"
    daemon: dict[str, Any] = {"status_socket": str(sock), "recorder": {"dir": str(tmp_path / "flights")}}
    if bad == "group":
        daemon["socket_group"] = "no-such-group-td8"
    else:
        sock.write_text("not a socket\n")
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"include": [str(CONFIG_DIR / "default.yaml")], "daemon": daemon}))
    assert cli.main(["--config", str(cfg), "run"]) == 2
    err = capsys.readouterr().err
    assert ("no such group" if bad == "group" else "a regular file is there") in err, err
    assert _Untouchable.made == 0
    if bad == "file":
        assert sock.read_text() == "not a socket\n"


def test_idle_clients_make_room_so_they_cannot_lock_the_operator_out(tmp_path):
    cap = 4

    async def go() -> None:
        srv = server(tmp_path / "s.sock", max_clients=cap, idle_timeout_s=60.0)
        await srv.start()
        try:
            idle = [await asyncio.open_unix_connection(str(srv.path)) for _ in range(cap)]
            await asyncio.sleep(0.1)
            assert srv.clients == cap
            # all slots held by idle connections: a new request is still answered ...
            assert await request(str(srv.path), {"cmd": "status"}) == SNAPSHOT
            # ... and the idle client that waited longest was told and closed
            r0, _ = idle[0]
            assert b"idle while all 4 slots were taken" in await asyncio.wait_for(r0.readline(), 5.0)
            assert await asyncio.wait_for(r0.read(), 5.0) == b""
            assert srv.evicted == 1 and srv.refused == 0 and srv.clients <= cap
            for _, w in idle:
                w.close()
        finally:
            await srv.close()

    run(go())


@pytest.mark.parametrize(
    ("line", "needle"),
    [
        (b'{"cmd": "engage", "terrain": 1}', "expected true or false"),
        (b'{"cmd": "engage", "terrain": "yes"}', "expected true or false"),
        (b'{"cmd": "engage", "terrain": true, "pad": 1}', "not both"),
    ],
)
def test_a_bad_terrain_engage_request_is_named(line, needle):
    from touchdownd.daemon.status import parse_request

    with pytest.raises(ValueError, match=needle):
        parse_request(line)
    assert parse_request(b'{"cmd": "engage", "terrain": true}') == ("engage", {"cmd": "engage", "terrain": True})
