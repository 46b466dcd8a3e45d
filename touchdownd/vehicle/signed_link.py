"""MAVLink 2 message signing for the autopilot link (issue 8, item 8).

Why: engage was authenticated by system id only, and one forged autopilot
HEARTBEAT aborted a landing and left the vehicle in GUIDED. With signing, a
frame reaches the daemon only if it carries a valid signature made with the
vehicle's 32-byte secret key, so a sender without the key can neither forge
a heartbeat or a command nor replay one it recorded.

MAVSDK 4.1 has no signing, so ``SignedLink`` sits between the real link and
MAVSDK's ``raw://`` connection::

    link (udpin/udpout/tcpout/serial)  <->  SignedLink  <->  MAVSDK raw://

* inbound: every datagram or stream chunk from the link is framed by
  pymavlink's parser; a frame whose signature is valid and whose timestamp is
  newer than the last one of its stream (link id, system id, component id)
  goes to MAVSDK as the original bytes (``Mavsdk.pass_received_raw_bytes``);
  everything else is dropped and counted in ``stats()``.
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
  type in ``allow_unsigned``;
* a timestamp not newer than the last accepted one of its stream (a replay,
  or a frame re-ordered behind a newer one) -> ``drop_replay``; the first frame
  of a stream more than one minute (6,000,000 ticks) behind our own timestamp
  -> ``drop_stale`` (both per the MAVLink spec);
* bytes that are no MAVLink frame, or a frame cut short -> ``drop_malformed``.

``require_signed=False`` accepts every unsigned frame (counted in
``in_unsigned_accepted``, and warned about at attach): for the bench while the
autopilot has no key yet. Wrongly signed and replayed frames are still
dropped. Outbound frames are always signed.

Signatures are checked here, not with pymavlink's ``setup_signing``: pymavlink
2.4.50's ``MAVLink.check_signature`` stores the frame's timestamp as the
stream's newest *before* it compares the signature, so one forged frame with
a garbage signature and a far-future timestamp makes every genuine frame of
that stream "old" (checked: the autopilot's heartbeats are then all
rejected). The MAVLink C library checks the signature first, and so does
this module. pymavlink is used for framing (and its CRC check) and for the
dialect's CRC_EXTRA values.

Timestamps (48 bits, 10 µs ticks since 2015-01-01 00:00 UTC, i.e. Unix time
minus 1,420,070,400 s): one counter for everything we send, each frame
``max(previous + 1, wall clock)``, and raised to the timestamp of every
correctly signed frame received (the spec's rules). The wall clock of a
companion computer without RTC can be behind after a boot; then the
autopilot, which remembers our stream, drops our frames until we have
received one signed frame from it and adopted its (newer) timestamp -- in
practice its first heartbeat, so within about a second. The spec also asks to
store the timestamp regularly and start from the larger of it and the clock:
give ``timestamp_file`` (e.g. /var/lib/touchdownd/signing.timestamp, systemd
``StateDirectory=touchdownd``) and it is written whenever it has moved 10 s
past the stored value, and at close; a start uses stored + 20 s (ArduPilot
does the same with 30 s / 60 s). Without the file the limitation above stays.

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

Wiring (another engineer's files; nothing of this is done here):

1. config.py: a ``daemon.signing`` section, absent = signing off::

       daemon:
         signing:
           key_file: ${CREDENTIALS_DIRECTORY}/signing.key   # load_key() expands $VARS
           link_id: 0            # 0..255, our link's id in the signatures
           timestamp_file: /var/lib/touchdownd/signing.timestamp   # optional
           allow_unsigned: []    # e.g. [RADIO_STATUS]
           require_signed: true

   Load the key at startup (``load_key(key_file)``) so a bad or exposed key
   file stops the daemon with SigningKeyError before anything flies.
2. MavsdkVehicle.__init__: take ``signing: SignedLink | None = None`` (built
   by the daemon as ``SignedLink(url, key, link_id, timestamp_file=...,
   allow_unsigned=..., require_signed=...)`` from the same connection URL).
3. MavsdkVehicle.connect: instead of ``await self._mavsdk.add_any_connection(self.url)``::

       if self._signing is not None:
           await self._signing.attach(self._mavsdk)
       else:
           await self._mavsdk.add_any_connection(self.url)

   ``first_autopilot()`` and everything after stay as they are.
4. MavsdkVehicle.close: ``await self._signing.close()`` *before* the Mavsdk
   object is destroyed (note ``Mavsdk.destroy()`` of the asyncio wrapper is
   not a coroutine: ``self._mavsdk.destroy()``, not ``await``).
5. The status socket: ``signing.stats()`` (dict[str, int], names below) under
   e.g. ``"signing"``; a climbing ``drop_unsigned``/``drop_bad_signature`` is
   someone talking to the vehicle without the key.

``stats()`` keys: in_frames, in_passed, in_unsigned_accepted, drop_unsigned,
drop_bad_signature, drop_replay, drop_stale, drop_malformed, out_signed,
out_unsignable (MAVSDK frames not signable: MAVLink 1 or malformed), out_unsent
(signed but not written: no UDP peer heard yet, TCP down, write error), and
timestamp (our current signing timestamp, 10 µs ticks since 2015).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import fcntl
import hashlib
import hmac
import logging
import os
import re
import select
import socket
import stat
import struct
import termios
import threading
import time
from collections.abc import Callable, Collection
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.generator.mavcrc import x25crc

from touchdownd.vehicle.port import BadConnectionUrl

log = logging.getLogger(__name__)

__all__ = [
    "SignedLink",
    "SigningKeyError",
    "key_from_passphrase",
    "load_key",
    "signing_timestamp",
]

EPOCH_2015_UNIX_S = 1_420_070_400  # s: 2015-01-01 00:00 UTC, the signing epoch
TICKS_PER_S = 100_000  # signing timestamps count 10 µs ticks
NEW_STREAM_MAX_BEHIND = 6_000_000  # ticks (60 s): oldest first frame of a new stream accepted
MAX_TIMESTAMP = (1 << 48) - 1
PERSIST_SLACK = 10 * TICKS_PER_S  # ticks: write the timestamp file when 10 s past the stored value
RESTART_MARGIN = 20 * TICKS_PER_S  # ticks: a start uses stored + 20 s
STX_V1, STX_V2 = 0xFE, 0xFD
IFLAG_SIGNED = 0x01
HEADER_V2 = 10  # bytes, magic included
SIGNATURE_LEN = 13  # link id (1) + timestamp (6) + signature (6)
MAX_UDP_PEERS = 16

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
    "out_unsignable",
    "out_unsent",
)
_OK, _UNSIGNED, _BAD_SIG, _REPLAY, _STALE = "ok", "unsigned", "bad_signature", "replay", "stale"


# ----------------------------------------------------------------------------- keys
class SigningKeyError(ValueError):
    """A signing key file that cannot be used: missing, exposed, or not a key."""


_HEX_KEY = re.compile(r"[0-9a-fA-F]{64}")
PASSPHRASE_PREFIX = "passphrase:"

# Linux POSIX ACL xattr (posix_acl_xattr.h): u32 version 2, then (u16 tag, u16 perm, u32 id) entries
_ACL_USER_OBJ, _ACL_USER, _ACL_GROUP_OBJ, _ACL_GROUP, _ACL_MASK, _ACL_OTHER = 0x01, 0x02, 0x04, 0x08, 0x10, 0x20


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy's ``signing setup PASSPHRASE`` derives: SHA-256 of the passphrase.

    MAVProxy encodes the passphrase as ASCII; UTF-8 is the same for ASCII and
    also takes other characters (which MAVProxy would refuse).
    """
    if not passphrase:
        raise SigningKeyError("empty signing passphrase")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def _acl_exposure(fd: int, euid: int) -> list[str] | None:
    """Who besides the owner (and this process's user) the file's POSIX ACL lets in; None: no ACL."""
    try:
        raw = os.getxattr(fd, "system.posix_acl_access")
    except OSError as e:
        if e.errno in (errno.ENODATA, errno.ENOTSUP, errno.EOPNOTSUPP):
            return None
        raise
    if len(raw) < 4 or (len(raw) - 4) % 8:
        return ["an unreadable POSIX ACL"]
    entries = [struct.unpack_from("<HHI", raw, off) for off in range(4, len(raw), 8)]
    mask = next((perm for tag, perm, _ in entries if tag == _ACL_MASK), 7)
    found = []
    for tag, perm, ident in entries:
        if tag == _ACL_USER and perm & mask and ident not in (0, euid):
            found.append(f"user {ident} (ACL)")
        elif tag in (_ACL_GROUP_OBJ, _ACL_GROUP) and perm & mask:
            found.append(f"group {'owner' if tag == _ACL_GROUP_OBJ else ident} (ACL)")
        elif tag == _ACL_OTHER and perm:
            found.append("others (ACL)")
    return found


def load_key(path: str | os.PathLike[str]) -> bytes:
    """Read the 32-byte signing key from ``path``; raise SigningKeyError if it is unusable.

    The file holds one line: either 64 hexadecimal digits, the key itself
    (``openssl rand -hex 32``), or ``passphrase:`` followed by a passphrase
    (the rest of the line, without the newline), whose SHA-256 is the key --
    what MAVProxy's ``signing setup PASSPHRASE`` gives the autopilot.
    ``$VARS`` in ``path`` are expanded, so
    ``${CREDENTIALS_DIRECTORY}/signing.key`` finds a systemd ``LoadCredential=``.

    Refused: a file whose mode gives group or others any access
    (``mode & 0o077``), one with a POSIX ACL entry for anyone but the owner
    and this process's user (systemd's credential files are 0400 root-owned
    with an ACL entry for the service's user, which ``stat`` shows as mode
    0440: accepted), one owned by a user other than root or this process's
    user, and an all-zero key (ArduPilot's "signing off").
    """
    p = os.path.expandvars(os.fspath(path))
    try:
        fd = os.open(p, os.O_RDONLY | os.O_CLOEXEC)
    except OSError as e:
        hint = ""
        if "CREDENTIALS_DIRECTORY" in p and "CREDENTIALS_DIRECTORY" not in os.environ:
            hint = " (CREDENTIALS_DIRECTORY is not set: is the service started with LoadCredential=?)"
        raise SigningKeyError(f"signing key file {p}: {e.strerror}{hint}") from e
    try:
        st = os.fstat(fd)
        mode = stat.S_IMODE(st.st_mode)
        if not stat.S_ISREG(st.st_mode):
            raise SigningKeyError(f"signing key file {p} is not a regular file")
        euid = os.geteuid()
        if st.st_uid not in (0, euid):
            raise SigningKeyError(
                f"signing key file {p} is owned by uid {st.st_uid}, neither root nor this process's user "
                f"(uid {euid}): chown it to the touchdownd user"
            )
        acl = _acl_exposure(fd, euid)
        exposed = (["group or others"] if mode & 0o077 else []) if acl is None else acl
        if exposed:
            raise SigningKeyError(
                f"signing key file {p} has mode {mode:04o} and is accessible to {', '.join(exposed)}: "
                f"refusing a key others can read; chmod 600 {p} (owned by the touchdownd user)"
            )
        data = os.read(fd, 4097)
    finally:
        os.close(fd)
    if len(data) > 4096:
        raise SigningKeyError(f"signing key file {p} is longer than 4096 bytes: not a key file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SigningKeyError(
            f"signing key file {p} is not text: expected 64 hex digits or a 'passphrase:...' line"
        ) from e
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if len(lines) != 1:
        raise SigningKeyError(f"signing key file {p}: expected exactly one line, found {len(lines)}")
    line = lines[0]
    if line.startswith(PASSPHRASE_PREFIX):
        key = key_from_passphrase(line[len(PASSPHRASE_PREFIX) :])
    elif _HEX_KEY.fullmatch(line.strip()):
        key = bytes.fromhex(line.strip())
    else:
        raise SigningKeyError(
            f"signing key file {p}: expected 64 hex digits (the key, e.g. from `openssl rand -hex 32`) or "
            "'passphrase:' and the passphrase (key = SHA-256 of it, as MAVProxy's `signing setup` makes it)"
        )
    if not any(key):
        raise SigningKeyError(f"signing key file {p}: an all-zero key means 'signing off' to ArduPilot")
    return key


# ----------------------------------------------------------------------------- timestamps
def signing_timestamp(unix_s: float) -> int:
    """Unix time (s) -> MAVLink signing timestamp (10 µs ticks since 2015-01-01 UTC), clamped to 48 bits."""
    return max(0, min(MAX_TIMESTAMP, int((unix_s - EPOCH_2015_UNIX_S) * TICKS_PER_S)))


def _read_timestamp_file(path: str) -> int | None:
    try:
        with open(path, encoding="ascii") as f:
            return int(f.read().strip())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        log.warning("signing timestamp file %s unreadable (%s): starting from the clock", path, e)
        return None


def _write_timestamp_file(path: str, ticks: int) -> None:
    """Atomically replace ``path`` with ``ticks`` (mode 0600, fsynced)."""
    tmp = f"{path}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o600)
    try:
        os.write(fd, f"{ticks}\n".encode("ascii"))
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- frames
def _msgid(frame: bytes | bytearray) -> int:
    if frame[0] == STX_V2:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[5]


def _crc(data: bytes | bytearray, crc_extra: int) -> int:
    c = x25crc(bytes(data))
    c.accumulate(bytes((crc_extra,)))
    return int(c.crc)


def split_frames(data: bytes) -> tuple[list[bytes], int]:
    """Cut MAVSDK's output into whole frames by their length fields; return (frames, bytes left over).

    MAVSDK is trusted to frame correctly (measured: one frame per callback);
    nothing here checks CRCs except ``_Signer.sign``.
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


class _Signer:
    """Signs outbound frames and checks inbound signatures; one lock for the shared timestamp state."""

    def __init__(self, key: bytes, link_id: int, initial_timestamp: int, clock: Callable[[], float]) -> None:
        self.key = key
        self.link_id = link_id
        self.timestamp = initial_timestamp  # the last one sent (or adopted)
        self._clock = clock
        self._streams: dict[tuple[int, int, int], int] = {}
        self._lock = threading.Lock()
        self._crc_extra: dict[int, int] = {}  # learnt for message ids pymavlink's dialect lacks

    def crc_extra(self, frame: bytes) -> int | None:
        """The CRC_EXTRA that makes ``frame``'s CRC right: the dialect's, else found once and cached."""
        msgid = _msgid(frame)
        crc = frame[-2] | frame[-1] << 8
        body = frame[1:-2]
        known = self._crc_extra.get(msgid)
        if known is None and msgid in mavlink2.mavlink_map:
            known = mavlink2.mavlink_map[msgid].crc_extra
        if known is not None and _crc(body, known) == crc:
            return known
        # not in the dialect (or defined differently there): the unsigned frame's CRC tells which it is
        for extra in range(256):
            if _crc(body, extra) == crc:
                self._crc_extra[msgid] = extra
                return extra
        return None

    def sign(self, frame: bytes) -> bytes | None:
        """``frame`` (unsigned MAVLink 2) signed with our key, link id and next timestamp; None: cannot."""
        if frame[0] != STX_V2 or frame[2] & IFLAG_SIGNED or len(frame) != HEADER_V2 + frame[1] + 2:
            return None
        extra = self.crc_extra(frame)
        if extra is None:
            return None
        out = bytearray(frame[:-2])
        out[2] |= IFLAG_SIGNED
        out += struct.pack("<H", _crc(out[1:], extra))
        now = signing_timestamp(self._clock())
        with self._lock:
            self.timestamp = ts = min(MAX_TIMESTAMP, max(self.timestamp + 1, now))
        out += struct.pack("<BQ", self.link_id, ts)[:7]
        out += hashlib.sha256(self.key + out).digest()[:6]
        return bytes(out)

    def check(self, frame: bytes | bytearray) -> str:
        """Verdict on one inbound frame: ok, unsigned, bad_signature, replay or stale.

        Signature first, then the stream's timestamp, which only a frame with a
        valid signature may move (unlike pymavlink 2.4.50, see the module doc).
        """
        if frame[0] != STX_V2 or not frame[2] & IFLAG_SIGNED:
            return _UNSIGNED
        if len(frame) != HEADER_V2 + frame[1] + 2 + SIGNATURE_LEN:
            return _BAD_SIG
        expected = hashlib.sha256(self.key + bytes(frame[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(frame[-6:])):
            return _BAD_SIG
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (frame[-13], frame[5], frame[6])  # link id, system id, component id
        with self._lock:
            last = self._streams.get(stream)
            if last is not None:
                if ts <= last:
                    return _REPLAY
            elif ts + NEW_STREAM_MAX_BEHIND < self.timestamp:
                return _STALE
            self._streams[stream] = ts
            if ts > self.timestamp:
                self.timestamp = ts
        return _OK


# ----------------------------------------------------------------------------- transports
class _Transport(Protocol):
    datagram: bool  # True: every recv() holds whole frames
    epoch: int  # changes when a stream transport reconnects (the parser starts over)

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
        try:
            if listen:
                self.sock.bind((host or "0.0.0.0", port))
            else:
                self._peers[(socket.gethostbyname(host), port)] = None
        except OSError:
            self.sock.close()
            raise

    def recv(self, timeout_s: float) -> tuple[bytes, Any] | None:
        if not _wait_readable(self.sock.fileno(), timeout_s):
            return None
        data, addr = self.sock.recvfrom(65535)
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
class SignedLink:
    """The autopilot link with MAVLink 2 signing, bridged to a MAVSDK ``raw://`` connection.

    ``url``: the link, in MAVSDK's syntax (see the module doc for the kinds).
    ``key``: the 32-byte secret (``load_key``). ``link_id``: 0..255, the id our
    signatures carry. ``require_signed``/``allow_unsigned``: the inbound policy
    (module doc); ``allow_unsigned`` holds message names, e.g. "RADIO_STATUS".
    ``timestamp_file``: where the signing timestamp persists across restarts
    (None: the wall clock only). ``clock``: Unix time in s (tests).
    """

    def __init__(
        self,
        url: str,
        key: bytes,
        link_id: int = 0,
        *,
        require_signed: bool = True,
        allow_unsigned: Collection[str] = (),
        timestamp_file: str | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.url = url
        self._kind, self._where, self._number = parse_url(url)
        if len(key) != 32:
            raise SigningKeyError(f"a MAVLink signing key is 32 bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"signing link_id {link_id} outside 0..255")
        self.require_signed = require_signed
        self._allowed: set[int] = set()
        for name in allow_unsigned:
            msgid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name.upper()}", None)
            if msgid is None:
                raise ValueError(f"allow_unsigned: unknown MAVLink message {name!r}")
            self._allowed.add(int(msgid))
        self.timestamp_file = timestamp_file
        start = signing_timestamp(clock())
        self._stored: int | None = _read_timestamp_file(timestamp_file) if timestamp_file else None
        if self._stored is not None:
            start = max(start, min(MAX_TIMESTAMP, self._stored + RESTART_MARGIN))
        self._signer = _Signer(bytes(key), link_id, start, clock)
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

    # ------------------------------------------------------------- lifecycle
    async def attach(self, mavsdk: Any) -> None:
        """Open the link, add MAVSDK's ``raw://`` connection and start bridging.

        ``mavsdk``: a ``mavsdk.asyncio.Mavsdk`` (its ctypes Mavsdk, which has the
        raw-bytes calls the wrapper lacks, is its ``_mavsdk``) or a ctypes
        ``mavsdk.mavsdk.Mavsdk``. MAVSDK allows one raw connection per instance.
        Raises OSError if the link cannot be opened (port taken, no device).
        """
        if self._sync is not None or self._closed:
            raise RuntimeError("SignedLink.attach() may be called once")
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
        if not self.require_signed:
            log.warning("signed link %s: require_signed is off, unsigned frames reach the daemon", self.url)
        self._thread = threading.Thread(target=self._read_loop, name="signed-link-reader", daemon=True)
        self._thread.start()
        log.info("signed link %s attached (link id %d)", self.url, self._signer.link_id)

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
        accepted = self._inbound(parser, data, source)
        if parser.buf_len():
            self._drop("drop_malformed", f"{parser.buf_len()} bytes cut short", source)
        return accepted

    def stats(self) -> dict[str, int]:
        """Frame counts since construction (names in the module doc) and the signing timestamp (10 µs ticks)."""
        out = dict(self._counts)
        out["timestamp"] = self._signer.timestamp
        return out

    # ------------------------------------------------------------- outbound (MAVSDK's thread)
    def _on_mavsdk_bytes(self, data: bytes) -> None:
        """MAVSDK's raw-bytes callback, on a MAVSDK thread: sign each frame and write it. Never raises."""
        try:
            frames, rest = split_frames(data)
            if rest:
                self._counts["out_unsignable"] += 1
                self._note("out_unsignable", f"{rest} bytes MAVSDK sent are no whole frame")
            transport = self._transport
            for frame in frames:
                signed = self._signer.sign(frame)
                if signed is None:
                    self._counts["out_unsignable"] += 1
                    kind = "MAVLink 1" if frame[0] == STX_V1 else "malformed"
                    self._note("out_unsignable", f"{kind} frame (message {_msgid(frame)}) from MAVSDK not sent")
                    continue
                self._counts["out_signed"] += 1
                if transport is None or not transport.send(signed):
                    self._counts["out_unsent"] += 1
        except Exception:  # an exception must not unwind into MAVSDK's C thread
            log.exception("signed link: outbound frame lost")

    # ------------------------------------------------------------- inbound (reader thread)
    def _read_loop(self) -> None:
        transport = self._transport
        assert transport is not None
        parser = self._new_parser()
        epoch = transport.epoch
        while not self._stop.is_set():
            try:
                got = transport.recv(0.2)
            except OSError as e:
                if self._stop.is_set():
                    break
                log.warning("signed link %s: read failed: %s", self.url, e)
                time.sleep(0.2)
                continue
            if transport.epoch != epoch:  # a stream transport reconnected: drop any partial frame
                parser, epoch = self._new_parser(), transport.epoch
            if got is not None:
                data, source = got
                accepted = self._inbound(parser, data, source)
                if transport.datagram and parser.buf_len():
                    self._drop("drop_malformed", f"{parser.buf_len()} bytes cut short", source)
                    parser = self._new_parser()
                if accepted:
                    try:
                        assert self._loop is not None
                        self._loop.call_soon_threadsafe(self._deliver, accepted)
                    except RuntimeError:  # the loop is closed: nobody to deliver to
                        break
            self._persist()

    @staticmethod
    def _new_parser() -> Any:
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True  # junk and bad CRCs come back as BAD_DATA instead of raising
        return parser

    def _inbound(self, parser: Any, data: bytes, source: Any) -> bytes:
        """Frame ``data``, judge every frame, return the accepted ones' bytes (concatenated)."""
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception as e:  # pymavlink raises a few things robust_parsing does not catch
            self._drop("drop_malformed", f"parser: {e}", source)
            parser.buf, parser.buf_index = bytearray(), 0
            return b""
        accepted = bytearray()
        for msg in msgs:
            frame = msg.get_msgbuf()
            self._counts["in_frames"] += 1
            if not frame or frame[0] not in (STX_V1, STX_V2):
                self._drop("drop_malformed", "not a MAVLink frame", source)
                continue
            verdict = self._signer.check(frame)
            if verdict == _OK:
                pass  # a bad CRC with a valid signature is a dialect difference: MAVSDK checks its own CRC
            elif msg.get_type() == "BAD_DATA" and verdict == _UNSIGNED:
                self._drop("drop_malformed", f"bad frame: {getattr(msg, 'reason', '?')}", source)
                continue
            elif verdict == _UNSIGNED and (not self.require_signed or _msgid(frame) in self._allowed):
                self._counts["in_unsigned_accepted"] += 1
            else:
                self._drop(f"drop_{verdict}", _describe(frame), source)
                continue
            self._counts["in_passed"] += 1
            self._transport_peer_ok(source)
            accepted += frame
        return bytes(accepted)

    def _transport_peer_ok(self, source: Any) -> None:
        if self._transport is not None and source is not None:
            self._transport.peer_ok(source)

    def _deliver(self, data: bytes) -> None:
        """On the event loop: accepted frames into MAVSDK, unless it is closed or destroyed meanwhile."""
        sync = self._sync
        if self._closed or sync is None or not getattr(sync, "_handle", True):
            return
        sync.pass_received_raw_bytes(data)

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
            log.warning("signed link %s: %s: %s%s", self.url, key, what, more)
            self._last_log[key] = (now, total)

    def _persist(self, force: bool = False) -> None:
        """Store the signing timestamp when it has moved PERSIST_SLACK past the stored value (or ``force``)."""
        path = self.timestamp_file
        if path is None:
            return
        ts = self._signer.timestamp
        if not force and self._stored is not None and ts < self._stored + PERSIST_SLACK:
            return
        if force and self._stored == ts:
            return
        try:
            _write_timestamp_file(path, ts)
            self._stored = ts
        except OSError as e:
            log.warning("signed link: cannot store the signing timestamp in %s: %s", path, e)
            self._stored = ts  # do not retry every 0.2 s; the next slack step tries again


def _describe(frame: bytes | bytearray) -> str:
    """'HEARTBEAT from 1/1' for a log line."""
    msgid = _msgid(frame)
    cls = mavlink2.mavlink_map.get(msgid)
    name = cls.msgname if cls is not None else f"message {msgid}"
    sysid, compid = (frame[5], frame[6]) if frame[0] == STX_V2 else (frame[3], frame[4])
    return f"{name} from {sysid}/{compid}"
