"""How ``touchdownd.sitl.fly`` engages the daemon besides its own NAV_LAND (``--engage``).

* ``rc``: the pilot's RC switch (``daemon.engage.rc_channel``). SITL has no transmitter here:
  the switch is RC_CHANNELS_OVERRIDE on ``--rc-channel`` from the ground station (what
  MAVProxy's ``rc 8 1500`` sends), which ArduPilot reports in RC_CHANNELS as the channel's
  value. With ``--rc-refused-from MODE`` the switch is first moved idle -> land in that mode
  (not in ``daemon.safety.engage_modes``: LOITER only): the daemon must refuse and never ask
  for GUIDED; then the pilot switches to LOITER, moves the switch back to idle and to land.
* ``gcs``: the user's own ground station engages (``sitl/run-ardupilot.sh --gcs PORT``):
  wait up to ``--gcs-wait-s`` for touchdownd's "engaged".

Times: s (``time.monotonic``); PWM: µs.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

ALT_HOLD, GUIDED, LOITER = 2, 4, 5
COPTER_MODES = {"STABILIZE": 0, "ALT_HOLD": ALT_HOLD, "GUIDED": GUIDED, "LOITER": LOITER, "POSHOLD": 16}
RC_IDLE, RC_LAND, RC_ABORT = 1100, 1500, 1900  # inside the default daemon.engage.rc_bands


def add_arguments(p: argparse.ArgumentParser) -> None:
    """fly.py's ``--engage`` options."""
    g = p.add_argument_group("engaging (--engage)")
    g.add_argument(
        "--engage",
        choices=("mavlink", "rc", "gcs"),
        default="mavlink",
        help="mavlink: fly.py sends NAV_LAND to 191; rc: an RC switch (RC override); gcs: wait for the user's "
        "ground station (run-ardupilot.sh --gcs)",
    )
    g.add_argument("--rc-channel", type=int, default=8, help="--engage rc: the switch's channel (1..8)")
    g.add_argument(
        "--rc-refused-from",
        choices=sorted(set(COPTER_MODES) - {"LOITER", "GUIDED"}),
        default=None,
        help="--engage rc: first try from this mode (not allowed: refused), then from LOITER",
    )
    g.add_argument("--gcs-wait-s", type=float, default=600.0, help="--engage gcs: how long to wait for the engage")


def daemon_settings(a: argparse.Namespace) -> tuple[str, str]:
    """(lines of the daemon section, keys inside its ``safety`` mapping) for ``--engage`` (a namespace
    without it: the default, ``mavlink``)."""
    if getattr(a, "engage", "mavlink") != "rc":
        return "", ""
    return f"  engage: {{rc_channel: {a.rc_channel}}}\n", ", engage_modes: [LOITER]"


def _texts_since(gcs: Any, t: float) -> list[str]:
    return [x for ts, x in gcs.texts if ts >= t]


def _switch(gcs: Any, a: argparse.Namespace, pwm: int, seconds: float) -> None:
    """Hold the switch at ``pwm`` for ``seconds`` (the override goes out with the centred sticks)."""
    gcs.rc_extra = {a.rc_channel: pwm}
    gcs.idle(seconds)


def _mode(gcs: Any, mode: int, what: str) -> None:
    gcs.set_mode(mode)
    gcs.wait(lambda: gcs.mode() == mode, 10, what)


def rc_engage(gcs: Any, a: argparse.Namespace) -> dict[str, Any]:
    """Engage by the switch (module docstring); returns the summary's ``engage`` part. Raises
    TimeoutError when the engage does not happen."""
    out: dict[str, Any] = {"by": "rc", "channel": a.rc_channel}
    _switch(gcs, a, RC_IDLE, 2.0)
    if a.rc_refused_from:
        mode = COPTER_MODES[a.rc_refused_from]
        _mode(gcs, mode, a.rc_refused_from)
        _switch(gcs, a, RC_IDLE, 1.5)
        t = time.monotonic()
        _switch(gcs, a, RC_LAND, 0.0)
        try:
            gcs.wait(lambda: any("engage refused" in x for x in _texts_since(gcs, t)), 10, "the refusal")
        except TimeoutError:
            out["refusal"] = None
        else:
            out["refusal"] = next(x for x in _texts_since(gcs, t) if "engage refused" in x)
        _switch(gcs, a, RC_LAND, 2.0)  # time for a wrong GUIDED to show
        out["refused_from"] = a.rc_refused_from
        out["mode_after_refusal"] = gcs.mode()
        out["refused"] = out["refusal"] is not None and gcs.mode() == mode
        _mode(gcs, LOITER, "LOITER after the refusal")
        gcs.idle(1.0)
        out["engaged_without_an_edge"] = any("engaged" in x for x in _texts_since(gcs, t))
        _switch(gcs, a, RC_IDLE, 1.5)
    t = time.monotonic()
    _switch(gcs, a, RC_LAND, 0.0)
    gcs.wait(lambda: any("touchdownd: engaged" in x for x in _texts_since(gcs, t)), 15, "engaged by the RC switch")
    out["engaged_after_s"] = round(time.monotonic() - t, 2)
    return out


def gcs_engage(gcs: Any, a: argparse.Namespace) -> dict[str, Any]:
    """Wait for the user's ground station to engage (``--gcs-wait-s``)."""
    t = time.monotonic()
    print(f"touchdownd is ready: engage it from your ground station (waiting {a.gcs_wait_s:g} s)", file=sys.stderr)
    gcs.wait(lambda: any("touchdownd: engaged" in x for x in _texts_since(gcs, t)), a.gcs_wait_s, "engaged by the GCS")
    return {"by": "gcs", "engaged_after_s": round(time.monotonic() - t, 2)}
