"""The RC-switch engage: a switch on the pilot's transmitter engages touchdownd and aborts it.

``daemon.engage.rc_channel`` (0 = off) names the RC channel; the autopilot reports it in
RC_CHANNELS (asked for at ``rc_rate_hz``), which the vehicle adapter hands to
``RcEngage.on_sample`` as each one arrives. Nothing here commands the vehicle: a settled
switch position becomes the same request a ground station's command does, submitted to the
daemon's ``CommandIntake`` and decided by the supervisor on the next control tick.

What a switch position is (``RcSwitch``, pure):

* the channel's PWM (µs) lies in one of the bands ``rc_bands.idle`` (the switch's off),
  ``land``, ``abort``
  (validated not to overlap); a value in none of them is no position;
* debounced: a position counts (``settled``) once it has been read in ``rc_hold_messages``
  consecutive RC_CHANNELS *and* for ``rc_hold_s``; a flapping switch never settles;
* stale RC data is no data: RC_CHANNELS arriving more than ``rc_stale_s`` apart, a channel
  the receiver does not deliver (``chancount``), a value of 0 or 65535, or the autopilot's
  SYS_STATUS reporting its RC receiver unhealthy (failsafe) forget the settled position;
* edge-triggered: "land" engages only when it settles right after "idle" settled. A switch
  found in "land" at start, after RC data was lost, or after "abort" does nothing until it
  has been moved to idle and back (said by STATUSTEXT).

What the positions do:

* **land** (right after idle): an engage of ``rc_pad`` (NAV_LAND param3's meaning: 0 the configured
  pad, N ``daemon.pads[N-1]``, -1 unmarked ground, checked by the intake's
  ``engage_target``). The supervisor refuses it as it refuses any engage
  (``supervisor.engage_refusal``): among the rest, from a flight mode not in
  ``daemon.safety.engage_modes``, which the configuration requires with a switch;
* **abort**: the ground station's abort path (the intake's abort slot: served before any
  engage on the next tick; zero velocity, then the fallback mode);
* **idle**: nothing (it re-arms "land"). Moving the switch back to idle does not stop a
  landing: the abort position does, and so does any pilot mode change.

At start ``RcEngage.run`` asks for RC_CHANNELS and, on ArduPilot, reads ``RCn_OPTION`` and
``FLTMODE_CH`` and says so when the autopilot itself acts on that channel. Times: s on the
daemon's monotonic clock; PWM: µs.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

from touchdownd.config import EngageConfig, RcBandsConfig
from touchdownd.daemon.commands import CommandIntake, Pending
from touchdownd.daemon.supervisor import Request
from touchdownd.vehicle.port import RcSample

log = logging.getLogger("touchdownd")

IDLE, LAND, ABORT = "idle", "land", "abort"
RC_WAIT_S = 3.0  # an RC request not served within this is dropped (as a ground station's)
RERQUEST_S = 5.0  # while no RC_CHANNELS arrive, ask for the stream again this often
PARAM_WAIT_S = 15.0  # at the daemon's end, a parameter read still under way is waited for this long at most
NO_VALUE = (0, 0xFFFF)  # RC_CHANNELS chanN_raw: not delivered


@dataclass(frozen=True)
class SwitchEvent:
    """What a sample changed: ``kind`` engage, abort, ready (idle settled: land may engage),
    land_without_idle (land settled without idle before it), lost (RC data stale or unhealthy
    after a position had settled); ``t``: the sample's arrival (s)."""

    kind: str
    t: float


class RcSwitch:
    """Debounce and edge detection of one RC channel (pure: no I/O, no clock of its own)."""

    def __init__(self, channel: int, bands: RcBandsConfig, hold_s: float, hold_messages: int, stale_s: float) -> None:
        self.channel = channel
        self.bands = {IDLE: bands.idle, LAND: bands.land, ABORT: bands.abort}
        self.hold_s = hold_s
        self.hold_messages = hold_messages
        self.stale_s = stale_s
        self.settled: str | None = None  # the last position that held (None: none since start or data loss)
        self.run_band: str | None = None  # the position of the current run of samples
        self.run_since = -math.inf  # s: the run's first sample
        self.run_count = 0
        self.last_t = -math.inf  # s: the newest usable sample
        self.last_pwm: int | None = None  # µs: its value

    def band_of(self, pwm: int) -> str | None:
        """The switch position of ``pwm`` (µs), None when it lies in no band."""
        return next((name for name, (lo, hi) in self.bands.items() if lo <= pwm <= hi), None)

    def _forget(self) -> bool:
        """No usable data: forget everything; True if a position had settled."""
        lost = self.settled is not None
        self.settled, self.run_band, self.run_since, self.run_count = None, None, -math.inf, 0
        self.last_t, self.last_pwm = -math.inf, None
        return lost

    def sample(self, s: RcSample) -> SwitchEvent | None:
        """Take one RC_CHANNELS (in arrival order); the event it causes, if any."""
        i = self.channel - 1
        pwm = s.pwm[i] if i < len(s.pwm) else 0
        if not s.receiver_ok or s.chancount < self.channel or pwm in NO_VALUE:
            return SwitchEvent("lost", s.t) if self._forget() else None
        lost = False
        if s.t - self.last_t > self.stale_s:
            lost = self._forget()  # a gap: what the switch did meanwhile is unknown
        band = self.band_of(pwm)
        if band != self.run_band:
            self.run_band, self.run_since, self.run_count = band, s.t, 0
        self.run_count += 1
        self.last_t, self.last_pwm = s.t, pwm
        held = self.run_count >= self.hold_messages and s.t - self.run_since >= self.hold_s
        if band is None or not held or band == self.settled:
            return SwitchEvent("lost", s.t) if lost else None
        before, self.settled = self.settled, band
        if band == LAND:
            return SwitchEvent("engage" if before == IDLE else "land_without_idle", s.t)
        return SwitchEvent("abort" if band == ABORT else "ready", s.t)


class RcEngage:
    """The switch in the daemon: samples in (``on_sample``), requests to the intake, words out.

    ``say(text, severity)``: the daemon's STATUSTEXT coroutine, awaited only in ``run``;
    ``clock``: the daemon's (s). ``on_sample`` is called on the event loop and never blocks.
    """

    def __init__(
        self,
        cfg: EngageConfig,
        intake: CommandIntake,
        say: Callable[[str, int], Awaitable[None]],
        clock: Callable[[], float],
    ) -> None:
        self.cfg = cfg
        self.channel = cfg.rc_channel
        self.switch = RcSwitch(cfg.rc_channel, cfg.rc_bands, cfg.rc_hold_s, cfg.rc_hold_messages, cfg.rc_stale_s)
        self.intake = intake
        self._say = say
        self.clock = clock
        self.samples = 0
        self.sample_t = -math.inf  # s: the newest RC_CHANNELS, usable or not
        self.last_event: SwitchEvent | None = None
        self.last_answer: tuple[str, bool, str] | None = None  # (kind, accepted, words) of the newest request
        self.requests = {"engage": 0, "abort": 0}
        self._texts: deque[tuple[str, int]] = deque(maxlen=16)
        self._wake: asyncio.Event | None = None

    # ------------------------------------------------------------ samples
    def on_sample(self, s: RcSample) -> None:
        """One RC_CHANNELS from the autopilot (the vehicle's ``on_rc_channels`` handler)."""
        self.samples += 1
        self.sample_t = s.t
        ev = self.switch.sample(s)
        if ev is None:
            return
        self.last_event = ev
        where = f"RC switch (channel {self.channel})"
        if ev.kind == "engage":
            self._engage(ev.t)
        elif ev.kind == "abort":
            self._submit(Pending(Request("abort", self.source), "", self._reply("abort"), ev.t + RC_WAIT_S))
        elif ev.kind == "land_without_idle":
            self._tell(f"{where} in land without passing through idle: move it to idle, then to land, to engage", 4)
        elif ev.kind == "lost":
            self._tell(f"{where}: RC data lost or stale; move the switch through idle again to engage", 4)

    @property
    def source(self) -> str:
        return f"rc:{self.channel}"

    def _engage(self, t: float) -> None:
        pad, terrain, _, text = self.intake.engage_target(float(self.cfg.rc_pad))
        if pad is None:
            self.last_answer = ("engage", False, text)
            self._tell(f"RC switch: {text}", 4)
            return
        reply = self._reply("engage")
        self._submit(Pending(Request("engage", self.source), pad, reply, t + RC_WAIT_S, ("rc",), terrain=terrain))

    def _submit(self, p: Pending) -> None:
        self.requests[p.request.kind] += 1
        if not self.intake.submit(p):
            self.last_answer = (p.request.kind, False, "busy: too many requests waiting")
            self._tell("RC switch: engage not queued (too many requests waiting); move it through idle again", 4)

    def _reply(self, kind: str) -> Callable[..., None]:
        def reply(ok: bool, reason: str, final: bool, late: bool = False) -> None:
            # the controller already says refusals and each engagement step by STATUSTEXT
            self.last_answer = (kind, ok, reason)
            log.info("RC switch %s: %s (%s)", kind, "accepted" if ok else "refused", reason)

        return reply

    def _tell(self, text: str, severity: int) -> None:
        log.info("%s", text)
        self._texts.append((text, severity))
        if self._wake is not None:
            self._wake.set()

    # ------------------------------------------------------------ the task
    async def run(self, vehicle: Any) -> None:
        """Ask for RC_CHANNELS, check the autopilot's use of the channel, then say what
        ``on_sample`` has to say and ask for the stream again while none arrives (a TaskGroup
        task; runs until cancelled)."""
        self._wake = asyncio.Event()
        start = asked = self.clock()
        await self._request(vehicle)
        # parameter reads take seconds when unanswered: beside the loop, never before what it says
        check = asyncio.create_task(self._check_autopilot(vehicle), name="rc-engage-params")
        try:
            await self._loop(vehicle, start, asked)
        finally:
            # a parameter read cannot be cancelled inside MAVSDK: its executor thread would outlive the
            # link and hang the daemon's exit. Let it end (MAVSDK's own timeout bounds it)
            with contextlib.suppress(Exception):
                await asyncio.wait({check}, timeout=PARAM_WAIT_S)
            check.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await check

    async def _loop(self, vehicle: Any, start: float, asked: float) -> None:
        assert self._wake is not None
        silent_said = False
        while True:
            while self._texts:
                text, sev = self._texts.popleft()
                await self._say(text, sev)
            now = self.clock()
            silent = now - self.sample_t > max(2.0, 4 * self.cfg.rc_stale_s)
            if not silent:
                silent_said = False
            elif now - asked >= RERQUEST_S:
                await self._request(vehicle)
                asked = now
            if silent and not silent_said and now - start >= 2.0:
                silent_said = True
                await self._say(f"RC switch (channel {self.channel}): no RC_CHANNELS from the autopilot", 4)
            self._wake.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(0.5):
                    await self._wake.wait()

    async def _request(self, vehicle: Any) -> None:
        try:
            await vehicle.request_stream("RC_CHANNELS", self.cfg.rc_rate_hz)
        except Exception as e:  # a failing link must not end the task
            log.warning("RC_CHANNELS request failed: %s", e)

    async def _check_autopilot(self, vehicle: Any) -> None:
        """ArduPilot: the channel must be the pilot's switch for touchdownd only (RCn_OPTION 0, not
        FLTMODE_CH). Slow (parameter reads): run off the control tick."""
        if vehicle.state().autopilot != "ardupilot":
            return
        ch = self.channel
        try:
            option = await vehicle.param_int(f"RC{ch}_OPTION")
            mode_ch = await vehicle.param_int("FLTMODE_CH")
        except Exception as e:
            log.warning("RC switch parameters: %s", e)
            return
        if option not in (None, 0):
            await self._say(
                f"RC switch: RC{ch}_OPTION is {option}: the autopilot acts on channel {ch} too; set it to 0", 3
            )
        if mode_ch == ch:
            await self._say(f"RC switch: channel {ch} is the autopilot's FLTMODE_CH: choose another channel", 3)

    # ------------------------------------------------------------ status
    def status(self, now: float) -> dict[str, Any]:
        """The status socket's ``rc_engage``."""
        sw = self.switch
        return {
            "channel": self.channel,
            "pwm": sw.last_pwm,
            "position": sw.run_band,
            "settled": sw.settled,
            "age_s": now - self.sample_t if math.isfinite(self.sample_t) else None,
            "samples": self.samples,
            "requests": dict(self.requests),
            "last_event": None if self.last_event is None else self.last_event.kind,
            "last_answer": None
            if self.last_answer is None
            else {"kind": self.last_answer[0], "ok": self.last_answer[1], "reason": self.last_answer[2]},
        }
