"""The autopilot link's transports, its URLs and the cutting of bytes into frames: what
``touchdownd.vehicle.signed_link.Link`` reads from and writes to.

Supported URLs (MAVSDK's syntax; ``parse_url``): ``udpin://HOST:PORT`` (and ``udp://``, its
old name; empty HOST = all interfaces; replies go to every address a frame
was accepted from), ``udpout://HOST:PORT``, ``tcpout://HOST:PORT`` (and
``tcp://``; reconnects every second while down), ``serial:///dev/NAME:BAUD``
(8N1, no flow control). ``tcpin://`` and ``serial_flowcontrol://`` are not:
ValueError (``BadConnectionUrl``).

The transports (``_open_transport``: ``_Udp``, ``_TcpOut``, ``_Serial``, each a ``_Transport``)
are blocking and know nothing of asyncio or MAVSDK: ``Link`` opens one in an executor, its reader
thread calls ``recv(timeout_s)`` (bytes and their source, e.g. the UDP sender's (host, port), or
None within ``timeout_s`` seconds), MAVSDK's thread calls ``send`` (False: not written). UDP
asks for a 4 MiB receive buffer (``UDP_RCVBUF_BYTES``; Linux caps it at net.core.rmem_max) and
counts the datagrams the kernel dropped (``SO_RXQ_OVFL``, ``kernel_drops``); udpin answers at
most ``MAX_UDP_PEERS`` addresses, the oldest forgotten first.

Frames: ``split_frames`` cuts bytes into whole MAVLink 1/2 frames by their length fields (no
CRC check); ``_describe`` names a frame for a log line. Log lines go to the link's logger,
``touchdownd.vehicle.signed_link``.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import re
import select
import socket
import termios
import threading
import time
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from touchdownd.vehicle.port import BadConnectionUrl
from touchdownd.vehicle.signing import HEADER_V2, IFLAG_SIGNED, SIGNATURE_LEN, STX_V1, STX_V2, frame_msgid

log = logging.getLogger("touchdownd.vehicle.signed_link")  # the link's logger, as before the split

MAX_UDP_PEERS = 16
UDP_RCVBUF_BYTES = 4 << 20  # asked for; Linux caps it at net.core.rmem_max (often 208 KiB)
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # Linux's number; Python names it on few builds


# ----------------------------------------------------------------------------- frames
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


def _describe(frame: bytes | bytearray) -> str:
    """'HEARTBEAT from 1/1' for a log line."""
    msgid = frame_msgid(frame)
    cls = mavlink2.mavlink_map.get(msgid)
    name = cls.msgname if cls is not None else f"message {msgid}"
    sysid, compid = (frame[5], frame[6]) if frame[0] == STX_V2 else (frame[3], frame[4])
    return f"{name} from {sysid}/{compid}"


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
