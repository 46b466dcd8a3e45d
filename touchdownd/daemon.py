"""``touchdownd run``: the daemon on a real (or SITL) autopilot.

``run`` opens the status socket server, then one ``asyncio.TaskGroup`` runs:

* ``_detect_loop``: newest camera frame -> detection worker (subprocess,
  shared memory) -> newest detection; stale frames are skipped, never queued;
  a dead or wedged worker is restarted,
* ``_command_loop``: COMMAND_LONG addressed to us (engage = MAV_CMD_NAV_LAND,
  abort = MAV_CMD_USER_1) -> checked -> handed to the control loop,
* in the group's body, ``_control_loop`` at ``policy.control_rate_hz``:
  supervisor first (the safety verdict), then, only if it allows, the policy
  and the setpoints, then the flight recorder and the systemd watchdog ping.

The vehicle adapter's subscriptions are tasks of the adapter (started by its
``connect``, cancelled by its ``close``) and the camera reads in its own
thread; both are closed by ``touchdownd run`` after the group ends.

Ordering inside one control tick is the safety argument: the supervisor's
decision is taken on this tick's telemetry before the policy runs, and a
STOP decision sends nothing at all (not even a zero setpoint), so a pilot's
mode change is never overridden. Nothing here arms, takes off, or changes
mode except the hand-over mode at engage, LAND at commit, and the configured
fallback after a fault.

Clock: ``time.monotonic`` (s) for everything the daemon decides on.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from touchdownd import sdnotify
from touchdownd.config import Config
from touchdownd.flightlog import FlightLog
from touchdownd.geometry import lens_step
from touchdownd.observe import observe
from touchdownd.perception.markers import validate_frame
from touchdownd.perception.worker import DetectionWorker
from touchdownd.policy.machine import Cameras, Context, PolicyState, step
from touchdownd.recorder import Recorder
from touchdownd.records import Command, Detection, DropCounter, FrameDropped, Mode, Observation, Telemetry
from touchdownd.status import StatusServer
from touchdownd.supervisor import (
    Action,
    Engagement,
    Health,
    Limits,
    Request,
    SupervisorState,
    mark_committed,
    supervise,
)
from touchdownd.vehicle import mavlink as mv
from touchdownd.vehicle.port import IncomingCommand, Vehicle, VehicleState

log = logging.getLogger("touchdownd")

# COMMAND_ACK.result_param2 reason codes (also said in STATUSTEXT)
REASON_NONE, REASON_SOURCE, REASON_PAD, REASON_REFUSED = 0, 1, 2, 3


@dataclass
class _Pending:
    request: Request
    pad: str
    # (accepted, reason, final): final False = in progress; a refusal on a
    # later tick (final and late) is a failure, not a denial
    reply: Callable[..., Any]


class Daemon:
    def __init__(
        self,
        cfg: Config,
        vehicle: Vehicle,
        camera: Any,
        worker_factory: Callable[[str], DetectionWorker],
        recorder: Recorder | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg = cfg
        self.vehicle = vehicle
        self.camera = camera
        self.worker_factory = worker_factory
        self.clock = clock
        self.recorder = recorder or Recorder(cfg.daemon.recorder.dir, cfg.daemon.recorder.keep)
        self.limits: Limits = cfg.daemon.safety
        self.model = cfg.cameras[cfg.daemon.camera.model]
        self.ctx = Context(cfg.policy, Cameras.single(self.model))
        self.period_s = 1.0 / cfg.policy.control_rate_hz
        self.pad = cfg.pad
        self.worker: DetectionWorker | None = None
        self.worker_alive = False
        self.worker_restarts = 0
        self._worker_lock = asyncio.Lock()  # one start/replace at a time (detect loop and pad changes)
        self.sup = SupervisorState()
        self.policy: PolicyState | None = None
        self.detection: Detection | None = None
        self.detection_at: Telemetry | None = None
        self.history: deque[Telemetry] = deque(maxlen=200)  # ~10 s at 20 Hz, to pair frames with telemetry
        self.pending: deque[_Pending] = deque()
        self.engage_reply: Callable[..., Any] | None = None
        self.log: FlightLog | None = None
        self.last_command: Command | None = None
        self.last_obs: Observation | None = None
        self.errors: deque[str] = deque(maxlen=10)
        self.drops = DropCounter()
        self.last_valid_frame_t = -math.inf
        self.land_sent = False
        self.released = True
        self.zoom_sent: float | None = None
        self.zoom_est = cfg.daemon.camera.fixed_zoom  # the lens's zoom as far as we know
        self.zoom_est_t = clock()
        self.stop_event = asyncio.Event()
        self.ticks = 0
        self.status_server: StatusServer | None = None

    # ------------------------------------------------------------ telemetry
    def telemetry(self, vs: VehicleState, now: float) -> Telemetry:
        dm = self.cfg.daemon.camera
        zoom = dm.fixed_zoom
        if dm.zoom_control:
            if now - vs.zoom_t <= self.cfg.daemon.safety.gimbal_timeout_s and math.isfinite(vs.zoom):
                zoom = self.zoom_est = vs.zoom
            else:
                # no zoom report: the lens is assumed to move toward the last
                # command at its rated speed (zoom_rate_per_s, a factor per second)
                zoom = self.zoom_est = lens_step(
                    self.zoom_est, self.zoom_sent, self.model.zoom_rate_per_s, now - self.zoom_est_t
                )
            self.zoom_est_t = now
        return Telemetry(
            t=now,
            gimbal_pan_deg=vs.gimbal_pan_deg,
            gimbal_tilt_deg=vs.gimbal_tilt_deg,
            zoom=zoom,
            source=self.model.name,
            heading_deg=vs.heading_deg,
            flight_mode=vs.flight_mode,
            armed=vs.armed,
            landed=not vs.in_air,
            altitude_m=vs.altitude_m,
            yaw_rate_deg_s=vs.yaw_rate_deg_s,
        )

    def health(self, vs: VehicleState, now: float) -> Health:
        return Health(
            t=now,
            # fresh = attitude within the timeout and a heartbeat (the mode) within it + 1 s (1 Hz default)
            telemetry_t=min(vs.t, vs.heartbeat_t + 1.0),
            flight_mode=vs.flight_mode,
            armed=vs.armed,
            in_air=vs.in_air,
            north_m=vs.north_m,
            east_m=vs.east_m,
            altitude_m=vs.altitude_m,
            battery_pct=vs.battery_pct,
            worker_alive=self.worker_alive,
            # frames that fail validation do not count: a camera sending only
            # wrong-sized or corrupt frames is a lost camera
            camera_frame_t=self.last_valid_frame_t,
        )

    def _at(self, t: float) -> Telemetry | None:
        """The recorded telemetry nearest before ``t`` (frame capture time)."""
        return next((tel for tel in reversed(self.history) if tel.t <= t), None)

    def observation(self, tel: Telemetry, now: float, vs: VehicleState) -> Observation:
        gimbal_fresh = now - vs.gimbal_t <= self.cfg.daemon.safety.gimbal_timeout_s
        if not gimbal_fresh or not math.isfinite(tel.heading_deg):
            last = self.detection.t if self.detection is not None else -math.inf
            return Observation.nothing(now, tel, last)
        return observe(self.detection, self.detection_at, tel, self.model)

    # ------------------------------------------------------------ status
    def snapshot(self) -> dict[str, Any]:
        now = self.clock()
        vs = self.vehicle.state()
        cam = self.camera.status()
        det = self.detection
        obs = self.last_obs
        cmd = self.last_command
        return {
            "class": "STATUS",
            "engagement": self.sup.engagement.value,
            "engaged": self.sup.engagement in (Engagement.ENGAGED, Engagement.HOLDING),
            "mode": self.policy.mode.value if self.policy is not None else None,
            "reason": self.sup.reason,
            "pad": self.pad,
            "vehicle": {
                "link": now - vs.t <= self.limits.telemetry_timeout_s,
                "telemetry_age_s": now - vs.t if math.isfinite(vs.t) else None,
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
            "worker": {"alive": self.worker_alive, "restarts": self.worker_restarts},
            "camera": {"open": cam.open, "fps": cam.fps, "frames": cam.frames, "error": cam.error},
            "frames_dropped": self.drops.total,
            "errors": list(self.errors),
        }

    async def control(self, cmd: str, req: dict[str, Any]) -> dict[str, Any]:
        """Local engage/abort from the status socket: answered when decided."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[dict[str, Any]] = loop.create_future()

        def reply(ok: bool, reason: str, final: bool, late: bool = False) -> None:
            if not fut.done():
                fut.set_result({"ok": ok, "reason": reason})

        pad = self.pad
        if cmd == "engage":
            pad_or_err = self.pad_choice(int(req.get("pad", 0)))
            if pad_or_err[0] is None:
                return {"ok": False, "reason": pad_or_err[1]}
            pad = pad_or_err[0]
        self.pending.append(_Pending(Request(cmd, "socket"), pad, reply))
        try:
            return await asyncio.wait_for(fut, 10.0)
        except TimeoutError:
            return {"ok": False, "reason": "no answer within 10 s"}

    def pad_choice(self, n: int) -> tuple[str | None, str]:
        pads = self.cfg.daemon.pads
        if n == 0:
            return self.cfg.pad, ""
        if 1 <= n <= len(pads):
            return pads[n - 1], ""
        return None, f"unknown pad {n}: expected 0 (default {self.cfg.pad}) or 1..{len(pads)} ({', '.join(pads)})"

    # ------------------------------------------------------------ loops
    async def say(self, text: str, severity: int = 6) -> None:
        log.info("%s", text)
        try:
            await self.vehicle.status_text(f"touchdownd: {text}", severity)
        except Exception as e:  # a failing link must not stop the control loop
            self.errors.append(f"statustext: {e}")

    async def _command_loop(self) -> None:
        async for ic in self.vehicle.commands():
            await self._handle_command(ic)

    async def _handle_command(self, ic: IncomingCommand) -> None:
        if ic.source_system not in self.cfg.daemon.allowed_systems:
            await self.vehicle.ack(ic, mv.MAV_RESULT_DENIED, REASON_SOURCE)
            await self.say(f"denied command {ic.command} from system {ic.source_system} (not allowed)", 4)
            return
        if ic.command == mv.MAV_CMD_NAV_LAND:
            raw = ic.params[2] if len(ic.params) > 2 else 0.0
            if not math.isfinite(raw) or raw < 0 or raw != int(raw):
                await self.vehicle.ack(ic, mv.MAV_RESULT_DENIED, REASON_PAD)
                await self.say(f"engage denied: pad number {raw!r} (param3) is not a whole number >= 0", 4)
                return
            pad, why = self.pad_choice(int(raw))
            if pad is None:
                await self.vehicle.ack(ic, mv.MAV_RESULT_DENIED, REASON_PAD)
                await self.say(f"engage denied: {why}", 4)
                return
            kind = "engage"
        elif ic.command == mv.MAV_CMD_USER_1:
            pad, kind = self.pad, "abort"
        else:
            await self.vehicle.ack(ic, mv.MAV_RESULT_UNSUPPORTED)
            return
        vehicle = self.vehicle

        def reply(ok: bool, reason: str, final: bool, late: bool = False) -> Any:
            if ok:
                result = mv.MAV_RESULT_ACCEPTED if final else mv.MAV_RESULT_IN_PROGRESS
            else:
                result = mv.MAV_RESULT_FAILED if late else mv.MAV_RESULT_DENIED
            return vehicle.ack(ic, result, REASON_NONE if ok else REASON_REFUSED)

        self.pending.append(_Pending(Request(kind, f"mavlink:{ic.source_system}"), pad, reply))

    async def _detect_loop(self) -> None:
        cam_model = self.model
        sizes = (cam_model.processing_resolution, cam_model.resolution)
        last_seq = -1
        timeout = self.cfg.daemon.safety.worker_timeout_s
        while True:
            if self.worker is None and not self._worker_lock.locked():
                await self._restart_worker()  # a start that failed earlier is retried (1 s apart)
                continue
            frame = self.camera.latest()
            if frame is None or frame.seq == last_seq or self.worker is None:
                await asyncio.sleep(0.005)
                continue
            last_seq = frame.seq
            bad = validate_frame(frame.image, sizes)
            if bad is not None:
                n = self.drops.add(bad.split(" (")[0])
                if n == 1 or n % 100 == 0:
                    self.errors.append(f"frame dropped ({n}x): {bad}")
                    log.warning("dropped frame %d: %s (%d so far)", frame.seq, bad, n)
                if self.log is not None:
                    self.log.write(FrameDropped(frame.t, frame.seq, frame.source, bad))
                continue
            self.last_valid_frame_t = frame.t
            worker = self.worker
            try:
                await asyncio.to_thread(worker.submit, frame)
                t0 = self.clock()
                res = None
                while res is None:
                    res = await asyncio.to_thread(worker.result, 0.05)
                    if res is None and self.clock() - t0 > timeout:
                        raise RuntimeError(f"detection took over {timeout:g} s: worker wedged")
            except Exception as e:  # whatever the worker did, the daemon goes on (and the supervisor holds)
                if worker is not self.worker or self._worker_lock.locked():
                    continue  # it was being replaced (pad change) while we used it
                self.worker_alive = False
                self.errors.append(str(e))
                log.error("detection worker: %s; restarting it", e)
                await self._restart_worker()
                continue
            if res.detection is not None:
                at = self._at(frame.t)
                if at is not None:
                    self.detection, self.detection_at = res.detection, at
                    if self.log is not None:
                        self.log.write(res.detection)

    async def _restart_worker(self, pad: str | None = None) -> None:
        """Close the current worker (if any) and start a new one; on failure wait 1 s and leave none.

        With no worker the supervisor refuses engagement / holds, and the detect
        loop calls this again.
        """
        async with self._worker_lock:
            if pad is not None:
                self.pad = pad
            old = self.worker
            self.worker = None
            self.worker_alive = False
            if old is not None:
                with contextlib.suppress(Exception):
                    await asyncio.to_thread(old.close)
            try:
                self.worker = await asyncio.to_thread(self.worker_factory, self.pad)
                self.worker_alive = True
                self.worker_restarts += 1
            except Exception as e:
                self.errors.append(f"worker start failed: {e}")
                log.error("worker start failed: %s", e)
                await asyncio.sleep(1.0)

    async def _control_loop(self) -> None:
        wd = sdnotify.watchdog_period_s()
        next_ping = 0.0
        nxt = self.clock()
        while not self.stop_event.is_set():
            nxt += self.period_s
            await self.tick()
            now = self.clock()
            if wd is not None and now >= next_ping:
                sdnotify.notify("WATCHDOG=1")
                next_ping = now + wd
            delay = nxt - self.clock()
            if delay < -self.period_s:
                nxt = self.clock()  # fell behind: do not burst to catch up
                delay = 0.0
            try:
                await asyncio.wait_for(self.stop_event.wait(), max(0.0, delay))
            except TimeoutError:
                pass

    async def tick(self) -> None:
        """One control period: supervisor, then (maybe) policy and setpoints."""
        now = self.clock()
        vs = self.vehicle.state()
        tel = self.telemetry(vs, now)
        self.history.append(tel)
        pending = self.pending.popleft() if self.pending else None
        req = pending.request if pending is not None else None
        if pending is not None and pending.request.kind == "engage" and pending.pad != self.pad:
            if self.sup.engagement is Engagement.IDLE:
                await self._restart_worker(pending.pad)
        was = self.sup.engagement
        self.sup, dec = supervise(self.sup, self.health(vs, now), now, self.limits, req)
        if pending is not None and dec.answer is not None:
            ok, reason = dec.answer
            # an accepted engage that still waits for the hand-over mode is answered again when it shows
            waiting = ok and pending.request.kind == "engage" and self.sup.engagement is Engagement.ENGAGING
            await _maybe_await(pending.reply(ok, reason, not waiting))
            if not ok:
                await self.say(f"{pending.request.kind} refused: {reason}", 4)
            if waiting:
                self.engage_reply = pending.reply
        # 1. safety actions first
        if dec.action is Action.STOP:
            if dec.release_gimbal and not self.released:
                await self._release()
        elif dec.action is Action.ZERO:
            await self.vehicle.send_velocity(0.0, 0.0, 0.0, 0.0)
        if dec.set_mode is not None:
            await self.vehicle.set_mode(dec.set_mode)
        for e in dec.events:
            await self.say(e, 6 if "fault" not in e and "aborted" not in e else 4)
        if dec.engaged_now:
            self._start_engagement(now, vs)
            if self.engage_reply is not None:
                await _maybe_await(self.engage_reply(True, "engaged", True))
                self.engage_reply = None
        if was is Engagement.ENGAGING and self.sup.engagement is Engagement.IDLE and self.engage_reply is not None:
            await _maybe_await(self.engage_reply(False, self.sup.reason, True, True))
            self.engage_reply = None
        if self.sup.engagement is Engagement.IDLE and was is not Engagement.IDLE:
            self._end_engagement()
        # 2. the policy, only when the supervisor allows it
        if dec.action is Action.POLICY and self.policy is not None:
            obs = self.observation(tel, now, vs)
            self.policy, cmd, change = step(self.policy, obs, now, self.ctx)
            self.last_obs, self.last_command = obs, cmd
            if change is not None:
                await self.say(f"{change.mode.value} ({change.reason})")
            await self._execute(cmd, vs)
            if self.log is not None:
                self.log.write(tel)
                self.log.write(obs)
                self.log.write(cmd)
                if change is not None:
                    self.log.write(change)
        elif self.log is not None and dec.action is Action.ZERO:
            self.log.write(tel)
        self.ticks += 1

    async def _execute(self, cmd: Command, vs: VehicleState) -> None:
        if cmd.land or cmd.mode is Mode.COMMIT:
            self.sup = mark_committed(self.sup, self.limits)
            if not self.land_sent:
                await self.vehicle.land()
                self.land_sent = True
            return
        if cmd.mode is Mode.LANDED:
            return
        await self.vehicle.send_velocity(cmd.forward_m_s, cmd.right_m_s, cmd.up_m_s, cmd.yaw_rate_deg_s)
        pan = vs.gimbal_pan_deg if math.isfinite(vs.gimbal_pan_deg) else 0.0
        tilt = vs.gimbal_tilt_deg if math.isfinite(vs.gimbal_tilt_deg) else -45.0
        target = mv.gimbal_target(cmd.pan, cmd.tilt, pan, tilt)
        if target is not None:
            await self.vehicle.send_gimbal(target)
            self.released = False
        if cmd.zoom is not None and self.cfg.daemon.camera.zoom_control:
            z = min(max(cmd.zoom, self.model.zoom_min), self.model.zoom_max)
            if self.zoom_sent is None or abs(z - self.zoom_sent) > 1e-3:
                await self.vehicle.send_zoom(z)
                self.zoom_sent = z

    def _start_engagement(self, now: float, vs: VehicleState) -> None:
        zoom = self.cfg.daemon.camera.fixed_zoom if not self.cfg.daemon.camera.zoom_control else None
        self.policy = PolicyState.initial(now, self.model.name, zoom)
        self.land_sent = False
        self.detection = None
        if self.worker is not None:
            with contextlib.suppress(Exception):
                self.worker.reset()
        try:
            self.log = self.recorder.open(
                {"kind": "daemon", "pad": self.pad, "camera": self.model.name, "connection": self.cfg.daemon.connection}
            )
        except OSError as e:
            self.errors.append(f"flight recorder: {e}")
            self.log = None
        if self.log is not None:
            self.log.write_raw(
                {
                    "type": "policy_start",
                    "t": now,
                    "source": self.model.name,
                    "zoom": zoom,
                    "cameras": [self.model.name],
                }
            )

    def _end_engagement(self) -> None:
        if self.log is not None:
            self.log.write_raw({"type": "end", "t": self.clock(), "reason": self.sup.reason})
            self.log.close()
            self.log = None
        self.policy = None

    async def _release(self) -> None:
        with contextlib.suppress(Exception):
            await self.vehicle.release_gimbal()
        self.released = True

    async def shutdown(self) -> None:
        """SIGTERM: stop setpoints, hand the vehicle back, release the gimbal."""
        if self.sup.engagement in (Engagement.ENGAGED, Engagement.HOLDING):
            vs = self.vehicle.state()
            mine = vs.flight_mode in self.sup.modes
            await self.vehicle.send_velocity(0.0, 0.0, 0.0, 0.0)
            if mine and self.limits.fallback_mode and not self.sup.committed:
                await self.vehicle.set_mode(self.limits.fallback_mode)
            await self._release()
            await self.say("stopped: daemon shutting down; vehicle handed back", 4)
            self.sup = replace(self.sup, engagement=Engagement.IDLE, reason="daemon stopped")
            self._end_engagement()

    async def run(self) -> int:
        """Run until ``stop_event``; returns the exit code."""
        dm = self.cfg.daemon
        self.worker = await asyncio.to_thread(self.worker_factory, self.pad)
        self.worker_alive = True
        self.status_server = StatusServer(dm.status_socket, self.snapshot, self.control, dm.socket_group)
        await self.status_server.start()
        sdnotify.notify("READY=1")
        await self.say("ready")
        try:
            async with asyncio.TaskGroup() as tg:
                tasks = [
                    tg.create_task(self._detect_loop(), name="detect"),
                    tg.create_task(self._command_loop(), name="commands"),
                ]
                await self._control_loop()
                for t in tasks:
                    t.cancel()
        finally:
            sdnotify.notify("STOPPING=1")
            await self.shutdown()
            await self.status_server.close()
            if self.worker is not None:
                await asyncio.to_thread(self.worker.close)
        return 0


async def _maybe_await(x: Any) -> None:
    if asyncio.iscoroutine(x) or isinstance(x, asyncio.Future):
        await x


def install_signal_handlers(daemon: Daemon) -> None:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, daemon.stop_event.set)
