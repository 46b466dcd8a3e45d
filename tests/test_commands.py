"""The command intake (daemon/commands.py): every check happens as a command arrives."""

from __future__ import annotations

import asyncio
import math

from touchdownd.daemon import commands as cm
from touchdownd.daemon.commands import CommandIntake, Pending
from touchdownd.daemon.supervisor import Request
from touchdownd.vehicle import mavlink as mv
from touchdownd.vehicle.port import IncomingCommand


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def intake(clock: Clock | None = None) -> tuple[CommandIntake, list, list]:
    acks: list[tuple[int, int, int, int]] = []
    texts: list[str] = []

    async def ack(ic: IncomingCommand, result: int, reason: int) -> None:
        acks.append((ic.source_system, ic.command, result, reason))

    async def say(text: str, severity: int) -> None:
        texts.append(text)

    def pads(n: int) -> tuple[str | None, str]:
        return ("visual-concentric", "") if n in (0, 1) else (None, f"unknown pad {n}")

    return CommandIntake(191, (255,), pads, ack, say, clock or Clock()), acks, texts


def cmd(command: int, src: int = 255, target: int = 191, *params: float) -> IncomingCommand:
    p = (*params, *([0.0] * (7 - len(params))))
    return IncomingCommand(command, p, src, 190, target)


def drain(i: CommandIntake) -> None:
    async def go() -> None:
        task = asyncio.create_task(i.serve())
        await asyncio.sleep(0.05)
        task.cancel()

    asyncio.run(go())


def test_broadcasts_and_commands_for_other_components_are_ignored_unanswered():
    i, acks, texts = intake()
    i.on_mavlink(cmd(mv.MAV_CMD_NAV_LAND, target=0))  # the ground station's "land now" to the whole vehicle
    i.on_mavlink(cmd(mv.MAV_CMD_NAV_LAND, target=1))  # to the autopilot
    i.on_mavlink(cmd(mv.MAV_CMD_USER_1, target=0))
    drain(i)
    assert i.take(0.0) is None and not acks and not texts
    assert i.stats.ignored_not_ours == 3


def test_an_abort_jumps_every_engage_and_is_never_dropped():
    i, _, _ = intake()
    for k in range(cm.MAX_PENDING):
        i.on_mavlink(cmd(mv.MAV_CMD_NAV_LAND, 255, 191, 0, 0, 0, float(k)))  # distinct params: not retransmissions
    for _ in range(3000):
        i.on_mavlink(cmd(mv.MAV_CMD_NAV_LAND, 42))  # a flood from another system
    i.on_mavlink(cmd(mv.MAV_CMD_USER_1))
    first = i.take(100.0)
    assert first is not None and first.request.kind == "abort"
    assert i.take(100.0).request.kind == "engage"


def test_a_disallowed_flood_costs_a_bounded_number_of_replies():
    clock = Clock()
    i, acks, texts = intake(clock)
    for k in range(2000):
        clock.t = 100.0 + k / 2000.0  # 2,000 commands in 1 s
        i.on_mavlink(cmd(mv.MAV_CMD_NAV_LAND, 42))
    drain(i)
    denied = [a for a in acks if a[0] == 42]
    assert all(a[2] == mv.MAV_RESULT_DENIED and a[3] == cm.REASON_SOURCE for a in denied)
    assert len(denied) <= cm.REPLY_BURST + cm.REPLY_RATE_HZ * 1.0 + 1
    assert i.stats.denied_source == 2000 and i.stats.by_source == {42: 2000}
    assert texts == ["denied command 21 from system 42 (not allowed)"]  # one text, then summaries
    # the summary comes DENY_TEXT_PERIOD_S later, with the count
    clock.t = 100.0 + cm.DENY_TEXT_PERIOD_S + 1.0
    drain(i)
    assert texts[-1] == "denied 1999 more commands from system 42 (not allowed)"


def test_the_engage_queue_is_bounded_and_a_full_queue_says_busy():
    i, acks, _ = intake()
    for k in range(cm.MAX_PENDING + 2):
        i.on_mavlink(cmd(mv.MAV_CMD_NAV_LAND, 255, 191, 0, 0, 0, float(k)))
    drain(i)
    assert len(i.engages) == cm.MAX_PENDING
    busy = [a for a in acks if a[2] == mv.MAV_RESULT_TEMPORARILY_REJECTED]
    assert len(busy) == 2 and all(a[3] == cm.REASON_BUSY for a in busy)


def test_a_retransmitted_engage_replaces_the_queued_one():
    i, _, _ = intake()
    i.on_mavlink(cmd(mv.MAV_CMD_NAV_LAND))
    i.on_mavlink(cmd(mv.MAV_CMD_NAV_LAND))  # the GCS did not see an ACK and sent it again
    assert len(i.engages) == 1


def test_requests_whose_caller_gave_up_are_never_served():
    clock = Clock()
    i, _, _ = intake(clock)
    i.on_mavlink(cmd(mv.MAV_CMD_NAV_LAND))  # MAVLink: deadline MAVLINK_WAIT_S
    p = Pending(Request("engage", "socket"), "visual-concentric", lambda *a: None, clock.t + 10.0)
    assert i.submit(p)
    p.cancelled = True  # the socket caller timed out
    assert i.take(clock.t + cm.MAVLINK_WAIT_S + 0.1) is None
    assert i.stats.expired == 2


def test_bad_pads_and_unknown_commands_are_answered():
    i, acks, texts = intake()
    i.on_mavlink(cmd(mv.MAV_CMD_NAV_LAND, 255, 191, 0, 0, math.nan))
    i.on_mavlink(cmd(mv.MAV_CMD_NAV_LAND, 255, 191, 0, 0, 7))
    i.on_mavlink(cmd(31011))
    drain(i)
    assert [(a[1], a[2], a[3]) for a in acks] == [
        (21, mv.MAV_RESULT_DENIED, cm.REASON_PAD),
        (21, mv.MAV_RESULT_DENIED, cm.REASON_PAD),
        (31011, mv.MAV_RESULT_UNSUPPORTED, cm.REASON_NONE),
    ]
    assert "not a whole number" in texts[0] and "unknown pad 7" in texts[1]
    assert i.take(0.0) is None


def test_the_reply_sender_stops_when_cancelled_even_as_a_reply_is_posted():
    """Python 3.11's wait_for swallowed a cancel arriving with the wake-up (gh-86296): the daemon never stopped."""

    async def trial() -> bool:
        i, _, _ = intake()
        task = asyncio.create_task(i.serve())
        await asyncio.sleep(0.01)
        i._wake.set()  # a reply posted ...
        await asyncio.sleep(0)
        task.cancel()  # ... in the same loop pass as the stop
        await asyncio.sleep(0.05)
        stopped = task.done()
        if not stopped:
            task.cancel()
            await asyncio.sleep(0.05)
        return stopped

    async def go() -> list[bool]:
        return [await trial() for _ in range(5)]

    assert all(asyncio.run(go()))


def test_param3_minus_one_engages_unmarked_ground_or_is_denied_saying_why():
    i, acks, texts = intake()  # the default: nothing configured for it
    i.on_mavlink(cmd(mv.MAV_CMD_NAV_LAND, 255, 191, 0.0, 0.0, cm.TERRAIN_PARAM3))
    drain(i)
    assert i.take(0.0) is None
    assert acks == [(255, mv.MAV_CMD_NAV_LAND, mv.MAV_RESULT_DENIED, cm.REASON_TERRAIN)]
    assert texts and "unmarked ground" in texts[0] and "no classifier or depth source" in texts[0]
    # configured: queued as a terrain engage (no pad), answered when decided
    i, acks, texts = intake()
    i.terrain_refusal = lambda: None
    i.on_mavlink(cmd(mv.MAV_CMD_NAV_LAND, 255, 191, 0.0, 0.0, cm.TERRAIN_PARAM3))
    p = i.take(100.0)
    assert p is not None and p.terrain and p.request.kind == "engage" and p.pad == ""
    # other negative numbers are still bad pad numbers, saying what -1 means
    i.on_mavlink(cmd(mv.MAV_CMD_NAV_LAND, 255, 191, 0.0, 0.0, -2.0))
    drain(i)
    assert acks[-1][2:] == (mv.MAV_RESULT_DENIED, cm.REASON_PAD) and "-1: unmarked ground" in texts[-1]
