"""``touchdownd run``: the daemon on a real (or SITL) autopilot: the wiring.

Where things enter and leave:

* a command enters at ``commands.CommandIntake.on_mavlink`` (called by the
  vehicle adapter as each COMMAND_LONG/INT arrives) or at ``Daemon.control``
  (the status socket); both are checked there and queued for the tick;
* a setpoint leaves from ``control.Controller.tick`` (20 Hz): supervisor
  first, then the policy, then the vehicle;
* frames go camera -> ``detection.DetectLoop`` -> worker subprocess; with
  ``daemon.classifier`` / ``daemon.geometric`` enabled, also camera ->
  ``classify.ClassifyLoop`` and stereo source -> ``geometric.GeometricLoop``,
  each to its own worker: they report, and an engagement on unmarked ground
  (NAV_LAND param3 -1, the socket's ``"terrain": true``) flies by them.

``run`` opens the status socket server, then one ``asyncio.TaskGroup`` runs
the detect loop and the intake's reply sender, and its body runs the control
loop (tick, then the systemd watchdog ping). The vehicle adapter's
subscriptions are tasks of the adapter (started by its ``connect``,
cancelled by its ``close``) and the camera reads in its own thread; both are
closed by ``touchdownd run`` after the group ends.

Clock: ``time.monotonic`` (s) for everything the daemon decides on.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import signal
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from touchdownd.config import Config
from touchdownd.daemon import sdnotify
from touchdownd.daemon.classify import ClassifyLoop
from touchdownd.daemon.commands import CommandIntake, Pending
from touchdownd.daemon.control import Controller
from touchdownd.daemon.detection import DetectLoop
from touchdownd.daemon.geometric import GeometricLoop
from touchdownd.daemon.rc_engage import RcEngage
from touchdownd.daemon.recorder import Recorder
from touchdownd.daemon.status import StatusServer
from touchdownd.daemon.supervisor import Engagement, Request
from touchdownd.perception.worker import ClassifierWorker, DetectionWorker, GeometricWorker
from touchdownd.policy.unmarked import UnmarkedState
from touchdownd.vehicle import mavlink as mv
from touchdownd.vehicle.port import Vehicle

log = logging.getLogger("touchdownd")

SOCKET_WAIT_S = 10.0  # a socket engage/abort is answered within this, or cancelled


class Daemon:
    def __init__(
        self,
        cfg: Config,
        vehicle: Vehicle,
        camera: Any,
        worker_factory: Callable[[str], DetectionWorker],
        recorder: Recorder | None = None,
        clock: Callable[[], float] = time.monotonic,
        classifier_factory: Callable[[], ClassifierWorker] | None = None,
        stereo_source: Any = None,
        geometric_factory: Callable[[], GeometricWorker] | None = None,
    ) -> None:
        self.cfg = cfg
        self.vehicle = vehicle
        self.camera = camera
        self.clock = clock
        self.errors: deque[str] = deque(maxlen=10)
        dm = cfg.daemon
        self.intake = CommandIntake(
            dm.component_id,
            dm.allowed_systems,
            self.pad_choice,
            vehicle.ack,
            self.say,
            clock,
            lambda: self.controller.terrain_refusal(),
        )
        self.detect = DetectLoop(
            cfg, camera, worker_factory, clock, self._pair, self._record, self.errors, lambda: self.controller.history
        )
        self.classify = (
            ClassifyLoop(cfg, camera, clock, self._record, self.errors, classifier_factory)
            if dm.classifier.enabled
            else None
        )
        if dm.geometric.enabled and stereo_source is None:
            raise ValueError("daemon.geometric.enabled needs a stereo source (daemon.geometric.source)")
        self.geometric = (
            GeometricLoop(cfg, stereo_source, clock, vehicle.state, self._record, self.errors, geometric_factory)
            if dm.geometric.enabled
            else None
        )
        self.controller = Controller(
            cfg,
            vehicle,
            self.detect,
            self.intake,
            recorder or Recorder(dm.recorder.dir, dm.recorder.keep),
            clock,
            self.say,
            self.errors,
            self.classify,
            self.geometric,
        )
        vehicle.on_command(self.intake.on_mavlink, self.intake.rank)
        # the RC-switch engage (daemon.engage.rc_channel): its samples become the intake's requests too
        self.rc: RcEngage | None = None
        if dm.engage.rc_channel:
            hook = getattr(vehicle, "on_rc_channels", None)
            if hook is None:
                raise ValueError("daemon.engage.rc_channel needs a MAVLink vehicle (RC_CHANNELS)")
            self.rc = RcEngage(dm.engage, self.intake, self.say, clock)
            hook(self.rc.on_sample)
        self.period_s = 1.0 / cfg.policy.control_rate_hz
        self.stop_event = asyncio.Event()
        self.status_server: StatusServer | None = None

    # the parts tests and the status read most
    @property
    def sup(self) -> Any:
        return self.controller.sup

    @property
    def ticks(self) -> int:
        return self.controller.ticks

    @property
    def worker(self) -> DetectionWorker | None:
        return self.detect.worker

    @property
    def worker_alive(self) -> bool:
        return self.detect.alive

    @property
    def worker_restarts(self) -> int:
        return self.detect.restarts

    @property
    def detection(self) -> Any:
        return self.detect.detection

    @property
    def drops(self) -> Any:
        return self.detect.drops

    def _pair(self, t: float) -> Any:
        return self.controller.at(t)

    def _record(self, rec: Any) -> None:
        self.controller.record(rec)

    async def say(self, text: str, severity: int = 6) -> None:
        log.info("%s", text)
        try:
            await self.vehicle.status_text(f"touchdownd: {text}", severity)
        except Exception as e:  # a failing link must not stop the control loop
            self.errors.append(f"statustext: {e}")

    def pad_choice(self, n: int) -> tuple[str | None, str]:
        pads = self.cfg.daemon.pads
        if n == 0:
            return self.cfg.pad, ""
        if 1 <= n <= len(pads):
            return pads[n - 1], ""
        return None, f"unknown pad {n}: expected 0 (default {self.cfg.pad}) or 1..{len(pads)} ({', '.join(pads)})"

    def engage_mode_problems(self) -> list[str]:
        """``daemon.safety.engage_modes`` names this autopilot lacks (an engage from them could never be
        taken: said at start; the other mode keys stop ``touchdownd run`` at connect)."""
        ap = self.vehicle.state().autopilot
        if ap not in ("ardupilot", "px4"):
            return []
        out = []
        kind = mv.MAV_AUTOPILOT_PX4 if ap == "px4" else mv.MAV_AUTOPILOT_ARDUPILOTMEGA
        for i, mode in enumerate(self.cfg.daemon.safety.engage_modes):
            try:
                mv.check_mode(kind, mode, f"daemon.safety.engage_modes[{i}]")
            except mv.UnknownMode as e:
                out.append(f"config: {e}")
        return out

    # ------------------------------------------------------------ status socket
    def snapshot(self) -> dict[str, Any]:
        now = self.clock()
        c = self.controller
        vs = self.vehicle.state()
        cam = self.camera.status()
        det = self.detect.detection
        obs = c.last_obs
        cmd = c.last_command
        sup = c.sup
        req = sup.request
        return {
            "class": "STATUS",
            "engagement": sup.engagement.value,
            "engaged": sup.engagement in (Engagement.ENGAGED, Engagement.HOLDING),
            "mode": c.policy.mode.value if c.policy is not None else None,
            "reason": sup.reason,
            "pad": None if c.terrain else self.detect.pad,
            "terrain": c.terrain,
            "unmarked": None
            if not isinstance(c.policy, UnmarkedState)
            else {
                "candidate": c.policy.candidate_id,
                "checks": c.policy.check_id,
                "rejections": c.policy.rejections,
                "since_engaged_s": now - c.policy.engaged_t,
                "shifts": c.policy.shifts,
                # the descent holds a spot by the displacement (a shift's, or the site where the
                # tracker lost it): the vehicle's displacement there since engagement (north, east, m)
                "holding_ne_m": None if c.policy.hold_ne is None else [round(v, 2) for v in c.policy.hold_ne],
                "ground_map": c.map_status(now),
            },
            "mode_request": None
            if req is None
            else {"mode": req.mode, "age_s": now - req.first_t, "failed": req.failed},
            "mode_failure": sup.mode_failure or None,
            "vehicle": {
                "link": now - min(vs.t, vs.heartbeat_t) <= c.limits.telemetry_timeout_s,
                "telemetry_age_s": now - vs.t if math.isfinite(vs.t) else None,
                "heartbeat_age_s": now - vs.heartbeat_t if math.isfinite(vs.heartbeat_t) else None,
                "flight_mode": vs.flight_mode,
                "armed": vs.armed,
                "in_air": vs.in_air,
                "autopilot": vs.autopilot,
                "altitude_m": vs.altitude_m,
                "height_agl_m": vs.height_agl_m,
                "velocity_ned_m_s": list(vs.velocity_ned_m_s),
                "battery_pct": vs.battery_pct,
            },
            "detection": None
            if det is None
            else {
                "age_s": now - det.t,
                "pad_pan_deg": obs.pad_pan_deg if obs is not None else None,
                "pad_tilt_deg": obs.pad_tilt_deg if obs is not None else None,
                "pixel_size": det.pixel_size,
            },
            "command": None
            if cmd is None
            else {
                "forward_m_s": cmd.forward_m_s,
                "right_m_s": cmd.right_m_s,
                "up_m_s": cmd.up_m_s,
                "yaw_rate_deg_s": cmd.yaw_rate_deg_s,
                "land": cmd.land,
                "age_s": now - cmd.t,
            },
            "commands": dataclasses.asdict(self.intake.stats),
            "link": self.vehicle.link_stats(),
            "worker": {
                "alive": self.detect.alive,
                "restarts": self.detect.restarts,
                "rejected": self.detect.rejections.n,
            },
            "rc_engage": None if self.rc is None else self.rc.status(now),
            "classifier": None if self.classify is None else self.classify.status(now),
            "geometric": None if self.geometric is None else self.geometric.status(now),
            "camera": {
                "open": cam.open,
                "fps": cam.fps,
                "frames": cam.frames,
                "error": cam.error,
                "timing": cam.timing,
                "jitter_s": cam.jitter_s,
                "rejected": cam.rejected,
                "read_errors": cam.read_errors,
                "valid_frame_age_s": now - self.detect.last_valid_frame_t
                if math.isfinite(self.detect.last_valid_frame_t)
                else None,
            },
            "precland": None
            if not c.precland
            else {
                "autopilot": dict(c.plnd_params),
                "ready": c.precland_ready,
                "landing_targets_sent": c.lt_sent,
                "last_age_s": c.last_lt.age_s if c.last_lt is not None else None,
                # PX4: how old its newest echoed target estimate is (None: none yet)
                "autopilot_estimate_age_s": (
                    now - vs.autopilot_target_t if math.isfinite(vs.autopilot_target_t) else None
                ),
            },
            "frames_dropped": self.detect.drops.total,
            "detections_discarded": self.detect.discarded,
            "errors": list(self.errors),
        }

    async def control(self, cmd: str, req: dict[str, Any]) -> dict[str, Any]:
        """Local engage/abort from the status socket: answered when decided (or cancelled after 10 s)."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[dict[str, Any]] = loop.create_future()

        def reply(ok: bool, reason: str, final: bool, late: bool = False) -> None:
            if not fut.done() and (final or not ok):
                fut.set_result({"ok": ok, "reason": reason})

        pad = self.detect.pad
        terrain = cmd == "engage" and req.get("terrain") is True
        if terrain:
            why = self.controller.terrain_refusal()
            if why is not None:
                return {"ok": False, "reason": f"unmarked ground: {why}"}
            pad = ""
        elif cmd == "engage":
            chosen, why = self.pad_choice(int(req.get("pad", 0)))
            if chosen is None:
                return {"ok": False, "reason": why}
            pad = chosen
        p = Pending(Request(cmd, "socket"), pad, reply, self.clock() + SOCKET_WAIT_S, terrain=terrain)
        if not self.intake.submit(p):
            return {"ok": False, "reason": "busy: too many requests waiting; try again"}
        try:
            return await asyncio.wait_for(fut, SOCKET_WAIT_S)
        except TimeoutError:
            p.cancelled = True  # never acted on after the caller gave up
            return {"ok": False, "reason": f"no answer within {SOCKET_WAIT_S:g} s (cancelled)"}

    # ------------------------------------------------------------ loops
    async def _control_loop(self) -> None:
        wd = sdnotify.watchdog_period_s()
        next_ping = 0.0
        nxt = self.clock()
        last = math.nan
        while not self.stop_event.is_set():
            nxt += self.period_s
            start = self.clock()
            # the watchdog on our own loop: a tick this late means the daemon was starved
            self.controller.tick_gap_s = start - last if math.isfinite(last) else 0.0
            last = start
            await self.controller.tick()
            now = self.clock()
            if wd is not None and now >= next_ping:
                sdnotify.notify("WATCHDOG=1")
                next_ping = now + wd
            delay = nxt - self.clock()
            if delay < -self.period_s:
                nxt = self.clock()  # fell behind: do not burst to catch up
                delay = 0.0
            with contextlib.suppress(TimeoutError):  # (asyncio.timeout: see CommandIntake.serve)
                async with asyncio.timeout(max(0.0, delay)):
                    await self.stop_event.wait()

    async def tick(self) -> None:
        await self.controller.tick()

    async def shutdown(self) -> None:
        await self.controller.shutdown()

    async def run(self) -> int:
        """Run until ``stop_event``; returns the exit code."""
        dm = self.cfg.daemon
        await self.detect.start()
        if self.classify is not None:
            await self.classify.start()
        if self.geometric is not None:
            await self.geometric.start()
        self.status_server = StatusServer(dm.status_socket, self.snapshot, self.control, dm.socket_group)
        await self.status_server.start()
        sdnotify.notify("READY=1")
        await self.say("ready")
        for text in self.engage_mode_problems():
            await self.say(text, 3)
        self.controller.check_precland_soon()  # daemon.commit: precland: is the autopilot set up for it?
        try:
            async with asyncio.TaskGroup() as tg:
                tasks = [
                    tg.create_task(self.detect.run(), name="detect"),
                    tg.create_task(self.intake.serve(), name="command-replies"),
                ]
                if self.rc is not None:
                    tasks.append(tg.create_task(self.rc.run(self.vehicle), name="rc-engage"))
                if self.classify is not None:
                    tasks.append(tg.create_task(self.classify.run(), name="classify"))
                if self.geometric is not None:
                    tasks.append(tg.create_task(self.geometric.run(), name="geometric"))
                await self._control_loop()
                for t in tasks:
                    t.cancel()
        finally:
            sdnotify.notify("STOPPING=1")
            await self.shutdown()
            await self.controller.stop_background()
            await self.status_server.close()
            await self.detect.close()
            if self.classify is not None:
                await self.classify.close()
            if self.geometric is not None:
                await self.geometric.close()
        return 0


def install_signal_handlers(daemon: Daemon) -> None:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, daemon.stop_event.set)
