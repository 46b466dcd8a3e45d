"""The control tick's view of the vehicle (daemon/control.py), without a link."""

from __future__ import annotations

import math
from collections import deque
from types import SimpleNamespace

import pytest

from touchdownd.daemon.control import Controller
from touchdownd.daemon.supervisor import Action, Engagement, Request, SupervisorState, supervise
from touchdownd.vehicle.port import VehicleState


def controller(cfg) -> Controller:
    detect = SimpleNamespace(alive=True, last_valid_frame_t=100.0, detection=None, detection_at=None, pad=cfg.pad)
    link = SimpleNamespace(overloaded=lambda now: False)  # health() asks the link whether it lost data
    return Controller(cfg, link, detect, None, None, lambda: 100.0, None, deque())  # type: ignore[arg-type]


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


def test_the_gimbal_pan_is_well_defined_looking_straight_down():
    """GIMBAL_DEVICE_ATTITUDE_STATUS at the nadir: the Euler yaw is undefined there (ArduPilot
    SITL's servo mount reported 0 and 180 deg by turns, which turned the tracker's prediction half
    round); the pan read is the camera's, continuous into the nadir, also for the same attitude
    written with roll and yaw 180."""
    from touchdownd.vehicle.mavlink import gimbal_from_device_status
    from touchdownd.vehicle.mavlink import quaternion_from_euler_deg as _q

    for yaw in (0.0, 30.0, -120.0, 179.0):
        for pitch in (-45.0, -89.9, -90.0):
            pan, tilt = gimbal_from_device_status({"q": _q(0.0, pitch, yaw), "flags": 44}, 0.0)
            assert pan == pytest.approx(yaw, abs=1e-6) and tilt == pytest.approx(pitch, abs=1e-6)
    pan, tilt = gimbal_from_device_status({"q": _q(180.0, -90.0, 180.0), "flags": 44}, 0.0)
    assert abs(pan) < 1e-6 and tilt == pytest.approx(-90.0)


def test_an_exception_in_the_tick_is_reported_and_holds_an_owned_vehicle(cfg):
    """Issue 27: the tick never raises; an owned vehicle is held (zero velocity, then the fallback)."""
    import asyncio
    import dataclasses

    from touchdownd.daemon.supervisor import Engagement

    sent: list[tuple[float, ...]] = []
    said: list[str] = []

    def broken_state() -> VehicleState:
        raise RuntimeError("state exploded")

    async def send_velocity(*v: float) -> None:
        sent.append(v)

    async def say(text: str, severity: int = 6) -> None:
        said.append(text)

    c = controller(cfg)
    c.vehicle = SimpleNamespace(state=broken_state, send_velocity=send_velocity, overloaded=lambda now: False)
    c.say = say
    c.sup = dataclasses.replace(c.sup, engagement=Engagement.ENGAGED, modes=("GUIDED",), engaged_t=100.0)
    asyncio.run(c.tick())  # does not raise
    assert c.sup.engagement is Engagement.HOLDING and "internal error" in c.sup.reason
    assert sent == [(0.0, 0.0, 0.0, 0.0)] and any("state exploded" in t for t in said) and c.ticks == 1
    assert any("state exploded" in e for e in c.errors)


class _Recorder:
    """A vehicle that records what the controller asks of it."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    async def set_mode(self, mode: str) -> None:
        self.calls.append(("mode", mode))

    async def land(self) -> None:
        self.calls.append(("land",))

    async def send_zoom(self, zoom: float) -> None:
        self.calls.append(("zoom", zoom))


def _px4_precland_controller(cfg) -> tuple[Controller, _Recorder]:
    import dataclasses

    from touchdownd.faults.rig import px4_modes

    dm = cfg.daemon
    camera = dataclasses.replace(dm.camera, model="h20t-zoom", zoom_control=True)
    cfg = px4_modes(dataclasses.replace(cfg, daemon=dataclasses.replace(dm, commit="precland", camera=camera)))
    c = controller(cfg)
    rec = _Recorder()
    c.vehicle = rec  # type: ignore[assignment]
    c.plnd_params = {"LTEST_SENS_ROT": 2}
    c.sup = SupervisorState(engagement=Engagement.ENGAGED, since=90.0, engaged_t=90.0, modes=("OFFBOARD",))

    async def say(text: str, severity: int) -> None:
        rec.calls.append(("say", text))

    c.say = say  # type: ignore[assignment]
    return c, rec


@pytest.mark.parametrize("estimate_age_s, precland", [(0.3, True), (1.5, False), (math.inf, False)])
def test_px4_commit_is_precland_only_on_a_fresh_estimate_and_then_zooms_out(cfg, estimate_age_s, precland):
    """PX4: PRECLAND (DO_SET_MODE) when its landing_target_estimator echoed an estimate within 1 s,
    the plain LAND otherwise; the zoom goes fully out for the precision landing only. The commit's
    mode is the one the supervisor then owns and waits for."""
    import asyncio

    from touchdownd.records import Command, Mode

    c, rec = _px4_precland_controller(cfg)
    vs = VehicleState(**{**vehicle(100.0, 0.0).__dict__, "autopilot": "px4", "flight_mode": "OFFBOARD"})
    vs = VehicleState(**{**vs.__dict__, "autopilot_target_t": 100.0 - estimate_age_s})
    asyncio.run(c._execute(Command(t=100.0, mode=Mode.COMMIT), vs, 100.0))
    acts = [x for x in rec.calls if x[0] != "say"]
    texts = [x[1] for x in rec.calls if x[0] == "say"]
    if precland:
        assert acts == [("mode", "PRECLAND"), ("zoom", 1.0)], rec.calls
        assert c.sup.request.mode == "PRECLAND" and c.sup.request.via == "mode" and "PRECLAND" in c.sup.modes
        assert any(t.startswith("commit: PRECLAND") for t in texts), texts
    else:
        assert acts == [("land",)], rec.calls
        assert c.sup.request.mode == "LAND" and c.sup.request.via == "land"
        assert any("landing_target_estimator" in t for t in texts), texts
    # once committed, a second commit tick sends nothing more
    rec.calls.clear()
    asyncio.run(c._execute(Command(t=100.05, mode=Mode.COMMIT), vs, 100.05))
    assert [x for x in rec.calls if x[0] != "say"] == []
