"""The RC-switch engage (``touchdownd.daemon.rc_engage``): the switch's debounce and edges, what
its positions submit to the daemon's intake, the configuration's checks, and the one
allowed-mode rule every engage shares (``supervisor.engage_refusal``)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from touchdownd.config import ConfigError, EngageConfig, RcBandsConfig, config_from_dict, load_config
from touchdownd.daemon.commands import CommandIntake
from touchdownd.daemon.rc_engage import RcEngage, RcSwitch
from touchdownd.daemon.supervisor import Engagement, Health, Request, SupervisorState, engage_refusal, supervise
from touchdownd.vehicle.port import RcSample

CH = 8
IDLE, LAND, ABORT, BETWEEN = 1100, 1500, 1900, 1350  # µs, in the default bands (1350: in none)


def sample(t: float, pwm: int, chancount: int = 16, ok: bool = True) -> RcSample:
    chans = [1500] * 18
    chans[CH - 1] = pwm
    return RcSample(t, tuple(chans), chancount, ok)


def switch(hold_s: float = 0.3, hold_messages: int = 3, stale_s: float = 0.5) -> RcSwitch:
    return RcSwitch(CH, RcBandsConfig(), hold_s, hold_messages, stale_s)


def feed(sw: RcSwitch, t0: float, pwm: int, seconds: float, period: float = 0.1) -> list[str]:
    """Samples of ``pwm`` every ``period`` s for ``seconds`` from ``t0``: the events they caused."""
    out = []
    n = round(seconds / period)
    for k in range(n):
        ev = sw.sample(sample(t0 + k * period, pwm))
        if ev is not None:
            out.append(ev.kind)
    return out


# ------------------------------------------------------------------ the switch
def test_idle_then_land_engages_once_after_the_hold():
    sw = switch()
    assert feed(sw, 0.0, IDLE, 0.5) == ["ready"]
    events = []
    for k in range(10):  # land from t = 0.5 s, every 0.1 s
        ev = sw.sample(sample(0.5 + 0.1 * k, LAND))
        events.append(None if ev is None else ev.kind)
    # the 4th land sample is the first with 3 messages *and* 0.3 s of land: then once only
    assert events == [None, None, None, "engage", None, None, None, None, None, None]


def test_a_switch_found_in_land_at_start_does_not_engage_until_it_passes_through_idle():
    sw = switch()
    assert feed(sw, 0.0, LAND, 1.0) == ["land_without_idle"]
    assert feed(sw, 1.0, ABORT, 0.5) == ["abort"]
    assert feed(sw, 1.5, LAND, 0.5) == ["land_without_idle"]  # abort -> land is not idle -> land
    assert feed(sw, 2.0, IDLE, 0.5) == ["ready"]
    assert feed(sw, 2.5, LAND, 0.5) == ["engage"]


def test_a_flapping_switch_never_settles():
    sw = switch()
    feed(sw, 0.0, IDLE, 0.5)
    t, events = 0.5, []
    for k in range(40):  # land and idle alternating every 0.1 s (each held 0.2 s, 2 messages)
        pwm = LAND if (k // 2) % 2 == 0 else IDLE
        ev = sw.sample(sample(t + 0.1 * k, pwm))
        if ev is not None:
            events.append(ev.kind)
    assert events == []
    assert sw.settled == "idle"


def test_a_value_between_bands_is_no_position_and_does_not_restart_the_edge():
    sw = switch()
    feed(sw, 0.0, IDLE, 0.5)
    assert feed(sw, 0.5, BETWEEN, 0.5) == []  # the switch moving: nothing, idle still the last position
    assert sw.run_band is None and sw.settled == "idle"
    assert feed(sw, 1.0, LAND, 0.5) == ["engage"]


def test_stale_rc_data_is_no_data_and_the_switch_must_pass_through_idle_again():
    sw = switch(stale_s=0.5)
    feed(sw, 0.0, IDLE, 0.5)
    # RC_CHANNELS arriving 0.8 s apart (a lossy link): every sample follows a gap: never a position
    events = [sw.sample(sample(1.2 + 0.8 * k, LAND)) for k in range(10)]
    assert all(e is None for e in events[1:]) and events[0] is not None and events[0].kind == "lost"
    assert sw.settled is None
    # the link recovers with the switch still in land: that is no engage
    assert feed(sw, 10.0, LAND, 1.0) == ["land_without_idle"]


@pytest.mark.parametrize(
    "bad",
    [
        {"ok": False},  # the autopilot reports its RC receiver unhealthy (failsafe)
        {"chancount": 6},  # the receiver does not deliver channel 8
        {"pwm": 0},  # no value
        {"pwm": 65535},
    ],
    ids=["receiver-failsafe", "channel-not-delivered", "pwm-0", "pwm-65535"],
)
def test_unusable_rc_data_forgets_the_position(bad):
    sw = switch()
    feed(sw, 0.0, IDLE, 0.5)
    pwm = bad.get("pwm", LAND)
    ev = sw.sample(sample(0.5, pwm, bad.get("chancount", 16), bad.get("ok", True)))
    assert ev is not None and ev.kind == "lost" and sw.settled is None
    # while the data stays unusable nothing happens, and after it, land needs idle first
    assert sw.sample(sample(0.6, pwm, bad.get("chancount", 16), bad.get("ok", True))) is None
    assert feed(sw, 0.7, LAND, 1.0) == ["land_without_idle"]


# ------------------------------------------------------------------ into the intake
class _Intake:
    """A real CommandIntake with the default pads, and what its requests were."""

    def __init__(self, terrain_ok: bool = False) -> None:
        cfg = load_config()
        self.cfg = cfg

        def pad_choice(n: int):
            pads = cfg.daemon.pads
            if n == 0:
                return cfg.pad, ""
            return (pads[n - 1], "") if 1 <= n <= len(pads) else (None, f"unknown pad {n}")

        async def ack(ic, result, reason):  # never called for RC requests
            raise AssertionError("an RC request was answered with a COMMAND_ACK")

        async def say(text, severity):
            pass

        self.now = 100.0
        self.intake = CommandIntake(
            191, (255,), pad_choice, ack, say, lambda: self.now, lambda: None if terrain_ok else "no classifier"
        )


def _rc(intake: CommandIntake, **kw) -> RcEngage:
    said: list[str] = []

    async def say(text, severity):
        said.append(text)

    e = RcEngage(dataclasses.replace(EngageConfig(), rc_channel=CH, **kw), intake, say, lambda: 100.0)
    e.said = said  # type: ignore[attr-defined]
    return e


def _feed(e: RcEngage, t0: float, pwm: int, seconds: float) -> None:
    for k in range(round(seconds / 0.1)):
        e.on_sample(sample(t0 + 0.1 * k, pwm))


def test_land_submits_an_engage_of_the_configured_pad_and_abort_the_abort_slot():
    box = _Intake()
    e = _rc(box.intake)
    _feed(e, 99.0, IDLE, 0.5)
    assert not box.intake.engages and not box.intake.aborts
    _feed(e, 99.5, LAND, 0.5)
    p = box.intake.take(box.now)
    assert p is not None and p.request == Request("engage", "rc:8") and p.pad == box.cfg.pad and not p.terrain
    assert box.intake.take(box.now) is None  # one engage for one switch movement
    _feed(e, 100.0, ABORT, 0.5)
    a = box.intake.take(box.now)
    assert a is not None and a.request == Request("abort", "rc:8")
    assert e.status(100.5)["requests"] == {"engage": 1, "abort": 1}


def test_rc_pad_picks_a_pad_or_unmarked_ground_through_the_intakes_own_check():
    box = _Intake()
    e = _rc(box.intake, rc_pad=2)
    _feed(e, 99.0, IDLE, 0.5)
    _feed(e, 99.5, LAND, 0.5)
    assert box.intake.take(box.now).pad == box.cfg.daemon.pads[1]
    # unmarked ground with no classifier configured: denied by the intake, nothing queued, said
    box = _Intake(terrain_ok=False)
    e = _rc(box.intake, rc_pad=-1)
    _feed(e, 99.0, IDLE, 0.5)
    _feed(e, 99.5, LAND, 0.5)
    assert box.intake.take(box.now) is None
    assert e.last_answer is not None and not e.last_answer[1] and "unmarked ground" in e.last_answer[2]
    box = _Intake(terrain_ok=True)
    e = _rc(box.intake, rc_pad=-1)
    _feed(e, 99.0, IDLE, 0.5)
    _feed(e, 99.5, LAND, 0.5)
    p = box.intake.take(box.now)
    assert p is not None and p.terrain and p.pad == ""


# ------------------------------------------------------------------ the allowed-mode rule
L = dataclasses.replace(load_config().daemon.safety, engage_modes=("LOITER", "POSHOLD"))


def _healthy(mode: str) -> Health:
    return Health(t=10.0, telemetry_t=9.9, flight_mode=mode, armed=True, in_air=True, camera_frame_t=9.9)


def test_an_engage_from_a_mode_not_in_engage_modes_is_refused_by_the_shared_rule():
    assert engage_refusal(_healthy("LOITER"), L) is None
    why = engage_refusal(_healthy("ALT_HOLD"), L)
    assert why is not None and "ALT_HOLD" in why and "LOITER, POSHOLD" in why
    # supervise (every engage: MAVLink, socket, RC) uses it: refused, nothing asked of the autopilot
    s, d = supervise(SupervisorState(), _healthy("ALT_HOLD"), 10.0, L, Request("engage", "rc:8"))
    assert s.engagement is Engagement.IDLE and d.set_mode is None and d.answer is not None and not d.answer[0]
    s, d = supervise(SupervisorState(), _healthy("LOITER"), 10.0, L, Request("engage", "mavlink:255"))
    assert s.engagement is Engagement.ENGAGING and d.set_mode == "GUIDED"
    # empty: any mode (the default)
    assert engage_refusal(_healthy("ALT_HOLD"), dataclasses.replace(L, engage_modes=())) is None


# ------------------------------------------------------------------ configuration
def _cfg(engage: dict, safety: dict | None = None, daemon: dict | None = None):
    from touchdownd.config import DEFAULT_CONFIG, _read_yaml

    data = _read_yaml(DEFAULT_CONFIG)
    data["daemon"]["engage"] = {**data["daemon"]["engage"], **engage}
    data["daemon"]["safety"] = {**data["daemon"]["safety"], **(safety or {})}
    data["daemon"].update(daemon or {})
    return config_from_dict(data, "test.yaml")


def test_the_shipped_config_has_the_switch_off():
    en = load_config().daemon.engage
    assert en.rc_channel == 0 and en.rc_bands.idle[1] < en.rc_bands.land[0] < en.rc_bands.land[1] < en.rc_bands.abort[0]


def test_a_configured_switch_loads():
    cfg = _cfg({"rc_channel": 8, "rc_bands": {"idle": [900, 1200], "land": [1800, 2100], "abort": [1300, 1700]}},
               {"engage_modes": ["LOITER"]})  # fmt: skip
    assert cfg.daemon.engage.rc_channel == 8 and cfg.daemon.engage.rc_bands.abort == (1300, 1700)


@pytest.mark.parametrize(
    ("engage", "safety", "daemon", "needle"),
    [
        ({"rc_bands": {"land": [1200, 1600]}}, None, None, "daemon.engage.rc_bands.land = [1200, 1600] overlaps"),
        ({"rc_bands": {"abort": [1500, 1500]}}, None, None, "daemon.engage.rc_bands.abort = [1500, 1500]"),
        ({"rc_bands": {"idle": [1600, 1650]}}, None, None, "overlaps daemon.engage.rc_bands.land"),
        ({"rc_bands": {"idle": [700, 1000]}}, None, None, "daemon.engage.rc_bands.idle[0] = 700"),
        ({"rc_channel": 19}, None, None, "daemon.engage.rc_channel = 19"),
        ({"rc_channel": 8}, None, None, "daemon.safety.engage_modes = []"),
        ({"rc_channel": 8, "rc_pad": 9}, {"engage_modes": ["LOITER"]}, None, "daemon.engage.rc_pad = 9"),
        ({"rc_channel": 8, "rc_pad": -1}, {"engage_modes": ["LOITER"]}, None, "daemon.engage.rc_pad = -1"),
        ({"rc_hold_messages": 0}, None, None, "daemon.engage.rc_hold_messages = 0"),
        ({}, {"engage_modes": ["loiter"]}, None, "daemon.safety.engage_modes[0] = 'loiter'"),
        ({"rc_bands": {"off": [800, 1300]}}, None, None, "daemon.engage.rc_bands.off"),
    ],
)
def test_bad_switch_settings_name_the_key(engage, safety, daemon, needle):
    with pytest.raises(ConfigError) as e:
        _cfg(engage, safety, daemon)
    assert needle in str(e.value), str(e.value)


def test_yaml_off_key_is_named_not_silently_taken():
    """``off:`` unquoted is YAML's false: the band is called ``idle``, and ``off`` is an unknown key."""
    import yaml

    from touchdownd.config import DEFAULT_CONFIG, _read_yaml

    data = _read_yaml(DEFAULT_CONFIG)
    data["daemon"]["engage"]["rc_bands"] = yaml.safe_load("{off: [800, 1300]}")
    with pytest.raises(ConfigError, match="rc_bands.False"):
        config_from_dict(data, "test.yaml")


def test_status_reports_the_switch():
    box = _Intake()
    e = _rc(box.intake)
    assert e.status(100.0)["age_s"] is None
    _feed(e, 99.0, IDLE, 0.5)
    st = e.status(99.5)
    assert st["settled"] == "idle" and st["pwm"] == IDLE and st["channel"] == CH and math.isclose(st["age_s"], 0.1)


# ------------------------------------------------------------------ the vehicle adapter
def test_the_vehicle_hands_each_autopilot_rc_channels_to_the_listener_with_the_receivers_health():
    from touchdownd.vehicle.mavsdk_vehicle import MavsdkVehicle

    v = MavsdkVehicle("udpin://127.0.0.1:14999")  # not connected: messages are handed in directly
    got: list[RcSample] = []
    v.on_rc_channels(got.append)
    f = {"time_boot_ms": 1, "chancount": 8, **{f"chan{i}_raw": 1000 + i for i in range(1, 19)}, "rssi": 255}
    assert v.handle("RC_CHANNELS", 1, f, 5.0)
    assert got == [RcSample(5.0, tuple(1000 + i for i in range(1, 19)), 8, True)]
    v.handle("RC_CHANNELS", 154, f, 5.1)  # another component's: not the autopilot's RC
    assert len(got) == 1
    bit = 0x10000  # MAV_SYS_STATUS_SENSOR_RC_RECEIVER
    unhealthy = {"battery_remaining": 80, "onboard_control_sensors_present": bit, "onboard_control_sensors_health": 0}
    assert v.handle("SYS_STATUS", 1, unhealthy, 5.2)
    assert v.handle("RC_CHANNELS", 1, f, 5.3) and got[-1].receiver_ok is False
    healthy = {**unhealthy, "onboard_control_sensors_health": bit}
    assert v.handle("SYS_STATUS", 1, healthy, 5.4)
    assert v.handle("RC_CHANNELS", 1, f, 5.5) and got[-1].receiver_ok is True
    for bad in ({"chancount": 8}, {**f, "chan8_raw": -1}, {**f, "chan3_raw": 1.5}, {**f, "chancount": None}):
        assert not v.handle("RC_CHANNELS", 1, bad, 6.0)  # rejected (counted), never handed on
    assert len(got) == 3 and v.rejected.counts["RC_CHANNELS"] == 4

    def broken(sample: RcSample) -> None:
        raise RuntimeError("listener bug")

    v.on_rc_channels(broken)  # a listener's failure neither rejects the message nor stops the others
    assert v.handle("RC_CHANNELS", 1, f, 7.0) and len(got) == 4


def test_the_generated_daemon_config_has_the_rc_switch_only_with_engage_rc(tmp_path):
    """fly.py's daemon config for ``--engage rc``: the switch on channel N and engages only from
    LOITER (what the SITL test's refusal relies on); without it, neither. No SITL needed."""
    import argparse

    from touchdownd.config import load_config
    from touchdownd.sitl.fly import _config

    for engage, channel in (("mavlink", 0), ("gcs", 0), ("rc", 7)):
        a = argparse.Namespace(
            daemon_connection="tcpout://127.0.0.1:5763", bridge_port=8554, camera="h20t-zoom", zoom=3.0,
            pad="visual-concentric", commit="touchdownd", engage=engage, rc_channel=7,
        )  # fmt: skip
        path = tmp_path / f"{engage}.yaml"
        _config(path, a, tmp_path / "s.sock", tmp_path / "flights")
        dm = load_config(path).daemon
        assert dm.engage.rc_channel == channel
        assert dm.safety.engage_modes == (("LOITER",) if engage == "rc" else ())
        assert dm.safety.max_distance_m == 100  # the run's own safety settings kept beside it
