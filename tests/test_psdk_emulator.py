"""The emulator's bridge rules (touchdownd.psdk.emulator.BridgeRules) on a simulated clock, over
every phase of the 50 Hz loop, as psdk/tests/test_bridge.c measures the C bridge: the first zero
no later than 200 ms after the last setpoint, the release no later than 500 ms after the last
message; one stick sample beyond 10 % is no override, two are; the clamps. And the emulated
aircraft: first-order velocity, landing (with and without landing protection)."""

from __future__ import annotations

import math

import pytest

from touchdownd.psdk.emulator import BridgeRules, EmulatedAircraft, Limits
from touchdownd.psdk.protocol import DEADMAN_MS, LOOP_PERIOD_MS, SILENCE_MS

VEL = {"type": "velocity", "forward": 2.0, "right": 0.0, "up": 0.0, "yaw_rate": 0.0}


def engaged() -> tuple[BridgeRules, EmulatedAircraft, list[dict]]:
    ac = EmulatedAircraft()
    out: list[dict] = []
    r = BridgeRules(ac, out.append, Limits())
    r.connect(0.0)
    assert r.message({"type": "hello", "protocol": 1}, 0.0)
    r.message({"type": "acquire"}, 0.0)
    assert r.state == "active" and ac.authority == "psdk"
    return r, ac, out


def zeros(ac: EmulatedAircraft) -> int:
    return sum(1 for k, v in ac.calls if k == "joystick" and v == (0.0, 0.0, 0.0, 0.0))


def test_deadman_and_silence_bounds_over_every_loop_phase():
    dead, silent = [], []
    for phase in range(LOOP_PERIOD_MS):
        r, ac, out = engaged()
        t, last, zero_at, release_at = 0, -1, None, None
        for tick in range(phase, 3000, LOOP_PERIOD_MS):
            while t <= tick and t < 1000:  # setpoints at 20 Hz until 1 s
                r.message(VEL, t)
                last, t = t, t + 50
            z, rel = zeros(ac), sum(1 for k, _ in ac.calls if k == "release")
            r.tick(tick)
            if zero_at is None and zeros(ac) > z:
                zero_at = tick
            if release_at is None and sum(1 for k, _ in ac.calls if k == "release") > rel:
                release_at = tick
        assert zero_at is not None and release_at is not None
        dead.append(zero_at - last)
        silent.append(release_at - last)
        assert [m["event"] for m in out if m["type"] == "event"] == ["deadman", "silence"]
        assert r.state == "idle" and sum(1 for k, _ in ac.calls if k == "obtain") == 1  # never re-acquires
    print(f"emulator deadman: first zero {min(dead)}-{max(dead)} ms after the last setpoint")
    print(f"emulator silence: released {min(silent)}-{max(silent)} ms after the last message")
    assert max(dead) <= DEADMAN_MS and min(dead) > DEADMAN_MS - LOOP_PERIOD_MS
    assert max(silent) <= SILENCE_MS and min(silent) > SILENCE_MS - LOOP_PERIOD_MS


def test_one_stick_sample_is_noise_two_are_the_pilot():
    r, ac, out = engaged()
    r.message(VEL, 0.0)
    for s in ((0.0, 0.0, 0.0, 0.2), (0.05, 0.0, 0.0, 0.0), (0.0, 0.0, -0.2, 0.0)):
        r.rc(s)
    assert r.state == "active"
    r.rc((0.0, 0.0, -0.2, 0.0))
    assert r.state == "latched" and ac.authority == "rc" and ac.calls[-2] == ("joystick", (0.0, 0.0, 0.0, 0.0))
    assert out[-1]["event"] == "override" and "yaw stick (20 %" in out[-1]["reason"]
    r.message({**VEL, "id": 4}, 10.0)
    assert out[-1]["ok"] is False and "latched" in out[-1]["error"]
    assert r.rc((math.nan, 0.0, 0.0, 0.0)) is None and r.stick_over == 1  # NaN counts as moved


def test_clamps_and_refusals():
    r, ac, out = engaged()
    r.message({"type": "velocity", "forward": 30, "right": -30, "up": -9, "yaw_rate": 500}, 0.0)
    r.tick(10.0)
    assert ac.command == (5.0, -5.0, -1.5, 60.0)
    r.message({"type": "velocity", "forward": 1, "right": 0, "up": 0, "yaw_rate": float("inf")}, 20.0)
    assert out[-1]["ok"] is False and "yaw_rate" in out[-1]["error"]


def test_the_aircraft_follows_the_joystick_and_lands():
    ac = EmulatedAircraft(height_m=10.0, heading_deg=90.0)
    assert ac.obtain() == 0
    ac.joystick(2.0, 0.0, 0.0, 0.0)
    for _ in range(500):  # 10 s at 50 Hz
        ac.step(0.02)
    assert ac.vel_ned[1] == pytest.approx(2.0, abs=1e-3) and abs(ac.vel_ned[0]) < 1e-6  # facing east
    ac.land()
    for _ in range(2000):
        ac.step(0.02)
    assert ac.flight_status == "stopped" and ac.height_m == 0.0 and ac.authority == "rc"
    prot = EmulatedAircraft(height_m=3.0, landing_protection=True)
    prot.land()
    for _ in range(1000):
        prot.step(0.02)
    assert prot.flight_status == "in_air" and prot.height_m == pytest.approx(0.7, abs=0.05)
    prot.confirm_land()
    for _ in range(500):
        prot.step(0.02)
    assert prot.flight_status == "stopped"
    assert EmulatedAircraft(flight_status="stopped").obtain() != 0  # no joystick on the ground


def test_the_emulated_gimbal_turns_to_an_angle_at_its_rate_and_its_yaw_follows_the_aircraft():
    ac = EmulatedAircraft(gimbal_pitch=0.0, gimbal_yaw=-10.0)
    ac.gimbal_angle(-90.0, 20.0)  # 90 deg down, 30 deg right
    ac.step(0.5)
    assert ac.gimbal_pitch == pytest.approx(-45.0) and ac.gimbal_yaw == pytest.approx(20.0)
    ac.step(0.5)
    assert ac.gimbal_pitch == pytest.approx(-90.0) and ac.gimbal_target is None
    ac.obtain()
    ac.joystick(0.0, 0.0, 0.0, 30.0)
    for _ in range(100):
        ac.step(0.02)
    assert ac.heading_deg > 30.0 and ac.gimbal_yaw == pytest.approx(20.0)  # from the nose: it turned with it


def test_a_gimbal_speed_command_lasts_a_tenth_of_a_second():
    ac = EmulatedAircraft(gimbal_pitch=-45.0, gimbal_yaw=0.0)
    ac.gimbal_speed(-10.0, 20.0)
    for _ in range(50):  # 1 s, no further command
        ac.step(0.02)
    assert ac.gimbal_pitch == pytest.approx(-46.0) and ac.gimbal_yaw == pytest.approx(2.0)


def test_the_emulated_zoom_lens_moves_at_its_rate():
    ac = EmulatedAircraft(zoom=1.0, zoom_rate_per_s=2.0)
    assert ac.zoom_target == 1.0  # it starts where it is
    ac.set_zoom(4.0)
    for _ in range(50):  # 1 s: x2
        ac.step(0.02)
    assert ac.zoom == pytest.approx(2.0)
    for _ in range(100):  # another 2 s: there (x4 at most), and it stays
        ac.step(0.02)
    assert ac.zoom == 4.0
    ac.set_zoom(1.0)
    for _ in range(25):  # back out: /2 per second
        ac.step(0.02)
    assert ac.zoom == pytest.approx(4.0 / math.sqrt(2.0))
