"""The link's inbound lanes: where ``touchdownd.vehicle.signed_link.Link`` puts the frames that
passed its signature check once commands are routed (``Link.route_commands``), and the hand-over
of everything it read to the event loop (issue 27: "aborts first, at any rate").

``_Lanes`` is ``Link``'s base class: its methods run on the link's reader thread but for
``_deliver`` (the event loop); its state is made by ``_init_lanes`` and guarded by ``_lock``.
Each frame is judged by ``touchdownd.vehicle.triage.Triage`` (with no commands routed none
is: every frame goes to MAVSDK): telemetry (and any other frame for MAVSDK) goes into the
backlog for MAVSDK (at most ``BACKLOG_MAX`` bytes, beyond: shed,
``drop_backlog``); a COMMAND_LONG/INT for this system goes into a lane by
``rank(source system, command, target component)``:

* urgent (an abort from an allowed station): always handed on first, never shed (at most
  ``URGENT_MAX`` waiting: more are duplicates);
* normal: bounded (``NORMAL_MAX``; beyond, the oldest are shed, ``commands_shed``), handed on
  ``NORMAL_PER_DRAIN`` per loop callback so that ticks run between;
* bulk (not for us, or from a system that is not allowed): a token bucket, ``BULK_RATE_HZ``
  per s and ``BULK_BURST`` at once; the rest are counted (``commands_bulk_shed``) and dropped.

On an unsigned UDP link the flood's shape (one unsigned COMMAND_LONG/INT per datagram, ranked
bulk: ``_bulk_key``) is shed as it is read (``_shed_bulk``, at most ``SHED_MAX`` datagrams per
round), one system call and a few byte comparisons per datagram. ``overload_t``
(time.monotonic s) is the last sign of overload: a shed normal command, a full backlog, or
kernel drops (``Link``'s reader). Counts go to ``Link``'s ``stats()``; log lines to the link's
logger, ``touchdownd.vehicle.signed_link``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from touchdownd.vehicle.port import IncomingCommand
from touchdownd.vehicle.signing import IFLAG_SIGNED, STX_V2
from touchdownd.vehicle.transport import _describe, _Udp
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

log = logging.getLogger("touchdownd.vehicle.signed_link")  # the link's logger, as before the split

OVERLOAD_HOLD_S = 1.0  # s after the last sign of overload (kernel drops, a backlog) that the link is "overloaded"
URGENT_MAX = 64  # urgent commands waiting for the loop (an abort once is enough: more are duplicates)
NORMAL_MAX = 256  # other commands waiting for the loop; beyond, the oldest are shed (counted)
NORMAL_PER_DRAIN = 64  # other commands handed on per loop callback (ticks run between)
BULK_RATE_HZ = 100.0  # bulk commands (not for us, or from systems not allowed) handed on per s ...
BULK_BURST = 50.0  # ... and at once; the rest are counted (commands_bulk_shed) and dropped
SHED_MAX = 4096  # datagrams the shedding loop reads before the reader's other duties come round
BACKLOG_MAX = 1 << 20  # bytes waiting to go into MAVSDK; beyond, frames are shed (counted)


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


class _Lanes:
    """The lanes of ``Link`` (the module doc). What it uses of ``Link``: ``_counts`` (the stats),
    ``_drop``/``_note`` (count and log), ``_transport_peer_ok``, and ``_loop``, ``_sync``,
    ``_closed``, ``_stop`` (made by ``Link.__init__``, set by ``attach`` and ``close``)."""

    _counts: dict[str, int]
    _loop: asyncio.AbstractEventLoop | None
    _sync: Any
    _closed: bool
    _stop: threading.Event

    def _init_lanes(self) -> None:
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
