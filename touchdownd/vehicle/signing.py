"""MAVLink 2 message signing at the frame level: the key, the timestamps, and ``Signer``, which
signs what we send and judges what we receive -- signature first (the fix below).

``touchdownd.vehicle.signed_link.Link`` owns the link and calls ``Signer`` for every frame; this
module does no I/O but the key file (``load_key``) and the timestamp file. Spec:
https://mavlink.io/en/guide/message_signing.html.

The signed frame (MAVLink 2 only; MAVLink 1 cannot be signed)::

    header (10 bytes, incompat flag 0x01 "signed" set) | payload | CRC (2) | signature block (13):
        link id (1) | timestamp (6, little endian) | signature (6)

The CRC covers the header (so the flag) and payload, plus the message's CRC_EXTRA; the signature
is the first 6 bytes of SHA-256(key (32 bytes) + every byte of the frame before the signature,
magic to timestamp). No secret is needed to make a valid CRC; only the signature needs the key.

Timestamps: 48 bits, 10 µs ticks since 2015-01-01 00:00 UTC (Unix time minus 1,420,070,400 s;
``signing_timestamp``), one counter for everything we send, each frame ``max(previous + 1, wall
clock)``, and raised to the timestamp of every correctly signed frame received (the spec's rules).
A stream is (link id, system id, component id); a frame is accepted if its signature is valid and
its timestamp is newer than the last accepted one of its stream, or, for the first frame of a
stream, at most one minute (``NEW_STREAM_MAX_BEHIND``, 6,000,000 ticks) behind our own timestamp.
The wall clock of a companion computer without RTC can be behind after a boot; then the
autopilot, which remembers our stream, drops our frames until we have received one signed frame
from it and adopted its (newer) timestamp -- in practice its first heartbeat, so within about a
second. The spec also asks to store the timestamp regularly and start from the larger of it and
the clock: with a ``timestamp_file`` (e.g. /var/lib/touchdownd/signing.timestamp, systemd
``StateDirectory=touchdownd``) the link writes it whenever it has moved 10 s (``PERSIST_SLACK``)
past the stored value, and at close; a start uses stored + 20 s (``RESTART_MARGIN``; ArduPilot
does the same with 30 s / 60 s). Without the file the limitation above stays.

The pymavlink defect this module works around
---------------------------------------------
pymavlink (2.4.50 installed here; the same in upstream master b4c7ca29, 2026-06-25) checks an
incoming signature in ``MAVLink.check_signature``, generated from the template in
``pymavlink/generator/mavgen_python.py`` (lines 919-959) into every dialect, e.g.
``pymavlink/dialects/v20/ardupilotmega.py`` lines 22760-22800. ``MAVLink.decode`` calls it (line
22860) for every frame with the "signed" flag, after the CRC check, once ``signing.secret_key``
is set (what ``mavutil.mavfile.setup_signing``, ``pymavlink/mavutil.py`` line 843, does). It
works in this order:

1. the stream's timestamp check: not newer than ``signing.stream_timestamps[stream]`` -> reject
   ("old timestamp"); a new stream more than a minute behind ``signing.timestamp`` -> reject;
2. ``self.signing.stream_timestamps[stream_key] = timestamp`` (line 22786): the frame's
   timestamp becomes the stream's newest ...
3. ... and only then the signature is compared (lines 22788-22795): a mismatch returns False
   ("sig mismatch"), but step 2 is not undone;
4. (valid signature only) ``signing.timestamp`` is raised to the frame's timestamp.

The wrong order is 2 before 3. Consequence: one frame that carries the "signed" flag, a valid
CRC, a message id the dialect knows, and the (link id, system id, component id) of a genuine
stream -- all in plain sight in any frame of that stream -- with any 6 bytes as signature and a
timestamp near 2^48 - 1 is itself rejected, yet it leaves that stream's newest timestamp at the
forged value. Every genuine frame of the stream is "old" from then on and rejected: a signed
autopilot's heartbeats, so the whole vehicle, vanish for that receiver until it restarts (the
genuine clock would need until about 2104 to pass 2^48 ticks). No key is needed. Unsigned frames
cannot do it (``check_signature`` is only called for frames with the flag), and the forged frame
does not move ``signing.timestamp`` (step 4), so the damage is to the one stream, for as long as
the receiver runs. History: upstream commit 1db7e7ed ("mavgen_python: fixed signature timestamp
update", pull request 1087 for issue 961; in v2.4.48 and later) moved step 2 to every frame;
before it, only the first timestamp of a new stream was stored, also before the signature check,
so there a forged *first* frame of a stream poisoned it. The MAVLink C library
(``mavlink_signature_check`` in ``mavlink_helpers.h``) compares the signature first.

(pymavlink's decode also lets its ``allow_unsigned_callback`` accept a frame whose signature is
wrong, as if it were unsigned; touchdownd never accepts a wrong signature, whatever
``allow_unsigned`` says.)

The fix: touchdownd never turns pymavlink's signing on for a link it reads (its parser,
``mavlink2.MAVLink(None)``, has no ``secret_key``, so ``check_signature`` never runs); pymavlink
only frames (and CRC-checks) and gives the dialect's CRC_EXTRA values. ``Signer.check`` does the
MAVLink C library's order: length, then the signature (``hmac.compare_digest``), and only a frame
whose signature is valid may create or move its stream's entry or raise our timestamp; the
forged frame above is ``bad_signature`` and changes nothing. ``tests/test_signing_defect.py``
reproduces the defect with plain pymavlink (it fails, saying the workaround may be dropped, once
an installed pymavlink no longer has it) and shows ``Signer`` and the link without it.
"""

from __future__ import annotations

import errno
import hashlib
import hmac
import logging
import os
import re
import stat
import struct
import threading
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.generator.mavcrc import x25crc

log = logging.getLogger(__name__)

__all__ = [
    "Signer",
    "SigningKeyError",
    "key_from_passphrase",
    "load_key",
    "read_timestamp_file",
    "signing_timestamp",
    "write_timestamp_file",
]

EPOCH_2015_UNIX_S = 1_420_070_400  # s: 2015-01-01 00:00 UTC, the signing epoch
TICKS_PER_S = 100_000  # signing timestamps count 10 µs ticks
NEW_STREAM_MAX_BEHIND = 6_000_000  # ticks (60 s): oldest first frame of a new stream accepted
MAX_TIMESTAMP = (1 << 48) - 1  # ticks: the 48-bit field's largest value (about the year 2104)
PERSIST_SLACK = 10 * TICKS_PER_S  # ticks: write the timestamp file when 10 s past the stored value
RESTART_MARGIN = 20 * TICKS_PER_S  # ticks: a start uses stored + 20 s
STX_V1, STX_V2 = 0xFE, 0xFD  # the magic bytes of MAVLink 1 and 2
IFLAG_SIGNED = 0x01  # MAVLink 2 incompat flag: a signature block follows the CRC
HEADER_V2 = 10  # bytes, magic included
SIGNATURE_LEN = 13  # bytes: link id (1) + timestamp (6) + signature (6)

# Signer.check's verdicts; the link counts a drop as f"drop_{verdict}"
OK, UNSIGNED, BAD_SIGNATURE, REPLAY, STALE = "ok", "unsigned", "bad_signature", "replay", "stale"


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


def read_timestamp_file(path: str) -> int | None:
    """The ticks stored in ``path``; None: no file, or unreadable (warned about: the clock is used)."""
    try:
        with open(path, encoding="ascii") as f:
            return int(f.read().strip())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        log.warning("signing timestamp file %s unreadable (%s): starting from the clock", path, e)
        return None


def write_timestamp_file(path: str, ticks: int) -> None:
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
def frame_msgid(frame: bytes | bytearray) -> int:
    """The message id of a MAVLink 2 (24 bits) or MAVLink 1 (8 bits) frame."""
    if frame[0] == STX_V2:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[5]


def frame_crc(data: bytes | bytearray, crc_extra: int) -> int:
    """X.25 CRC of ``data`` (a frame from the length byte to the payload's end) and ``crc_extra``."""
    c = x25crc(bytes(data))
    c.accumulate(bytes((crc_extra,)))
    return int(c.crc)


class Signer:
    """Signs outbound frames (``sign``) and judges inbound ones (``check``, signature first).

    ``key``: the 32-byte secret. ``link_id``: 0..255, the id our signatures carry.
    ``initial_timestamp``: ticks (10 µs since 2015-01-01 UTC) to count on from. ``clock``: Unix
    time in s. ``timestamp``: the last one sent or adopted, in ticks. ``sign`` runs on MAVSDK's
    thread and ``check`` on the link's reader, so one lock guards the timestamp and the streams'.
    """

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
        msgid = frame_msgid(frame)
        crc = frame[-2] | frame[-1] << 8
        body = frame[1:-2]
        known = self._crc_extra.get(msgid)
        if known is None and msgid in mavlink2.mavlink_map:
            known = mavlink2.mavlink_map[msgid].crc_extra
        if known is not None and frame_crc(body, known) == crc:
            return known
        # not in the dialect (or defined differently there): the unsigned frame's CRC tells which it is
        for extra in range(256):
            if frame_crc(body, extra) == crc:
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
        out += struct.pack("<H", frame_crc(out[1:], extra))
        now = signing_timestamp(self._clock())
        with self._lock:
            self.timestamp = ts = min(MAX_TIMESTAMP, max(self.timestamp + 1, now))
        out += struct.pack("<BQ", self.link_id, ts)[:7]
        out += hashlib.sha256(self.key + out).digest()[:6]
        return bytes(out)

    def check(self, frame: bytes | bytearray) -> str:
        """Verdict on one inbound frame: ok, unsigned, bad_signature, replay or stale.

        Signature first, then the stream's timestamp, which only a frame with a valid
        signature may set or move (unlike pymavlink's ``check_signature``: the module doc).
        """
        if frame[0] != STX_V2 or not frame[2] & IFLAG_SIGNED:
            return UNSIGNED
        if len(frame) != HEADER_V2 + frame[1] + 2 + SIGNATURE_LEN:
            return BAD_SIGNATURE
        expected = hashlib.sha256(self.key + bytes(frame[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(frame[-6:])):
            return BAD_SIGNATURE
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (frame[-13], frame[5], frame[6])  # link id, system id, component id
        with self._lock:
            last = self._streams.get(stream)
            if last is not None:
                if ts <= last:
                    return REPLAY
            elif ts + NEW_STREAM_MAX_BEHIND < self.timestamp:
                return STALE
            self._streams[stream] = ts
            if ts > self.timestamp:
                self.timestamp = ts
        return OK
