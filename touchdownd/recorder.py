"""Flight recorder: one flight log per engagement, oldest ones rotated out.

Files are ``DIR/flight-YYYYmmdd-HHMMSS-N.jsonl`` in the same format as
``touchdownd demo`` writes (``touchdownd.flightlog``), so ``touchdownd plot``
and ``touchdownd replay`` read both.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from touchdownd.flightlog import FlightLog


class Recorder:
    def __init__(self, directory: str | Path, keep: int) -> None:
        self.dir = Path(directory)
        self.keep = keep
        self._n = 0

    def open(self, meta: dict[str, Any]) -> FlightLog:
        """Start the log of a new engagement (and drop the oldest beyond ``keep``)."""
        self.dir.mkdir(parents=True, exist_ok=True)
        self._n += 1
        path = self.dir / f"flight-{time.strftime('%Y%m%d-%H%M%S')}-{self._n}.jsonl"
        log = FlightLog(path, meta)
        self.rotate()
        return log

    def logs(self) -> list[Path]:
        return sorted(self.dir.glob("flight-*.jsonl"), key=lambda p: (p.stat().st_mtime, p.name))

    def rotate(self) -> None:
        logs = self.logs()
        for old in logs[: max(0, len(logs) - self.keep)]:
            old.unlink(missing_ok=True)
