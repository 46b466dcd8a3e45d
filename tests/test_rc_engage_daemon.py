"""The RC-switch engage in the real daemon on the scripted copter (its RC_CHANNELS and SYS_STATUS):
engage and land, refused from a disallowed mode, stale / flapping / failsafe switches doing
nothing, a switch left in land at start, and the abort position through the abort path."""

from __future__ import annotations

import asyncio
import dataclasses
import time
from pathlib import Path

import pytest
from gcsrig import DaemonRig, mode_requests, until

from touchdownd.faults.rig import render_pad_video
from touchdownd.vehicle.mavlink import StatusTextAssembler

CH = 8
IDLE, LAND, ABORT = 1100, 1500, 1900
GUIDED, LOITER = 4, 5


@pytest.fixture(scope="module")
def pad_video(tmp_path_factory, cfg) -> Path:
    return render_pad_video(tmp_path_factory.mktemp("video") / "pad.avi", cfg)


def _switch_cfg(cfg):
    dm = cfg.daemon
    return dataclasses.replace(
        cfg,
        daemon=dataclasses.replace(
            dm,
            engage=dataclasses.replace(dm.engage, rc_channel=CH),
            safety=dataclasses.replace(dm.safety, engage_modes=("LOITER",)),
        ),
    )


def texts(rig: DaemonRig, since: float = 0.0) -> list[str]:
    """The daemon's STATUSTEXTs the copter heard (the hub forwards them to it), joined."""
    whole = StatusTextAssembler()
    out = []
    for r in rig.copter.messages("STATUSTEXT", since):
        if r.src == (1, 191):
            t = whole.add(r.src, r.fields["text"], int(r.fields.get("id", 0)))
            if t is not None:
                out.append(t)
    return out


def said(rig: DaemonRig, needle: str, since: float = 0.0) -> bool:
    return any(needle in t for t in texts(rig, since))


async def hold(rig: DaemonRig, pwm: int, seconds: float) -> None:
    rig.copter.rc_pwm = {CH: pwm}
    await asyncio.sleep(seconds)


def setpoints(rig: DaemonRig, since: float):
    return rig.copter.messages("SET_POSITION_TARGET_LOCAL_NED", since)


def test_a_switch_left_in_land_at_start_does_nothing_then_idle_then_land_engages_and_lands(cfg, tmp_path, pad_video):
    async def go():
        rig = DaemonRig(_switch_cfg(cfg), tmp_path, pad_video, mode="LOITER")
        rig.copter.rc_pwm = {CH: LAND}  # the switch is in land when the daemon starts
        try:
            t0 = time.monotonic()
            await rig.start()
            await until(lambda: said(rig, "in land without passing through idle", t0), 10.0, "the warning")
            await asyncio.sleep(1.0)
            assert not mode_requests(rig.copter, GUIDED) and not setpoints(rig, t0)
            st = rig.daemon.snapshot()["rc_engage"]
            assert st["settled"] == "land" and st["pwm"] == LAND and st["requests"]["engage"] == 0
            # RC_CHANNELS was asked for (SET_MESSAGE_INTERVAL 65)
            assert any(
                m.fields["command"] == 511 and int(m.fields["param1"]) == 65
                for m in rig.copter.messages("COMMAND_LONG", t0)
            )
            await hold(rig, IDLE, 0.8)
            t = time.monotonic()
            await hold(rig, LAND, 0.0)
            await until(lambda: mode_requests(rig.copter, GUIDED, t), 5.0, "GUIDED asked for")
            await until(lambda: said(rig, "engaged", t), 5.0, "engaged")
            assert rig.copter.mode == "GUIDED" and rig.daemon.snapshot()["engaged"]
            await until(lambda: len(setpoints(rig, t)) >= 10, 5.0, "setpoints while engaged")
            await rig.force_commit()
            await until(lambda: rig.copter.mode == "LAND", 10.0, "the autopilot's LAND at commit")
            await until(lambda: said(rig, "landed", t), 15.0, "landed")
            assert not rig.copter.armed
            ans = rig.daemon.snapshot()["rc_engage"]["last_answer"]
            assert ans == {"kind": "engage", "ok": True, "reason": "engaged"}
        finally:
            await rig.close()

    asyncio.run(go())


def test_refused_from_a_disallowed_mode_stale_flapping_and_failsafe_do_nothing_and_abort_aborts(
    cfg, tmp_path, pad_video
):
    async def go():
        rig = DaemonRig(_switch_cfg(cfg), tmp_path, pad_video, mode="ALT_HOLD")
        rig.copter.rc_pwm = {CH: IDLE}
        try:
            await rig.start()
            await asyncio.sleep(0.8)
            # 1. from ALT_HOLD (not in engage_modes): refused, nothing asked of the autopilot
            t = time.monotonic()
            await hold(rig, LAND, 0.0)
            await until(lambda: said(rig, "engage refused: vehicle in ALT_HOLD", t), 5.0, "the refusal")
            await asyncio.sleep(0.5)
            assert not mode_requests(rig.copter, GUIDED) and not setpoints(rig, t)
            # the pilot then picks LOITER with the switch still in land: an edge is needed, nothing happens
            rig.copter.mode = "LOITER"
            await asyncio.sleep(1.0)
            assert not mode_requests(rig.copter, GUIDED)
            # 2. stale: RC_CHANNELS 0.8 s apart (rc_stale_s 0.5) while the switch goes idle -> land
            await hold(rig, IDLE, 0.8)
            rig.copter.rc_period_s = 0.8
            t = time.monotonic()
            await hold(rig, LAND, 3.0)
            assert not mode_requests(rig.copter, GUIDED, t), "engaged from stale RC data"
            rig.copter.rc_period_s = 0.1
            # 3. flapping: land and idle every 0.15 s (never held 0.3 s)
            await hold(rig, IDLE, 0.8)
            t = time.monotonic()
            for k in range(20):
                await hold(rig, LAND if k % 2 == 0 else IDLE, 0.15)
            await hold(rig, IDLE, 0.5)
            assert not mode_requests(rig.copter, GUIDED, t), "a flapping switch engaged"
            # 4. the autopilot reports its RC receiver unhealthy (failsafe): its values are not the pilot's
            rig.copter.rc_receiver_ok = False
            await asyncio.sleep(0.5)
            t = time.monotonic()
            await hold(rig, LAND, 1.0)
            assert not mode_requests(rig.copter, GUIDED, t), "engaged from a receiver in failsafe"
            rig.copter.rc_receiver_ok = True
            await hold(rig, LAND, 1.0)  # the receiver back, the switch still in land: still nothing
            assert not mode_requests(rig.copter, GUIDED, t)
            # 5. now properly: idle, land -> engaged; then abort -> the abort path (zero, then LOITER)
            await hold(rig, IDLE, 0.8)
            t = time.monotonic()
            await hold(rig, LAND, 0.0)
            await until(lambda: said(rig, "engaged", t), 5.0, "engaged")
            await asyncio.sleep(0.5)
            ta = time.monotonic()
            await hold(rig, ABORT, 0.0)
            await until(lambda: said(rig, "aborted: operator", ta), 5.0, "aborted: operator")
            await until(lambda: mode_requests(rig.copter, LOITER, ta), 5.0, "the fallback LOITER")
            fallback_t = mode_requests(rig.copter, LOITER, ta)[0].t
            # served on the tick after the abort position held (rc_hold_s): from its STATUSTEXT on, zeros
            abort_texts = [r for r in rig.copter.messages("STATUSTEXT", ta) if "aborted: operator" in r.fields["text"]]
            served_t = abort_texts[0].t
            assert served_t - ta < 1.0
            zeros = [s for s in setpoints(rig, served_t + 0.06) if s.t < fallback_t]
            assert zeros and all(s.fields["vx"] == s.fields["vy"] == s.fields["vz"] == 0.0 for s in zeros)
            await until(lambda: rig.copter.mode == "LOITER", 5.0, "LOITER")
            await asyncio.sleep(0.5)
            t2 = time.monotonic()
            await asyncio.sleep(0.5)
            assert not setpoints(rig, t2)
            st = rig.daemon.snapshot()
            assert not st["engaged"] and st["reason"] == "aborted: operator"
            assert st["rc_engage"]["requests"] == {"engage": 2, "abort": 1}
        finally:
            await rig.close()

    asyncio.run(go())
