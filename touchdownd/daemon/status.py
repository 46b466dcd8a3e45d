"""The status socket: JSON lines over a Unix socket, as easy as gpsd.

Requests (one JSON object per line)::

    {"cmd": "status"}                 -> one status object
    {"cmd": "watch", "rate_hz": 2}    -> a status object every 1/rate_hz s until the client goes
    {"cmd": "engage", "pad": 0}       -> {"ok": true|false, "reason": ...}
    {"cmd": "engage", "terrain": true} -> the same, landing on unmarked ground (no pad)
    {"cmd": "abort"}                  -> {"ok": true|false, "reason": ...}

A malformed request (bad JSON, nested too deeply, over ``MAX_LINE`` bytes)
gets ``{"error": "..."}`` and the connection stays up. Each client is its own
task and only reads a snapshot the daemon publishes, so a slow or stuck
client never blocks the daemon (a watcher whose writes stall for ``stall_s``
is dropped). The socket file is mode 0660, group configurable. Try it:
``socat - UNIX-CONNECT:/run/touchdownd/status.sock``.

Clients cannot use up the daemon's file descriptors (issue 8: ~1,000 idle
connections left none for restarting the detection worker):

* at most ``MAX_CLIENTS`` (16) at once; when all are taken, the client
  idle longest (connected, waiting, no request under way) is closed to make
  room, so idle connections cannot lock the operator out; only when none is
  idle does the new client get a single ``{"error": "too many clients ..."}``
  line and is closed;
* a request line must be complete within ``LINE_TIMEOUT_S`` (10 s) of its
  first byte, or the client is dropped (also a slow drip of bytes);
* a client waiting between requests is dropped after ``IDLE_TIMEOUT_S``
  (60 s) without a complete line: ``touchdownctl`` sends its request at once,
  a program polling ``status`` less often than that reconnects;
* a ``watch`` client is never timed out: once watching, the server only
  writes to it, for as long as it reads (it is dropped when a write stalls
  for ``stall_s``, or when it goes).

Each dropped client first gets an ``{"error": ...}`` line saying why.

``start`` binds only where ``check_socket_path`` allows: nothing at the path
but, at most, a stale socket (never a regular file), and no other daemon
serving it; ``touchdownd run`` checks the same before it connects.
"""

from __future__ import annotations

import asyncio
import contextlib
import grp
import json
import logging
import os
import socket
import stat
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any

from touchdownd.flightlog import json_ready

log = logging.getLogger(__name__)

MAX_LINE = 4096  # bytes per request line
MAX_CLIENTS = 16  # connections served at once
LINE_TIMEOUT_S = 10.0  # a request line must be complete within this of its first byte
IDLE_TIMEOUT_S = 60.0  # a client that is not watching: at most this between complete lines
SUN_PATH_MAX = 107  # bytes of a Unix socket path (sockaddr_un.sun_path, less the NUL)
Snapshot = Callable[[], dict[str, Any]]
Control = Callable[[str, dict[str, Any]], Awaitable[dict[str, Any]]]


def encode(obj: dict[str, Any]) -> bytes:
    return (json.dumps(json_ready(obj), separators=(",", ":")) + "\n").encode()


def parse_request(line: bytes) -> tuple[str, dict[str, Any]]:
    """One request line -> (cmd, request); raises ValueError naming what was wrong."""
    try:
        req = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"not a JSON object: {e}") from None
    except RecursionError:  # b"[" * 1000: json recurses per level
        raise ValueError('nested too deeply: expected one flat JSON object like {"cmd": "status"}') from None
    if not isinstance(req, dict):
        raise ValueError('expected a JSON object like {"cmd": "status"}')
    cmd = req.get("cmd")
    if cmd not in ("status", "watch", "engage", "abort"):
        raise ValueError(f"cmd = {cmd!r}: expected status, watch, engage or abort")
    if cmd == "watch":
        rate = req.get("rate_hz", 2.0)
        if isinstance(rate, bool) or not isinstance(rate, int | float) or not 0.1 <= rate <= 50:
            raise ValueError(f"rate_hz = {rate!r}: expected a number in [0.1, 50]")
    if cmd == "engage" and "pad" in req:
        pad = req["pad"]
        if isinstance(pad, bool) or not isinstance(pad, int) or pad < 0:
            raise ValueError(f"pad = {pad!r}: expected a pad number >= 0")
    if cmd == "engage" and "terrain" in req:
        if not isinstance(req["terrain"], bool):
            raise ValueError(f"terrain = {req['terrain']!r}: expected true or false")
        if req["terrain"] and "pad" in req:
            raise ValueError("engage: give a pad or terrain: true, not both")
    return cmd, req


def _kind(mode: int) -> str:
    """What a non-socket ``st_mode`` is, for error messages."""
    if stat.S_ISREG(mode):
        return "a regular file"
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    return "not a socket"


def check_socket_path(path: str | Path, group: str = "") -> None:
    """Raise ``ValueError`` unless the status socket can be made at ``path`` for ``group``.

    ``touchdownd run`` calls this before anything talks to the vehicle, and
    ``StatusServer.start`` again before it binds:

    * ``group`` ("" = the daemon's own) exists, and this process may give the
      socket to it (a member of it, or root);
    * ``path`` fits a Unix socket address, and its parent is a directory this
      process can write in (or the nearest existing ancestor is, to create it);
    * whatever is at ``path`` already is a socket, never a file or a
      directory (only a stale socket is ever removed), and no live process
      accepts connections on it (that would be another touchdownd).
    """
    p = Path(path)
    where = f"daemon.status_socket = {str(p)!r}"
    if group:
        try:
            gid = grp.getgrnam(group).gr_gid
        except KeyError:
            raise ValueError(f"daemon.socket_group = {group!r}: no such group") from None
        if os.geteuid() != 0 and gid != os.getegid() and gid not in os.getgroups():
            raise ValueError(
                f"daemon.socket_group = {group!r}: this process (uid {os.geteuid()}) is not in that group, "
                'so it cannot give the socket to it; expected one of its groups, or ""'
            )
    if len(os.fsencode(p)) > SUN_PATH_MAX:
        raise ValueError(f"{where}: {len(os.fsencode(p))} bytes; expected at most {SUN_PATH_MAX} (a Unix socket path)")
    ancestor = p.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ValueError(f"{where}: {str(ancestor)!r} is not a directory; expected a path in a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        verb = "write in" if ancestor == p.parent else "create the directory in"
        raise ValueError(f"{where}: cannot {verb} {str(ancestor)!r} (permission denied)")
    try:
        mode = os.lstat(p).st_mode
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(mode):
        raise ValueError(
            f"{where}: {_kind(mode)} is there; expected a socket path (only a stale socket is replaced: "
            "remove that file yourself, or choose another path)"
        )
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
        probe.settimeout(1.0)
        try:
            probe.connect(str(p))
        except ConnectionRefusedError:
            return  # stale: nothing listens; start() replaces it
        except TimeoutError:
            raise ValueError(f"{where}: another touchdownd is running on it (its connection queue is full)") from None
        except OSError as e:
            raise ValueError(f"{where}: an existing socket there cannot be checked ({e.strerror or e})") from None
    raise ValueError(f"{where}: another touchdownd is running on it (it accepts connections); stop it first")


class StatusServer:
    """Serves ``snapshot()`` to clients; hands engage/abort to ``control``.

    ``max_clients``, ``line_timeout_s`` and ``idle_timeout_s`` bound what
    clients hold (see the module docstring); ``stall_s`` is how long a write
    may wait for a client to read (s).
    """

    def __init__(
        self,
        path: str,
        snapshot: Snapshot,
        control: Control,
        group: str = "",
        stall_s: float = 2.0,
        max_clients: int = MAX_CLIENTS,
        line_timeout_s: float = LINE_TIMEOUT_S,
        idle_timeout_s: float = IDLE_TIMEOUT_S,
    ) -> None:
        self.path = Path(path)
        self.snapshot = snapshot
        self.control = control
        self.group = group
        self.stall_s = stall_s
        self.max_clients = max_clients
        self.line_timeout_s = line_timeout_s
        self.idle_timeout_s = idle_timeout_s
        self._server: asyncio.AbstractServer | None = None
        self.clients = 0  # connections being served now (at most max_clients)
        self.refused = 0  # connections turned away because max_clients were being served
        self.evicted = 0  # idle connections closed to make room for a new one
        # clients waiting between requests: since when (loop time), and their connection
        self._idle: dict[asyncio.Task[Any], tuple[float, asyncio.StreamWriter]] = {}

    async def start(self) -> None:
        """Bind the socket; ``ValueError`` (from ``check_socket_path``) if the path or group will not do."""
        await asyncio.to_thread(check_socket_path, self.path, self.group)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):
            if stat.S_ISSOCK(os.lstat(self.path).st_mode):
                self.path.unlink()  # a stale socket from a previous run: nothing accepted on it
        self._server = await asyncio.start_unix_server(self._client, path=str(self.path), limit=MAX_LINE)
        gid = grp.getgrnam(self.group).gr_gid if self.group else -1
        os.chown(self.path, -1, gid)
        os.chmod(self.path, 0o660)

    async def close(self) -> None:
        if self._server is None:
            return  # never bound: whatever is at the path is not ours to remove
        self._server.close()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self._server.wait_closed(), 2.0)
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()

    async def _send(self, writer: asyncio.StreamWriter, obj: dict[str, Any]) -> None:
        writer.write(encode(obj))
        await asyncio.wait_for(writer.drain(), self.stall_s)

    async def _lines(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> AsyncIterator[bytes]:
        """Request lines; a line over MAX_LINE bytes is answered with an error and skipped.

        Ends (after an error line saying why) when a line stays incomplete for
        ``line_timeout_s`` from its first byte, or no line completes within
        ``idle_timeout_s`` of the previous one (or of the connection); the
        time the caller spends on a line does not count.
        """
        loop = asyncio.get_running_loop()
        buf = b""
        discarding = False
        idle_since = loop.time()  # the last complete line, or the connection
        line_since = idle_since  # the first byte of the incomplete line in buf (or being discarded)
        while True:
            partial = bool(buf) or discarding
            deadline = line_since + self.line_timeout_s if partial else idle_since + self.idle_timeout_s
            task = asyncio.current_task()
            if not partial and task is not None:
                self._idle[task] = (idle_since, writer)  # may be closed to make room for another client
            try:
                async with asyncio.timeout_at(deadline):
                    chunk = await reader.read(4096)
            except TimeoutError:
                if partial:
                    why = f"request line incomplete for {self.line_timeout_s:g} s"
                else:
                    why = f"no request for {self.idle_timeout_s:g} s"
                await self._send(writer, {"error": f"{why}: closing"})
                return
            finally:
                if task is not None:
                    self._idle.pop(task, None)
            if not chunk:
                return
            if not partial or b"\n" in chunk:
                line_since = loop.time()  # what stays in buf after this chunk began with it
            buf += chunk
            while True:
                i = buf.find(b"\n")
                if i < 0:
                    if len(buf) > MAX_LINE:
                        if not discarding:
                            await self._send(writer, {"error": f"request longer than {MAX_LINE} bytes"})
                        discarding, buf = True, b""
                    break
                line, buf = buf[:i], buf[i + 1 :]
                if discarding:  # the end of an over-long line
                    discarding = False
                    continue
                if len(line) > MAX_LINE:
                    await self._send(writer, {"error": f"request longer than {MAX_LINE} bytes"})
                    continue
                yield line
                idle_since = loop.time()

    async def _refuse(self, writer: asyncio.StreamWriter) -> None:
        """One error line to a client over ``max_clients``, then close it."""
        self.refused += 1
        try:
            await self._send(writer, {"error": f"too many clients (at most {self.max_clients} at once); try later"})
        except Exception:
            pass  # it is being closed anyway
        finally:
            writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(writer.wait_closed(), 1.0)

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while self.clients >= self.max_clients:  # checked again after each wait: others connect meanwhile
            if not self._idle:
                await self._refuse(writer)
                return
            oldest = min(self._idle, key=lambda t: self._idle[t][0])
            _, old_writer = self._idle.pop(oldest)
            with contextlib.suppress(Exception):
                await self._send(old_writer, {"error": f"closed: idle while all {self.max_clients} slots were taken"})
            # closing its transport ends its read with EOF: it finishes as any client that
            # went away (a cancelled server callback would be logged by asyncio as an error)
            old_writer.close()
            await asyncio.wait({oldest}, timeout=1.0)
            self.evicted += 1
        self.clients += 1
        try:
            async for line in self._lines(reader, writer):
                if not line.strip():
                    continue
                try:
                    cmd, req = parse_request(line)
                except ValueError as e:
                    await self._send(writer, {"error": str(e)})
                    continue
                if cmd == "status":
                    await self._send(writer, self.snapshot())
                elif cmd == "watch":
                    period = 1.0 / float(req.get("rate_hz", 2.0))
                    while True:
                        await self._send(writer, self.snapshot())
                        await asyncio.sleep(period)
                else:
                    await self._send(writer, await self.control(cmd, req))
        except (TimeoutError, ConnectionError, BrokenPipeError):
            pass  # a slow or vanished client: drop it
        except asyncio.CancelledError:
            raise
        except Exception:  # never let one client take the daemon down
            log.exception("status client failed")
        finally:
            self.clients -= 1
            writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(writer.wait_closed(), 1.0)


async def request(path: str, obj: dict[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
    """One request, one answer (for touchdownctl and tests)."""
    reader, writer = await asyncio.wait_for(asyncio.open_unix_connection(path), timeout_s)
    try:
        writer.write(encode(obj))
        await writer.drain()
        line = await asyncio.wait_for(reader.readline(), timeout_s)
        if not line:
            raise ConnectionError("daemon closed the connection")
        return dict(json.loads(line))
    finally:
        writer.close()
