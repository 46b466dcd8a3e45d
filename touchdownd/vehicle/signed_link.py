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

The modules of the link: ``touchdownd.vehicle.transport`` has the supported URLs (MAVSDK's
syntax, ``parse_url``: udpin/udp, udpout, tcpout/tcp, serial; not tcpin), the transports and
``split_frames``; ``touchdownd.vehicle.lanes`` the command lanes and the hand-over to the event
loop (``_Lanes``, ``Link``'s base class). This module holds ``Link`` (the reader thread, the
signing policy, outbound signing, the counts) and ``SignedLink``, and still exports the names
the others define (``parse_url``, ``split_frames``, ``SUPPORTED_URLS``, the limits, the signing
constants).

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
import logging
import threading
import time
from collections.abc import Callable, Collection
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from touchdownd.vehicle.lanes import (
    BACKLOG_MAX,
    BULK_BURST,
    BULK_RATE_HZ,
    NORMAL_MAX,
    NORMAL_PER_DRAIN,
    OVERLOAD_HOLD_S,
    SHED_MAX,
    URGENT_MAX,
    _Lanes,
)
from touchdownd.vehicle.lanes import _bulk_key as _bulk_key  # still importable from here
from touchdownd.vehicle.port import IncomingCommand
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
from touchdownd.vehicle.transport import (
    MAX_UDP_PEERS,
    SO_RXQ_OVFL,
    SUPPORTED_URLS,
    UDP_RCVBUF_BYTES,
    _describe,
    _open_transport,
    _Transport,
    _Udp,
    parse_url,
    split_frames,
)
from touchdownd.vehicle.transport import _Serial as _Serial  # still importable from here
from touchdownd.vehicle.transport import _TcpOut as _TcpOut  # still importable from here
from touchdownd.vehicle.triage import Triage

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
    # defined in touchdownd.vehicle.transport and .lanes since the split, still importable from here
    "MAX_UDP_PEERS",
    "SO_RXQ_OVFL",
    "SUPPORTED_URLS",
    "UDP_RCVBUF_BYTES",
    "BACKLOG_MAX",
    "BULK_BURST",
    "BULK_RATE_HZ",
    "NORMAL_MAX",
    "NORMAL_PER_DRAIN",
    "OVERLOAD_HOLD_S",
    "SHED_MAX",
    "URGENT_MAX",
]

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


# ----------------------------------------------------------------------------- the link
class Link(_Lanes):
    """The autopilot link, read by a thread of its own and bridged to a MAVSDK ``raw://`` connection,
    with MAVLink 2 signing when given a key.

    ``url``: the link, in MAVSDK's syntax (the kinds: ``touchdownd.vehicle.transport``).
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
    through lanes (``touchdownd.vehicle.lanes``), the urgent one (an abort from
    an allowed station) always emptied first and never shed, the normal one
    bounded (``NORMAL_MAX``, the oldest shed and counted), the bulk one cut to
    ``BULK_RATE_HZ`` (the rest shed and counted); telemetry floods are cut to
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
        self._init_lanes()  # commands and the hand-over to the loop (lanes.py); guarded by _lock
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
