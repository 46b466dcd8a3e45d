"""systemd notification (Type=notify, WatchdogSec) without a dependency.

``notify("READY=1")`` etc. send to $NOTIFY_SOCKET when systemd set it and do
nothing otherwise, so the daemon runs the same by hand and under systemd.
"""

from __future__ import annotations

import os
import socket


def notify(state: str) -> bool:
    """Send ``state`` (e.g. READY=1, WATCHDOG=1, STOPPING=1, STATUS=...); True if sent."""
    addr = os.environ.get("NOTIFY_SOCKET")
    if not addr:
        return False
    if addr.startswith("@"):
        addr = "\0" + addr[1:]  # abstract namespace
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            s.connect(addr)
            s.sendall(state.encode())
        return True
    except OSError:
        return False


def watchdog_period_s() -> float | None:
    """Half the watchdog interval systemd expects pings at (None: no watchdog)."""
    usec = os.environ.get("WATCHDOG_USEC")
    pid = os.environ.get("WATCHDOG_PID")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    try:
        return int(usec) / 2e6
    except ValueError:
        return None
