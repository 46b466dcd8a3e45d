"""The status socket under abuse (issue 27 item 4).

The contract (``touchdownd/daemon/status.py``): every complete request line
gets exactly one JSON answer line, in order (a blank line none); the daemon
closes a connection only for a stated reason, said first in an
``{"error": ...}`` line; after any abuse the socket still serves.

Part A replays what the fault bench's ``socket_fuzz`` row (seed 4711) found,
one regression test per defect; part B states the contract as Hypothesis
properties over arbitrary request bytes. Every server is a ``StatusServer``
with a canned snapshot and a fake ``control`` on a socket in a fresh
temporary directory; every test is bounded by ``run`` and stops by itself.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import tempfile
import zlib
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from touchdownd.daemon.status import MAX_LINE, StatusServer, parse_request, request
from touchdownd.faults.fuzz import drive_socket_fuzz

SNAPSHOT = {"class": "STATUS", "engagement": "idle"}
Reader, Writer = asyncio.StreamReader, asyncio.StreamWriter


def run(coro: Any, timeout_s: float = 30.0) -> Any:
    """Run ``coro`` on a fresh event loop, failing after ``timeout_s``."""

    async def bounded() -> Any:
        return await asyncio.wait_for(coro, timeout_s)

    return asyncio.run(bounded())


async def control(cmd: str, req: dict[str, Any]) -> dict[str, Any]:
    """A fake ``Daemon.control``: answers on the next turn of the loop; a request with "boom" raises."""
    await asyncio.sleep(0)
    if "boom" in req:
        raise RuntimeError("boom")
    return {"ok": False, "reason": f"{cmd}: not in this test"}


@contextlib.asynccontextmanager
async def serving(
    snapshot: Callable[[], dict[str, Any]] = lambda: dict(SNAPSHOT), **kw: Any
) -> AsyncIterator[StatusServer]:
    """A started ``StatusServer`` on a short socket path (a Unix socket path has at most 107 bytes)."""
    d = tempfile.mkdtemp(prefix="tds-")
    srv = StatusServer(str(Path(d) / "s.sock"), snapshot, kw.pop("control", control), **kw)
    try:
        await srv.start()
        yield srv
    finally:
        await srv.close()
        shutil.rmtree(d, ignore_errors=True)


async def connect(srv: StatusServer) -> tuple[Reader, Writer]:
    return await asyncio.open_unix_connection(str(srv.path))


async def ask(reader: Reader, writer: Writer, line: bytes) -> dict[str, Any]:
    """Send ``line``; the one answer line, parsed."""
    writer.write(line)
    await writer.drain()
    return dict(json.loads(await asyncio.wait_for(reader.readline(), 5.0)))


async def until(pred: Callable[[], Any], timeout_s: float = 5.0) -> bool:
    """Poll ``pred`` on the loop until it holds (True) or ``timeout_s`` passes (False)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not pred():
        if loop.time() > end:
            return False
        await asyncio.sleep(0.01)
    return True


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


# ======================================================= A: the defects the bench found
async def replay_socket_fuzz(srv: StatusServer, n: int, seed: int = 4711) -> dict[str, Any]:
    """The fault bench's ``row_socket_fuzz`` request loop (its driver, ``drive_socket_fuzz``)
    against ``srv``, its generator seeded as the campaign seeds the row."""
    return await drive_socket_fuzz(str(srv.path), np.random.default_rng([seed, zlib.crc32(b"socket_fuzz")]), n)


def test_the_bench_sequence_seed_4711_is_answered_in_full_with_few_slots():
    # issue 27: with seed 4711 the row got 1722/1818 answers and 102 drops, then "too many
    # clients" to the status afterwards: its 0.1 Hz watchers (read one line, hang up) kept their
    # slots for 10 s, to their next write. Four slots here make the first 500 requests enough.
    async def go() -> None:
        async with serving(max_clients=4) as srv:
            c = await replay_socket_fuzz(srv, 500)
            assert c["answered"] == c["expected"] and not (c["missing"] or c["malformed"] or c["dropped"]), c
            assert srv.refused == 0 and srv.evicted == 0
            assert (await request(str(srv.path), {"cmd": "status"}))["class"] == "STATUS"
            assert await until(lambda: srv.clients == 0)

    run(go())


def test_watchers_that_hang_up_give_their_slots_back_at_once():
    # the row's pattern: a main connection asking, and 0.1 Hz watchers that read the first
    # snapshot and close; before: each kept its slot until its next write (10 s), so the fourth
    # evicted the idle main connection, and the next ones were refused
    async def go() -> None:
        async with serving(max_clients=4) as srv:
            reader, writer = await connect(srv)
            for _ in range(12):
                r2, w2 = await connect(srv)
                w2.write(b'{"cmd": "watch", "rate_hz": 0.1}\n')
                await w2.drain()
                assert b'"class":"STATUS"' in await asyncio.wait_for(r2.readline(), 5.0)
                w2.close()
                assert await ask(reader, writer, b'{"cmd": "status"}\n') == SNAPSHOT
            assert srv.refused == 0 and srv.evicted == 0
            assert await until(lambda: srv.clients == 1)  # the main connection only
            writer.close()

    run(go())


def test_a_watcher_that_hung_up_is_not_counted_against_a_new_client_at_a_full_house():
    # one slot: a watcher takes it and hangs up, and at once another client connects: the
    # watcher's end of file must be seen (and its probing write fail) before that one is judged
    async def go() -> None:
        async with serving(max_clients=1) as srv:
            for _ in range(20):
                r2, w2 = await connect(srv)
                w2.write(b'{"cmd": "watch", "rate_hz": 0.1}\n')
                await w2.drain()
                assert b'"class":"STATUS"' in await asyncio.wait_for(r2.readline(), 5.0)
                w2.close()
                assert await request(str(srv.path), {"cmd": "status"}) == SNAPSHOT
            assert srv.refused == 0

    run(go())


def test_a_client_that_left_mid_line_does_not_cost_the_next_one_its_slot():
    # the row's partial_line: '{"cmd": "stat', hang up, reconnect. With all slots taken (a
    # watcher holds the other), the new connection came in before the old one's end of file was
    # read, and was refused: the one that left was neither idle nor finished
    async def go() -> None:
        async with serving(max_clients=2) as srv:
            rw, ww = await connect(srv)
            ww.write(b'{"cmd": "watch", "rate_hz": 0.1}\n')
            await ww.drain()
            await rw.readline()
            reader, writer = await connect(srv)
            for _ in range(30):
                writer.write(b'{"cmd": "stat')
                await writer.drain()
                writer.close()
                reader, writer = await connect(srv)
                assert await ask(reader, writer, b'{"cmd": "status"}\n') == SNAPSHOT
            assert srv.refused == 0 and srv.evicted == 0
            writer.close()
            ww.close()

    run(go())


async def _raises(cmd: str, req: dict[str, Any]) -> dict[str, Any]:
    raise KeyError("pad")  # e.g. a daemon bug behind an engage


async def _not_a_dict(cmd: str, req: dict[str, Any]) -> Any:
    return None


def _bad_snapshot() -> dict[str, Any]:
    raise RuntimeError("no vehicle state yet")


@pytest.mark.parametrize(
    ("kw", "line", "needle"),
    [
        ({"control": _raises}, b'{"cmd": "engage", "pad": 1}\n', "engage failed inside the daemon: KeyError"),
        ({"control": _raises}, b'{"cmd": "abort"}\n', "abort failed inside the daemon: KeyError"),
        ({"control": _not_a_dict}, b'{"cmd": "abort"}\n', "control answered NoneType"),
        ({"snapshot": _bad_snapshot}, b'{"cmd": "status"}\n', "status failed inside the daemon: RuntimeError"),
        ({"snapshot": lambda: {"class": "STATUS", "x": object()}}, b'{"cmd": "status"}\n', "could not be encoded"),
    ],
)
def test_a_request_the_daemon_fails_to_answer_gets_an_error_and_the_connection_stays(kw, line, needle):
    # before: the exception reached _client's catch-all, was logged, and the connection was
    # closed without a line: a request with no answer, a drop with no reason
    async def go() -> None:
        async with serving(**kw) as srv:
            reader, writer = await connect(srv)
            for _ in range(2):
                ans = await ask(reader, writer, line)
                assert needle in ans.get("error", ""), ans
            assert "error" in await ask(reader, writer, b"[]\n")  # the same connection still answers
            assert srv.clients == 1
            writer.close()

    run(go())


def test_a_watch_whose_snapshot_fails_streams_errors_and_is_not_dropped():
    calls = {"n": 0}

    def flaky() -> dict[str, Any]:
        calls["n"] += 1
        if calls["n"] % 2 == 0:
            raise RuntimeError("flaky")
        return dict(SNAPSHOT)

    async def go() -> None:
        async with serving(snapshot=flaky) as srv:
            reader, writer = await connect(srv)
            writer.write(b'{"cmd": "watch", "rate_hz": 50}\n')
            lines = [json.loads(await asyncio.wait_for(reader.readline(), 5.0)) for _ in range(6)]
            assert SNAPSHOT in lines and any("flaky" in x.get("error", "") for x in lines), lines
            writer.close()

    run(go())


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="counts descriptors in /proc/self/fd")
def test_a_client_that_never_reads_is_dropped_and_gives_its_descriptor_back():
    # before: dropped after stall_s, but close() waits for the unread answers to be flushed, so
    # the server's end stayed open for as long as the client did
    big = {"class": "STATUS", "pad": "x" * 3000}

    async def go() -> None:
        async with serving(snapshot=lambda: big, stall_s=0.2) as srv:
            fds0 = open_fds()
            _, writer = await connect(srv)
            writer.write(b'{"cmd": "status"}\n' * 3000)  # ~9 MB of answers it never reads
            await writer.drain()
            assert await until(lambda: srv.clients == 0)
            assert await until(lambda: open_fds() - fds0 == 1), open_fds() - fds0  # our end only
            writer.close()

    run(go())


def test_over_long_lines_are_lines_for_the_idle_timeout():
    # an over-long line is a complete line (answered with an error); it did not reset the
    # idle clock, so a client sending only those was dropped as "no request for ..."
    async def go() -> None:
        async with serving(line_timeout_s=5.0, idle_timeout_s=1.0) as srv:
            reader, writer = await connect(srv)
            for _ in range(6):  # 1.5 s in all
                ans = await ask(reader, writer, b"x" * (MAX_LINE + 10) + b"\n")
                assert "longer than" in ans["error"], ans
                await asyncio.sleep(0.25)
            assert await ask(reader, writer, b'{"cmd": "status"}\n') == SNAPSHOT
            writer.close()

    run(go())


def test_requests_on_a_watching_connection_are_answered_in_order():
    # a watcher now reads its end (to see it go); what it sends is served like any request,
    # the watch itself answered first by its first status object, another watch changing the rate
    async def go() -> None:
        async with serving() as srv:
            reader, writer = await connect(srv)
            writer.write(
                b'{"cmd": "watch", "rate_hz": 0.1}\n{"cmd": "abort"}\nnot json\n\n'
                b'{"cmd": "status"}\n{"cmd": "watch", "rate_hz": 50}\n'
            )
            got = [json.loads(await asyncio.wait_for(reader.readline(), 5.0)) for _ in range(7)]
            assert got[0] == SNAPSHOT
            assert got[1] == {"ok": False, "reason": "abort: not in this test"}
            assert "not a JSON object" in got[2]["error"]
            assert got[3] == got[4] == got[5] == got[6] == SNAPSHOT  # status, the new watch, the stream
            writer.close()

    run(go())


def test_a_watcher_that_only_shuts_its_sending_side_keeps_its_stream():
    # end of file from a watcher: a probing status object tells a hang-up from a half-close
    # (printf '{"cmd":"watch"}\n' | a client that keeps reading)
    async def go() -> None:
        async with serving() as srv:
            reader, writer = await connect(srv)
            writer.write(b'{"cmd": "watch", "rate_hz": 20}\n')
            await writer.drain()
            writer.write_eof()
            for _ in range(5):
                assert b'"class":"STATUS"' in await asyncio.wait_for(reader.readline(), 5.0)
            assert srv.clients == 1
            writer.close()
            assert await until(lambda: srv.clients == 0)

    run(go())


# ======================================================= B: the contract, as properties
SCALARS = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
    | st.sampled_from(["status", "watch", "engage", "abort", "\u00e9\u2603\U0001f681", "\x00", "\r"])
)
JSON = st.recursive(
    SCALARS,
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=6), kids, max_size=4),
    max_leaves=12,
)
FIELDS = st.sampled_from(["pad", "terrain", "rate_hz", "boom", "extra"]) | st.text(max_size=6)
REQUESTS = st.builds(
    lambda cmd, extra: {"cmd": cmd, **extra},
    st.sampled_from(["status", "watch", "engage", "abort"]) | JSON,
    st.dictionaries(FIELDS, JSON | st.integers(-2, 5), max_size=4),
)
BAD_UTF8 = [b"\xff\xfe", b"\xc0\xaf", b"\xed\xa0\x80", b"\xf8\x88\x80\x80\x80", b"\x80", b"\xe2\x82", b"\xef\xbb\xbf"]


def _dumps(obj: Any) -> bytes:
    return json.dumps(obj, allow_nan=True).encode()


def _splice(t: tuple[bytes, bytes, int]) -> bytes:
    line, bad, at = t
    at %= len(line) + 1
    return line[:at] + bad + line[at:]


BODIES = st.one_of(
    REQUESTS.map(_dumps),
    JSON.map(_dumps),
    st.binary(max_size=300),
    st.tuples(REQUESTS.map(_dumps), st.sampled_from(BAD_UTF8), st.integers(0, 10_000)).map(_splice),
    st.integers(MAX_LINE - 30, 4 * MAX_LINE).map(lambda n: b'{"cmd": "status", "pad": "' + b"x" * n + b'"}'),
    st.integers(MAX_LINE - 2, 3 * MAX_LINE).map(lambda n: b"\x00" * n),
    st.tuples(st.sampled_from([b"[", b'{"a":', b'{"cmd":[', b'{"cmd":"status","x":[']), st.integers(1, 3000)).map(
        lambda t: t[0] * t[1]
    ),
    st.sampled_from([b"", b" \t\r", b"\r", b"\x00", b"\x0b\x0c", b'{"cmd": "status"}\r', b'{"cmd":"status"}\x00']),
)


def _is_watch(line: bytes) -> bool:
    """A valid watch (its answer is a stream: kept out of the one-answer-per-line properties)."""
    if len(line) > MAX_LINE:
        return False
    try:
        return parse_request(line)[0] == "watch"
    except ValueError:
        return False


LINES = BODIES.map(lambda b: b.replace(b"\n", b"")).filter(lambda b: not _is_watch(b))


def expected_kind(line: bytes) -> str | None:
    """What the server owes for one complete line: "STATUS", "ok", "error", or None (blank)."""
    if len(line) > MAX_LINE:
        return "error"
    if not line.strip():
        return None
    try:
        cmd, req = parse_request(line)
    except ValueError:
        return "error"
    if cmd == "status":
        return "STATUS"
    return "error" if "boom" in req else "ok"


def answer_kind(obj: Any) -> str:
    if not isinstance(obj, dict):
        return f"not an object: {obj!r}"
    if obj.get("class") == "STATUS":
        return "STATUS"
    if "ok" in obj:
        return "ok"
    if isinstance(obj.get("error"), str):
        return "error"
    return f"no answer: {obj!r}"


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(st.binary(max_size=6000) | LINES | st.integers(4301, 6000).map(lambda n: b'{"cmd":"engage","pad":' + b"9" * n))
def test_parse_request_raises_only_value_error_with_a_short_reason(line):
    try:
        cmd, req = parse_request(line)
    except ValueError as e:
        assert len(str(e)) < 300, str(e)  # a client's 4,000-byte field is not echoed back whole
    else:
        assert cmd in ("status", "watch", "engage", "abort") and isinstance(req, dict)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(lines=st.lists(LINES, min_size=1, max_size=8), data=st.data())
def test_any_request_lines_get_one_answer_each_in_order_and_the_connection_stays(lines, data):
    stream = b"".join(line + b"\n" for line in lines)
    cuts = sorted(set(data.draw(st.lists(st.integers(1, max(1, len(stream) - 1)), max_size=12), label="cuts")))
    chunks = [stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True) if stream[a:b]]
    owed = [k for k in map(expected_kind, lines) if k is not None]

    async def go() -> None:
        async with serving() as srv:
            reader, writer = await connect(srv)
            got: list[str] = []

            async def collect() -> None:  # read while writing: answers never back up
                while len(got) < len(owed) + 1:
                    line = await asyncio.wait_for(reader.readline(), 5.0)
                    assert line.endswith(b"\n"), f"closed after {got}: {line!r}"
                    got.append(answer_kind(json.loads(line)))

            collecting = asyncio.create_task(collect())
            for chunk in chunks:  # each piece its own read on the server, as far as the loop goes
                writer.write(chunk)
                await writer.drain()
                for _ in range(3):
                    await asyncio.sleep(0)
            writer.write(b'{"cmd": "status"}\n')
            await writer.drain()
            await collecting
            assert got == [*owed, "STATUS"]
            assert srv.clients == 1 and srv.refused == 0 and srv.evicted == 0
            assert await request(str(srv.path), {"cmd": "status"}) == SNAPSHOT  # and a new connection
            writer.close()

    run(go(), timeout_s=20.0)
