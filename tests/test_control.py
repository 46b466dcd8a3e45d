"""The control tick's view of the vehicle (daemon/control.py), without a link."""

from __future__ import annotations

import math
from collections import deque
from types import SimpleNamespace

from touchdownd.daemon.control import Controller
from touchdownd.daemon.supervisor import Action, Engagement, Request, SupervisorState, supervise
from touchdownd.vehicle.port import VehicleState


def controller(cfg) -> Controller:
    detect = SimpleNamespace(alive=True, last_valid_frame_t=100.0, detection=None, detection_at=None, pad=cfg.pad)
    return Controller(cfg, None, detect, None, None, lambda: 100.0, None, deque())  # type: ignore[arg-type]


def vehicle(now: float, heartbeat_age_s: float) -> VehicleState:
    return VehicleState(
        t=now,
        heartbeat_t=now - heartbeat_age_s,
        flight_mode="GUIDED",
        armed=True,
        in_air=True,
        heading_deg=0.0,
        altitude_m=10.0,
        north_m=0.0,
        east_m=0.0,
        battery_pct=80.0,
    )


def test_a_heartbeat_older_than_the_telemetry_timeout_is_stale_telemetry(cfg):
    c = controller(cfg)
    lim = cfg.daemon.safety
    s, d = supervise(SupervisorState(), c.health(vehicle(100.0, 0.1), 100.0), 100.0, lim, Request("engage"))
    assert s.engagement is Engagement.ENGAGED
    # attitude fresh, heartbeat (the flight mode) 1.2 s old with a 1 s timeout: no mode information
    h = c.health(vehicle(101.0, lim.telemetry_timeout_s + 0.2), 101.0)
    s, d = supervise(s, h, 101.0, lim)
    assert d.action is Action.ZERO and "stale telemetry" in s.reason
    # and within the timeout it is fresh
    h = c.health(vehicle(101.0, lim.telemetry_timeout_s - 0.2), 101.0)
    assert h.telemetry_t == 101.0 - lim.telemetry_timeout_s + 0.2


def test_refusals_reach_the_supervisor(cfg):
    c = controller(cfg)
    vs = vehicle(100.0, 0.0)
    vs = VehicleState(**{**vs.__dict__, "mode_refused_t": 99.5, "refusal": "DENIED"})
    h = c.health(vs, 100.0)
    assert h.mode_refused_t == 99.5 and h.refusal == "DENIED" and math.isinf(h.land_refused_t)
