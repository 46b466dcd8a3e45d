"""The status socket on its own: bad requests, client limits and timeouts, the socket path.

Every server here is a StatusServer on a Unix socket in tmp_path with a
canned snapshot; each test is bounded by ``run`` and stops by itself.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest

from touchdownd.status import StatusServer, parse_request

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
