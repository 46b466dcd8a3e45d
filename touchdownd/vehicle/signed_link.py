"""The autopilot link, read by a thread of its own before MAVSDK (``Link``), with MAVLink 2
message signing (``SignedLink``; issue 8, item 8).

Every connection the daemon makes through MAVSDK goes through ``Link`` (MAVSDK
gets ``raw://``): its reader triages each frame (``touchdownd.vehicle.triage``:
commands decoded and laned, aborts first; floods shed; kernel drops seen) and
hands what is left to MAVSDK in batches (issue 27: "aborts first, at any
rate"). Without a key the link neither checks nor adds signatures.

Signing (the frame format, the timestamps, the key file, and the pymavlink
defect it avoids) is ``touchdownd.vehicle.signing``; this module is the link
that applies it. Why: engage was authenticated by system id only, and one
forged autopilot HEARTBEAT aborted a landing and left the vehicle in GUIDED.
With signing, a frame reaches the daemon only if it carries a valid signature
made with the vehicle's 32-byte secret key, so a sender without the key can
neither forge a heartbeat or a command nor replay one it recorded.

MAVSDK 4.1 has no signing, so ``SignedLink`` sits between the real link and
MAVSDK's ``raw://`` connection::

    link (udpin/udpout/tcpout/serial)  <->  SignedLink  <->  MAVSDK raw://

* inbound: every datagram or stream chunk from the link is framed (by
  pymavlink's parser; a datagram on a link that routes commands: by its length
  fields, ``split_frames``); a frame whose signature is valid and whose timestamp is newer than the last
  one of its stream (link id, system id, component id) goes to MAVSDK as the
  original bytes (``Mavsdk.pass_received_raw_bytes``); everything else is
  dropped and counted in ``stats()``.
* outbound: every frame MAVSDK wants to send (``subscribe_raw_bytes_to_be_sent``)
  is signed in place and written to the link: same header (sequence, system
  and component id), payload and message; the "signed" incompat flag set, the
  CRC recomputed (it covers that flag) and the 13-byte signature appended.
  No decode/re-encode round trip, so any message MAVSDK can send (also one
  pymavlink's dialect does not know) goes out byte for byte as MAVSDK made it.

Policy (``require_signed=True``, the default, and the one to fly with):

* unsigned frames (MAVLink 1 included) are dropped -> ``drop_unsigned``,
  except the message types named in ``allow_unsigned`` (default: none).
  A SiK radio injects unsigned RADIO_STATUS (system 51); touchdownd does not
  read it, so it is dropped and counted too, unless
  ``allow_unsigned=("RADIO_STATUS",)`` (what ArduPilot and MAVProxy accept);
* a wrong signature -> ``drop_bad_signature``; never accepted, not even for a
  type in ``allow_unsigned``, and it moves no timestamp (``signing.Signer.check``);
* a timestamp not newer than the last accepted one of its stream (a replay,
  or a frame re-ordered behind a newer one) -> ``drop_replay``; the first frame
  of a stream more than one minute (6,000,000 ticks of 10 µs) behind our own
  timestamp -> ``drop_stale`` (both per the MAVLink spec);
* bytes that are no MAVLink frame, or a frame cut short -> ``drop_malformed``.

``require_signed=False`` accepts every unsigned frame (counted in
``in_unsigned_accepted``, and warned about at attach): for the bench while the
autopilot has no key yet. Wrongly signed and replayed frames are still
dropped. Outbound frames are always signed.

Threads: MAVSDK calls the outbound callback on one of its own C threads
(measured: a thread Python did not create, never the event loop's); signing
and the socket/tty write happen right there (no asyncio object is touched,
the write is thread-safe), so MAVSDK's heartbeats do not wait for the loop.
A reader thread reads the link and checks signatures; accepted frames are
handed to the event loop with ``loop.call_soon_threadsafe`` and passed to
MAVSDK from the loop thread, the thread that also destroys the Mavsdk object,
so a frame can never be passed into a destroyed instance.

Cost per frame (measured, CPython 3.11 on one x86 Xeon core; expect several
times more on a Pi): inbound 9.7 µs (pymavlink's framing and decode ~7, the
signature ~1; an unsigned frame dropped 8.8 µs), plus ~4 µs in MAVSDK's
``pass_received_raw_bytes``; outbound 4.8 µs to sign (7.5 µs with the UDP
send). Decoding MAVSDK's frame with pymavlink and re-packing it signed
(``msg.pack(mav)`` with ``mav.srcSystem/srcComponent/seq`` set to the
frame's) gives the same bytes for known messages but costs 11.9 µs and cannot
re-pack a message the dialect lacks.

MAVSDK logs "No raw connection available" once at attach: the raw-bytes
subscription is made before ``raw://`` is added, so that no frame MAVSDK sends
once the connection exists is lost.

Supported URLs (MAVSDK's syntax): ``udpin://HOST:PORT`` (and ``udp://``, its
old name; empty HOST = all interfaces; replies go to every address a frame
was accepted from), ``udpout://HOST:PORT``, ``tcpout://HOST:PORT`` (and
``tcp://``; reconnects every second while down), ``serial:///dev/NAME:BAUD``
(8N1, no flow control). ``tcpin://`` and ``serial_flowcontrol://`` are not:
ValueError (``BadConnectionUrl``).

Wiring (as the code stands; ``docs/signing.md`` is the operator's page):

1. ``touchdownd.config``: the ``daemon.signing`` section (``SigningConfig``:
   ``key_file``, ``link_id``, ``timestamp_file``, ``allow_unsigned``,
   ``require_signed``); absent, or ``key_file: ""``, = signing off. The loader
   checks ``link_id`` (0..255) and that ``allow_unsigned`` holds message-name
   syntax; which names exist is checked here (ValueError).
2. ``touchdownd run`` (cli.py): with a ``key_file``, ``load_key(key_file)`` at
   startup (a bad or exposed key file: SigningKeyError, printed, exit status 2,
   before anything connects), then ``SignedLink(connection, key, link_id,
   require_signed=..., allow_unsigned=..., timestamp_file=... or None)``,
   handed to ``MavsdkVehicle(..., signing=...)``. ``touchdownd check``
   (check.py) runs the same ``load_key`` and checks ``timestamp_file``'s directory.
3. ``MavsdkVehicle.connect``: ``route_commands`` then ``attach(mavsdk)`` on the
   given link; without one, an unsigned ``Link`` for every URL but ``tcpin://``.
   ``MavsdkVehicle.close``: ``await link.close()`` before ``Mavsdk.destroy()``.
4. The status socket: ``MavsdkVehicle.link_stats()`` under ``"link"``: ``"link"``
   is ``stats()``, ``"signing"`` the same dict when the link is signed, else null.
   A climbing ``drop_unsigned``/``drop_bad_signature`` is someone talking to the
   vehicle without the key.

``stats()`` keys (``STAT_KEYS``): in_frames, in_passed, in_unsigned_accepted,
drop_unsigned, drop_bad_signature, drop_replay, drop_stale, drop_malformed,
out_signed, out_plain (sent unsigned: no key), out_unsignable (MAVSDK frames
not signable: MAVLink 1 or malformed), out_unsent (not written: no UDP peer
heard yet, TCP down, write error), commands (for this system, into the
lanes), commands_urgent, commands_shed, commands_bulk_shed, drop_not_ours,
drop_duplicate, drop_backlog, kernel_drops; and timestamp (our current
signing timestamp, 10 µs ticks since 2015; 0 without a key).
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import logging
import math
import os
import re
import select
import socket
import termios
import threading
import time
from collections import deque
from collections.abc import Callable, Collection
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from touchdownd.vehicle.port import BadConnectionUrl, IncomingCommand
from touchdownd.vehicle.signing import (
    EPOCH_2015_UNIX_S,
    HEADER_V2,
    IFLAG_SIGNED,
    MAX_TIMESTAMP,
    NEW_STREAM_MAX_BEHIND,
    OK,
    PASSPHRASE_PREFIX,
    PERSIST_SLACK,
    RESTART_MARGIN,
    SIGNATURE_LEN,
    STX_V1,
    STX_V2,
    TICKS_PER_S,
    UNSIGNED,
    Signer,
    SigningKeyError,
    frame_msgid,
    key_from_passphrase,
    load_key,
    read_timestamp_file,
    signing_timestamp,
    write_timestamp_file,
)
from touchdownd.vehicle.triage import (
    BULK,
    COMMAND,
    COMMAND_INT_ID,
    COMMAND_LONG_ID,
    DUPLICATE,
    MALFORMED,
    NORMAL,
    NOT_OURS,
    PASS,
    URGENT,
    Triage,
)

log = logging.getLogger(__name__)

__all__ = [
    "Link",
    "SignedLink",
    "SigningKeyError",
    "key_from_passphrase",
    "load_key",
    "signing_timestamp",
    # defined in touchdownd.vehicle.signing since the split, still importable from here
    "EPOCH_2015_UNIX_S",
    "HEADER_V2",
    "IFLAG_SIGNED",
    "MAX_TIMESTAMP",
    "NEW_STREAM_MAX_BEHIND",
    "PASSPHRASE_PREFIX",
    "PERSIST_SLACK",
    "RESTART_MARGIN",
    "SIGNATURE_LEN",
    "STX_V1",
    "STX_V2",
    "TICKS_PER_S",
]

MAX_UDP_PEERS = 16
UDP_RCVBUF_BYTES = 4 << 20  # asked for; Linux caps it at net.core.rmem_max (often 208 KiB)
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # Linux's number; Python names it on few builds
OVERLOAD_HOLD_S = 1.0  # s after the last sign of overload (kernel drops, a backlog) that the link is "overloaded"
URGENT_MAX = 64  # urgent commands waiting for the loop (an abort once is enough: more are duplicates)
NORMAL_MAX = 256  # other commands waiting for the loop; beyond, the oldest are shed (counted)
NORMAL_PER_DRAIN = 64  # other commands handed on per loop callback (ticks run between)
BULK_RATE_HZ = 100.0  # bulk commands (not for us, or from systems not allowed) handed on per s ...
BULK_BURST = 50.0  # ... and at once; the rest are counted (commands_bulk_shed) and dropped
SHED_MAX = 4096  # datagrams the shedding loop reads before the reader's other duties come round
BACKLOG_MAX = 1 << 20  # bytes waiting to go into MAVSDK; beyond, frames are shed (counted)

STAT_KEYS = (
    "in_frames",
    "in_passed",
    "in_unsigned_accepted",
    "drop_unsigned",
    "drop_bad_signature",
    "drop_replay",
    "drop_stale",
    "drop_malformed",
    "out_signed",
    "out_plain",
    "out_unsignable",
    "out_unsent",
    "commands",
    "commands_urgent",
    "commands_shed",
    "commands_bulk_shed",
    "drop_not_ours",
    "drop_duplicate",
    "drop_backlog",
    "kernel_drops",
)


# ----------------------------------------------------------------------------- frames
def _bulk_key(data: bytes) -> tuple[int, int, int] | None:
    """(source system, command, target component) when ``data`` is exactly one unsigned MAVLink 2
    COMMAND_LONG/INT (the flood's shape), else None. No CRC check: only the lane is decided here;
    a command that is handed on is decoded and CRC-checked by ``Triage.judge``."""
    n = len(data)
    if not (
        n >= 12
        and data[0] == STX_V2
        and n == 12 + data[1]
        and (data[7] == COMMAND_LONG_ID or data[7] == COMMAND_INT_ID)
        and not data[8]
        and not data[9]
        and not data[2] & IFLAG_SIGNED
    ):
        return None
    end = 10 + data[1]
    # command (uint16) at payload offset 28, target component at 31, in both messages
    command = (data[38] | data[39] << 8) if end > 39 else (data[38] if end > 38 else 0)
    return data[5], command, data[41] if end > 41 else 0


def split_frames(data: bytes) -> tuple[list[bytes], int]:
    """Cut MAVSDK's output into whole frames by their length fields; return (frames, bytes left over).

    MAVSDK is trusted to frame correctly (measured: one frame per callback);
    nothing here checks CRCs except ``Signer.sign``.
    """
    frames, i, n = [], 0, len(data)
    while i < n:
        stx = data[i]
        if stx == STX_V2 and i + 3 <= n:
            size = HEADER_V2 + data[i + 1] + 2 + (SIGNATURE_LEN if data[i + 2] & IFLAG_SIGNED else 0)
        elif stx == STX_V1 and i + 2 <= n:
            size = 6 + data[i + 1] + 2
        else:
            break
        if i + size > n:
            break
        frames.append(bytes(data[i : i + size]))
        i += size
    return frames, n - i


# ----------------------------------------------------------------------------- transports
class _Transport(Protocol):
    datagram: bool  # True: every recv() holds whole frames
    epoch: int  # changes when a stream transport reconnects (the parser starts over)
    kernel_drops: int  # inbound datagrams the kernel dropped (full buffer): 0 where not known

    def recv(self, timeout_s: float) -> tuple[bytes, Any] | None: ...

    def send(self, data: bytes) -> bool: ...

    def peer_ok(self, source: Any) -> None: ...

    def close(self) -> None: ...


def _wait_readable(fd: int, timeout_s: float) -> bool:
    r, _, _ = select.select([fd], [], [], timeout_s)
    return bool(r)


class _Udp:
    """udpin: bound to HOST:PORT, answers every address a frame was accepted from. udpout: sends to HOST:PORT."""

    datagram = True
    epoch = 0

    def __init__(self, host: str, port: int, listen: bool) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._lock = threading.Lock()
        self._peers: dict[tuple[str, int], None] = {}
        self._listen = listen
        self.kernel_drops = 0  # datagrams the kernel dropped for want of buffer (SO_RXQ_OVFL; 0 if unknown)
        try:
            if listen:
                self.sock.bind((host or "0.0.0.0", port))
            else:
                self._peers[(socket.gethostbyname(host), port)] = None
            with contextlib.suppress(OSError):  # the kernel caps it at net.core.rmem_max
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_BYTES)
            self._ovfl = False
            with contextlib.suppress(OSError):  # Linux: the drop count comes with every datagram
                self.sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
                self._ovfl = True
            self.sock.setblocking(False)
        except OSError:
            self.sock.close()
            raise

    def recv(self, timeout_s: float) -> tuple[bytes, Any] | None:
        """The next datagram (waiting at most ``timeout_s``): read at once while they queue, so a
        flood costs one system call per datagram, no select."""
        try:
            return self.recv_now()
        except BlockingIOError:
            pass
        if not _wait_readable(self.sock.fileno(), timeout_s):
            return None
        try:
            return self.recv_now()
        except BlockingIOError:
            return None

    def recv_now(self) -> tuple[bytes, Any]:
        """The next queued datagram and its source, with the kernel's drop count updated;
        BlockingIOError when none is queued."""
        if not self._ovfl:
            return self.sock.recvfrom(65535)
        data, anc, _, addr = self.sock.recvmsg(65535, 64)
        for level, kind, value in anc:
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(value) >= 4:
                self.kernel_drops = int.from_bytes(value[:4], "little")
        return data, addr

    def peer_ok(self, source: Any) -> None:
        if not self._listen or source in self._peers:
            return
        with self._lock:
            self._peers[source] = None
            while len(self._peers) > MAX_UDP_PEERS:
                self._peers.pop(next(iter(self._peers)))
        log.info("signed link: sending to %s:%d from now on", *source)

    def send(self, data: bytes) -> bool:
        sent = False
        for addr in list(self._peers):
            try:
                self.sock.sendto(data, addr)
                sent = True
            except OSError as e:  # e.g. ECONNREFUSED from an earlier ICMP, ENETUNREACH
                log.debug("signed link: send to %s failed: %s", addr, e)
        return sent

    def close(self) -> None:
        self.sock.close()


class _TcpOut:
    """A TCP client to HOST:PORT; reconnects (every ~1 s) while the server is away."""

    datagram = False
    kernel_drops = 0

    def __init__(self, host: str, port: int) -> None:
        self.addr = (host, port)
        self.epoch = 0
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()
        self._closed = False

    def _connect(self, timeout_s: float) -> None:
        try:
            s = socket.create_connection(self.addr, timeout=min(1.0, max(0.1, timeout_s)))
        except OSError as e:
            log.debug("signed link: tcp %s:%d: %s", *self.addr, e)
            time.sleep(min(1.0, timeout_s))
            return
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._lock:
            if self._closed:
                s.close()
                return
            self._sock = s
            self.epoch += 1
        log.info("signed link: connected to tcp %s:%d", *self.addr)

    def _drop(self, s: socket.socket) -> None:
        with self._lock:
            if self._sock is s:
                self._sock = None
        with contextlib.suppress(OSError):
            s.close()

    def recv(self, timeout_s: float) -> tuple[bytes, Any] | None:
        s = self._sock
        if s is None:
            self._connect(timeout_s)
            return None
        try:
            if not _wait_readable(s.fileno(), timeout_s):
                return None
            data = s.recv(65536)
        except (OSError, ValueError):
            data = b""
        if not data:
            log.warning("signed link: tcp %s:%d closed; reconnecting", *self.addr)
            self._drop(s)
            return None
        return data, None

    def peer_ok(self, source: Any) -> None:
        pass

    def send(self, data: bytes) -> bool:
        with self._lock:
            s = self._sock
            if s is None:
                return False
            try:
                s.sendall(data)
                return True
            except OSError:
                pass
        self._drop(s)
        return False

    def close(self) -> None:
        with self._lock:
            self._closed = True
            s, self._sock = self._sock, None
        if s is not None:
            s.close()


class _Serial:
    """A serial port, raw 8N1 without flow control, at BAUD (termios; no pyserial needed)."""

    datagram = False
    epoch = 0
    kernel_drops = 0

    def __init__(self, device: str, baud: int) -> None:
        speed = getattr(termios, f"B{baud}", None)
        if speed is None:
            raise BadConnectionUrl(f"serial baud rate {baud} is not one termios knows (e.g. 57600, 115200, 921600)")
        # O_NONBLOCK so that open does not wait for carrier; writes are made blocking again below
        self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK | os.O_CLOEXEC)
        try:
            iflag, oflag, cflag, lflag, _, _, cc = termios.tcgetattr(self.fd)
            iflag &= ~(
                termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP | termios.INLCR | termios.IGNCR
            )
            iflag &= ~(termios.ICRNL | termios.IXON | termios.IXOFF | termios.IXANY)
            oflag &= ~termios.OPOST
            lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
            cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | getattr(termios, "CRTSCTS", 0))
            cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
            cc[termios.VMIN], cc[termios.VTIME] = 0, 0
            termios.tcsetattr(self.fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])
            fl = fcntl.fcntl(self.fd, fcntl.F_GETFL)
            fcntl.fcntl(self.fd, fcntl.F_SETFL, fl & ~os.O_NONBLOCK)
        except (OSError, termios.error):
            os.close(self.fd)
            raise
        self._lock = threading.Lock()

    def recv(self, timeout_s: float) -> tuple[bytes, Any] | None:
        if not _wait_readable(self.fd, timeout_s):
            return None
        data = os.read(self.fd, 4096)
        return (data, None) if data else None

    def peer_ok(self, source: Any) -> None:
        pass

    def send(self, data: bytes) -> bool:
        view = memoryview(data)
        with self._lock:
            try:
                while view:
                    view = view[os.write(self.fd, view) :]
            except OSError as e:
                log.warning("signed link: serial write failed: %s", e)
                return False
        return True

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)


_NET_URL = re.compile(r"^(?P<kind>udp|udpin|udpout|tcp|tcpout)://(?P<host>[^:/]*):(?P<port>\d+)$")
_SERIAL_URL = re.compile(r"^serial://(?P<dev>/[^:]+):(?P<baud>\d+)$")
SUPPORTED_URLS = "udpin://HOST:PORT, udp://HOST:PORT, udpout://HOST:PORT, tcpout://HOST:PORT, tcp://HOST:PORT, "
SUPPORTED_URLS += "serial:///dev/NAME:BAUD"


def parse_url(url: str) -> tuple[str, str, int]:
    """MAVSDK connection URL -> (kind, host or device, port or baud); kind udpin, udpout, tcpout or serial."""
    m = _NET_URL.match(url)
    if m:
        kind = {"udp": "udpin", "tcp": "tcpout"}.get(m["kind"], m["kind"])
        port = int(m["port"])
        if not 1 <= port <= 65535:
            raise BadConnectionUrl(f"signed link {url!r}: port {port} outside 1..65535")
        if kind != "udpin" and not m["host"]:
            raise BadConnectionUrl(f"signed link {url!r}: {kind}:// needs a host")
        return kind, m["host"], port
    m = _SERIAL_URL.match(url)
    if m:
        return "serial", m["dev"], int(m["baud"])
    raise BadConnectionUrl(f"signed link {url!r}: not supported with signing; use {SUPPORTED_URLS}")


def _open_transport(kind: str, where: str, number: int) -> _Transport:
    if kind == "udpin":
        return _Udp(where, number, listen=True)
    if kind == "udpout":
        return _Udp(where, number, listen=False)
    if kind == "tcpout":
        return _TcpOut(where, number)
    return _Serial(where, number)


# ----------------------------------------------------------------------------- the link
class Link:
    """The autopilot link, read by a thread of its own and bridged to a MAVSDK ``raw://`` connection,
    with MAVLink 2 signing when given a key.

    ``url``: the link, in MAVSDK's syntax (see the module doc for the kinds).
    ``key``: the 32-byte secret (``load_key``), or None: no signing (every
    inbound frame is judged unsigned-accepted, outbound frames go as MAVSDK
    made them). ``link_id``: 0..255, the id our signatures carry.
    ``require_signed``/``allow_unsigned``: the inbound policy (module doc);
    ``allow_unsigned`` holds message names, e.g. "RADIO_STATUS".
    ``timestamp_file``: where the signing timestamp persists across restarts
    (None: the wall clock only). ``clock``: Unix time in s (tests).

    Commands and overload (``route_commands``): once a command sink is set,
    every frame that passed the signature check is judged by
    ``touchdownd.vehicle.triage.Triage`` in the reader thread. Commands for
    this system never go to MAVSDK: they go to the sink, from the event loop,
    through two lanes, the urgent one (``urgent(ic)`` true: an abort from an
    allowed station) always emptied first and never shed, the other bounded
    (``NORMAL_MAX``, the oldest shed and counted); telemetry floods are cut to
    ``triage.RATE_HZ`` per sender and type. ``overloaded(now)`` says the link
    lost or shed frames within ``OVERLOAD_HOLD_S``: the kernel dropped
    datagrams (its buffer was full, so an abort may have been among them),
    or the backlog into MAVSDK overflowed.
    """

    def __init__(
        self,
        url: str,
        key: bytes | None = None,
        link_id: int = 0,
        *,
        require_signed: bool = True,
        allow_unsigned: Collection[str] = (),
        timestamp_file: str | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.url = url
        self._kind, self._where, self._number = parse_url(url)
        if key is not None and len(key) != 32:
            raise SigningKeyError(f"a MAVLink signing key is 32 bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"signing link_id {link_id} outside 0..255")
        self.require_signed = require_signed and key is not None
        self._allowed: set[int] = set()
        for name in allow_unsigned:
            msgid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name.upper()}", None)
            if msgid is None:
                raise ValueError(f"allow_unsigned: unknown MAVLink message {name!r}")
            self._allowed.add(int(msgid))
        self.timestamp_file = timestamp_file if key is not None else None
        self._signer: Signer | None = None
        self._stored: int | None = None
        if key is not None:
            start = signing_timestamp(clock())
            self._stored = read_timestamp_file(timestamp_file) if timestamp_file else None
            if self._stored is not None:
                start = max(start, min(MAX_TIMESTAMP, self._stored + RESTART_MARGIN))
            self._signer = Signer(bytes(key), link_id, start, clock)
        self._counts = dict.fromkeys(STAT_KEYS, 0)
        self._transport: _Transport | None = None
        self._sync: Any = None  # the ctypes Mavsdk (mavsdk.mavsdk.Mavsdk)
        self._async: Any = None  # what attach() got (the asyncio wrapper, normally)
        self._raw_handle: Any = None
        self._sub: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False
        self._last_log: dict[str, tuple[float, int]] = {}
        # commands and the hand-over to the loop (route_commands); guarded by _lock
        self._lock = threading.Lock()
        self._triage: Triage | None = None
        self._sink: Callable[[IncomingCommand], None] | None = None
        self._rank: Callable[[int, int, int], int] = lambda source, command, target: NORMAL
        self._bulk = (BULK_BURST, 0.0)  # the bulk lane's token bucket: (tokens, time.monotonic())
        self._ranks: dict[tuple[int, int, int], int] = {}  # rank's answers (it is pure)
        self._urgent_q: deque[IncomingCommand] = deque()
        self._normal_q: deque[IncomingCommand] = deque()
        self._backlog = bytearray()
        self._scheduled = False
        self.overload_t = -math.inf  # time.monotonic() of the last sign of overload
        self._kernel_drops_seen = 0

    @property
    def signed(self) -> bool:
        return self._signer is not None

    # ------------------------------------------------------------- lifecycle
    def route_commands(
        self, sink: Callable[[IncomingCommand], None], own_system: int, rank: Callable[[int, int, int], int]
    ) -> None:
        """Hand every COMMAND_LONG/INT for ``own_system`` (or system 0) to ``sink`` on the event loop,
        by the lanes ``rank(source system, command, target component)`` picks (0 urgent, 1 normal,
        2 bulk: see the class docstring), instead of to MAVSDK. Call before ``attach``. ``rank``
        runs on the reader thread, once per command frame: it must be pure and quick."""
        self._triage = Triage(own_system)
        self._sink = sink
        self._rank = rank

    async def attach(self, mavsdk: Any) -> None:
        """Open the link, add MAVSDK's ``raw://`` connection and start bridging.

        ``mavsdk``: a ``mavsdk.asyncio.Mavsdk`` (its ctypes Mavsdk, which has the
        raw-bytes calls the wrapper lacks, is its ``_mavsdk``) or a ctypes
        ``mavsdk.mavsdk.Mavsdk``. MAVSDK allows one raw connection per instance.
        Raises OSError if the link cannot be opened (port taken, no device).
        """
        if self._sync is not None or self._closed:
            raise RuntimeError("Link.attach() may be called once")
        sync = getattr(mavsdk, "_mavsdk", mavsdk)
        if not hasattr(sync, "pass_received_raw_bytes") or not hasattr(sync, "subscribe_raw_bytes_to_be_sent"):
            raise TypeError(f"not a MAVSDK 4 Mavsdk object: {type(mavsdk).__name__}")
        self._loop = loop = asyncio.get_running_loop()
        self._transport = await loop.run_in_executor(None, _open_transport, self._kind, self._where, self._number)
        self._sync, self._async = sync, mavsdk
        # subscribe first, so nothing MAVSDK sends once raw:// exists goes unsigned to nowhere
        self._sub = sync.subscribe_raw_bytes_to_be_sent(self._on_mavsdk_bytes)
        try:
            if sync is mavsdk:
                self._raw_handle = await loop.run_in_executor(None, sync.add_any_connection_with_handle, "raw://")
            else:
                self._raw_handle = await mavsdk.add_any_connection("raw://")
        except Exception:
            sync.unsubscribe_raw_bytes_to_be_sent(self._sub)
            self._transport.close()
            self._sync = None
            raise
        if self._signer is not None and not self.require_signed:
            log.warning("signed link %s: require_signed is off, unsigned frames reach the daemon", self.url)
        self._thread = threading.Thread(target=self._read_loop, name="link-reader", daemon=True)
        self._thread.start()
        if self._signer is not None:
            log.info("signed link %s attached (link id %d)", self.url, self._signer.link_id)
        else:
            log.info("link %s attached (unsigned)", self.url)

    async def close(self) -> None:
        """Stop bridging, remove the raw connection, store the timestamp, close the link. Idempotent.

        Call it before the Mavsdk object is destroyed.
        """
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        loop = asyncio.get_running_loop()
        if self._thread is not None:
            await loop.run_in_executor(None, self._thread.join, 2.0)
        sync = self._sync
        if sync is not None:
            if self._sub is not None:
                # waits for a callback still running on MAVSDK's thread
                await loop.run_in_executor(None, sync.unsubscribe_raw_bytes_to_be_sent, self._sub)
            if self._raw_handle is not None and getattr(sync, "_handle", None):
                with contextlib.suppress(Exception):
                    await loop.run_in_executor(None, sync.remove_connection, self._raw_handle)
        self._persist(force=True)
        if self._transport is not None:
            self._transport.close()

    def screen(self, data: bytes, source: Any = None) -> bytes:
        """Judge ``data`` (whole frames, e.g. one datagram) as the reader thread does.

        Returns the accepted frames' bytes; the others are counted in ``stats()``.
        For tests and bench tools: it needs no attach().
        """
        parser = self._new_parser()
        accepted = b"".join(self._inbound(parser, data, source))
        if parser.buf_len():
            self._drop("drop_malformed", f"{parser.buf_len()} bytes cut short", source)
        return accepted

    def stats(self) -> dict[str, int]:
        """Frame counts since construction (names in the module doc) and the signing timestamp (10 µs ticks)."""
        out = dict(self._counts)
        out["timestamp"] = self._signer.timestamp if self._signer is not None else 0
        return out

    def overloaded(self, now: float) -> bool:
        """Frames were lost or shed within ``OVERLOAD_HOLD_S`` before ``now`` (time.monotonic s)."""
        return now - self.overload_t <= OVERLOAD_HOLD_S

    # ------------------------------------------------------------- outbound (MAVSDK's thread)
    def _on_mavsdk_bytes(self, data: bytes) -> None:
        """MAVSDK's raw-bytes callback, on a MAVSDK thread: sign each frame and write it. Never raises."""
        try:
            transport = self._transport
            if self._signer is None:
                self._counts["out_plain"] += 1
                if transport is None or not transport.send(data):
                    self._counts["out_unsent"] += 1
                return
            frames, rest = split_frames(data)
            if rest:
                self._counts["out_unsignable"] += 1
                self._note("out_unsignable", f"{rest} bytes MAVSDK sent are no whole frame")
            for frame in frames:
                signed = self._signer.sign(frame)
                if signed is None:
                    self._counts["out_unsignable"] += 1
                    kind = "MAVLink 1" if frame[0] == STX_V1 else "malformed"
                    self._note("out_unsignable", f"{kind} frame (message {frame_msgid(frame)}) from MAVSDK not sent")
                    continue
                self._counts["out_signed"] += 1
                if transport is None or not transport.send(signed):
                    self._counts["out_unsent"] += 1
        except Exception:  # an exception must not unwind into MAVSDK's C thread
            log.exception("link: outbound frame lost")

    # ------------------------------------------------------------- inbound (reader thread)
    def _read_loop(self) -> None:
        transport = self._transport
        assert transport is not None
        parser = self._new_parser()
        epoch = transport.epoch
        shed = self._signer is None and self._triage is not None and isinstance(transport, _Udp)
        while not self._stop.is_set():
            try:
                # a flood of bulk commands costs the shedding loop only; anything else comes back
                got = self._shed_bulk(transport) if shed else None  # type: ignore[arg-type]
                if got is None:
                    got = transport.recv(0.2)
            except OSError as e:
                if self._stop.is_set():
                    break
                log.warning("link %s: read failed: %s", self.url, e)
                time.sleep(0.2)
                continue
            if transport.epoch != epoch:  # a stream transport reconnected: drop any partial frame
                parser, epoch = self._new_parser(), transport.epoch
            if transport.kernel_drops != self._kernel_drops_seen:
                self._counts["kernel_drops"] += (transport.kernel_drops - self._kernel_drops_seen) % (1 << 32)
                self._kernel_drops_seen = transport.kernel_drops
                self._overload("kernel_drops", "the kernel dropped inbound datagrams (receive buffer full)")
            if got is not None:
                data, source = got
                try:
                    if transport.datagram and self._triage is not None:
                        accepted = self._inbound_datagram(data, source)
                    else:
                        frames = self._inbound(parser, data, source)
                        if transport.datagram and parser.buf_len():
                            self._drop("drop_malformed", f"{parser.buf_len()} bytes cut short", source)
                            parser = self._new_parser()
                        accepted = self._triaged(frames, source)
                except Exception:  # one bad datagram must never end the reader
                    log.exception("link %s: inbound data lost", self.url)
                    parser = self._new_parser()
                    continue
                if accepted and not self._hand_over(accepted):
                    break
            self._persist()

    def _inbound_datagram(self, data: bytes, source: Any) -> bytes:
        """One datagram (whole frames, cut by their length fields: no decoding), signature-checked
        when signed, then triaged; the bytes for MAVSDK.

        The flood's shape, one unsigned COMMAND_LONG/INT that ranks bulk (from a system that is not
        allowed, or not for us), is counted and shed without building anything, but for the bulk
        lane's sample (``BULK_RATE_HZ``): what costs the reader least goes first."""
        if self._signer is None:
            taken = self._bulk_datagram(data, source)
            if taken is not None:
                if not taken:
                    self._count_shed(1)
                return b""
        frames, rest = split_frames(data)
        if rest:
            self._drop("drop_malformed", f"{rest} bytes that are no whole frame", source)
        ok = []
        for frame in frames:
            self._counts["in_frames"] += 1
            if self._judge_signature(frame, None, source):
                ok.append(frame)
        return self._triaged(ok, source)

    def _bulk_datagram(self, data: bytes, source: Any) -> bool | None:
        """If ``data`` is one unsigned bulk command (``_bulk_key``, ranked bulk): hand it on with the
        bulk lane's token (True), or not (False: the caller counts it shed, ``_count_shed``); None
        for anything else."""
        key = _bulk_key(data)
        if key is None or self._rank_of(key) != BULK:
            return None
        if self._bulk_token():
            self._take_bulk(data, source)
            return True
        return False

    def _take_bulk(self, data: bytes, source: Any) -> None:
        """A bulk command that has its token: decoded (CRC checked) into the normal lane."""
        c = self._counts
        c["in_frames"] += 1
        c["in_passed"] += 1
        c["in_unsigned_accepted"] += 1
        verdict, ic = self._triage.judge(data, time.monotonic()) if self._triage else (MALFORMED, None)
        if verdict == COMMAND and ic is not None:
            c["commands"] += 1
            self._queue_command(ic, granted=True)
        elif verdict == NOT_OURS:
            c["drop_not_ours"] += 1
        else:
            self._drop("drop_malformed", f"bad command frame ({_describe(data)})", source)

    def _count_shed(self, n: int) -> None:
        """``n`` bulk commands read and shed without a token (counted as frames passed the
        signature policy, commands, and shed)."""
        c = self._counts
        for key in ("in_frames", "in_passed", "in_unsigned_accepted", "commands", "commands_bulk_shed"):
            c[key] += n

    def _rank_of(self, key: tuple[int, int, int]) -> int:
        """``rank(source system, command, target component)`` through a cache (it is pure): one dict
        look-up per flood frame."""
        r = self._ranks.get(key)
        if r is None:
            if len(self._ranks) >= 4096:
                self._ranks.clear()
            try:
                r = self._ranks[key] = int(self._rank(*key))
            except Exception:
                r = NORMAL
        return r

    def _shed_bulk(self, transport: _Udp) -> tuple[bytes, Any] | None:
        """Read datagrams as fast as they queue while each is a bulk command (``_bulk_datagram``:
        its sample handed on, the rest shed and counted); the first datagram that is anything
        else is returned for the normal path, None once the socket is empty (or after
        ``SHED_MAX`` datagrams, so the reader's other duties come round). The flood's path:
        one system call and a few byte comparisons per datagram."""
        recv, bulk = transport.recv_now, self._bulk_datagram
        shed = 0
        try:
            for _ in range(SHED_MAX):
                try:
                    data, addr = recv()
                except BlockingIOError:
                    return None
                taken = bulk(data, addr)
                if taken is None:
                    return data, addr
                shed += not taken
            return None
        finally:
            self._count_shed(shed)

    def _bulk_token(self) -> bool:
        """One bulk command may be handed on now (the bulk lane's bucket)."""
        now = time.monotonic()
        tokens, t = self._bulk
        tokens = min(BULK_BURST, tokens + (now - t) * BULK_RATE_HZ)
        if tokens < 1.0:
            self._bulk = (tokens, now)
            return False
        self._bulk = (tokens - 1.0, now)
        return True

    def _triaged(self, frames: list[bytes], source: Any) -> bytes:
        """Frames that passed the signature check -> commands into their lanes, the rest (their
        bytes) for MAVSDK."""
        triage = self._triage
        if triage is None or not frames:
            return b"".join(frames)
        now = time.monotonic()
        out = bytearray()
        for frame in frames:
            verdict, ic = triage.judge(frame, now)
            if verdict == PASS:
                out += frame
                self._transport_peer_ok(source)
            elif verdict == COMMAND:
                assert ic is not None
                self._counts["commands"] += 1
                self._transport_peer_ok(source)
                self._queue_command(ic)
            elif verdict == NOT_OURS:
                self._counts["drop_not_ours"] += 1
            elif verdict == DUPLICATE:
                self._counts["drop_duplicate"] += 1
            else:
                self._drop("drop_malformed", f"bad command frame ({_describe(frame)})", source)
        return bytes(out)

    def _queue_command(self, ic: IncomingCommand, granted: bool = False) -> None:
        """Into its lane (``granted``: a bulk command that already has its token)."""
        try:
            lane = BULK if granted else self._rank_of((ic.source_system, ic.command, ic.target_component))
        except Exception:
            lane = NORMAL
        if lane == BULK and not granted and not self._bulk_token():
            self._counts["commands_bulk_shed"] += 1
            return
        with self._lock:
            if lane == URGENT:
                self._counts["commands_urgent"] += 1
                if len(self._urgent_q) < URGENT_MAX:
                    self._urgent_q.append(ic)
            else:
                if len(self._normal_q) >= NORMAL_MAX:
                    self._normal_q.popleft()
                    self._counts["commands_shed"] += 1
                    self.overload_t = time.monotonic()
                self._normal_q.append(ic)
        if not self._hand_over(b""):
            self._stop.set()

    def _hand_over(self, data: bytes) -> bool:
        """Queue ``data`` for MAVSDK and make sure one loop callback will take everything queued.
        False: the loop is closed (nobody to deliver to)."""
        with self._lock:
            if data:
                if len(self._backlog) + len(data) > BACKLOG_MAX:
                    self._counts["drop_backlog"] += 1
                    self.overload_t = time.monotonic()
                else:
                    self._backlog += data
            if self._scheduled:
                return True
            self._scheduled = True
        try:
            assert self._loop is not None
            self._loop.call_soon_threadsafe(self._deliver)
        except RuntimeError:
            return False
        return True

    def _overload(self, key: str, what: str) -> None:
        self.overload_t = time.monotonic()
        self._note(key, what)

    @staticmethod
    def _new_parser() -> Any:
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True  # junk and bad CRCs come back as BAD_DATA instead of raising
        return parser

    def _inbound(self, parser: Any, data: bytes, source: Any) -> list[bytes]:
        """Frame ``data``, judge every frame, return the accepted ones."""
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception as e:  # pymavlink raises a few things robust_parsing does not catch
            self._drop("drop_malformed", f"parser: {e}", source)
            parser.buf, parser.buf_index = bytearray(), 0
            return []
        accepted: list[bytes] = []
        for msg in msgs:
            frame = msg.get_msgbuf()
            self._counts["in_frames"] += 1
            if not frame or frame[0] not in (STX_V1, STX_V2):
                self._drop("drop_malformed", "not a MAVLink frame", source)
                continue
            if self._judge_signature(frame, msg.get_type() == "BAD_DATA", source):
                accepted.append(bytes(frame))
        return accepted

    def _judge_signature(self, frame: bytes | bytearray, bad_data: bool | None, source: Any) -> bool:
        """The signing policy on one frame (counted); ``bad_data``: pymavlink found it corrupt
        (None: not parsed, MAVSDK checks its CRC)."""
        verdict = self._signer.check(frame) if self._signer is not None else UNSIGNED
        if verdict == OK:
            pass  # a bad CRC with a valid signature is a dialect difference: MAVSDK checks its own CRC
        elif bad_data and verdict == UNSIGNED:
            self._drop("drop_malformed", f"bad frame ({_describe(frame)})", source)
            return False
        elif verdict == UNSIGNED and (not self.require_signed or frame_msgid(frame) in self._allowed):
            self._counts["in_unsigned_accepted"] += 1
        else:
            self._drop(f"drop_{verdict}", _describe(frame), source)
            return False
        self._counts["in_passed"] += 1
        if self._triage is None:
            self._transport_peer_ok(source)
        return True

    def _transport_peer_ok(self, source: Any) -> None:
        if self._transport is not None and source is not None:
            self._transport.peer_ok(source)

    def _deliver(self) -> None:
        """On the event loop: urgent commands to the sink, queued frames into MAVSDK (unless it is
        closed or destroyed meanwhile), then up to ``NORMAL_PER_DRAIN`` other commands; again on
        the next loop pass while commands remain."""
        with self._lock:
            urgent = list(self._urgent_q)
            self._urgent_q.clear()
            data = bytes(self._backlog)
            self._backlog.clear()
            normal = [self._normal_q.popleft() for _ in range(min(NORMAL_PER_DRAIN, len(self._normal_q)))]
            more = bool(self._normal_q)
            self._scheduled = more
        sink = self._sink
        for ic in urgent:
            self._give(sink, ic)
        sync = self._sync
        if data and not self._closed and sync is not None and getattr(sync, "_handle", True):
            sync.pass_received_raw_bytes(data)
        for ic in normal:
            self._give(sink, ic)
        if more and self._loop is not None and not self._closed:
            self._loop.call_soon(self._deliver)

    @staticmethod
    def _give(sink: Callable[[IncomingCommand], None] | None, ic: IncomingCommand) -> None:
        if sink is None:
            return
        try:
            sink(ic)
        except Exception:  # a handler bug must not end the delivery
            log.exception("command handler failed on %s", ic)

    # ------------------------------------------------------------- bookkeeping
    def _drop(self, key: str, what: str, source: Any) -> None:
        self._counts[key] += 1
        self._note(key, f"{what}{f' from {source[0]}:{source[1]}' if isinstance(source, tuple) else ''}")

    def _note(self, key: str, what: str) -> None:
        """Log a drop at once the first time, then at most every 10 s per kind with the count meanwhile."""
        now = time.monotonic()
        last, count_then = self._last_log.get(key, (-1e9, 0))
        if now - last >= 10.0:
            total = self._counts.get(key, 0)
            more = f" ({total - count_then} since the last report)" if count_then else ""
            log.warning("link %s: %s: %s%s", self.url, key, what, more)
            self._last_log[key] = (now, total)

    def _persist(self, force: bool = False) -> None:
        """Store the signing timestamp when it has moved PERSIST_SLACK past the stored value (or ``force``)."""
        path = self.timestamp_file
        if path is None or self._signer is None:
            return
        ts = self._signer.timestamp
        if not force and self._stored is not None and ts < self._stored + PERSIST_SLACK:
            return
        if force and self._stored == ts:
            return
        try:
            write_timestamp_file(path, ts)
            self._stored = ts
        except OSError as e:
            log.warning("signed link: cannot store the signing timestamp in %s: %s", path, e)
            self._stored = ts  # do not retry every 0.2 s; the next slack step tries again


class SignedLink(Link):
    """A ``Link`` with MAVLink 2 signing: ``key`` (32 bytes) is required."""

    def __init__(self, url: str, key: bytes, link_id: int = 0, **kw: Any) -> None:
        if key is None:
            raise SigningKeyError("a signed link needs a 32-byte key")
        super().__init__(url, key, link_id, **kw)


def _describe(frame: bytes | bytearray) -> str:
    """'HEARTBEAT from 1/1' for a log line."""
    msgid = frame_msgid(frame)
    cls = mavlink2.mavlink_map.get(msgid)
    name = cls.msgname if cls is not None else f"message {msgid}"
    sysid, compid = (frame[5], frame[6]) if frame[0] == STX_V2 else (frame[3], frame[4])
    return f"{name} from {sysid}/{compid}"
