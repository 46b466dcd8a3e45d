"""The status socket: JSON lines over a Unix socket, as easy as gpsd.

Requests (one JSON object per line)::

    {"cmd": "status"}                 -> one status object
    {"cmd": "watch", "rate_hz": 2}    -> a status object every 1/rate_hz s until the client goes
    {"cmd": "engage", "pad": 0}       -> {"ok": true|false, "reason": ...}
    {"cmd": "engage", "terrain": true} -> the same, landing on unmarked ground (no pad)
    {"cmd": "abort"}                  -> {"ok": true|false, "reason": ...}

Every complete request line (ended by a newline) gets exactly one answer line, in
order: a status object, an ``{"ok": ...}`` answer, or ``{"error": "..."}``. A
malformed request (bad JSON or UTF-8, binary, nested too deeply, a wrong
``cmd`` or field, over ``MAX_LINE`` bytes) gets ``{"error": "..."}`` and the
connection stays up; so does a request the daemon fails to answer (an
exception in ``snapshot`` or ``control``: logged, answered with an error).
A blank line (only whitespace) is no request and gets no answer. A ``watch``
is answered by its stream (the first status object at once); lines a watcher
sends afterwards are served as on any connection, their answers in among the
stream's (another ``watch`` changes the rate). Each client is its own task and
only reads a snapshot the daemon publishes, so a slow or stuck client never
blocks the daemon (a client whose writes stall for ``stall_s`` is dropped: it
does not read, so it could not read why either). The socket file is mode 0660,
group configurable. Try it: ``socat - UNIX-CONNECT:/run/touchdownd/status.sock``.

Clients cannot use up the daemon's file descriptors (issue 8: ~1,000 idle
connections left none for restarting the detection worker):

* at most ``MAX_CLIENTS`` (16) at once; when all are taken, the client
  idle longest (connected, waiting, no request under way) is closed to make
  room, so idle connections cannot lock the operator out; only when none is
  idle does the new client get a single ``{"error": "too many clients ..."}``
  line and is closed; a client that has gone gives its slot back at once
  (a watcher too: the server reads its end of the connection, issue 27: fifteen
  departed 0.1 Hz watchers held their slots until their next write, 10 s on,
  and turned every other client away);
* a request line must be complete within ``LINE_TIMEOUT_S`` (10 s) of its
  first byte, or the client is dropped (also a slow drip of bytes);
* a client waiting between requests is dropped after ``IDLE_TIMEOUT_S``
  (60 s) without a complete line: ``touchdownctl`` sends its request at once,
  a program polling ``status`` less often than that reconnects;
* a ``watch`` client is never timed out: once watching, the server writes
  to it for as long as it reads (it is dropped when a write stalls for
  ``stall_s``, or when it goes: at its end of file the next status object is
  sent at once, which fails if it closed and goes on if it only shut down
  its sending side).

Each client dropped for a reason it can read first gets an ``{"error": ...}``
line saying why.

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
import reprlib
import socket
import stat
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from touchdownd.flightlog import json_ready

log = logging.getLogger(__name__)

MAX_LINE = 4096  # bytes per request line
MAX_CLIENTS = 16  # connections served at once
LINE_TIMEOUT_S = 10.0  # a request line must be complete within this of its first byte
IDLE_TIMEOUT_S = 60.0  # a client that is not watching: at most this between complete lines
# event-loop turns (no timer) a new client waits, when all slots are taken, for clients that have
# gone but not yet finished to give theirs back: a departed watcher takes ~6 (end of file, the
# probing write failing, the connection lost), one that left mid-line 1
ADMIT_YIELDS = 16
SUN_PATH_MAX = 107  # bytes of a Unix socket path (sockaddr_un.sun_path, less the NUL)
Snapshot = Callable[[], dict[str, Any]]
Control = Callable[[str, dict[str, Any]], Awaitable[dict[str, Any]]]


_SHOW = reprlib.Repr()  # a client's value in an error message: short, and never recursing deeply
_SHOW.maxlevel, _SHOW.maxstring, _SHOW.maxother, _SHOW.maxlist, _SHOW.maxdict = 3, 60, 60, 6, 6


def _show(v: Any, limit: int = 120) -> str:
    """``repr(v)``, cut short (a request's field can be 4,000 characters or 1,000 levels deep)."""
    s = _SHOW.repr(v)
    return s if len(s) <= limit else s[: limit - 3] + "..."


def encode(obj: dict[str, Any]) -> bytes:
    """One answer line: compact JSON (non-finite floats as null, as ``json_ready`` makes them), newline."""
    return (json.dumps(json_ready(obj), separators=(",", ":"), allow_nan=False) + "\n").encode()


def parse_request(line: bytes) -> tuple[str, dict[str, Any]]:
    """One request line -> (cmd, request); raises ValueError (only) naming what was wrong."""
    try:
        req = json.loads(line.decode("utf-8"))
    except RecursionError:  # b"[" * 1000: json recurses per level
        raise ValueError('nested too deeply: expected one flat JSON object like {"cmd": "status"}') from None
    except ValueError as e:  # UnicodeDecodeError, JSONDecodeError, an integer over 4,300 digits
        raise ValueError(f"not a JSON object: {e}") from None
    if not isinstance(req, dict):
        raise ValueError('expected a JSON object like {"cmd": "status"}')
    cmd = req.get("cmd")
    if cmd not in ("status", "watch", "engage", "abort"):
        raise ValueError(f"cmd = {_show(cmd)}: expected status, watch, engage or abort")
    if cmd == "watch":
        rate = req.get("rate_hz", 2.0)
        if isinstance(rate, bool) or not isinstance(rate, int | float) or not 0.1 <= rate <= 50:
            raise ValueError(f"rate_hz = {_show(rate)}: expected a number in [0.1, 50]")
    if cmd == "engage" and "pad" in req:
        pad = req["pad"]
        if isinstance(pad, bool) or not isinstance(pad, int) or pad < 0:
            raise ValueError(f"pad = {_show(pad)}: expected a pad number >= 0")
    if cmd == "engage" and "terrain" in req:
        if not isinstance(req["terrain"], bool):
            raise ValueError(f"terrain = {_show(req['terrain'])}: expected true or false")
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
        """Write one answer line; ``TimeoutError`` when the client has not read it within ``stall_s``."""
        writer.write(_encoded(obj))
        async with asyncio.timeout(self.stall_s):  # (not wait_for: it can swallow a cancel on 3.11, gh-86296)
            await writer.drain()

    def _status(self) -> dict[str, Any]:
        """``snapshot()``, or an error object when the daemon fails to make one (logged)."""
        try:
            return self.snapshot()
        except Exception as e:
            log.exception("status snapshot failed")
            return {"error": f"status failed inside the daemon: {type(e).__name__}: {str(e)[:200]}"}

    async def _lines(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, watch: _Watch
    ) -> AsyncIterator[bytes]:
        """Request lines; a line over MAX_LINE bytes is answered with an error and skipped.

        Ends (after an error line saying why) when a line stays incomplete for
        ``line_timeout_s`` from its first byte, or no line completes within
        ``idle_timeout_s`` of the previous one (or of the connection); the
        time the caller spends on a line does not count, and neither limit
        applies once the client is watching. Ends without a line at the
        client's end of file.
        """
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        buf = b""
        discarding = False
        idle_since = loop.time()  # the last complete line, or the connection
        line_since = idle_since  # the first byte of the incomplete line in buf (or being discarded)
        while True:
            partial = bool(buf) or discarding
            deadline: float | None = None
            if watch.task is None:
                deadline = line_since + self.line_timeout_s if partial else idle_since + self.idle_timeout_s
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
                if discarding:  # the end of an over-long line (answered when it grew too long)
                    discarding = False
                    idle_since = loop.time()
                    continue
                if len(line) > MAX_LINE:
                    await self._send(writer, {"error": f"request longer than {MAX_LINE} bytes"})
                    idle_since = loop.time()
                    continue
                yield line
                idle_since = loop.time()

    async def _answer(self, line: bytes, writer: asyncio.StreamWriter, watch: _Watch) -> dict[str, Any]:
        """The one answer to a complete, non-blank line (a watch's: the first status object of its stream)."""
        try:
            cmd, req = parse_request(line)
        except ValueError as e:
            return {"error": str(e)}
        try:
            if cmd == "status":
                return self._status()
            if cmd == "watch":  # answered by the stream's first status object, this one
                watch.period = 1.0 / float(req.get("rate_hz", 2.0))
                if watch.task is None:
                    watch.task = asyncio.create_task(self._stream(writer, watch))
                else:
                    watch.wake.set()  # a new rate: the next one a period after this
                return self._status()
            ans = await self.control(cmd, req)
            if not isinstance(ans, dict):
                raise TypeError(f"control answered {type(ans).__name__}, not a dict")
            return ans
        except Exception as e:  # a fault of the daemon's, not of the request: answered, logged
            log.exception("status request %s failed", cmd)
            return {"error": f"{cmd} failed inside the daemon: {type(e).__name__}: {str(e)[:200]}"}

    async def _stream(self, writer: asyncio.StreamWriter, watch: _Watch) -> None:
        """A watch after its first status object: one every ``watch.period`` s (``watch.wake``:
        the rate changed, the period starts again).

        A write that stalls or fails ends it and aborts the connection (which
        ends the client's read with end of file; see ``_client``).
        """
        try:
            while True:
                watch.wake.clear()
                try:  # (asyncio.timeout, not wait_for: see CommandIntake.serve)
                    async with asyncio.timeout(watch.period):
                        await watch.wake.wait()
                    continue
                except TimeoutError:
                    pass
                await self._send(writer, self._status())
        except Exception:
            writer.transport.abort()
            raise

    async def _refuse(self, writer: asyncio.StreamWriter) -> None:
        """One error line to a client over ``max_clients``, then close it."""
        self.refused += 1
        try:
            await self._send(writer, {"error": f"too many clients (at most {self.max_clients} at once); try later"})
        except Exception:
            pass  # it is being closed anyway
        finally:
            await _close(writer)

    async def _admit(self, writer: asyncio.StreamWriter) -> bool:
        """Make room for a new client (closing the one idle longest if need be); False: refused.

        With none idle, clients that have gone but not yet finished (their end
        of file not yet read) get ``ADMIT_YIELDS`` turns of the event loop to
        give their slots back before the new one is refused.
        """
        while self.clients >= self.max_clients:  # checked again after each wait: others connect meanwhile
            if not self._idle:
                for _ in range(ADMIT_YIELDS):
                    await asyncio.sleep(0)
                    if self.clients < self.max_clients:
                        break
                else:
                    await self._refuse(writer)
                    return False
                continue
            oldest = min(self._idle, key=lambda t: self._idle[t][0])
            _, old_writer = self._idle.pop(oldest)
            with contextlib.suppress(Exception):
                await self._send(old_writer, {"error": f"closed: idle while all {self.max_clients} slots were taken"})
            # closing its transport ends its read with EOF: it finishes as any client that
            # went away (a cancelled server callback would be logged by asyncio as an error)
            old_writer.close()
            await asyncio.wait({oldest}, timeout=1.0)
            self.evicted += 1
        return True

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if not await self._admit(writer):
            return
        self.clients += 1
        watch = _Watch()
        try:
            async for line in self._lines(reader, writer, watch):
                if not line.strip():
                    continue  # a blank line: no request, no answer
                await self._send(writer, await self._answer(line, writer, watch))
            if watch.task is not None:
                # end of file from a watcher: closed, or only its sending side shut? A status
                # object now tells: a write to a closed peer fails at once; else the stream goes on
                await self._send(writer, self._status())
                await watch.task
        except (TimeoutError, ConnectionError):
            pass  # a slow or vanished client: drop it
        except asyncio.CancelledError:
            raise
        except Exception:  # never let one client take the daemon down
            log.exception("status client failed")
            with contextlib.suppress(Exception):
                writer.write(encode({"error": "internal error in the status server: closing"}))
        finally:
            self.clients -= 1
            if watch.task is not None:
                watch.task.cancel()
                watch.task.add_done_callback(_retrieved)  # its failure was dealt with above, or is moot now
            await _close(writer)


@dataclass
class _Watch:
    """A connection's watch: its stream task (None: not watching), period (s), and a wake-up."""

    task: asyncio.Task[None] | None = None
    period: float = 0.5
    wake: asyncio.Event = field(default_factory=asyncio.Event)


def _retrieved(task: asyncio.Task[Any]) -> None:
    """Mark a finished task's exception as seen (asyncio would log it as never retrieved)."""
    if not task.cancelled():
        task.exception()


def _encoded(obj: dict[str, Any]) -> bytes:
    """``encode(obj)``, or an error line when ``obj`` cannot be encoded (logged): never raises."""
    try:
        return encode(obj)
    except Exception as e:  # not JSON-able, a non-finite float json_ready missed, too deep
        log.exception("status answer could not be encoded")
        return encode({"error": f"the answer could not be encoded: {type(e).__name__}"})


async def _close(writer: asyncio.StreamWriter) -> None:
    """Close a connection: what was written is flushed for up to 1 s, then it is aborted
    (a client that does not read must not keep its descriptor)."""
    writer.close()
    try:
        async with asyncio.timeout(1.0):
            await writer.wait_closed()
    except Exception:
        writer.transport.abort()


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
