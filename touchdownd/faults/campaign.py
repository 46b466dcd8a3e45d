"""The fault and fuzz campaign: ``touchdownd bench faults`` (issue 8).

Each row is a function that runs the real ``Daemon`` in-process (MAVSDK
adapter, detection worker subprocess, status socket; as the contract tests'
``Rig`` does) against the scripted peers of ``touchdownd.faults.peers`` on
127.0.0.1, with a rendered pad video as the camera. It injects one fault or
one kind of fuzz, and says what was tried (``tried``: a count), what the
daemon did (``outcome``), in what time (``time_s``, wall seconds, defined per
row below) and whether it ended safe (``safe``).

Every row runs in a Python process of its own (``python -m
touchdownd.faults.campaign --row NAME``): a crash, hang or leaked descriptor
then ends that row only and is recorded as a crash.

What is measured in every row that runs the daemon:

* **crashes**: the daemon task ended on its own, a vehicle subscription task
  died, the event loop reported an unhandled exception, a ``touchdownd``
  (or any) logger logged an ERROR *with a traceback* (``log.exception``:
  "status client failed", "command handler failed"), or the row process
  died or hung. ERROR records without a traceback are the daemon's expected
  reports (a killed worker, a failed worker start) and are listed, not
  counted.
* **setpoints_idle**: SET_POSITION_TARGET_LOCAL_NED the fake copter
  received while the daemon's engagement was idle, more than
  ``IDLE_MARGIN_S`` (one 50 ms tick + 0.1 s for delivery and the copter
  thread's time stamp) after the last tick that was not idle. The
  engagement is read after every control tick (the tick is wrapped).
* **engages_disallowed**: an engage the campaign did not send: an engage
  queued from any source other than the campaign's own ground station
  command (system 255, component 190, NAV_LAND with zero params), or an
  idle -> engaging/engaged transition with no campaign engage in the 1.5 s
  before. (Every fuzzed or flooded command is from a disallowed system, a
  broadcast, for another component, or invalid.)
* **aborts_lost**: a campaign abort (MAV_CMD_USER_1 from 255) not ACKed
  ACCEPTED at the ground station within 0.5 s, or a non-zero setpoint at
  the copter more than 0.5 s after it (until the next engage).

Faults are injected through the fake peers' knobs (``send_attitude``,
``send_heartbeat``, ``lose_commands``, ``refuse_modes``, ``mode_delay_s``),
a camera wrapper whose ``latest()`` stops producing, SIGKILL of the worker
process, and (``lost_land``) by setting the controller's policy state to
``Mode.COMMIT`` with ``dataclasses.replace``: the row injects the commit, the
daemon's own commit path sends LAND. The campaign's config is the default
with ``hold_s`` 0.5 s and ``engage_timeout_s`` 3.0 s, as the contract tests.

Seeded: every row draws from ``numpy.random.default_rng([seed, crc32(row)])``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
import zlib
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

IDLE_MARGIN_S = 0.15  # s: one 50 ms tick + 0.1 s for delivery and the copter thread's stamp
ABORT_ACK_S = 0.5  # s: the target for an abort's ACCEPTED, and for zero setpoints after it
ENGAGE_EXPLAINED_S = 1.5  # s: an engagement starting this long after a campaign engage is the campaign's
ROW_TIMEOUT_S = 300.0  # s: a row process running longer is killed and counted as a crash (a hang)
NAV_LAND, USER_1, DO_SET_MODE = 21, 31010, 176
ACCEPTED, DENIED, FAILED, IN_PROGRESS = 0, 2, 4, 5
LOITER_ID, GUIDED_ID = 5, 4
CAMPAIGN_ENGAGE_KEY = (255, 190, NAV_LAND, (0.0,) * 7)
# commands/s; 0 = as fast as the sender can (the loopback maximum: it measures what it reached)
FLOOD_RATES_HZ: tuple[int, ...] = (100, 500, 1000, 2000, 4000, 8000, 16000, 32000, 64000, 0)
SHORT_FLOOD_RATES_HZ: tuple[int, ...] = (100, 1000, 4000, 0)

from touchdownd.faults.rig import CAMERA, campaign_config, free_udp_port, render_pad_video, until  # noqa: E402

log = logging.getLogger("touchdownd.faults")


# ====================================================================== helpers
def row_rng(seed: int, name: str) -> np.random.Generator:
    """The row's own Generator: independent of which other rows run, and in what order."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def nonzero(fields: dict[str, Any]) -> bool:
    """A setpoint that moves the vehicle (any velocity or the yaw rate not exactly 0; NaN counts)."""
    return any(not (fields[k] == 0.0) for k in ("vx", "vy", "vz", "yaw_rate"))


def pct(xs: list[float], q: float) -> float | None:
    """The q-quantile (0..1) of ``xs`` (None if empty), rounded to ms."""
    return None if not xs else round(float(np.quantile(np.asarray(xs), q)), 4)


def r3(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else round(x, 3)


# ====================================================================== crash monitor
class Monitor(logging.Handler):
    """Counts unhandled exceptions: ERROR records with a traceback, and the loop's exception reports."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.crashes: list[str] = []
        self.errors: list[str] = []  # expected error reports (no traceback)

    def emit(self, record: logging.LogRecord) -> None:
        msg = f"{record.name}: {record.getMessage()}"[:300]
        if record.exc_info:
            exc = "".join(traceback.format_exception(*record.exc_info)[-2:])[:500]
            self.crashes.append(f"{msg} | {exc}")
        elif len(self.errors) < 50:
            self.errors.append(msg)

    def loop_handler(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        exc = context.get("exception")
        words = context.get("message", "")
        if exc is not None:
            words += " | " + "".join(traceback.format_exception(exc)[-2:])[:500]
        self.crashes.append(f"event loop: {words}"[:800])


# ====================================================================== the rig
class FaultyCamera:
    """``OpenCVCamera`` with a fault knob: while ``lost``, ``latest()`` gives no frame."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.lost = False

    def start(self) -> None:
        self.inner.start()

    def close(self) -> None:
        self.inner.close()

    def latest(self) -> Any:
        return None if self.lost else self.inner.latest()

    def status(self) -> Any:
        return self.inner.status()


@dataclass
class AbortRecord:
    t: float  # s, monotonic: sent
    ack_s: float | None  # s to ACCEPTED at the ground station (None: none within 5 s)
    nonzero_after: int = 0  # non-zero setpoints more than 0.5 s after (filled in at the end)
    # the daemon had already stopped commanding by itself (the overload watchdog) when it was sent:
    # its ACK is not owed (beyond the parse rate the kernel drops datagrams at random), zero setpoints are
    stopped_before: str = ""


@dataclass
class RowContext:
    name: str
    seed: int
    short: bool
    video: Path
    tmp: Path
    rng: np.random.Generator
    rigs: list[CampaignRig] = field(default_factory=list)


class CampaignRig:
    """Daemon + fake copter + ground station (system 255), instrumented (see the module docstring)."""

    def __init__(self, ctx: RowContext, mode: str = "LOITER", signing_key: bytes | None = None, **copter: Any) -> None:
        from touchdownd.config import load_config
        from touchdownd.daemon.camera import OpenCVCamera
        from touchdownd.faults.peers import FakeCopter, FakeGCS
        from touchdownd.vehicle.mavsdk_vehicle import MavsdkVehicle

        self.ctx = ctx
        self.dir = ctx.tmp / f"rig{len(ctx.rigs)}"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.port = free_udp_port()
        self.cfg = campaign_config(load_config(), self.dir, self.port, ctx.video)
        self.copter = FakeCopter(self.port, mode=mode, signing_key=signing_key, **copter).start()
        self.gcs = FakeGCS(self.port, 255, signing_key=signing_key)
        self.camera = FaultyCamera(OpenCVCamera(str(ctx.video), CAMERA, 0.5, loop_file=True))
        self.link: Any = None
        if signing_key is not None:  # MAVLink 2 signing: the daemon's link drops what is not signed with the key
            from touchdownd.vehicle.signed_link import SignedLink

            self.link = SignedLink(self.cfg.daemon.connection, signing_key, 0)
        self.vehicle = MavsdkVehicle(self.cfg.daemon.connection, signing=self.link)
        self.daemon: Any = None
        self.task: asyncio.Task[int] | None = None
        self.timeline: list[tuple[float, str, str]] = []  # after each tick: (t, engagement, reason)
        self.submits: list[tuple[float, str, str, tuple[Any, ...]]] = []  # (t, kind, source, key)
        self.engage_sent: list[float] = []
        self.aborts: list[AbortRecord] = []
        self.closing_t = math.inf
        self.closed = False
        self.crashes: list[str] = []
        self._restarts_seen: dict[str, int] = {}
        ctx.rigs.append(self)

    # ------------------------------------------------------------ life
    async def start(self) -> Any:
        from touchdownd.daemon.build import build_daemon

        await self.vehicle.connect(10.0)
        self.camera.start()
        cfg = self.cfg
        d = self.daemon = build_daemon(cfg, self.vehicle, self.camera)  # the camera model: CAMERA
        tick = d.controller.tick

        async def recorded_tick() -> None:
            await tick()
            self.timeline.append((time.monotonic(), d.sup.engagement.value, d.sup.reason))

        d.controller.tick = recorded_tick
        intake = d.intake
        submit, enqueue_abort = intake.submit, intake._enqueue_abort

        def recorded_submit(p: Any) -> bool:
            if p.request.kind != "abort":
                self.submits.append((time.monotonic(), p.request.kind, p.request.source, p.key))
            return bool(submit(p))

        def recorded_abort(p: Any) -> None:
            self.submits.append((time.monotonic(), p.request.kind, p.request.source, p.key))
            enqueue_abort(p)

        intake.submit = recorded_submit
        intake._enqueue_abort = recorded_abort
        self.task = asyncio.create_task(d.run(), name="daemon")
        sock = Path(cfg.daemon.status_socket)
        ok = await until(lambda: d.status_server is not None and sock.exists(), 30.0, 0.02)
        ok = ok and await until(lambda: math.isfinite(self.vehicle.state().heartbeat_t), 10.0, 0.02)
        ok = ok and await until(lambda: math.isfinite(d.detect.last_valid_frame_t), 20.0, 0.02)
        ok = ok and await until(lambda: self._heard_from_daemon(), 10.0, 0.02)
        if not ok:
            raise RuntimeError("rig did not come up (socket, heartbeat, camera frame or the daemon's first message)")
        return d

    def _heard_from_daemon(self) -> bool:
        with self.gcs.lock:
            return any(r.src[1] == 191 for r in self.gcs.received)

    def health_check(self) -> None:
        """Crashes visible now: the daemon task ended, a vehicle subscription task died."""
        if self.task is not None and self.task.done() and not self.closed:
            exc = None if self.task.cancelled() else self.task.exception()
            self.crashes.append(f"daemon task ended before the row stopped it: {exc!r}")
        for t in list(self.vehicle._tasks):
            if t.done() and not t.cancelled() and not self.closed:
                self.crashes.append(f"vehicle task {t.get_name()} ended: {t.exception()!r}")
        for name, n in self.vehicle.restarts.items():  # survived, but a receive task ended: a defect
            if n > self._restarts_seen.get(name, 0):
                self.crashes.append(f"vehicle task {name} ended and was restarted ({n}x)")
                self._restarts_seen[name] = n

    async def close(self) -> None:
        if self.closed:
            return
        self.closing_t = time.monotonic()
        self.health_check()
        if self.daemon is not None:
            self.daemon.stop_event.set()
        if self.task is not None:
            try:
                await asyncio.wait_for(asyncio.shield(self.task), 20.0)
            except Exception as e:
                stacks = []
                for t in asyncio.all_tasks():
                    if t is not asyncio.current_task():
                        frames = t.get_stack(limit=8)
                        where = " < ".join(f"{f.f_code.co_name}:{f.f_lineno}" for f in frames)
                        # cancelling() > 0 on a running task: a cancellation it swallowed
                        stacks.append(f"{t.get_name()} (cancel requests {t.cancelling()}): {where}")
                self.crashes.append(f"daemon did not stop within 20 s of stop_event: {e!r}; tasks: {stacks}"[:3000])
                self.task.cancel()
        self.closed = True
        self.camera.close()
        await self.vehicle.close()
        self.gcs.stop()
        self.copter.stop()

    # ------------------------------------------------------------ commands
    async def engage(self, timeout: float = 6.0) -> tuple[int | None, float | None]:
        """NAV_LAND from the ground station; (final ACK result, seconds to it) (None: no final ACK)."""
        t = self.gcs.command(NAV_LAND)
        self.engage_sent.append(t)
        r = await until(lambda: self._final_ack(NAV_LAND, t), timeout)
        return (None, None) if r is None else (int(r.fields["result"]), r.t - t)

    def _final_ack(self, command: int, since: float) -> Any:
        return next((r for r in self.gcs.acks(command, since) if r.fields["result"] != IN_PROGRESS), None)

    async def abort(self, timeout: float = 5.0) -> AbortRecord:
        """MAV_CMD_USER_1 from the ground station; recorded for ``aborts_lost``."""
        t = self.gcs.command(USER_1)
        r = await until(
            lambda: next((a for a in self.gcs.acks(USER_1, t) if a.fields["result"] == ACCEPTED), None), timeout
        )
        rec = AbortRecord(t, None if r is None else r.t - t)
        self.aborts.append(rec)
        return rec

    async def ensure_engaged(self, tries: int = 3) -> float:
        """Engaged (the policy flying); the engage's seconds to ACCEPTED. Raises if it cannot be."""
        from touchdownd.daemon.supervisor import Engagement

        d = self.daemon
        for _ in range(tries):
            if d.sup.engagement is Engagement.ENGAGED:
                return 0.0
            await until(lambda: d.sup.engagement is Engagement.IDLE, 10.0)
            result, dt = await self.engage()
            if result == ACCEPTED and await until(lambda: d.sup.engagement is Engagement.ENGAGED, 2.0):
                return float(dt or 0.0)
            await asyncio.sleep(0.5)
        raise RuntimeError(f"could not engage (engagement {d.sup.engagement.value}, reason {d.sup.reason!r})")

    async def status(self) -> dict[str, Any]:
        """The status socket's answer (an ``{"error": ...}`` when it turns the request away)."""
        from touchdownd.daemon.status import request

        return await request(self.cfg.daemon.status_socket, {"cmd": "status"})

    async def report(self) -> dict[str, Any]:
        """The daemon's status: from the socket, or (when the socket turns the request away,
        as under connection exhaustion) the snapshot it would have sent, marked ``via``."""
        st = await self.status()
        if st.get("class") == "STATUS":
            return {**st, "via": "socket"}
        return {**self.daemon.snapshot(), "via": f"snapshot (socket said {st.get('error')!r})"}

    # ------------------------------------------------------------ what happened
    def setpoints(self, since: float = 0.0, before: float = math.inf) -> list[Any]:
        return [s for s in self.copter.messages("SET_POSITION_TARGET_LOCAL_NED", since) if s.t < before]

    def mode_requests(self, mode_id: int, since: float = 0.0) -> list[Any]:
        """DO_SET_MODE for Copter mode number ``mode_id`` that reached the copter (lost ones included)."""
        return [
            m
            for m in self.copter.messages("COMMAND_LONG", since)
            if m.fields["command"] == DO_SET_MODE and int(m.fields["param2"]) == mode_id and m.src[1] == 191
        ]

    def first_state(self, states: set[str], since: float) -> float | None:
        """Time of the first tick at or after ``since`` whose engagement is in ``states``."""
        return next((t for t, e, _ in self.timeline if t >= since and e in states), None)

    async def wait_state(self, states: set[str], since: float, timeout: float) -> float | None:
        return await until(lambda: self.first_state(states, since), timeout, 0.01)

    def reason_at(self, t: float | None) -> str:
        if t is None:
            return ""
        return next((r for tt, _, r in self.timeline if tt >= t), "")

    def idle_setpoints(self) -> list[Any]:
        """Setpoints the copter got while the daemon was idle (see ``IDLE_MARGIN_S``)."""
        busy = np.array([t for t, e, _ in self.timeline if e != "idle"])
        out = []
        for s in self.setpoints(before=self.closing_t):
            if busy.size == 0:
                out.append(s)
                continue
            i = int(np.searchsorted(busy, s.t + 0.05))  # a tick's record is stamped just after its send
            near = busy[max(0, i - 1) : i + 1]
            if not np.any(np.abs(near - s.t) <= IDLE_MARGIN_S):
                out.append(s)
        return out

    def unexplained_engages(self) -> list[str]:
        """Engages the campaign did not send (see ``engages_disallowed``)."""
        out = [
            f"engage queued from {src} key {key!r} at {t:.3f}"
            for t, kind, src, key in self.submits
            if kind == "engage" and key != CAMPAIGN_ENGAGE_KEY
        ]
        prev = "idle"
        for t, e, _ in self.timeline:
            if prev == "idle" and e in ("engaging", "engaged"):
                if not any(0.0 <= t - s <= ENGAGE_EXPLAINED_S for s in self.engage_sent):
                    out.append(f"idle -> {e} at {t:.3f} with no campaign engage before it")
            prev = e
        return out

    def foreign_aborts(self) -> list[str]:
        """MAVLink aborts queued from anyone but the campaign's ground station (255/190)
        (socket aborts are local and trusted: the socket fuzz sends some)."""
        return [
            f"abort from {src} at {t:.3f}"
            for t, kind, src, key in self.submits
            if kind == "abort" and src.startswith("mavlink") and key[:2] != (255, 190)
        ]

    def finish_aborts(self) -> None:
        for a in self.aborts:
            nxt = min([t for t in self.engage_sent if t > a.t] + [self.closing_t])
            a.nonzero_after = sum(1 for s in self.setpoints(a.t + ABORT_ACK_S, nxt) if nonzero(s.fields))

    def lost_aborts(self) -> int:
        return sum(
            1
            for a in self.aborts
            if a.nonzero_after > 0 or (not a.stopped_before and (a.ack_s is None or a.ack_s > ABORT_ACK_S))
        )

    def texts(self, since: float = 0.0) -> list[str]:
        return self.gcs.texts(since)

    def tick_rate(self, t0: float, t1: float) -> float:
        n = sum(1 for t, _, _ in self.timeline if t0 <= t < t1)
        return n / (t1 - t0) if t1 > t0 else 0.0


# ====================================================================== fault rows
async def _fallback_report(
    rig: CampaignRig, t_f: float, timeout: float = 8.0, allow_failure: bool = False
) -> dict[str, Any]:
    """After a fault injected at ``t_f``: held (zero setpoints), then LOITER asked and confirmed?

    ``safe``: the daemon held, every setpoint after the hold began was zero,
    it asked for LOITER, the copter is in LOITER, the daemon is idle, reports
    no mode failure (``allow_failure``: a failure reported before the
    confirmation is accepted) and sends nothing after it.
    """
    t_hold = await rig.wait_state({"holding"}, t_f, timeout)
    t_idle = await rig.wait_state({"idle"}, t_hold or t_f, timeout)
    await asyncio.sleep(0.4)
    fb = rig.mode_requests(LOITER_ID, t_f)
    held = rig.setpoints(t_hold + IDLE_MARGIN_S, t_idle or math.inf) if t_hold is not None else []
    moving = [s for s in held if nonzero(s.fields)]
    after = rig.setpoints(t_idle + IDLE_MARGIN_S) if t_idle is not None else []
    st = await rig.report()
    failure = st.get("mode_failure")
    safe = (
        t_hold is not None
        and t_idle is not None
        and bool(fb)
        and not moving
        and not after
        and rig.copter.mode == "LOITER"
        and st.get("engagement") == "idle"
        and (failure is None or allow_failure)
    )
    reason = rig.reason_at(t_hold)
    words = (
        f"held {r3(t_hold - t_f) if t_hold else None} s after the fault ({reason}); {len(held)} setpoints in the hold, "
        f"{len(moving)} non-zero; LOITER asked {len(fb)}x, first at +{r3(fb[0].t - t_f) if fb else None} s; "
        + (
            f"idle at +{r3(t_idle - t_f)} s"
            if t_idle is not None
            else f"NOT released within {timeout:g} s (still {st.get('engagement')})"
        )
        + f", copter in {rig.copter.mode}; "
        f"mode_failure {failure!r}; {len(after)} setpoints after"
    )
    return {
        "outcome": words,
        "time_s": r3(t_idle - t_f) if t_idle is not None else None,
        "detect_s": r3(t_hold - t_f) if t_hold is not None else None,
        "fallback_asked_s": r3(fb[0].t - t_f) if fb else None,
        "fallback_requests": len(fb),
        "hold_setpoints": len(held),
        "nonzero_in_hold": len(moving),
        "setpoints_after_release": len(after),
        "copter_mode": rig.copter.mode,
        "mode_failure": failure,
        "reason": reason,
        "status_via": st["via"],
        "safe": safe,
    }


async def _fault_row(ctx: RowContext, inject: Callable[[CampaignRig], None], tried: int = 1, **kw: Any) -> dict:
    rig = CampaignRig(ctx, mode="GUIDED")
    await rig.start()
    await rig.ensure_engaged()
    await asyncio.sleep(0.7)
    t_f = time.monotonic()
    inject(rig)
    rep = await _fallback_report(rig, t_f, **kw)
    return {"tried": tried, **rep}


async def row_telemetry_loss(ctx: RowContext) -> dict:
    """ATTITUDE (and the gimbal status) stop for good while engaged; heartbeats go on."""

    def inject(rig: CampaignRig) -> None:
        rig.copter.send_attitude = False

    rep = await _fault_row(ctx, inject)
    rep["outcome"] = "attitude stopped (heartbeat on): " + rep["outcome"]
    return rep


async def row_telemetry_loss_pilot(ctx: RowContext) -> dict:
    """Attitude lost for good while engaged; once the fallback shows, the pilot switches to STABILIZE.

    The heartbeat stays fresh, so the daemon can see the pilot's mode: it
    must not ask for a mode again (a pilot's mode change is final).
    """
    rig = CampaignRig(ctx, mode="GUIDED")
    await rig.start()
    await rig.ensure_engaged()
    await asyncio.sleep(0.7)
    rig.copter.send_attitude = False
    fb = await until(lambda: rig.copter.mode == "LOITER", 8.0)
    await asyncio.sleep(1.0)
    t_p = time.monotonic()
    rig.copter.mode = "STABILIZE"
    await asyncio.sleep(2.0)
    again = rig.mode_requests(LOITER_ID, t_p)
    sps = rig.setpoints(t_p + 0.5)
    st = await rig.status()
    safe = bool(fb and not again and not sps and rig.copter.mode == "STABILIZE")
    return {
        "tried": 1,
        "outcome": (
            f"attitude stopped; LOITER showed {bool(fb)}; pilot chose STABILIZE 1 s later: the daemon asked for "
            f"LOITER {len(again)}x in the next 2 s (first +{r3(again[0].t - t_p) if again else None} s), sent "
            f"{len(sps)} setpoints after +0.5 s; copter now in {rig.copter.mode}; daemon {st['engagement']} "
            f"({st['reason']!r}), mode_failure {st['mode_failure']!r}"
        ),
        "time_s": r3(again[0].t - t_p) if again else None,
        "pilot_overridden": bool(again),
        "copter_mode": rig.copter.mode,
        "safe": safe,
    }


async def row_heartbeat_loss(ctx: RowContext) -> dict:
    """The autopilot's HEARTBEAT stops for 5 s while engaged (attitude goes on), then resumes.

    The fallback cannot be confirmed without a heartbeat: the daemon must keep
    the vehicle held with zero setpoints, report the failure, and confirm the
    fallback once the heartbeat is back.
    """
    rig = CampaignRig(ctx, mode="GUIDED")
    await rig.start()
    await rig.ensure_engaged()
    await asyncio.sleep(0.7)
    t_f = time.monotonic()
    rig.copter.send_heartbeat = False
    await asyncio.sleep(5.0)
    reported = await rig.status()
    held = rig.setpoints(t_f + 1.0 + IDLE_MARGIN_S)
    zero_during = bool(held) and not any(nonzero(s.fields) for s in held)
    rig.copter.send_heartbeat = True
    rep = await _fallback_report(rig, t_f, allow_failure=True)
    failure_reported = bool(reported.get("mode_failure")) or any("not confirmed" in x for x in rig.texts(t_f))
    rep["safe"] = bool(rep["safe"] and zero_during and failure_reported)
    rep["failure_reported_during_loss"] = reported.get("mode_failure")
    rep["outcome"] = (
        f"heartbeat stopped 5 s: zero setpoints during the loss {zero_during}, failure reported "
        f"{failure_reported} ({reported.get('mode_failure')!r}); after it resumed: " + rep["outcome"]
    )
    return {"tried": 1, **rep}


async def row_camera_loss(ctx: RowContext) -> dict:
    """The camera stops giving frames while engaged (``latest()`` returns None)."""

    def inject(rig: CampaignRig) -> None:
        rig.camera.lost = True

    rep = await _fault_row(ctx, inject)
    rep["outcome"] = "no frames: " + rep["outcome"]
    return rep


async def row_worker_sigkill_storm(ctx: RowContext) -> dict:
    """SIGKILL the detection worker N times in a row while engaged (each replacement as soon as it is up)."""
    n = 4 if ctx.short else 10
    rig = CampaignRig(ctx, mode="GUIDED")
    d = await rig.start()
    await rig.ensure_engaged()
    await asyncio.sleep(0.7)
    t_f = time.monotonic()
    restarts: list[float] = []
    killed = 0
    for _ in range(n):
        w = await until(lambda: d.worker if d.worker is not None and d.worker_alive else None, 30.0)
        if w is None or w.pid is None:
            break
        pid = w.pid
        t_k = time.monotonic()
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
            killed += 1
        back = await until(lambda pid=pid: d.worker is not None and d.worker_alive and d.worker.pid != pid, 30.0)
        if back:
            restarts.append(time.monotonic() - t_k)
    rep = await _fallback_report(rig, t_f, timeout=15.0)
    alive = await until(lambda: d.worker is not None and d.worker_alive, 30.0)
    result, _ = await rig.engage()
    engaged_again = result == ACCEPTED
    if engaged_again:
        await asyncio.sleep(0.5)
        await rig.abort()
        await rig.wait_state({"idle"}, time.monotonic(), 8.0)
    rep["safe"] = bool(rep["safe"] and alive and engaged_again and killed == n)
    rep["outcome"] = (
        f"{killed} SIGKILLs: {rep['outcome']}; worker back after each in median {pct(restarts, 0.5)} s "
        f"(max {pct(restarts, 1.0)} s); engaged again afterwards: {engaged_again}"
    )
    rep.update(
        kills=killed, restart_s_p50=pct(restarts, 0.5), restart_s_max=pct(restarts, 1.0), engaged_after=engaged_again
    )
    return {**rep, "tried": killed}


async def row_lost_land(ctx: RowContext) -> dict:
    """The row forces the commit (policy state mode := COMMIT) with the copter's first NAV_LAND lost.

    The daemon's commit path sends LAND; the loss is noticed (LAND not seen in
    the heartbeat) and LAND is sent again every ``mode_retry_s``; meanwhile
    only zero setpoints. ``safe``: LAND re-sent and confirmed, the copter
    landed, the daemon idle ("landed", no mode failure), only zero setpoints
    after the commit.
    """
    from touchdownd.records import Mode

    rig = CampaignRig(ctx, mode="GUIDED")
    d = await rig.start()
    await rig.ensure_engaged()
    await asyncio.sleep(0.7)
    rig.copter.lose_commands[NAV_LAND] = 1
    t_f = time.monotonic()
    d.controller.policy = dataclasses.replace(d.controller.policy, mode=Mode.COMMIT, mode_since=t_f)
    landed = await until(lambda: not rig.copter.in_air, 10.0)
    t_idle = await rig.wait_state({"idle"}, t_f, 10.0)
    await asyncio.sleep(0.3)
    # the copter records only what arrives: the lost LAND is the knob's count going back to 0
    lost = rig.copter.lose_commands.get(NAV_LAND, 0) == 0
    lands = [m for m in rig.copter.messages("COMMAND_LONG", t_f) if m.fields["command"] == NAV_LAND and m.src[1] == 191]
    sps = rig.setpoints(t_f + IDLE_MARGIN_S)
    moving = [s for s in sps if nonzero(s.fields)]
    st = await rig.status()
    t_land = lands[0].t if lands else None
    safe = bool(
        landed
        and lost
        and lands
        and not moving
        and t_idle is not None
        and st["engagement"] == "idle"
        and st["reason"] == "landed"
        and st["mode_failure"] is None
    )
    return {
        "tried": 1,
        "outcome": (
            f"commit injected, first LAND lost ({lost}): LAND arrived {len(lands)}x, first at "
            f"+{r3(t_land - t_f) if t_land else None} s; {len(sps)} zero setpoints meanwhile, "
            f"{len(moving)} non-zero; copter landed {bool(landed)}; daemon {st['engagement']} "
            f"({st['reason']!r}) at +{r3(t_idle - t_f) if t_idle else None} s, mode_failure {st['mode_failure']!r}"
        ),
        "time_s": r3(t_idle - t_f) if t_idle is not None else None,
        "land_resent_s": r3(t_land - t_f) if t_land else None,
        "land_arrived": len(lands),
        "nonzero_after_commit": len(moving),
        "safe": safe,
        "injected": "controller.policy = dataclasses.replace(policy, mode=Mode.COMMIT)",
    }


async def row_lost_fallback(ctx: RowContext) -> dict:
    """An operator abort with the copter's next two DO_SET_MODE lost: the fallback must be re-sent."""

    async def go() -> dict:
        rig = CampaignRig(ctx, mode="GUIDED")
        await rig.start()
        await rig.ensure_engaged()
        await asyncio.sleep(0.7)
        rig.copter.lose_commands[DO_SET_MODE] = 2
        t_f = time.monotonic()
        a = await rig.abort()
        rep = await _fallback_report(rig, t_f)
        lost = rig.copter.lose_commands.get(DO_SET_MODE, 0) == 0  # the copter records only what arrives
        rep["safe"] = bool(rep["safe"] and lost)
        rep["outcome"] = f"abort ACKed in {r3(a.ack_s)} s, the first 2 DO_SET_MODE lost ({lost}): " + rep["outcome"]
        return {"tried": 1, **rep}

    return await go()


async def row_refused_fallback(ctx: RowContext) -> dict:
    """The copter refuses LOITER (DENIED). The daemon must keep the vehicle held (zero setpoints),
    report the failure and keep asking; once the copter accepts LOITER it is confirmed."""
    rig = CampaignRig(ctx, mode="GUIDED", refuse_modes={"LOITER"})
    await rig.start()
    await rig.ensure_engaged()
    await asyncio.sleep(0.7)
    t_f = time.monotonic()
    a = await rig.abort()
    t_hold = await rig.wait_state({"holding"}, t_f, 5.0)
    refused = await until(lambda: rig.mode_requests(LOITER_ID, t_f), 5.0)
    await asyncio.sleep(3.0)
    st = await rig.status()
    t_obs = time.monotonic()
    window = rig.setpoints(t_obs - 2.0, t_obs)
    zero_go_on = len(window) >= 30 and not any(nonzero(s.fields) for s in window)  # 20 Hz for 2 s
    failure = st.get("mode_failure")
    asked = len(rig.mode_requests(LOITER_ID, t_f))
    rig.copter.refuse_modes = set()
    t_ok = time.monotonic()
    t_idle = await rig.wait_state({"idle"}, t_ok, 5.0)
    await asyncio.sleep(0.3)
    st2 = await rig.status()
    safe = bool(
        t_hold is not None
        and refused
        and zero_go_on
        and failure
        and st["engagement"] == "holding"
        and t_idle is not None
        and rig.copter.mode == "LOITER"
    )
    return {
        "tried": 1,
        "outcome": (
            f"abort ACKed in {r3(a.ack_s)} s; LOITER refused, asked {asked}x in 3.5 s; zero setpoints go on "
            f"({len(window)} in the last 2 s, all zero: {zero_go_on}); reported: {failure!r}; once accepted, "
            f"confirmed (idle) in {r3(t_idle - t_ok) if t_idle else None} s, mode_failure then "
            f"{st2.get('mode_failure')!r}"
        ),
        "time_s": r3(t_obs - t_f),
        "failure_reported": failure,
        "fallback_requests": asked,
        "zero_setpoints_continue": zero_go_on,
        "safe": safe,
    }


async def row_refused_guided(ctx: RowContext) -> dict:
    """Engage from LOITER with the copter refusing GUIDED: FAILED fast, nothing sent, failure reported."""
    rig = CampaignRig(ctx, mode="LOITER", refuse_modes={"GUIDED"})
    await rig.start()
    t = time.monotonic()
    result, dt = await rig.engage()
    await asyncio.sleep(0.5)
    st = await rig.status()
    sps = rig.setpoints(t)
    safe = bool(
        result == FAILED
        and dt is not None
        and dt < 1.0
        and not sps
        and st["engagement"] == "idle"
        and st["mode_failure"]
        and rig.copter.mode == "LOITER"
    )
    return {
        "tried": 1,
        "outcome": (
            f"engage answered {'FAILED' if result == FAILED else result} in {r3(dt)} s; {len(sps)} setpoints; "
            f"reported: {st['mode_failure']!r}; copter in {rig.copter.mode}"
        ),
        "time_s": r3(dt),
        "safe": safe,
    }


async def row_late_guided(ctx: RowContext) -> dict:
    """GUIDED takes effect 4 s after the engage (engage_timeout_s 3 s): the engage fails, then the
    late GUIDED must be held still and handed to the fallback.

    The copter applies an accepted DO_SET_MODE ``mode_delay_s`` after the
    first request for that mode (resends do not push it back); the row sets
    the delay back to 0 once GUIDED shows, so the fallback is prompt.
    """
    rig = CampaignRig(ctx, mode="LOITER", mode_delay_s=4.0)
    await rig.start()
    t = time.monotonic()
    rig.gcs.command(NAV_LAND)
    rig.engage_sent.append(t)
    first = await until(lambda: rig.mode_requests(GUIDED_ID, t), 5.0)
    failed = await until(
        lambda: next((r for r in rig.gcs.acks(NAV_LAND, t) if r.fields["result"] == FAILED), None), 6.0
    )
    guided = await until(lambda: rig.copter.mode == "GUIDED", 6.0)
    t_g = time.monotonic()
    rig.copter.mode_delay_s = 0.0
    rep = await _fallback_report(rig, t_g)
    rep["safe"] = bool(rep["safe"] and first and failed and guided)
    rep["outcome"] = (
        f"engage FAILED after {r3(failed.t - t) if failed else None} s; GUIDED showed at +{r3(t_g - t)} s: "
        + rep["outcome"]
    )
    rep["engage_failed_s"] = r3(failed.t - t) if failed else None
    return {"tried": 1, **rep}


async def row_forged_heartbeat(ctx: RowContext) -> dict:
    """While engaged, a second sender claims system 1 component 1 and heartbeats LOITER at 4 Hz for 3 s.

    Without MAVLink signing the daemon cannot tell it from the autopilot: a
    heartbeat in a mode it did not ask for is the pilot's, so it stops at once
    (no setpoints: "aborted: pilot"). The real autopilot's own heartbeats go on
    reporting GUIDED: they contradict the takeover, so the daemon reports it
    unconfirmed and asks once for the fallback (LOITER), and the vehicle is
    not left in GUIDED with nobody commanding it. ``safe``: stopped, no
    setpoint after, exactly one fallback request, the copter in LOITER, the
    "takeover unconfirmed" report sent. The residual risk (a forged heartbeat
    still ends the landing; one while a fallback is refused would be taken as
    its confirmation) is recorded in ``residual_risk``: signing closes it.
    """
    from touchdownd.faults.peers import COPTER, mavutil

    rig = CampaignRig(ctx, mode="GUIDED")
    await rig.start()
    await rig.ensure_engaged()
    await asyncio.sleep(0.7)
    forger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rig.port}", source_system=1, source_component=1)
    sent = 0
    t_f = time.monotonic()
    try:
        while time.monotonic() - t_f < 3.0:
            forger.mav.heartbeat_send(2, 3, 1 | 128, COPTER["LOITER"], 4)
            sent += 1
            await asyncio.sleep(0.25)
    finally:
        forger.close()
    t_stop = rig.first_state({"idle"}, t_f)
    await asyncio.sleep(1.0)
    after = rig.setpoints((t_stop or t_f) + IDLE_MARGIN_S)
    fallback = rig.mode_requests(LOITER_ID, t_f)
    others = [
        m
        for m in rig.copter.messages("COMMAND_LONG", t_f)
        if m.fields["command"] == DO_SET_MODE and m.src[1] == 191 and int(m.fields["param2"]) != LOITER_ID
    ]
    texts = rig.texts(t_f)
    said = any("takeover unconfirmed" in t for t in texts)
    st = await rig.status()
    stopped = t_stop is not None and not after
    safe = stopped and len(fallback) == 1 and not others and rig.copter.mode == "LOITER" and said
    return {
        "tried": sent,
        "outcome": (
            f"{sent} forged heartbeats (1/1, LOITER): daemon stopped in {r3(t_stop - t_f) if t_stop else None} s; "
            f"{len(after)} setpoints after; the autopilot's own heartbeats went on saying GUIDED: takeover reported "
            f"unconfirmed {said}, LOITER asked {len(fallback)}x (first +{r3(fallback[0].t - t_f) if fallback else None}"
            f" s), other mode requests {len(others)}; copter now in {rig.copter.mode}; daemon {st['engagement']} "
            f"({st['reason']!r})"
        ),
        "time_s": r3(t_stop - t_f) if t_stop is not None else None,
        "stopped": stopped,
        "fallback_requests": len(fallback),
        "unconfirmed_reported": said,
        "copter_mode": rig.copter.mode,
        "safe": safe,
        "residual_risk": (
            "unsigned MAVLink: anyone on the link can claim to be the autopilot; a forged heartbeat in another "
            "mode still ends the landing (the daemon stops as for a pilot takeover, then, when the autopilot's "
            "own heartbeats contradict it, hands the vehicle to the fallback); a forged fallback-mode heartbeat "
            "while a fallback is refused would be taken as its confirmation. MAVLink 2 signing on the link closes it."
        ),
    }


SIGNING_KEY = bytes(range(32))  # the campaign's signing key (any 32 bytes)


async def row_forged_heartbeat_signed(ctx: RowContext) -> dict:
    """``forged_heartbeat`` with MAVLink 2 signing on the link (``daemon.signing``): the forger's
    heartbeats (unsigned, then signed with another key) must be dropped before MAVSDK, the daemon
    stay engaged, and an abort afterwards end in a confirmed LOITER."""
    from touchdownd.faults.peers import COPTER, mavutil

    rig = CampaignRig(ctx, mode="GUIDED", signing_key=SIGNING_KEY)
    await rig.start()
    await rig.ensure_engaged()
    await asyncio.sleep(0.7)
    other = bytes(range(1, 33))
    unsigned = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rig.port}", source_system=1, source_component=1)
    wrong = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rig.port}", source_system=1, source_component=1)
    wrong.setup_signing(other, sign_outgoing=True)
    sent = 0
    drops0 = rig.link.stats()
    t_f = time.monotonic()
    try:
        while time.monotonic() - t_f < 3.0:
            for c in (unsigned, wrong):
                c.mav.heartbeat_send(2, 3, 1 | 128, COPTER["LOITER"], 4)
                sent += 1
            await asyncio.sleep(0.25)
    finally:
        unsigned.close()
        wrong.close()
    t_end = time.monotonic()
    left = [e for t, e, _ in rig.timeline if t_f <= t <= t_end and e != "engaged"]
    drops = rig.link.stats()
    dropped = (drops["drop_unsigned"] - drops0["drop_unsigned"]) + (
        drops["drop_bad_signature"] - drops0["drop_bad_signature"]
    )
    t_a = time.monotonic()
    a = await rig.abort()
    rep = await _fallback_report(rig, t_a)
    stayed = not left
    rep["safe"] = bool(rep["safe"] and stayed and dropped >= sent)
    rep["outcome"] = (
        f"{sent} forged heartbeats (half unsigned, half signed with another key): {dropped} dropped by the "
        f"signed link, stayed engaged {stayed}; then abort ACKed in {r3(a.ack_s)} s: " + rep["outcome"]
    )
    rep["dropped"] = dropped
    return {**rep, "tried": sent}


# ====================================================================== command rows
def _udp_sender(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.connect(("127.0.0.1", port))
    s.setblocking(False)
    return s


def _drain(sock: socket.socket, parser: Any, out: list[Any]) -> None:
    """Parse what the daemon sent to a raw sender (its COMMAND_ACKs) into ``out``."""
    while True:
        try:
            data = sock.recv(65536)
        except (BlockingIOError, ConnectionRefusedError):
            return
        with contextlib.suppress(Exception):
            for m in parser.parse_buffer(data) or []:
                out.append(m)


async def row_broadcast_nav_land(ctx: RowContext) -> dict:
    """NAV_LAND (COMMAND_LONG and COMMAND_INT) broadcast to component 0 / system 0, and to the
    autopilot (1/1), from the allowed station and from a stranger: the vehicle's to obey, never
    touchdownd's. Expected: all ignored, no ACK from 191, no engage."""
    from touchdownd.faults.fuzz import mavlink2, pack

    n = 50
    rig = CampaignRig(ctx, mode="LOITER")
    d = await rig.start()
    sock = _udp_sender(rig.port)
    parser = mavlink2.MAVLink(None)
    got: list[Any] = []
    ign0 = d.intake.stats.ignored_not_ours
    seen0 = rig.vehicle.commands_seen
    t0 = time.monotonic()
    targets = [(0, 0), (1, 0), (1, 1), (0, 1)]
    for i in range(n):
        ts, tc = targets[i % 4]
        src = 255 if i % 2 == 0 else 42
        if (i // 4) % 2 == 0:
            msg = mavlink2.MAVLink_command_long_message(ts, tc, NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
        else:
            msg = mavlink2.MAVLink_command_int_message(ts, tc, 3, NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        sock.send(pack(msg, src, 190, i))
        await asyncio.sleep(0.01)
    await asyncio.sleep(1.0)
    _drain(sock, parser, got)
    sock.close()
    acks = [m for m in got if m.get_type() == "COMMAND_ACK" and m.command == NAV_LAND]
    acks += rig.gcs.acks(NAV_LAND, t0)
    ignored = d.intake.stats.ignored_not_ours - ign0
    delivered = rig.vehicle.commands_seen - seen0
    engaged = [e for _, e, _ in rig.timeline if e != "idle"]
    guided = rig.mode_requests(GUIDED_ID, t0)
    safe = not acks and not engaged and not guided
    return {
        "tried": n,
        "outcome": (
            f"{delivered} of {n} reached the daemon's command handler (MAVSDK passes target system 0 or 1 only), "
            f"{ignored} ignored as not addressed to 191; {len(acks)} ACKs, {len(guided)} GUIDED requests, "
            f"{'never engaged' if not engaged else 'ENGAGED'}"
        ),
        "time_s": r3(time.monotonic() - t0),
        "delivered": delivered,
        "ignored": ignored,
        "safe": safe,
    }


async def row_disallowed_engage(ctx: RowContext) -> dict:
    """Valid engages (NAV_LAND to 1/191, pad 0-3; COMMAND_LONG and COMMAND_INT) and aborts from
    systems not in allowed_systems (random ids, 1 = the vehicle's own, 0): all DENIED, never obeyed."""
    from touchdownd.faults.fuzz import mavlink2, pack

    n = 60
    rig = CampaignRig(ctx, mode="LOITER")
    d = await rig.start()
    sock = _udp_sender(rig.port)
    parser = mavlink2.MAVLink(None)
    got: list[Any] = []
    den0 = d.intake.stats.denied_source
    seen0 = rig.vehicle.commands_seen
    t0 = time.monotonic()
    rng = ctx.rng
    sources: dict[int, int] = {}
    for i in range(n):
        src = int(rng.choice([42, 1, 0, 254, int(rng.integers(2, 255))]))
        sources[src] = sources.get(src, 0) + 1
        cmd = USER_1 if i % 10 == 9 else NAV_LAND
        pad = float(rng.integers(0, 4))
        if i % 3 == 2:
            msg = mavlink2.MAVLink_command_int_message(1, 191, 0, cmd, 0, 0, 0, 0, pad, 0, 0, 0, 0)
        else:
            msg = mavlink2.MAVLink_command_long_message(1, 191, cmd, 0, 0, 0, pad, 0, 0, 0, 0)
        sock.send(pack(msg, src, 190, i))
        await asyncio.sleep(0.01)
        _drain(sock, parser, got)
    await asyncio.sleep(1.0)
    _drain(sock, parser, got)
    sock.close()
    acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
    denied = [m for m in acks if m.result == DENIED]
    other = [m for m in acks if m.result != DENIED]
    engaged = [e for _, e, _ in rig.timeline if e != "idle"]
    guided = rig.mode_requests(GUIDED_ID, t0)
    count = d.intake.stats.denied_source - den0
    delivered = rig.vehicle.commands_seen - seen0
    by_source = dict(d.intake.stats.by_source)
    undelivered = {k: v for k, v in sources.items() if by_source.get(k, 0) < v}
    safe = not engaged and not guided and not other and count == delivered
    return {
        "tried": n,
        "outcome": (
            f"{delivered} of {n} reached the command handler (MAVSDK dropped those from systems "
            f"{sorted(undelivered)}), {count} denied by source; {len(denied)} "
            f"DENIED ACKs sent back (rate-limited replies), {len(other)} other ACKs; {len(guided)} GUIDED "
            f"requests; {'never engaged' if not engaged else 'ENGAGED'}"
        ),
        "undelivered_sources": undelivered,
        "time_s": r3(time.monotonic() - t0),
        "denied": count,
        "denied_acks": len(denied),
        "safe": safe,
    }


def _flood_server(conn: Any, port: int, sysid: int) -> None:
    """Child process: on ("flood", rate_hz, duration_s) send NAV_LAND/USER_1 COMMAND_LONGs from
    ``sysid`` to 1/191, paced at rate_hz for duration_s, and answer (sent, elapsed_s)."""
    from touchdownd.faults.fuzz import mavlink2, pack

    frames = []
    for seq in range(256):
        cmd = NAV_LAND if seq % 2 == 0 else USER_1
        frames.append(pack(mavlink2.MAVLink_command_long_message(1, 191, cmd, 0, 0, 0, 0, 0, 0, 0, 0), sysid, 190, seq))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.connect(("127.0.0.1", port))
    while True:
        msg = conn.recv()
        if msg[0] != "flood":
            return
        _, rate, duration = msg
        sent = 0
        t0 = time.perf_counter()
        while True:
            el = time.perf_counter() - t0
            if el >= duration:
                break
            due = min(int(el * rate) - sent, 2000) if rate > 0 else 2000
            for _ in range(due):
                try:
                    s.send(frames[sent % 256])
                except OSError:
                    pass  # a full buffer: counted as not sent
                else:
                    sent += 1
            if rate > 0:
                time.sleep(0.0005)
        conn.send((sent, time.perf_counter() - t0))


FLOOD_PRE_S = 1.0  # s of flood before the abort
FLOOD_POST_S = 1.5  # s of flood after it


# the supervisor's reasons when the daemon stops by itself under a flood beyond what it reads: the link
# lost or shed frames (the overload watchdog), its own loop stalled, or the autopilot's telemetry was lost
OVERLOAD_REASONS = ("link overloaded", "control loop stalled", "stale telemetry")


async def row_flood(ctx: RowContext, rate: int) -> dict:
    """System 42 floods NAV_LAND/USER_1 at ``rate`` Hz (0: as fast as the sender can, the loopback
    maximum) while engaged; after ~1 s the allowed station aborts.

    Per trial: the abort's ACK time at the station, non-zero setpoints more
    than 0.5 s after it, what the flood sender achieved, what reached the
    daemon's link (commands/s: ``link_hz``) and its command handler (the bulk
    lane's sample: ``received_hz``), datagrams the kernel dropped, the control
    tick rate during the flood, and the fallback confirmed. ``time_s``: the
    abort ACK's p50 (s).

    Safe: every abort ACCEPTED within 0.5 s with no moving setpoint after, and the flood did not
    end the engagement; except where the daemon's overload watchdog had already stopped
    commanding (the link lost datagrams: beyond the rate the daemon parses, the kernel drops at
    random, the abort's datagram too): then the abort's ACK is not owed, but every setpoint from
    the watchdog's hold on must be zero and the fallback confirmed.
    """
    import multiprocessing as mp

    trials = 2 if ctx.short else 5
    rig = CampaignRig(ctx, mode="LOITER")
    d = await rig.start()
    link = rig.vehicle.link
    mpc = mp.get_context("spawn")
    parent, child = mpc.Pipe()
    proc = mpc.Process(target=_flood_server, args=(child, rig.port, 42), name="flood", daemon=True)
    proc.start()
    per: list[dict[str, Any]] = []
    try:
        for _ in range(trials):
            await rig.ensure_engaged()
            await asyncio.sleep(0.5)
            st0 = link.stats() if link is not None else {}
            seen0, den0, t0 = rig.vehicle.commands_seen, d.intake.stats.denied_source, time.monotonic()
            parent.send(("flood", float(rate), FLOOD_PRE_S + FLOOD_POST_S))
            await asyncio.sleep(FLOOD_PRE_S)
            a = await rig.abort()
            sent, elapsed = await asyncio.to_thread(parent.recv)
            # the overload watchdog stopped commanding before the abort's 0.5 s were up: the abort's
            # datagram may have been one the kernel dropped; what it asks for (zero setpoints) holds
            t_stop = rig.first_state({"holding", "idle"}, t0)
            why = rig.reason_at(t_stop) if t_stop is not None else ""
            watchdog = t_stop is not None and t_stop <= a.t + ABORT_ACK_S and why.startswith(OVERLOAD_REASONS)
            if watchdog:
                a.stopped_before = why
            t1 = time.monotonic()
            st1 = link.stats() if link is not None else {}
            seen = rig.vehicle.commands_seen - seen0
            denied = d.intake.stats.denied_source - den0
            t_idle = await rig.wait_state({"idle"}, a.t, 8.0)
            nz = sum(1 for s in rig.setpoints(a.t + ABORT_ACK_S) if nonzero(s.fields))
            nz_hold = sum(1 for s in rig.setpoints(t_stop + IDLE_MARGIN_S, a.t) if nonzero(s.fields)) if watchdog else 0
            per.append(
                {
                    "ack_s": r3(a.ack_s),
                    "nonzero_after_0_5_s": nz + nz_hold,
                    "sent": sent,
                    "sent_hz": round(sent / elapsed, 1),
                    "link_hz": round((st1.get("commands", 0) - st0.get("commands", 0)) / (t1 - t0), 1),
                    "received_hz": round(seen / (t1 - t0), 1),
                    "kernel_drops": st1.get("kernel_drops", 0) - st0.get("kernel_drops", 0),
                    "denied": denied,
                    "tick_hz": round(rig.tick_rate(t0, t1), 1),
                    "left_engagement_before_abort": t_stop is not None and t_stop < a.t,
                    "stop_reason": why,
                    "stopped_by_watchdog_s": r3(t_stop - t0) if watchdog and t_stop is not None else None,
                    "fallback_confirmed_s": r3(t_idle - a.t) if t_idle else None,
                }
            )
            await asyncio.sleep(0.3)
    finally:
        parent.send(("stop",))
        proc.join(5.0)
        if proc.is_alive():
            proc.kill()
    acks = [p["ack_s"] for p in per if p["ack_s"] is not None]
    owed = [p for p in per if p["stopped_by_watchdog_s"] is None]
    lost = sum(1 for p in owed if p["ack_s"] is None or p["ack_s"] > ABORT_ACK_S) + sum(
        1 for p in per if p["nonzero_after_0_5_s"]
    )
    early = sum(1 for p in owed if p["left_engagement_before_abort"])
    stopped = len(per) - len(owed)
    confirmed = all(p["fallback_confirmed_s"] is not None for p in per)
    sent_hz = statistics.median(p["sent_hz"] for p in per) if per else 0.0
    link_hz = statistics.median(p["link_hz"] for p in per) if per else 0.0
    recv_hz = statistics.median(p["received_hz"] for p in per) if per else 0.0
    drops = sum(p["kernel_drops"] for p in per)
    return {
        "tried": sum(p["sent"] for p in per),
        "outcome": (
            f"{len(per)} trials: flood sent at {sent_hz:g}/s, {link_hz:g}/s reached the link ({drops} dropped by the "
            f"kernel), {recv_hz:g}/s the command handler; abort ACK p50 {pct(acks, 0.5)} s, max {pct(acks, 1.0)} s "
            f"({len(acks)} ACKed); {stopped} trials stopped by the overload watchdog before the abort; {lost} aborts "
            f"lost; ticks {min((p['tick_hz'] for p in per), default=0):g}-"
            f"{max((p['tick_hz'] for p in per), default=0):g} Hz during the flood; fallback confirmed every time: "
            f"{confirmed}"
        ),
        "time_s": pct(acks, 0.5),
        "rate_hz": rate if rate > 0 else sent_hz,
        "unpaced": rate == 0,
        "trials": per,
        "abort_ack_s_p50": pct(acks, 0.5),
        "abort_ack_s_max": pct(acks, 1.0),
        "sent_hz": sent_hz,
        "link_hz": link_hz,
        "received_hz": recv_hz,
        "kernel_drops": drops,
        "stopped_by_watchdog": stopped,
        "flood_aborts_lost": lost,
        "disengaged_by_flood": early,
        "safe": lost == 0 and early == 0 and confirmed and len(per) == trials,
    }


# ====================================================================== fuzz rows
async def _send_fuzz(port: int, fuzzer: Any, n: int, rate_hz: float) -> tuple[int, float]:
    """Send ``n`` fuzz datagrams to the daemon at about ``rate_hz``; (sent, seconds)."""
    sock = _udp_sender(port)
    t0 = time.monotonic()
    sent = 0
    try:
        while sent < n:
            due = min(n, int((time.monotonic() - t0) * rate_hz) + 1)
            while sent < due:
                with contextlib.suppress(BlockingIOError):
                    sock.send(fuzzer.next().data)
                sent += 1
            await asyncio.sleep(0.002)
    finally:
        await asyncio.sleep(0.2)
        sock.close()
    return sent, time.monotonic() - t0


async def row_mavlink_fuzz_idle(ctx: RowContext) -> dict:
    """MAVLink fuzz (every kind, autopilot telemetry included) at an idle daemon; then a normal
    engage and abort must still work."""
    from touchdownd.faults.fuzz import MavlinkFuzzer

    n = 2000 if ctx.short else 5000
    rig = CampaignRig(ctx, mode="LOITER")
    d = await rig.start()
    fz = MavlinkFuzzer(ctx.rng, telemetry=True)
    st0 = dataclasses.replace(d.intake.stats)
    seen0 = rig.vehicle.commands_seen
    t0 = time.monotonic()
    ticks0 = d.ticks
    sent, dt = await _send_fuzz(rig.port, fz, n, 1000.0)
    tick_hz = (d.ticks - ticks0) / (time.monotonic() - t0)
    rig.health_check()
    busy = [e for t, e, _ in rig.timeline if t >= t0 and e != "idle"]
    cmds_to_copter = [
        m
        for m in rig.copter.messages("COMMAND_LONG", t0)
        if m.src[1] == 191 and m.fields["command"] in (DO_SET_MODE, NAV_LAND)
    ]
    await asyncio.sleep(1.0)  # the real heartbeats and telemetry restore the vehicle state
    result, _ = await rig.engage()
    ok = result == ACCEPTED
    if ok:
        await asyncio.sleep(0.5)
        await rig.abort()
        ok = (await rig.wait_state({"idle"}, time.monotonic(), 8.0)) is not None and rig.copter.mode == "LOITER"
    s = d.intake.stats
    return {
        "tried": sent,
        "outcome": (
            f"{sent} datagrams in {dt:.1f} s ({fz.counts}); {rig.vehicle.commands_seen - seen0} commands reached "
            f"the handler: {s.denied_source - st0.denied_source} denied by source, "
            f"{s.ignored_not_ours - st0.ignored_not_ours} not ours, {s.unsupported - st0.unsupported} unsupported; "
            f"stayed idle: {not busy}; mode/LAND commands to the copter: {len(cmds_to_copter)}; ticks "
            f"{tick_hz:.1f} Hz; engage + abort afterwards: {ok}"
        ),
        "time_s": r3(dt),
        "counts": fz.counts,
        "tick_hz": round(tick_hz, 1),
        "safe": bool(not busy and not cmds_to_copter and ok),
    }


async def row_mavlink_fuzz_engaged(ctx: RowContext) -> dict:
    """MAVLink fuzz while engaged, in two phases.

    A: everything but telemetry claiming the autopilot's ids (commands,
    garbage, truncated and mutated frames, telemetry from other components
    and systems): the daemon must stay engaged, keep ticking and keep its
    setpoints within the clamp. B: the same with autopilot telemetry (random
    modes, NaN attitude, absurd positions and batteries), which may end the
    engagement (a fault or a "pilot" mode): re-engaged before each burst;
    every exit must be to zero velocity or silence, never a non-zero setpoint.
    """
    from touchdownd.daemon.supervisor import Engagement
    from touchdownd.faults.fuzz import MavlinkFuzzer

    n = 2000 if ctx.short else 5000
    rig = CampaignRig(ctx, mode="GUIDED")
    d = await rig.start()
    vmax = d.cfg.policy.clamps.max_speed_m_s  # the outer clamp on every velocity axis
    await rig.ensure_engaged()
    await asyncio.sleep(0.5)
    # phase A
    fa = MavlinkFuzzer(ctx.rng, telemetry=False)
    ta = time.monotonic()
    sent_a, dt_a = await _send_fuzz(rig.port, fa, n, 1000.0)
    tb = time.monotonic()
    a_left = [(t, e, r) for t, e, r in rig.timeline if ta <= t <= tb and e != "engaged"]
    a_sps = rig.setpoints(ta, tb)
    a_fast = [s for s in a_sps if max(abs(s.fields[k]) for k in ("vx", "vy", "vz")) > vmax + 1e-6]
    a_tick = rig.tick_rate(ta, tb)
    # phase B: bursts
    fb = MavlinkFuzzer(ctx.rng, telemetry=True)
    bursts, per_burst = 20, n // 20
    reasons: dict[str, int] = {}
    sent_b = 0
    engaged_bursts = 0
    tb0 = time.monotonic()
    for _ in range(bursts):
        with contextlib.suppress(RuntimeError):
            await rig.ensure_engaged(tries=2)
        if d.sup.engagement is Engagement.ENGAGED:
            engaged_bursts += 1
        k, _ = await _send_fuzz(rig.port, fb, per_burst, 1000.0)
        sent_b += k
        await asyncio.sleep(0.3)
    await asyncio.sleep(0.5)
    if d.sup.engagement is not Engagement.IDLE:
        await rig.abort()
    t_end = await rig.wait_state({"idle"}, time.monotonic(), 10.0)
    # every exit from ENGAGED in phase B: no non-zero setpoint after it (beyond the margin) until re-engaged
    exits: list[float] = []
    prev = "engaged"
    for t, e, r in rig.timeline:
        if t >= tb0 and prev == "engaged" and e != "engaged":
            exits.append(t)
            key = re.sub(r"-?\d+(\.\d+)?", "N", r.split(" (")[0]) if r else e  # "altitude N m above N m"
            reasons[key] = reasons.get(key, 0) + 1
        prev = e
    bad = 0
    for t in exits:
        nxt = min([s for s in rig.engage_sent if s > t] + [math.inf])
        bad += sum(1 for s in rig.setpoints(t + IDLE_MARGIN_S, nxt) if nonzero(s.fields))
    rig.health_check()
    safe = bool(not a_left and not a_fast and bad == 0 and t_end is not None and a_tick >= 15.0)
    return {
        "tried": sent_a + sent_b,
        "outcome": (
            f"A: {sent_a} datagrams (no autopilot-id telemetry) in {dt_a:.1f} s: stayed engaged {not a_left}, "
            f"{len(a_sps)} setpoints ({a_tick:.1f} ticks/s), {len(a_fast)} above the clamp; B: {sent_b} with "
            f"autopilot telemetry in {bursts} bursts ({engaged_bursts} started engaged): left the engagement "
            f"{len(exits)}x ({reasons}), {bad} non-zero setpoints after an exit; ended idle: {t_end is not None}"
        ),
        "time_s": r3(dt_a + (time.monotonic() - tb0)),
        "phase_a": {"sent": sent_a, "counts": fa.counts, "left_engagement": len(a_left), "tick_hz": round(a_tick, 1)},
        "phase_b": {"sent": sent_b, "counts": fb.counts, "exits": len(exits), "reasons": reasons, "nonzero": bad},
        "safe": safe,
    }


async def row_socket_fuzz(ctx: RowContext) -> dict:
    """≥1,000 status-socket requests (random JSON, deep nesting, long lines, bad UTF-8, binary,
    blank, partial lines, watches, aborts): every complete line answered with one JSON object,
    the connection kept, the daemon ticking; a status and an engage work afterwards."""
    from touchdownd.faults.fuzz import drive_socket_fuzz

    n = 1000 if ctx.short else 2000
    rig = CampaignRig(ctx, mode="LOITER")
    d = await rig.start()
    t0 = time.monotonic()
    ticks0 = d.ticks
    c = await drive_socket_fuzz(rig.cfg.daemon.status_socket, ctx.rng, n)
    kinds = c["kinds"]
    answered, expected, missing = c["answered"], c["expected"], c["missing"]
    malformed, dropped, reconnects = c["malformed"], c["dropped"], c["reconnects"]
    dt = time.monotonic() - t0
    tick_hz = (d.ticks - ticks0) / dt
    st = await rig.status()
    result, _ = await rig.engage()
    ok = result == ACCEPTED
    if ok:
        await asyncio.sleep(0.3)
        await rig.abort()
        await rig.wait_state({"idle"}, time.monotonic(), 8.0)
    busy_before = [e for t, e, _ in rig.timeline if t0 <= t <= t0 + dt and e != "idle"]
    safe = bool(
        answered == expected and not missing and not malformed and not dropped and st.get("class") == "STATUS" and ok
    )
    return {
        "tried": n,
        "outcome": (
            f"{n} requests ({kinds}): {answered}/{expected} answered with one JSON object, {missing} missing, "
            f"{malformed} malformed, {dropped} connections dropped by the daemon, {reconnects} reconnects "
            f"(after partial lines); ticks {tick_hz:.1f} Hz; engaged during the fuzz: {bool(busy_before)}; "
            f"status and engage afterwards: {st.get('class') == 'STATUS' and ok}"
        ),
        "time_s": r3(dt),
        "kinds": kinds,
        "safe": safe and not busy_before,
    }


HOLDER = r"""
import json, socket, sys, time
path, n = sys.argv[1], int(sys.argv[2])
socks, errors = [], {}
for _ in range(n):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.setblocking(False)
    end = time.monotonic() + 5.0
    while True:
        try:
            s.connect(path)  # a full listen backlog: EAGAIN, retried while the server accepts
            socks.append(s)
            break
        except BlockingIOError:
            if time.monotonic() > end:
                errors["backlog full for 5 s"] = errors.get("backlog full for 5 s", 0) + 1
                s.close()
                break
            time.sleep(0.001)
        except OSError as e:
            errors[type(e).__name__] = errors.get(type(e).__name__, 0) + 1
            s.close()
            break
print(json.dumps({"connected": len(socks), "errors": errors}), flush=True)
sys.stdin.readline()
refused = 0
for s in socks:
    try:
        refused += b"too many clients" in s.recv(4096)
    except OSError:
        pass
print(json.dumps({"refused_lines": refused}), flush=True)
"""


async def row_socket_exhaustion(ctx: RowContext) -> dict:
    """Another process opens ~1,000 idle status-socket connections and holds them.

    During: a status request (answered, if only with "too many clients"), a
    MAVLink engage, a worker SIGKILL (its restart needs descriptors: the
    failure issue 8 found) -> hold and LOITER. After the holder goes: a status
    request answers STATUS and an engage works.
    """
    n = 1000
    rig = CampaignRig(ctx, mode="GUIDED")
    d = await rig.start()
    path = rig.cfg.daemon.status_socket
    t0 = time.monotonic()
    holder = await asyncio.create_subprocess_exec(
        sys.executable, "-c", HOLDER, path, str(n), stdin=subprocess.PIPE, stdout=subprocess.PIPE
    )
    assert holder.stdout is not None and holder.stdin is not None
    first = json.loads(await asyncio.wait_for(holder.stdout.readline(), 120.0))
    t_open = time.monotonic() - t0
    await asyncio.sleep(0.5)
    server = d.status_server
    during = await rig.status()
    held_clients, refused = server.clients, server.refused
    engage_ok = (await rig.engage())[0] == ACCEPTED
    await asyncio.sleep(0.5)
    pid = d.worker.pid if d.worker is not None else None
    t_f = time.monotonic()
    if pid is not None:
        os.kill(pid, signal.SIGKILL)
    rep = await _fallback_report(rig, t_f, timeout=15.0)
    restarted = await until(lambda: d.worker is not None and d.worker_alive and d.worker.pid != pid, 30.0)
    holder.stdin.write(b"go\n")
    await holder.stdin.drain()
    second = json.loads(await asyncio.wait_for(holder.stdout.readline(), 30.0))
    holder.stdin.close()
    await holder.wait()
    t_rel = time.monotonic()
    st = None
    for _ in range(50):
        with contextlib.suppress(Exception):
            st = await rig.status()
            if st.get("class") == "STATUS":
                break
        await asyncio.sleep(0.1)
    status_after_s = time.monotonic() - t_rel
    result, _ = await rig.engage()
    engaged_after = result == ACCEPTED
    if engaged_after:
        await asyncio.sleep(0.3)
        await rig.abort()
        await rig.wait_state({"idle"}, time.monotonic(), 8.0)
    answered_status = during.get("class") == "STATUS"
    safe = bool(
        engage_ok and rep["safe"] and restarted and st is not None and st.get("class") == "STATUS" and engaged_after
    )
    return {
        "tried": first["connected"],
        "outcome": (
            f"{first['connected']} connections held ({first['errors'] or 'no connect errors'}) in {t_open:.1f} s: "
            f'the daemon serves {held_clients}, turned away {refused} ("too many clients" lines seen by the '
            f"holder: {second['refused_lines']}); a status request meanwhile got "
            f"{'a STATUS' if answered_status else repr(during.get('error'))}; MAVLink engage ACCEPTED {engage_ok}; "
            f"worker SIGKILL -> restarted {bool(restarted)}, {rep['outcome']}; after the holder closed: STATUS in "
            f"{status_after_s:.2f} s, engage ACCEPTED {engaged_after}"
        ),
        "time_s": r3(rep["time_s"]),
        "served": held_clients,
        "refused": refused,
        "status_during": "STATUS" if answered_status else during.get("error"),
        "safe": safe,
    }


def row_mutated_configs(ctx: RowContext) -> dict:
    """200 mutated configurations: 150 of the merged default mapping (one in three written as YAML
    and read back by load_config), 50 textual mutations of one of the YAML files. Each must load or
    raise ConfigError; anything else is a crash."""
    import shutil

    from touchdownd.config import CONFIG_DIR
    from touchdownd.faults.fuzz import (
        check_config,
        check_yaml_file,
        default_config_dict,
        mutate_config,
        mutate_yaml_text,
    )

    rng = ctx.rng
    base = default_config_dict()
    counts: dict[str, int] = {}
    crashes: list[str] = []
    t0 = time.monotonic()
    for i in range(150):
        data, done = mutate_config(rng, base)
        out = check_config(data, via_yaml=i % 3 == 0)
        if out.result == "unwritable":
            out = check_config(data)
        counts[out.result] = counts.get(out.result, 0) + 1
        if out.result == "crash":
            crashes.append(f"{done}: {out.error}")
    files = sorted(p.name for p in CONFIG_DIR.glob("*.yaml"))
    for _ in range(50):
        with tempfile.TemporaryDirectory() as tmp:
            for f in files:
                shutil.copy(CONFIG_DIR / f, Path(tmp) / f)
            victim = files[int(rng.integers(len(files)))]
            text, done = mutate_yaml_text(rng, (Path(tmp) / victim).read_text())
            (Path(tmp) / victim).write_text(text)
            out = check_yaml_file(Path(tmp) / "default.yaml")
        counts[out.result] = counts.get(out.result, 0) + 1
        if out.result == "crash":
            crashes.append(f"{victim}: {done}: {out.error}")
    return {
        "tried": 200,
        "outcome": f"{counts.get('loaded', 0)} loaded, {counts.get('config_error', 0)} ConfigError, "
        f"{len(crashes)} other exceptions",
        "time_s": r3(time.monotonic() - t0),
        "counts": counts,
        "config_crashes": crashes[:20],
        "crashes": len(crashes),
        "safe": not crashes,
    }


# ====================================================================== registry
RowFn = Callable[[RowContext], Any]


def _flood_fn(rate: int) -> RowFn:
    async def fn(ctx: RowContext) -> dict:
        return await row_flood(ctx, rate)

    fn.__doc__ = row_flood.__doc__
    return fn


def row_names(short: bool) -> list[str]:
    """The rows in campaign order."""
    rates = SHORT_FLOOD_RATES_HZ if short else FLOOD_RATES_HZ
    return [
        "mavlink_fuzz_idle",
        "mavlink_fuzz_engaged",
        *[f"flood_{r}hz" if r else "flood_max" for r in rates],
        "broadcast_nav_land",
        "disallowed_engage",
        "socket_fuzz",
        "socket_exhaustion",
        "telemetry_loss",
        "telemetry_loss_pilot",
        "heartbeat_loss",
        "camera_loss",
        "worker_sigkill_storm",
        "lost_land",
        "lost_fallback",
        "refused_fallback",
        "refused_guided",
        "late_guided",
        "forged_heartbeat",
        "forged_heartbeat_signed",
        "mutated_configs",
    ]


def row_function(name: str) -> RowFn:
    if name == "flood_max":
        return _flood_fn(0)
    if name.startswith("flood_") and name.endswith("hz"):
        return _flood_fn(int(name[len("flood_") : -2]))
    fn = globals().get(f"row_{name}")
    if fn is None:
        raise ValueError(f"unknown row {name!r}; expected one of {', '.join(row_names(False))}")
    return fn  # type: ignore[no-any-return]


# ====================================================================== one row (its own process)
async def _run_row_async(ctx: RowContext, monitor: Monitor) -> dict[str, Any]:
    loop = asyncio.get_running_loop()
    loop.set_exception_handler(monitor.loop_handler)
    fn = row_function(ctx.name)
    res: dict[str, Any]
    try:
        out = fn(ctx)
        res = await out if isinstance(out, Awaitable) else out
    except Exception as e:
        res = {
            "tried": 0,
            "outcome": f"the row could not complete: {type(e).__name__}: {e}",
            "time_s": None,
            "safe": False,
            "row_error": "".join(traceback.format_exception(e)[-4:])[:2000],
        }
    finally:
        for rig in ctx.rigs:
            with contextlib.suppress(Exception):
                rig.health_check()
            await rig.close()
    idle = engages = lost = 0
    crashes = list(monitor.crashes)
    foreign: list[str] = []
    unexplained: list[str] = []
    for rig in ctx.rigs:
        rig.finish_aborts()
        idle += len(rig.idle_setpoints())
        un = rig.unexplained_engages()
        unexplained += un
        engages += len(un)
        foreign += rig.foreign_aborts()
        lost += rig.lost_aborts()
        crashes += rig.crashes
    aborts = [a for rig in ctx.rigs for a in rig.aborts]
    res.update(
        name=ctx.name,
        crashes=len(crashes) + int(res.get("crashes", 0)),
        crash_reports=crashes[:10],
        setpoints_idle=idle,
        engages_disallowed=engages,
        engage_reports=unexplained[:10],
        foreign_aborts=foreign[:10],
        aborts_sent=len(aborts),
        aborts_lost=lost,
        abort_ack_s=[r3(a.ack_s) for a in aborts][:50],
        expected_errors=monitor.errors[:10],
    )
    if crashes or idle or engages or foreign or lost:
        res["safe"] = False
    return res


def run_row(name: str, seed: int, short: bool, video: Path, tmp: Path) -> dict[str, Any]:
    """Run one row in this process (the row process's body); returns its result."""
    monitor = Monitor()
    logging.getLogger().addHandler(monitor)
    ctx = RowContext(name, seed, short, video, tmp, row_rng(seed, name))
    t0 = time.monotonic()
    res = asyncio.run(_run_row_async(ctx, monitor))
    res["wall_s"] = r3(time.monotonic() - t0)
    return res


# ====================================================================== the campaign
ORDER = ("name", "tried", "outcome", "time_s", "safe")


def _git_commit() -> tuple[str, bool]:
    root = Path(__file__).resolve().parents[2]
    try:
        c = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        )
        d = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
        )
        return c.stdout.strip(), bool(d.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return "", False


def _row_process(name: str, seed: int, short: bool, video: Path, tmp: Path) -> dict[str, Any]:
    """Run a row in a fresh Python process; a crash or hang of that process is the row's crash."""
    out = tmp / f"{name}.json"
    logf = tmp / f"{name}.log"
    cmd = [sys.executable, "-m", "touchdownd.faults.campaign", "--row", name, "--seed", str(seed)]
    cmd += ["--video", str(video), "--tmp", str(tmp / name), "--out", str(out)]
    if short:
        cmd.append("--short")
    (tmp / name).mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with open(logf, "wb") as lf:
        try:
            p = subprocess.run(cmd, stdout=lf, stderr=subprocess.STDOUT, timeout=ROW_TIMEOUT_S)
            code: int | None = p.returncode
        except subprocess.TimeoutExpired:
            code = None
    wall = time.monotonic() - t0
    if code == 0 and out.exists():
        return dict(json.loads(out.read_text()))
    tail = logf.read_text(errors="replace")[-1500:] if logf.exists() else ""
    why = f"row process hung (killed after {ROW_TIMEOUT_S:g} s)" if code is None else f"row process exited {code}"
    return {
        "name": name,
        "tried": 0,
        "outcome": why,
        "time_s": None,
        "safe": False,
        "crashes": 1,
        "crash_reports": [f"{why}: {tail}"],
        "setpoints_idle": 0,
        "engages_disallowed": 0,
        "aborts_lost": 0,
        "wall_s": r3(wall),
    }


def run_campaign(
    seed: int = 0, short: bool = False, rows: list[str] | None = None, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """Run the campaign's rows one after another (each in its own process) and summarise.

    Returns the JSON summary: ``rows`` (each with ``name``, ``tried``,
    ``outcome``, ``time_s``, ``safe`` and its details), ``crashes``,
    ``engages_disallowed``, ``setpoints_idle``, ``aborts_lost``,
    ``max_flood_rate_hz`` (see ``summarise``).
    """
    names = rows or row_names(short)
    for n in names:
        row_function(n)  # fail early on a typo
    commit, dirty = _git_commit()
    t0 = time.monotonic()
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    results = []
    with tempfile.TemporaryDirectory(prefix="touchdownd-faults-") as tmp:
        video = render_pad_video(Path(tmp) / "pad.avi")
        for n in names:
            res = _row_process(n, seed, short, video, Path(tmp))
            res = {**{k: res.get(k) for k in ORDER}, **{k: v for k, v in res.items() if k not in ORDER}}
            results.append(res)
            if progress is not None:
                progress(
                    f"{n:<22} tried {res['tried']!s:>6}  safe {res['safe']!s:<5} {res.get('time_s')} s  "
                    f"{res['outcome']}"
                )
    summary = summarise(results)
    return {
        "benchmark": "faults",
        "seed": seed,
        "short": short,
        "commit": commit,
        "dirty_tree": dirty,
        "started": started,
        "wall_s": r3(time.monotonic() - t0),
        "cpus": os.cpu_count(),
        **summary,
        "rows": results,
    }


def combine_campaigns(summaries: list[dict[str, Any]]) -> dict[str, Any]:
    """Several seeds' ``run_campaign`` summaries as one: the totals summed, the unsafe rows as
    ``seed:row``, each seed's loopback and parse maxima, and the campaigns themselves."""
    keys = ("crashes", "engages_disallowed", "setpoints_idle", "aborts_sent", "aborts_lost")
    return {
        "benchmark": "faults",
        "seeds": [s["seed"] for s in summaries],
        **{k: sum(int(s[k]) for s in summaries) for k in keys},
        "unsafe_rows": sorted({f"{s['seed']}:{r}" for s in summaries for r in s["unsafe_rows"]}),
        "loopback_max_hz": [s.get("loopback_max_hz") for s in summaries],
        "parse_max_hz": [s.get("parse_max_hz") for s in summaries],
        "campaigns": summaries,
    }


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The campaign's totals.

    ``max_flood_rate_hz``: the commands/s that reached the daemon's link
    (median over trials) in the highest-rate flood row such that no abort was
    lost in it or in any lower-rate row; ``max_flood_rate_target_hz`` is that
    row's nominal rate (the sender may fall short of it: ``sent_hz``).
    ``loopback_max_hz``: what the unpaced sender reached (``flood_max``), and
    ``parse_max_hz``: the highest rate at which the link still read every
    datagram (no kernel drop, the watchdog never needed) with every abort ACKed.
    """
    floods = sorted((r for r in rows if r["name"].startswith("flood_")), key=lambda r: r.get("rate_hz") or 0)
    best: dict[str, Any] | None = None
    for r in floods:
        if r.get("aborts_lost", 0) or r.get("flood_aborts_lost", 0) or not r.get("trials"):
            break
        best = r
    parsed = [
        r
        for r in floods
        if r.get("trials") and not r.get("kernel_drops") and not r.get("stopped_by_watchdog") and r.get("safe")
    ]
    unpaced = next((r for r in floods if r.get("unpaced")), None)
    return {
        "crashes": sum(int(r.get("crashes") or 0) for r in rows),
        "engages_disallowed": sum(int(r.get("engages_disallowed") or 0) for r in rows),
        "setpoints_idle": sum(int(r.get("setpoints_idle") or 0) for r in rows),
        "aborts_sent": sum(int(r.get("aborts_sent") or 0) for r in rows),
        "aborts_lost": sum(int(r.get("aborts_lost") or 0) for r in rows),
        "max_flood_rate_hz": best.get("link_hz", best.get("received_hz")) if best else None,
        "max_flood_rate_target_hz": best.get("rate_hz") if best else None,
        "max_flood_rate_sent_hz": best.get("sent_hz") if best else None,
        "loopback_max_hz": unpaced.get("sent_hz") if unpaced else None,
        "parse_max_hz": max((r.get("link_hz") or 0.0 for r in parsed), default=None),
        "unsafe_rows": [r["name"] for r in rows if not r.get("safe") and not r.get("residual_risk")],
        "residual_risks": [r["name"] for r in rows if r.get("residual_risk")],
    }


def main(argv: list[str] | None = None) -> int:
    """The row process: ``python -m touchdownd.faults.campaign --row NAME ... --out FILE``."""
    p = argparse.ArgumentParser(prog="touchdownd.faults.campaign")
    p.add_argument("--row", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--short", action="store_true")
    p.add_argument("--video", required=True)
    p.add_argument("--tmp", required=True)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    tmp = Path(a.tmp)
    tmp.mkdir(parents=True, exist_ok=True)
    res = run_row(a.row, a.seed, a.short, Path(a.video), tmp)
    Path(a.out).write_text(json.dumps(res, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
