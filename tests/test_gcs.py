"""Ground stations: the MAVProxy module (``touchdownd.gcs.mavproxy_touchdownd``) and the
QGroundControl actions file (``touchdownd/gcs/qgc/touchdownd-actions.json``).

What each command or button sends is checked against the daemon's own command parser
(``CommandIntake.on_mavlink``); the module is loaded the way MAVProxy loads modules into a
minimal MAVProxy (``gcsrig.MiniMavproxy``) and lands the scripted copter through the real
daemon behind a mavlink-router-like hub. With ``TOUCHDOWND_MAVPROXY`` naming a real
``mavproxy.py`` (a MAVProxy install of its own: MAVProxy 1.8 pulls in vtk and opencv-python,
which is why it is no dependency here) the same landing is flown by the real MAVProxy.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from gcsrig import DaemonRig, MiniMavproxy, end_group, install_fake_mp_module, mode_requests, until

import touchdownd
from touchdownd.config import DaemonConfig
from touchdownd.daemon import commands as dc
from touchdownd.daemon.commands import CommandIntake
from touchdownd.faults.rig import render_pad_video
from touchdownd.gcs import QGC_ACTIONS
from touchdownd.gcs import mavproxy_touchdownd as mp
from touchdownd.vehicle import mavlink as mv
from touchdownd.vehicle.port import IncomingCommand

GUIDED, LOITER, LAND = 4, 5, 9


# ------------------------------------------------------------------ the daemon's own parser
class Intake:
    """The daemon's CommandIntake with the shipped pads; a terrain-capable vehicle when ``terrain``."""

    def __init__(self, cfg, terrain: bool = True) -> None:
        self.acks: list[tuple[int, int, int]] = []

        def pad_choice(n: int):
            pads = cfg.daemon.pads
            if n == 0:
                return cfg.pad, ""
            return (pads[n - 1], "") if 1 <= n <= len(pads) else (None, f"unknown pad {n}")

        async def ack(ic, result, reason):
            self.acks.append((ic.command, result, reason))

        async def say(text, severity):
            pass

        self.intake = CommandIntake(
            cfg.daemon.component_id,
            cfg.daemon.allowed_systems,
            pad_choice,
            ack,
            say,
            time.monotonic,
            lambda: None if terrain else "no classifier",
        )

    def send(self, command: int, params: tuple[float, ...], component: int, source: int = 255):
        """One COMMAND_LONG as the daemon receives it; the request it queued (None: not queued)."""
        self.intake.on_mavlink(IncomingCommand(command, tuple(params), source, 190, component))
        return self.intake.take(time.monotonic())


def test_the_modules_numbers_are_the_daemons():
    assert mp.NAV_LAND == mv.MAV_CMD_NAV_LAND and mp.USER_1 == mv.MAV_CMD_USER_1
    assert mp.TERRAIN_PARAM3 == dc.TERRAIN_PARAM3
    assert mp.DEFAULT_COMPONENT == DaemonConfig().component_id == 191
    codes = {dc.REASON_SOURCE, dc.REASON_PAD, dc.REASON_REFUSED, dc.REASON_BUSY, dc.REASON_TERRAIN}
    assert set(mp.REASONS) == codes


def test_each_module_command_is_taken_by_the_daemons_parser(cfg):
    box = Intake(cfg)
    c = mp.command_for(["land"])
    p = box.send(c.command, c.params, mp.DEFAULT_COMPONENT)
    assert p is not None and p.request.kind == "engage" and p.pad == cfg.pad and not p.terrain
    c = mp.command_for(["land", "2"])
    p = box.send(c.command, c.params, mp.DEFAULT_COMPONENT)
    assert p is not None and p.pad == cfg.daemon.pads[1]
    c = mp.command_for(["terrain"])
    p = box.send(c.command, c.params, mp.DEFAULT_COMPONENT)
    assert p is not None and p.request.kind == "engage" and p.terrain
    c = mp.command_for(["abort"])
    p = box.send(c.command, c.params, mp.DEFAULT_COMPONENT)
    assert p is not None and p.request.kind == "abort"
    # the pitfall the module avoids: the same NAV_LAND to the autopilot (MAVProxy's target_component 0 or 1)
    assert box.send(c.command, mp.command_for(["land"]).params, 0) is None
    assert box.send(mp.NAV_LAND, mp.command_for(["land"]).params, 1) is None
    assert box.intake.stats.ignored_not_ours == 2 and not box.acks


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        ([], "usage: touchdownd land"),
        (["land", "-1"], "unmarked ground: touchdownd terrain"),
        (["land", "x"], "PAD is a whole number"),
        (["land", "1", "2"], r"usage: touchdownd land \[PAD\]"),
        (["terrain", "1"], "usage:"),
        (["fly"], "usage:"),
    ],
)
def test_bad_module_command_lines_say_what_they_expect(args, needle):
    with pytest.raises(mp.UsageError, match=needle):
        mp.command_for(args)


def test_the_component_can_be_changed_but_never_to_the_autopilots():
    assert mp.component_for(["200"]) == 200
    for bad in (["0"], ["1"], ["256"], ["x"], []):
        with pytest.raises(mp.UsageError):
            mp.component_for(bad)


def test_ack_words_and_text_joining():
    assert mp.ack_words(21, 0) == "land: ACCEPTED"
    assert mp.ack_words(21, 2, 2) == "land: DENIED (bad pad number)"
    assert mp.ack_words(31010, 2, 3).startswith("abort: DENIED (refused")
    assert mp.ack_words(21, 5, 0) == "land: IN_PROGRESS"
    j = mp.TextJoiner()
    assert j.add("touchdownd: ready") == "touchdownd: ready"
    first = "touchdownd: approach (vehicle faces the pad, 12.3 "  # 50 characters: a chunk
    assert len(first) == 50
    assert j.add(first, 7, 0, now=1.0) is None
    assert j.add("m ahead)", 7, 1, now=1.1) == first + "m ahead)"
    assert j.add(first, 8, 0, now=2.0) is None
    assert j.add("late", 8, 1, now=9.0) == "late"  # the unfinished start was dropped after 5 s


# ------------------------------------------------------------------ QGroundControl
# QGC's MavlinkActionManager (src/QmlControls/MavlinkActionManager.cc, QGC 5): a JSON object with
# "fileType" "MavlinkActions" (string) and "version" 1 (number) (JsonHelper::validateInternalQGCJsonFile),
# "actions" an array (required) of objects with label, description (strings) and mavCmd (number)
# required, compId and param1..param7 (numbers) optional; compId defaults to 1 (the autopilot!)
QGC_REQUIRED = {"label": str, "description": str, "mavCmd": (int, float)}
QGC_OPTIONAL = {"compId": (int, float), **{f"param{i}": (int, float) for i in range(1, 8)}}


def _qgc_errors(doc) -> list[str]:
    """What QGC 5 would refuse in ``doc``, plus keys it would silently ignore (a typo)."""
    errs = []
    if not isinstance(doc, dict):
        return ["root is not an object"]
    if doc.get("fileType") != "MavlinkActions":
        errs.append(f"fileType {doc.get('fileType')!r}")
    v = doc.get("version")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or v != 1:
        errs.append(f"version {v!r}")
    actions = doc.get("actions")
    if not isinstance(actions, list):
        return [*errs, "actions is not an array"]
    for i, a in enumerate(actions):
        if not isinstance(a, dict):
            errs.append(f"actions[{i}] is not an object")
            continue
        for k, tp in QGC_REQUIRED.items():
            if k not in a or isinstance(a[k], bool) or not isinstance(a[k], tp):
                errs.append(f"actions[{i}].{k} missing or of the wrong type")
        for k, tp in QGC_OPTIONAL.items():
            if k in a and (isinstance(a[k], bool) or not isinstance(a[k], tp)):
                errs.append(f"actions[{i}].{k} is not a number")
        extra = set(a) - set(QGC_REQUIRED) - set(QGC_OPTIONAL)
        if extra:
            errs.append(f"actions[{i}] has keys QGC ignores: {sorted(extra)}")
    if set(doc) - {"version", "fileType", "actions", "groundStation"}:
        errs.append(f"top-level keys QGC ignores: {sorted(set(doc) - {'version', 'fileType', 'actions'})}")
    return errs


def test_the_schema_check_catches_what_qgc_refuses():
    good = {"version": 1, "fileType": "MavlinkActions", "actions": [{"label": "a", "description": "b", "mavCmd": 21}]}
    assert _qgc_errors(good) == []
    assert _qgc_errors({**good, "fileType": "CustomActions"})  # QGC 4.4's name
    assert _qgc_errors({**good, "version": 2})
    assert _qgc_errors({**good, "actions": [{"label": "a", "mavCmd": 21}]})  # no description
    assert _qgc_errors({**good, "actions": [{"label": "a", "description": "b", "mavCmd": "21"}]})
    assert _qgc_errors({**good, "actions": [{"label": "a", "description": "b", "mavCmd": 21, "param 3": 1}]})


def test_the_qgc_actions_file_is_valid_and_each_button_is_what_the_daemon_takes(cfg):
    doc = json.loads(QGC_ACTIONS.read_text())
    assert _qgc_errors(doc) == []
    actions = doc["actions"]
    assert len({a["label"] for a in actions}) == len(actions)
    got = {}
    box = Intake(cfg)
    for a in actions:
        # QGC's own defaults for what is not given: compId 1, params 0.0
        comp = int(a.get("compId", 1))
        assert comp == cfg.daemon.component_id, f"{a['label']}: compId {comp} is not the daemon's"
        params = tuple(float(a.get(f"param{i}", 0.0)) for i in range(1, 8))
        p = box.send(int(a["mavCmd"]), params, comp)
        assert p is not None, f"{a['label']}: the daemon did not take it ({box.acks})"
        got[a["label"]] = (p.request.kind, p.pad, p.terrain)
    assert sorted(got.values()) == [("abort", "", False), ("engage", "", True), ("engage", cfg.pad, False)]
    assert not box.acks  # nothing denied


def test_the_qgc_file_ships_in_the_package():
    assert QGC_ACTIONS.is_file() and QGC_ACTIONS.is_relative_to(Path(touchdownd.__file__).parent)
    pyproject = (Path(__file__).parents[1] / "pyproject.toml").read_text()
    assert '"gcs/qgc/*.json"' in pyproject


# ------------------------------------------------------------------ loading, as MAVProxy does
def test_module_load_touchdownd_finds_the_package_and_registers_the_command(monkeypatch):
    install_fake_mp_module(monkeypatch)
    mav = MiniMavproxy("udpout:127.0.0.1:9")  # nothing listens: only loading is tested
    try:
        mod = mav.load_module("touchdownd")  # MAVProxy.modules.mavproxy_touchdownd: none; then touchdownd
        assert mod.name == "touchdownd" and mod.multi_vehicle
        assert "touchdownd" in mav.command_map
        mav.command("touchdownd land")  # no vehicle seen yet: nothing is sent
        assert "no vehicle yet" in mav.console.since(0.0)[-1]
        mav.command("touchdownd land 1 2")
        assert mav.console.since(0.0)[-1].startswith("usage: touchdownd land")
        dotted = mav.load_module("touchdownd.gcs.mavproxy_touchdownd")
        assert dotted.name == "touchdownd"
    finally:
        mav.stop()
    assert "touchdownd" not in mav.command_map  # unload removes the command


# ------------------------------------------------------------------ landing through it (scripted peer)
@pytest.fixture(scope="module")
def pad_video(tmp_path_factory, cfg) -> Path:
    return render_pad_video(tmp_path_factory.mktemp("video") / "pad.avi", cfg)


def test_the_mavproxy_module_engages_aborts_and_lands_the_scripted_copter_through_the_daemon(
    cfg, tmp_path, pad_video, monkeypatch
):
    install_fake_mp_module(monkeypatch)

    async def go():
        rig = DaemonRig(cfg, tmp_path, pad_video, mode="LOITER")
        mav = MiniMavproxy(f"udpout:127.0.0.1:{rig.hub.port}")
        try:
            await rig.start()
            mod = mav.load_module("touchdownd")
            await until(lambda: mav.settings.target_system == 1, 10.0, "MAVProxy sees the autopilot")
            c = mav.console
            # MAVProxy has taken the autopilot's component as its target: the module must not use it
            assert mav.settings.target_component == 1
            await until(lambda: math.isfinite(mod.heard.heartbeat_t), 10.0, "the daemon's heartbeat (1/191)")
            t = time.monotonic()
            mav.command("touchdownd land")
            await asyncio.to_thread(c.wait, "land: IN_PROGRESS", 10.0, t)
            await asyncio.to_thread(c.wait, "land: ACCEPTED", 10.0, t)
            await asyncio.to_thread(c.wait, "touchdownd: engaged", 10.0, t)
            assert mode_requests(rig.copter, GUIDED, t) and rig.copter.mode == "GUIDED"
            sent = [m for m in rig.copter.messages("COMMAND_LONG", t) if m.src == (255, 190)]
            assert sent and all(m.fields["target_component"] == 191 for m in sent)  # through the hub, to 191
            # status shows what was heard
            mav.command("touchdownd status")
            assert any("heartbeat" in line and "s ago" in line for line in c.since(t))
            # abort: the daemon's abort path, shown
            ta = time.monotonic()
            mav.command("touchdownd abort")
            await asyncio.to_thread(c.wait, "abort: ACCEPTED", 10.0, ta)
            await asyncio.to_thread(c.wait, "aborted: operator", 10.0, ta)
            await until(lambda: rig.copter.mode == "LOITER", 10.0, "the fallback LOITER")
            await asyncio.to_thread(c.wait, "released", 10.0, ta)
            # land again, and this time all the way: commit -> the autopilot's LAND -> landed
            tl = time.monotonic()
            mav.command("touchdownd land")
            await asyncio.to_thread(c.wait, "touchdownd: engaged", 10.0, tl)
            await asyncio.sleep(0.5)
            await rig.force_commit()
            await until(lambda: rig.copter.mode == "LAND", 10.0, "the autopilot's LAND at commit")
            await asyncio.to_thread(c.wait, "touchdownd: landed", 15.0, tl)
            assert not rig.copter.in_air and not rig.copter.armed
            # a bad pad is denied and the reason shown
            tb = time.monotonic()
            mav.command("touchdownd land 9")
            await asyncio.to_thread(c.wait, "land: DENIED (bad pad number)", 10.0, tb)
            await asyncio.to_thread(c.wait, "unknown pad 9", 10.0, tb)
        finally:
            mav.stop()
            await rig.close()

    asyncio.run(go())


MAVPROXY = os.environ.get("TOUCHDOWND_MAVPROXY", "")


@pytest.mark.skipif(
    not MAVPROXY or not os.access(MAVPROXY, os.X_OK),
    reason="set TOUCHDOWND_MAVPROXY to a mavproxy.py of MAVProxy's own install (it is no dependency of touchdownd)",
)
def test_the_real_mavproxy_loads_the_module_and_lands_the_scripted_copter(cfg, tmp_path, pad_video):
    """The real MAVProxy (``mavproxy.py --master udpout:HUB``), commands typed on its standard
    input, with touchdownd importable on its PYTHONPATH (as after ``pip install --no-deps``)."""

    async def go():
        rig = DaemonRig(cfg, tmp_path, pad_video, mode="LOITER")
        env = {**os.environ, "PYTHONPATH": str(Path(touchdownd.__file__).parents[1])}
        out = (tmp_path / "mavproxy.out").open("w")
        proc = None
        try:
            await rig.start()
            proc = subprocess.Popen(
                [MAVPROXY, f"--master=udpout:127.0.0.1:{rig.hub.port}", f"--state-basedir={tmp_path}", "--nowait"],
                stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT, text=True, env=env, cwd=tmp_path,
        start_new_session=True,
            )  # fmt: skip

            def typed(line: str) -> None:
                proc.stdin.write(line + "\n")
                proc.stdin.flush()

            def log() -> str:
                return (tmp_path / "mavproxy.out").read_text()

            await until(lambda: "Detected vehicle 1:1" in log(), 30.0, "MAVProxy sees the autopilot")
            typed("module load touchdownd")
            await until(lambda: "Loaded module touchdownd" in log(), 15.0, "module load touchdownd")
            t = time.monotonic()
            typed("touchdownd land")
            await until(lambda: "touchdownd: engaged" in log(), 15.0, "engaged, shown by MAVProxy")
            assert "land: ACCEPTED" in log() and mode_requests(rig.copter, GUIDED, t)
            await asyncio.sleep(0.5)
            await rig.force_commit()
            await until(lambda: "touchdownd: landed" in log(), 15.0, "landed, shown by MAVProxy")
        finally:
            if proc is not None:
                end_group(proc)
            out.close()
            await rig.close()

    asyncio.run(go())


def test_module_import_needs_nothing_but_the_standard_library():
    """A ground-station computer may have touchdownd with ``--no-deps``: the package root and the
    module import without numpy, MAVSDK, OpenCV or pymavlink."""
    code = (
        "import sys\n"
        "for name in ('numpy', 'mavsdk', 'cv2', 'pymavlink', 'yaml'): sys.modules[name] = None\n"
        "import touchdownd, touchdownd.gcs.mavproxy_touchdownd as m\n"
        "assert callable(touchdownd.init) and m.command_for(['abort']).command == 31010\n"
        "print('ok')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
    assert math.isfinite(mp.RETRY_S)
