"""Flight recorder: one flight log per engagement, oldest ones rotated out.

Files are ``DIR/flight-SSSSSS-YYYYmmdd-HHMMSS.jsonl`` in the same format as
``touchdownd demo`` writes (``touchdownd.flightlog``), so ``touchdownd plot``
and ``touchdownd replay`` read both.

``SSSSSS`` is a sequence number: one more than the highest in ``DIR`` when
the log is opened, so it keeps counting across restarts; zero-padded to six
digits so names sort in a listing, and compared as a number (past 999999
too). Logs are ordered by it alone. The time stamp is the wall clock's, for
people: a Pi without a real-time clock runs from a stale (or future) time
until NTP steps it, so neither modification times nor stamps say which log
is older (ordering by mtime once deleted the log just opened).

Rotation keeps the ``keep`` highest sequence numbers and never removes the
log being written. Logs named the old way (``flight-YYYYmmdd-HHMMSS-N.jsonl``)
count as older than every numbered one (among themselves, by name) and go
first; other files in ``DIR`` are left alone.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

from touchdownd.flightlog import FlightLog

_NUMBERED = re.compile(r"flight-(\d{6,})-\d{8}-\d{6}\.jsonl")
_OLD_NAMING = re.compile(r"flight-\d{8}-\d{6}-\d+\.jsonl")


def _order(path: Path) -> tuple[int, int, str] | None:
    """Sort key of a flight log's name (older first), or None if it is not one."""
    m = _NUMBERED.fullmatch(path.name)
    if m:
        return (1, int(m.group(1)), path.name)
    if _OLD_NAMING.fullmatch(path.name):
        return (0, 0, path.name)
    return None


class Recorder:
    """Flight logs in ``directory``; the newest ``keep`` (>= 1) are kept."""

    def __init__(self, directory: str | Path, keep: int) -> None:
        self.dir = Path(directory)
        self.keep = keep
        self.current: Path | None = None  # the log opened last: never rotated out
        self._seq = 0  # the highest sequence number this recorder has used

    def open(self, meta: dict[str, Any]) -> FlightLog:
        """Start the log of a new engagement (and drop the oldest beyond ``keep``)."""
        self.dir.mkdir(parents=True, exist_ok=True)
        self._seq = max(self._seq, self._highest()) + 1
        path = self.dir / f"flight-{self._seq:06d}-{time.strftime('%Y%m%d-%H%M%S')}.jsonl"
        log = FlightLog(path, meta)
        self.current = path
        self.rotate()
        return log

    def _highest(self) -> int:
        """The highest sequence number among the logs in the directory (0: none)."""
        keys = [k for k in map(_order, self.dir.glob("flight-*.jsonl")) if k is not None]
        return max((seq for _, seq, _ in keys), default=0)

    def logs(self) -> list[Path]:
        """The flight logs in the directory, oldest first (by sequence number, not by clock)."""
        found = [(k, p) for p in self.dir.glob("flight-*.jsonl") if (k := _order(p)) is not None]
        return [p for _, p in sorted(found)]

    def rotate(self) -> None:
        """Delete the oldest logs beyond ``keep``; never the one being written."""
        logs = self.logs()
        for old in logs[: max(0, len(logs) - self.keep)]:
            if old != self.current:
                old.unlink(missing_ok=True)
