"""Where every operator command enters: MAVLink COMMAND_LONG/INT and the status socket.

A MAVLink command is checked as it arrives, before anything is queued:

1. not addressed to our component id (a broadcast to component 0, or another
   component of this system): ignored and counted, never answered. A ground
   station's ordinary "land now" goes to the whole vehicle and is the
   autopilot's to obey; only a NAV_LAND addressed to touchdownd engages it.
2. from a system not in ``daemon.allowed_systems``: DENIED, with at most
   ``REPLY_BURST`` + ``REPLY_RATE_HZ``/s such replies, and a STATUSTEXT for the
   first denial of a source, then one summary per ``DENY_TEXT_PERIOD_S``.
   A flood from another system costs a counter increment per command.
3. an abort (MAV_CMD_USER_1) from an allowed system: the abort slot. It is
   never dropped or rate-limited and is served before any engage, on the next
   control tick (one 20 Hz period).
4. an engage (MAV_CMD_NAV_LAND) with a bad pad number (param3): DENIED;
   param3 = -1 (``TERRAIN_PARAM3``) engages the unmarked-ground landing
   instead, DENIED (reason ``REASON_TERRAIN``) when the daemon has no
   classifier or no depth source configured (``terrain_refusal``).
5. an engage: the engage queue, at most ``MAX_PENDING`` deep (a full queue
   answers TEMPORARILY_REJECTED). A retransmission of a queued engage (same
   source and parameters) replaces it. Each engage carries a deadline
   (``MAVLINK_WAIT_S`` after arrival; a socket request's own timeout): one
   whose caller has given up is dropped without being acted on.
6. any other command: UNSUPPORTED.

Socket requests enter at step 3 or 5 through ``submit``; a socket caller that
times out cancels its request (``Pending.cancelled``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from touchdownd.daemon.supervisor import Request
from touchdownd.vehicle import mavlink as mv
from touchdownd.vehicle.port import IncomingCommand
from touchdownd.vehicle.triage import BULK, NORMAL, URGENT

log = logging.getLogger("touchdownd")

# COMMAND_ACK.result_param2 reason codes (also said in STATUSTEXT)
REASON_NONE, REASON_SOURCE, REASON_PAD, REASON_REFUSED, REASON_BUSY, REASON_TERRAIN = 0, 1, 2, 3, 4, 5
TERRAIN_PARAM3 = -1.0  # NAV_LAND param3: land on unmarked ground (no pad)

MAX_PENDING = 4  # queued engages
MAVLINK_WAIT_S = 3.0  # a ground station retries or gives up on an unanswered command after ~1-3 s
REPLY_RATE_HZ = 5.0  # denial/busy/unsupported ACKs per second, all sources together
REPLY_BURST = 10.0
DENY_TEXT_PERIOD_S = 5.0
OUTBOX_MAX = 64

# (accepted, reason, final, late): final False = in progress; a refusal on a
# later tick (final and late) is a failure, not a denial
Reply = Callable[..., Any]


@dataclass
class Pending:
    """A queued operator request (``request.kind`` engage or abort)."""

    request: Request
    pad: str
    reply: Reply
    deadline: float  # s, daemon clock: after this the caller has given up
    key: tuple[Any, ...] = ()  # retransmissions of the same command share it
    cancelled: bool = False
    terrain: bool = False  # an engage of the unmarked-ground landing (no pad)


@dataclass
class IntakeStats:
    ignored_not_ours: int = 0
    denied_source: int = 0
    replies_suppressed: int = 0
    unsupported: int = 0
    busy: int = 0
    expired: int = 0
    aborts: int = 0
    engages: int = 0
    by_source: dict[int, int] = field(default_factory=dict)  # denied commands per disallowed system


class CommandIntake:
    """Checks and queues operator commands (see the module docstring).

    ``ack(ic, result, reason)`` and ``say(text, severity)`` are the daemon's
    coroutines; the intake never awaits them itself (it is called from the
    vehicle adapter's receive path) but puts them in an outbox that
    ``serve()`` sends, so a reply never delays the next command's check.
    """

    def __init__(
        self,
        component_id: int,
        allowed_systems: tuple[int, ...],
        pad_choice: Callable[[int], tuple[str | None, str]],
        ack: Callable[[IncomingCommand, int, int], Awaitable[None]],
        say: Callable[[str, int], Awaitable[None]],
        clock: Callable[[], float],
        terrain_refusal: Callable[[], str | None] = lambda: "no classifier or depth source configured",
    ) -> None:
        self.component_id = component_id
        self.allowed = frozenset(allowed_systems)
        self.pad_choice = pad_choice
        self.terrain_refusal = terrain_refusal
        self._ack = ack
        self._say = say
        self.clock = clock
        self.aborts: deque[Pending] = deque()
        self.engages: deque[Pending] = deque()
        self.stats = IntakeStats()
        self._tokens = REPLY_BURST
        self._tokens_t = clock()
        self._outbox: deque[Callable[[], Awaitable[None]]] = deque(maxlen=OUTBOX_MAX)
        self._wake: Any = None  # asyncio.Event, made in serve()
        self._deny_seen: dict[int, int] = {}  # source -> denials not yet summarised
        self._deny_text_t: dict[int, float] = {}

    # ------------------------------------------------------------ intake
    def rank(self, source_system: int, command: int, target_component: int) -> int:
        """How a command weighs under a flood (``URGENT``, ``NORMAL``, ``BULK``), for the link's
        lanes: an abort for us from an allowed system is urgent (it jumps every queue); any other
        command for us from an allowed system is normal; what is not for us or comes from a
        system that is not allowed is bulk (it is only counted and denied: under a flood the link
        hands on a sample of it). Pure (called on the link's reader thread, per frame)."""
        if target_component != self.component_id or source_system not in self.allowed:
            return BULK
        return URGENT if command == mv.MAV_CMD_USER_1 else NORMAL

    def on_mavlink(self, ic: IncomingCommand) -> None:
        """Check one received command at once (synchronous, never blocks)."""
        if ic.target_component != self.component_id:
            self.stats.ignored_not_ours += 1
            return
        now = self.clock()
        if ic.source_system not in self.allowed:
            self._deny_source(ic, now)
            return
        if ic.command == mv.MAV_CMD_USER_1:
            self._enqueue_abort(self._mavlink_pending(ic, "abort", "", now))
            return
        if ic.command != mv.MAV_CMD_NAV_LAND:
            self.stats.unsupported += 1
            self._limited_reply(ic, mv.MAV_RESULT_UNSUPPORTED, REASON_NONE, None)
            return
        raw = ic.params[2] if len(ic.params) > 2 else 0.0
        pad, terrain, reason, text = self.engage_target(raw)
        if pad is None:
            self._limited_reply(ic, mv.MAV_RESULT_DENIED, reason, text)
            return
        p = self._mavlink_pending(ic, "engage", pad, now)
        p.terrain = terrain
        if not self.submit(p):
            self.stats.busy += 1
            self._limited_reply(ic, mv.MAV_RESULT_TEMPORARILY_REJECTED, REASON_BUSY, None)

    def engage_target(self, raw: float) -> tuple[str | None, bool, int, str]:
        """What an engage's pad number asks for (NAV_LAND param3, and the RC switch's
        ``daemon.engage.rc_pad``): ``(pad, terrain, reason, words)``. ``pad`` None: denied, with
        the reason code (``REASON_PAD``, ``REASON_TERRAIN``) and the words to say; ``terrain``:
        the unmarked-ground landing (``TERRAIN_PARAM3``, pad "")."""
        if raw == TERRAIN_PARAM3:
            why = self.terrain_refusal()
            if why is not None:
                return None, True, REASON_TERRAIN, f"engage denied: unmarked ground: {why}"
            return "", True, REASON_NONE, ""
        if not math.isfinite(raw) or raw < 0 or raw != int(raw):
            text = f"engage denied: pad number {raw!r} (param3) is not a whole number >= 0 (or -1: unmarked ground)"
            return None, False, REASON_PAD, text
        pad, why = self.pad_choice(int(raw))
        if pad is None:
            return None, False, REASON_PAD, f"engage denied: {why}"
        return pad, False, REASON_NONE, ""

    def submit(self, p: Pending) -> bool:
        """Queue a request (an abort always; an engage if there is room). False: queue full."""
        if p.request.kind == "abort":
            self._enqueue_abort(p)
            return True
        self.stats.engages += 1
        for i, q in enumerate(self.engages):
            if p.key and q.key == p.key:
                self.engages[i] = p  # a retransmission: answer the newest
                return True
        self._drop_dead(self.clock())
        if len(self.engages) >= MAX_PENDING:
            return False
        self.engages.append(p)
        return True

    def take(self, now: float, engages: bool = True) -> Pending | None:
        """The next request to serve: any abort first, then the oldest live engage."""
        while self.aborts:
            p = self.aborts.popleft()
            if not p.cancelled:
                return p
        if not engages:
            return None
        self._drop_dead(now)
        return self.engages.popleft() if self.engages else None

    def _drop_dead(self, now: float) -> None:
        live = deque(p for p in self.engages if not p.cancelled and now <= p.deadline)
        self.stats.expired += len(self.engages) - len(live)
        self.engages = live

    def _enqueue_abort(self, p: Pending) -> None:
        self.stats.aborts += 1
        self.aborts.append(p)

    def _mavlink_pending(self, ic: IncomingCommand, kind: str, pad: str, now: float) -> Pending:
        ack = self._ack

        def reply(ok: bool, reason: str, final: bool, late: bool = False) -> Awaitable[None]:
            if ok:
                result = mv.MAV_RESULT_ACCEPTED if final else mv.MAV_RESULT_IN_PROGRESS
            else:
                result = mv.MAV_RESULT_FAILED if late else mv.MAV_RESULT_DENIED
            return ack(ic, result, REASON_NONE if ok else REASON_REFUSED)

        key = (ic.source_system, ic.source_component, ic.command, ic.params)
        return Pending(Request(kind, f"mavlink:{ic.source_system}"), pad, reply, now + MAVLINK_WAIT_S, key)

    # ------------------------------------------------------------ replies
    def _spend(self, now: float) -> bool:
        self._tokens = min(REPLY_BURST, self._tokens + (now - self._tokens_t) * REPLY_RATE_HZ)
        self._tokens_t = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        self.stats.replies_suppressed += 1
        return False

    def _limited_reply(self, ic: IncomingCommand, result: int, reason: int, text: str | None) -> None:
        if not self._spend(self.clock()):
            return
        self._post(lambda: self._ack(ic, result, reason))
        if text is not None:
            log.info("%s", text)
            self._post(lambda: self._say(text, 4))

    def _deny_source(self, ic: IncomingCommand, now: float) -> None:
        src = ic.source_system
        self.stats.denied_source += 1
        self.stats.by_source[src] = self.stats.by_source.get(src, 0) + 1
        first = src not in self._deny_text_t
        self._limited_reply(ic, mv.MAV_RESULT_DENIED, REASON_SOURCE, None)
        if first:
            self._deny_text_t[src] = now
            text = f"denied command {ic.command} from system {src} (not allowed)"
            self._post(lambda: self._say(text, 4))
        else:
            self._deny_seen[src] = self._deny_seen.get(src, 0) + 1

    def _summaries(self, now: float) -> None:
        for src, n in list(self._deny_seen.items()):
            if n and now - self._deny_text_t[src] >= DENY_TEXT_PERIOD_S:
                text = f"denied {n} more commands from system {src} (not allowed)"
                self._deny_seen[src] = 0
                self._deny_text_t[src] = now
                self._post(lambda text=text: self._say(text, 4))

    def _post(self, job: Callable[[], Awaitable[None]]) -> None:
        if len(self._outbox) == self._outbox.maxlen:
            self.stats.replies_suppressed += 1  # the oldest reply is dropped
        self._outbox.append(job)
        if self._wake is not None:
            self._wake.set()

    async def serve(self) -> None:
        """Send the intake's replies (a TaskGroup task; runs until cancelled)."""
        self._wake = asyncio.Event()
        while True:
            self._summaries(self.clock())
            while self._outbox:
                job = self._outbox.popleft()
                try:
                    await job()
                except Exception as e:  # a failing link must not stop the intake
                    log.warning("command reply failed: %s", e)
            self._wake.clear()
            # asyncio.timeout, not wait_for: on Python 3.11 wait_for swallows a
            # cancel that arrives as the event is set (gh-86296), and the
            # daemon then never stopped (the fault campaign's 16,000/s flood)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(1.0):
                    await self._wake.wait()
