"""MAVProxy module: engage and abort touchdownd from MAVProxy's command line.

Load it with ``module load touchdownd`` (MAVProxy imports ``MAVProxy.modules.mavproxy_touchdownd``,
then the top-level name ``touchdownd``: the package, whose ``init`` hands over to this
file), or ``module load touchdownd.gcs.mavproxy_touchdownd`` (MAVProxy takes a dotted name too).
Commands::

    touchdownd land [PAD]     COMMAND_LONG MAV_CMD_NAV_LAND, param3 = PAD (0: the daemon's pad,
                              N: daemon.pads[N-1])
    touchdownd terrain        MAV_CMD_NAV_LAND, param3 = -1: land on unmarked ground
    touchdownd abort          MAV_CMD_USER_1: zero velocity, then the daemon's fallback mode
    touchdownd status         what was last heard from touchdownd (heartbeat, answers, texts)
    touchdownd component [N]  the daemon's component id (daemon.component_id; default 191)

Every command goes to MAVProxy's target system and **the daemon's component** (191), never to
MAVProxy's ``target_component``: MAVProxy's own ``long NAV_LAND`` goes to component 0 or 1, the
autopilot itself lands, and touchdownd (rightly) ignores it. A command is sent again after
``RETRY_S`` while no COMMAND_ACK has come (``SENDS`` times in all; the daemon takes a
retransmission as the same request). The daemon's COMMAND_ACKs (with its reason code,
``result_param2``) and its STATUSTEXTs (chunked ones joined) are printed on MAVProxy's console:
MAVProxy prints neither from a component that is not its target.

The command building and the printing are plain functions and classes (``command_for``,
``ack_words``, ``TextJoiner``, ``Outstanding``), testable without MAVProxy; this file imports
only the standard library until ``init`` imports MAVProxy's ``mp_module``. Times: s
(``time.monotonic``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

NAV_LAND = 21  # MAV_CMD_NAV_LAND
USER_1 = 31010  # MAV_CMD_USER_1: touchdownd's abort
TERRAIN_PARAM3 = -1.0  # NAV_LAND param3: unmarked ground
DEFAULT_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER: touchdownd's daemon.component_id default
RETRY_S = 1.0  # s without an ACK before a command is sent again
SENDS = 3  # sends of one command in all
RESULTS = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}
# COMMAND_ACK.result_param2 of touchdownd (touchdownd.daemon.commands REASON_*)
REASONS = {
    1: "this ground station's system id is not in daemon.allowed_systems",
    2: "bad pad number",
    3: "refused (the reason is in touchdownd's STATUSTEXT)",
    4: "busy: too many requests waiting",
    5: "unmarked ground is not configured on the vehicle",
}
NAMES = {NAV_LAND: "land", USER_1: "abort"}
USAGE = "usage: touchdownd land [PAD] | terrain | abort | status | component [N]"


class UsageError(ValueError):
    """A command line the module does not take (the message says what it expected)."""


@dataclass(frozen=True)
class Command:
    """One COMMAND_LONG for the daemon: ``command`` id and ``params`` (param1..param7)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    words: str  # what the operator asked for, for the console


def command_for(args: list[str]) -> Command:
    """``touchdownd land [PAD]`` / ``terrain`` / ``abort`` (args without the word ``touchdownd``)
    as the COMMAND_LONG the daemon takes; UsageError otherwise."""
    if not args:
        raise UsageError(USAGE)
    verb, rest = args[0], args[1:]
    if verb == "land":
        if len(rest) > 1:
            raise UsageError("usage: touchdownd land [PAD] (PAD: 0 = the daemon's pad, N = daemon.pads[N-1])")
        pad = 0
        if rest:
            try:
                pad = int(rest[0])
            except ValueError:
                raise UsageError(f"touchdownd land {rest[0]}: PAD is a whole number >= 0") from None
            if pad < 0:
                raise UsageError(f"touchdownd land {pad}: PAD is >= 0 (unmarked ground: touchdownd terrain)")
        words = "land on the daemon's pad" if pad == 0 else f"land on pad {pad}"
        return Command(NAV_LAND, (0.0, 0.0, float(pad), 0.0, 0.0, 0.0, 0.0), words)
    if verb == "terrain" and not rest:
        return Command(NAV_LAND, (0.0, 0.0, TERRAIN_PARAM3, 0.0, 0.0, 0.0, 0.0), "land on unmarked ground")
    if verb == "abort" and not rest:
        return Command(USER_1, (0.0,) * 7, "abort")  # type: ignore[arg-type]
    raise UsageError(USAGE)


def component_for(args: list[str]) -> int:
    """``touchdownd component N``: the daemon's component id (1 and 0 are the autopilot's own)."""
    try:
        comp = int(args[0])
    except (IndexError, ValueError):
        raise UsageError("usage: touchdownd component N (the daemon's daemon.component_id, default 191)") from None
    if not 2 <= comp <= 255:
        raise UsageError(
            f"touchdownd component {comp}: expected 2..255 (0 is a broadcast and 1 the autopilot: either would "
            "make the autopilot itself land)"
        )
    return comp


def ack_words(command: int, result: int, reason: int = 0) -> str:
    """A COMMAND_ACK of the daemon in words, e.g. ``land: DENIED (bad pad number)``."""
    name = NAMES.get(command, f"command {command}")
    out = f"{name}: {RESULTS.get(result, f'result {result}')}"
    if result not in (0, 5) and reason in REASONS:
        out += f" ({REASONS[reason]})"
    return out


class TextJoiner:
    """STATUSTEXTs joined from their MAVLink 2 chunks (same ``id``, ``chunk_seq`` 0, 1, ...).

    A text is complete when a chunk shorter than 50 characters arrives, or for ``id`` 0 (not
    chunked) at once. An unfinished text is dropped after ``max_age_s``."""

    def __init__(self, max_age_s: float = 5.0) -> None:
        self.max_age_s = max_age_s
        self._parts: dict[int, tuple[float, dict[int, str]]] = {}

    def add(self, text: str, text_id: int = 0, chunk_seq: int = 0, now: float | None = None) -> str | None:
        """One STATUSTEXT's ``text``; the whole text when this chunk completes it, else None."""
        now = time.monotonic() if now is None else now
        text = text.rstrip("\x00")
        for key, (t, _) in list(self._parts.items()):
            if now - t > self.max_age_s:
                del self._parts[key]
        if text_id == 0:
            return text
        t0, parts = self._parts.get(text_id, (now, {}))
        parts[chunk_seq] = text
        if len(text) >= 50:
            self._parts[text_id] = (t0, parts)
            return None
        self._parts.pop(text_id, None)
        return "".join(parts[k] for k in sorted(parts))


@dataclass
class Outstanding:
    """A command sent and not yet answered: sent again every ``RETRY_S`` until ``SENDS``."""

    command: Command
    component: int
    sends: int = 1
    last_t: float = field(default_factory=time.monotonic)

    def due(self, now: float) -> bool:
        """Time to send it again (``now``: s, monotonic)."""
        return self.sends < SENDS and now - self.last_t >= RETRY_S

    def given_up(self, now: float) -> bool:
        """Sent ``SENDS`` times and still no answer after ``RETRY_S``."""
        return self.sends >= SENDS and now - self.last_t >= RETRY_S


@dataclass
class Heard:
    """What the module last heard from the daemon (for ``touchdownd status``); times: s, monotonic."""

    heartbeat_t: float = -math.inf
    acks: dict[int, tuple[float, str]] = field(default_factory=dict)  # command -> (t, words)
    texts: list[tuple[float, str]] = field(default_factory=list)  # the newest STATUSTEXTs

    def lines(self, now: float, component: int, system: int) -> list[str]:
        """``touchdownd status``: one line per thing known."""
        out = [f"touchdownd: component {system}/{component}"]
        if math.isfinite(self.heartbeat_t):
            out.append(f"  heartbeat {now - self.heartbeat_t:.1f} s ago")
        else:
            out.append("  no heartbeat heard (is touchdownd running, and its link routed to this station?)")
        for cmd, (t, words) in sorted(self.acks.items()):
            out.append(f"  last answer to {NAMES.get(cmd, cmd)}: {words} ({now - t:.1f} s ago)")
        for t, text in self.texts[-5:]:
            out.append(f"  {now - t:6.1f} s ago: {text}")
        return out


def init(mpstate: Any) -> Any:
    """MAVProxy's entry point (``module load``): the module instance for ``mpstate``."""
    from MAVProxy.modules.lib import mp_module

    class TouchdowndModule(mp_module.MPModule):  # type: ignore[misc,name-defined]
        """The MAVProxy module (see the file's docstring)."""

        def __init__(self, mpstate: Any) -> None:
            # multi_vehicle: MAVProxy passes other components' HEARTBEATs only to such modules
            super().__init__(
                mpstate, "touchdownd", "touchdownd: engage and abort the landing daemon", multi_vehicle=True
            )
            self.component = DEFAULT_COMPONENT
            self.heard = Heard()
            self.joiner = TextJoiner()
            self.pending: dict[int, Outstanding] = {}
            self.add_command("touchdownd", self.cmd_touchdownd, "touchdownd landing daemon", [USAGE[7:]])

        def say_line(self, text: str) -> None:
            self.console.writeln(text)

        # ---------------------------------------------------------- commands
        def cmd_touchdownd(self, args: list[str]) -> None:
            try:
                if args and args[0] == "status":
                    for line in self.heard.lines(time.monotonic(), self.component, self.target_system):
                        self.say_line(line)
                    return
                if args and args[0] == "component":
                    if len(args) > 1:
                        self.component = component_for(args[1:])
                    self.say_line(f"touchdownd: commands go to component {self.component}")
                    return
                cmd = command_for(args)
            except UsageError as e:
                self.say_line(str(e))
                return
            if not self.target_system:
                self.say_line("touchdownd: no vehicle yet (MAVProxy has not seen the autopilot's heartbeat)")
                return
            self.pending[cmd.command] = Outstanding(cmd, self.component)
            self._send(cmd, self.component, 0)
            self.say_line(f"touchdownd: {cmd.words} (sent to {self.target_system}/{self.component})")

        def _send(self, cmd: Command, component: int, confirmation: int) -> None:
            self.master.mav.command_long_send(self.target_system, component, cmd.command, confirmation, *cmd.params)

        def idle_task(self) -> None:
            now = time.monotonic()
            for key, out in list(self.pending.items()):
                if out.due(now):
                    out.last_t, out.sends = now, out.sends + 1
                    self._send(out.command, out.component, out.sends - 1)
                elif out.given_up(now):
                    del self.pending[key]
                    self.say_line(
                        f"touchdownd: no answer to {NAMES[key]} from component {out.component} after {SENDS} sends "
                        "(is touchdownd running, and its link routed to this station?)"
                    )

        # ---------------------------------------------------------- messages
        def mavlink_packet(self, m: Any) -> None:
            if m.get_srcSystem() != self.target_system or m.get_srcComponent() != self.component:
                return
            kind = m.get_type()
            now = time.monotonic()
            if kind == "HEARTBEAT":
                self.heard.heartbeat_t = now
            elif kind == "COMMAND_ACK" and m.command in NAMES:
                if getattr(m, "target_system", 0) not in (0, self.settings.source_system):
                    return  # an answer to another ground station
                words = ack_words(m.command, m.result, int(getattr(m, "result_param2", 0) or 0))
                self.heard.acks[m.command] = (now, words)
                if m.result != 5:  # IN_PROGRESS: more to come, but no need to send again
                    self.pending.pop(m.command, None)
                else:
                    out = self.pending.get(m.command)
                    if out is not None:
                        out.sends = SENDS  # answered: never sent again ...
                        out.last_t = math.inf  # ... nor given up on
                self.say_line(f"touchdownd: {words}")
            elif kind == "STATUSTEXT":
                # without the MAVLink 2 extension fields, ``m.id`` is the message's own id (253), not the text's
                chunked = hasattr(m, "chunk_seq")
                text = self.joiner.add(m.text, int(m.id) if chunked else 0, int(m.chunk_seq) if chunked else 0)
                if text is not None:
                    self.heard.texts = [*self.heard.texts[-19:], (now, text)]
                    self.say_line(text if text.startswith("touchdownd") else f"touchdownd: {text}")

        def unload(self) -> None:
            self.remove_command("touchdownd")
            super().unload()

    return TouchdowndModule(mpstate)
