"""What the ground-station tests share: a UDP hub (a vehicle's mavlink-router), the real daemon
behind it with the scripted copter, and a minimal MAVProxy (its ``mp_module`` API and module
loading, faithful to MAVProxy 1.8's signatures) to load the touchdownd module into.

Topology (all 127.0.0.1): copter --udpout--> hub <--udpout-- ground station; the hub forwards
every datagram to every other client and to the daemon (``udpin://``), and the daemon's to
every client, as mavlink-router does on a companion computer. So the ground station hears
the autopilot (and picks its system id from its heartbeat, as MAVProxy does), the daemon hears
the ground station, and what the daemon says (COMMAND_ACK, STATUSTEXT) reaches the station
the way it would on a vehicle.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import importlib
import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import types
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from mavpeer import FakeCopter, poll  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from touchdownd.daemon.app import Daemon  # noqa: E402
from touchdownd.daemon.build import build_daemon  # noqa: E402
from touchdownd.daemon.camera import OpenCVCamera  # noqa: E402
from touchdownd.faults.rig import CAMERA, campaign_config, free_udp_port  # noqa: E402
from touchdownd.records import Mode  # noqa: E402
from touchdownd.vehicle.mavsdk_vehicle import MavsdkVehicle  # noqa: E402


class UdpHub:
    """Forwards datagrams between clients (any address that sent to ``port``) and the daemon."""

    def __init__(self, daemon_port: int) -> None:
        self.clients_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.clients_sock.bind(("127.0.0.1", 0))
        self.port = self.clients_sock.getsockname()[1]
        self.daemon_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.daemon_sock.bind(("127.0.0.1", 0))
        self.daemon_addr = ("127.0.0.1", daemon_port)
        self.clients: set[tuple[str, int]] = set()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True, name="udp-hub")
        self.thread.start()

    def _run(self) -> None:
        socks = [self.clients_sock, self.daemon_sock]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.05)
            for s in ready:
                try:
                    data, addr = s.recvfrom(65536)
                except OSError:
                    continue
                with contextlib.suppress(OSError):
                    if s is self.clients_sock:
                        self.clients.add(addr)
                        self.daemon_sock.sendto(data, self.daemon_addr)
                        for c in self.clients - {addr}:
                            self.clients_sock.sendto(data, c)
                    else:
                        for c in self.clients:
                            self.clients_sock.sendto(data, c)

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.clients_sock.close()
        self.daemon_sock.close()


class DaemonRig:
    """The real daemon (MAVSDK adapter, detection worker, camera, socket) behind a hub, with the
    scripted copter on the hub. ``cfg``: the base configuration (``campaign_config`` puts the
    link, socket and recorder under ``tmp``)."""

    def __init__(self, cfg: Any, tmp: Path, video: Path, mode: str = "LOITER") -> None:
        self.daemon_port = free_udp_port()
        self.cfg = campaign_config(cfg, tmp, self.daemon_port, video)
        self.hub = UdpHub(self.daemon_port)
        self.copter = FakeCopter(self.hub.port, mode=mode).start()
        self.camera = OpenCVCamera(str(video), CAMERA, 0.5, loop_file=True)
        self.vehicle = MavsdkVehicle(self.cfg.daemon.connection)
        self.daemon: Daemon | None = None
        self.task: asyncio.Task[int] | None = None

    async def start(self) -> Daemon:
        await self.vehicle.connect(15.0)
        self.camera.start()
        self.daemon = build_daemon(self.cfg, self.vehicle, self.camera)
        self.task = asyncio.create_task(self.daemon.run())
        await until(lambda: self.daemon.status_server is not None, 15.0, "the status socket")
        await until(lambda: math.isfinite(self.daemon.detect.last_valid_frame_t), 20.0, "a valid camera frame")
        return self.daemon

    async def force_commit(self) -> None:
        """The scripted copter does not move, so the policy never descends to its commit by itself:
        set the policy's mode to COMMIT, as the contract tests do; the daemon then sends LAND."""
        d = self.daemon
        assert d is not None and d.controller.policy is not None
        d.controller.policy = dataclasses.replace(d.controller.policy, mode=Mode.COMMIT, mode_since=time.monotonic())

    async def close(self) -> None:
        if self.daemon is not None:
            self.daemon.stop_event.set()
        if self.task is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self.task, 15.0)
        self.camera.close()
        await self.vehicle.close()
        self.copter.stop()
        self.hub.stop()


async def until(pred: Any, timeout: float = 15.0, what: str = "condition") -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        await asyncio.sleep(0.02)
    raise AssertionError(f"{what} not reached within {timeout} s")


def end_group(proc: Any, wait_s: float = 10.0) -> None:
    """End a process started with ``start_new_session=True`` and everything in its group: SIGTERM,
    then SIGKILL for what is left (MAVProxy leaves a forked child that ignores SIGTERM)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(wait_s)
    except subprocess.TimeoutExpired:
        pass
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(wait_s)


def mode_requests(copter: FakeCopter, mode: int, since: float = 0.0) -> list[Any]:
    """DO_SET_MODE (176) COMMAND_LONGs the copter received asking for Copter mode number ``mode``."""
    return [
        m
        for m in copter.messages("COMMAND_LONG", since)
        if m.fields["command"] == 176 and int(m.fields["param2"]) == mode
    ]


# ------------------------------------------------------------------ a minimal MAVProxy
class _MPModule:
    """MAVProxy 1.8's ``MAVProxy.modules.lib.mp_module.MPModule``: the constructor and the members
    a module uses (same names and signatures; read from its source, not copied)."""

    def __init__(
        self,
        mpstate: Any,
        name: str,
        description: str | None = None,
        public: bool = False,
        multi_instance: bool = False,
        multi_vehicle: bool = False,
    ) -> None:
        self.mpstate = mpstate
        self.name = name
        self.description = description if description is not None else name + " handling"
        self.multi_instance = multi_instance
        self.multi_vehicle = multi_vehicle
        self.needs_unloading = False
        if public:
            mpstate.public_modules[name] = self

    def idle_task(self) -> None:
        pass

    def unload(self) -> None:
        pass

    def mavlink_packet(self, packet: Any) -> None:
        pass

    def add_command(self, name: str, callback: Any, description: str, completions: Any = None) -> None:
        self.mpstate.command_map[name] = (callback, description)
        if completions is not None:
            self.mpstate.completions[name] = completions

    def remove_command(self, name: str) -> None:
        self.mpstate.command_map.pop(name, None)
        self.mpstate.completions.pop(name, None)

    @property
    def console(self) -> Any:
        return self.mpstate.console

    @property
    def settings(self) -> Any:
        return self.mpstate.settings

    @property
    def target_system(self) -> int:
        return self.settings.target_system

    @property
    def target_component(self) -> int:
        return self.settings.target_component

    @property
    def master(self) -> Any:
        return self.mpstate.master()


def install_fake_mp_module(monkeypatch: Any) -> None:
    """Make ``from MAVProxy.modules.lib import mp_module`` give ``_MPModule`` (for this test)."""
    names = ["MAVProxy", "MAVProxy.modules", "MAVProxy.modules.lib"]
    for n in names:
        pkg = types.ModuleType(n)
        pkg.__path__ = []  # a package: submodules not given here do not exist
        monkeypatch.setitem(sys.modules, n, pkg)
    mp = types.ModuleType("MAVProxy.modules.lib.mp_module")
    mp.MPModule = _MPModule  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "MAVProxy.modules.lib.mp_module", mp)
    monkeypatch.setattr(sys.modules["MAVProxy.modules.lib"], "mp_module", mp, raising=False)


class Console:
    """MAVProxy's text console: ``writeln(text, fg, bg)``; keeps the lines."""

    def __init__(self) -> None:
        self.lines: list[tuple[float, str]] = []
        self.lock = threading.Lock()

    def writeln(self, text: Any, fg: str = "black", bg: str = "white") -> None:
        with self.lock:
            self.lines.append((time.monotonic(), str(text)))

    def since(self, t: float) -> list[str]:
        with self.lock:
            return [x for ts, x in self.lines if ts >= t]

    def wait(self, needle: str, timeout: float = 10.0, since: float = 0.0) -> str:
        found = poll(lambda: next((x for x in self.since(since) if needle in x), None), timeout)
        if found is None:
            raise AssertionError(f"no console line with {needle!r} within {timeout} s: {self.since(since)}")
        return found


class MiniMavproxy:
    """MAVProxy's module host, reduced to what a module sees: ``load_module`` (MAVProxy's
    search: ``MAVProxy.modules.mavproxy_NAME``, then ``NAME``; its module's ``init(mpstate)``
    must return an MPModule), commands from the command line (``command_map``), each
    received message to ``mavlink_packet`` with MAVProxy's filter (only the target system;
    other components' HEARTBEATs only to multi-vehicle modules), ``idle_task`` every 0.1 s,
    and the target system taken from the first autopilot heartbeat, as MAVProxy does."""

    def __init__(self, master_url: str, sysid: int = 255) -> None:
        self.settings = types.SimpleNamespace(
            target_system=0, target_component=0, source_system=sysid, source_component=190
        )
        self.console = Console()
        self.command_map: dict[str, Any] = {}
        self.completions: dict[str, Any] = {}
        self.public_modules: dict[str, Any] = {}
        self.modules: list[tuple[Any, Any]] = []
        self.conn = mavutil.mavlink_connection(master_url, source_system=sysid, source_component=190)
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True, name="mini-mavproxy")
        self.thread.start()

    def master(self) -> Any:
        return self.conn

    def load_module(self, name: str) -> Any:
        err: Exception | None = None
        for path in (f"MAVProxy.modules.mavproxy_{name}", name):
            try:
                m = importlib.import_module(path)
                importlib.reload(m)
            except ImportError as e:
                err = err or e
                continue
            module = m.init(self)
            assert isinstance(module, _MPModule), f"{path}.init did not return an MPModule"
            with self.lock:
                self.modules.append((module, m))
            return module
        raise AssertionError(f"module {name} not found: {err}")

    def command(self, line: str) -> None:
        """A MAVProxy command line, as typed."""
        args = line.split()
        fn, _ = self.command_map[args[0]]
        with self.lock:
            fn(args[1:])

    def _run(self) -> None:
        last_hb = last_idle = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last_hb >= 1.0:
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)  # a GCS heartbeat, as MAVProxy sends
                last_hb = now
            m = self.conn.recv_match(blocking=True, timeout=0.02)
            while m is not None:
                if m.get_type() != "BAD_DATA":
                    self._deliver(m)
                m = self.conn.recv_match(blocking=False)
            if time.monotonic() - last_idle >= 0.1:
                last_idle = time.monotonic()
                with self.lock:
                    for mod, _ in self.modules:
                        mod.idle_task()

    def _deliver(self, m: Any) -> None:
        kind, sysid, comp = m.get_type(), m.get_srcSystem(), m.get_srcComponent()
        st = self.settings
        if kind == "HEARTBEAT" and m.type != 6 and comp == 1 and st.target_system == 0:
            st.target_system, st.target_component = sysid, comp  # the autopilot found
        primary = st.target_system in (0, sysid) and st.target_component in (0, comp)
        with self.lock:
            for mod, _ in self.modules:
                if kind == "HEARTBEAT" and not primary and not mod.multi_vehicle:
                    continue
                if not mod.multi_vehicle and sysid != st.target_system:
                    continue
                mod.mavlink_packet(m)

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        with self.lock:
            for mod, _ in self.modules:
                mod.unload()
        self.conn.close()
