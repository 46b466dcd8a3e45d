"""One SITL landing, driven as a ground station would, with a JSON summary.

Run by ``sitl/run-ardupilot.sh`` inside a private network namespace where
ArduPilot SITL already runs (TCP 5760 = this ground station, 5762 = the
camera bridge, 5763 = touchdownd, 5765 = the depth bridge of --terrain). Steps:

1. wait for the EKF, GUIDED, arm, take off to ``--alt`` at home (the start
   point: the pad lies ``--pad-north``/``--pad-east`` m from home), then hand
   the vehicle to LOITER as a pilot would before engaging;
2. start the camera bridge, measure its MJPEG path's latency with the
   daemon's own camera reader (``measure_mjpeg_latency``: each frame carries
   its render time; ``mjpeg_latency_ms`` in the summary), and start
   ``touchdownd run`` with a generated config whose ``daemon.camera``
   ``latency_s`` / ``latency_jitter_s`` are the measured ones;
3. engage with COMMAND_LONG MAV_CMD_NAV_LAND to component 191, exactly as a
   ground station does, and wait for the ACK;
4. optionally (``--pilot-takeover-s S``) switch to LOITER S s after engage
   and measure how long touchdownd's setpoints went on (from its flight log);
5. wait for touchdown (landed state on ground, or disarmed), read the true
   position from SITL, and print the summary: ``landed``, ``error_m``
   (horizontal distance to the pad centre), ``time_s`` (engage to touchdown),
   ``mode_sequence`` (from touchdownd's STATUSTEXTs), ``commit``.

``--commit precland`` sets ``daemon.commit: precland`` (run-ardupilot.sh then
loads copter-precland.parm too); the summary's ``precland`` says whether
ArduPilot used the LANDING_TARGETs: its "PrecLand: ..." STATUSTEXTs, how
many touchdownd sent and how old their detections were (flight log), and,
from SITL's own dataflash log (``--sitl-logs``), the PL records during the
final LAND with the target acquired (TAcq).

``--terrain`` (with ``--survey`` and the terrain build's inputs, and
``--home-crs``): the unmarked-ground landing. The bridge renders the
survey's terrain (``touchdownd.sitl.bridge``: the gimbal camera at
``TERRAIN_FRAME`` and the D455 pair at ``TERRAIN_DEPTH``, two streams);
after the take-off the ground station flies to ``--start-north`` /
``--start-east`` at ``--alt``, points the camera ahead and hands over to
LOITER; the daemon runs with the classifier and the geometric check
(``_terrain_config``) and is engaged with NAV_LAND param3 -1. The summary
adds ``touchdown`` (the model's label and the vehicle's truth where SITL
set down, ``TerrainScene.truth``), ``gave_up`` (touchdownd's words, when it
gave up), ``candidates_picked`` and ``rejections`` (from its STATUSTEXTs).

``--autopilot px4`` (``sitl/run-px4.sh``): the same flight against PX4 SIH
(``AUTOPILOTS``: its links and mode names): MIS_TAKEOFF_ALT and NAV_TAKEOFF,
HOLD for the hand-over, gimbal control taken before the aim, the simulated
gimbal device (``touchdownd.sitl.gimbal_device``) started; touchdownd in
OFFBOARD with HOLD as its fallback. ``--abort-s`` (the ground station's
abort) and ``--kill-daemon-s`` (SIGKILL) report the autopilot's modes
afterwards with their delays (``abort`` / ``daemon_killed``). On PX4 the
camera and the summary's ``error_m`` are SIH's ground truth
(``touchdownd.sitl.truth``; the EKF's own figure beside it as
``error_estimate_m``).

Exit status 0 when it landed within 0.5 m (unmarked ground: on ground
labelled safe; or, with a takeover, when the abort was clean), 1 otherwise.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from touchdownd.config import CONFIG_DIR, load_config  # noqa: E402
from touchdownd.daemon.camera import OpenCVCamera  # noqa: E402
from touchdownd.flightlog import read_log  # noqa: E402
from touchdownd.sitl import engage as engage_by  # noqa: E402
from touchdownd.sitl.bridge import read_stamp  # noqa: E402
from touchdownd.sitl.truth import HIL_STATE_QUATERNION, Origin, read_origin, truth_pose  # noqa: E402
from touchdownd.vehicle import mavlink as mv  # noqa: E402
from touchdownd.vehicle.mavlink import StatusTextAssembler  # noqa: E402

GUIDED, LOITER, LAND = 4, 5, 9


@dataclass(frozen=True)
class Autopilot:
    """Where each party talks to one autopilot's SITL, and the mode names the flight uses.

    ``gcs``/``bridge``: pymavlink URLs of the ground station's and the camera bridge's links;
    ``daemon``: touchdownd's ``daemon.connection``; ``hold``: the mode the pilot hands over from
    (and takes back in); ``handover``/``fallback``: ``daemon.safety.handover_mode`` /
    ``fallback_mode``; ``kind``: HEARTBEAT.autopilot (MAV_AUTOPILOT)."""

    name: str
    kind: int
    gcs: str
    bridge: str
    daemon: str
    hold: str
    handover: str
    fallback: str


AUTOPILOTS = {
    # run-ardupilot.sh: TCP 5760 (SERIAL0) this ground station, 5762 the bridge, 5763 touchdownd
    "ardupilot": Autopilot(
        "ardupilot",
        3,
        "tcp:127.0.0.1:5760",
        "tcp:127.0.0.1:5762",
        "tcpout://127.0.0.1:5763",
        "LOITER",
        "GUIDED",
        "LOITER",
    ),
    # run-px4.sh (px4-rc.mavlink): the GCS instance on UDP 18570 (answers whoever sends to it), the
    # offboard instance sends to 14540 (touchdownd), the gimbal instance to 13280
    # (touchdownd.sitl.gimbal_device); run-px4.sh starts one more that sends to 14595 (the bridge)
    "px4": Autopilot(
        "px4",
        12,
        "udpout:127.0.0.1:18570",
        "udpin:127.0.0.1:14595",
        "udpin://127.0.0.1:14540",
        "HOLD",
        "OFFBOARD",
        "HOLD",
    ),
}
PX4_GIMBAL_DEVICE = "udpin:127.0.0.1:13280"
LANDING_MODES = ("LAND", "PRECLAND")  # the modes touchdownd's commit hands the landing to
# The floor of the measured capture-time uncertainty (s): the bridge renders
# the newest pose it has, which is up to one 20 Hz telemetry message older
# than the render time it stamps, and the daemon samples the same 20 Hz
# stream; neither is visible in arrival - stamp.
JITTER_FLOOR_S = 0.05
# the unmarked-ground flight's streams: the gimbal camera's frames (W, H) and the depth imager's
# (each of the pair): sizes this 2-core machine renders at about 5 Hz beside SITL and the daemon
TERRAIN_FRAME = (480, 360)
TERRAIN_DEPTH = (640, 360)
TERRAIN_CAMERA = "sitl-wide"  # h20t-wide's optics at TERRAIN_FRAME (_terrain_config)
TERRAIN_HOLD_S, TERRAIN_LOST_S = 0.8, 1.5  # policy.recovery for its slow rendered frames (_terrain_config)


def latency_summary(latencies_s: list[float]) -> dict[str, Any]:
    """``mjpeg_latency_ms`` of the summary (count, p50/p95/max in ms) and, when
    there are samples, the daemon's ``latency_s`` (the median, s) and
    ``latency_jitter_s`` (max(p95 - p50, JITTER_FLOOR_S), s)."""
    out: dict[str, Any] = {"count": len(latencies_s)}
    if not latencies_s:
        return out
    x = sorted(latencies_s)

    def q(f: float) -> float:  # nearest-rank quantile
        return x[min(len(x) - 1, max(0, math.ceil(f * len(x)) - 1))]

    p50, p95 = q(0.5), q(0.95)
    out.update(
        p50_ms=round(p50 * 1000, 1),
        p95_ms=round(p95 * 1000, 1),
        max_ms=round(x[-1] * 1000, 1),
        latency_s=round(max(0.0, p50), 4),
        latency_jitter_s=round(max(p95 - p50, JITTER_FLOOR_S), 4),
    )
    return out


def measure_mjpeg_latency(url: str, seconds: float = 5.0, wait_s: float = 30.0) -> dict[str, Any]:
    """Open ``url`` with the daemon's own ``OpenCVCamera`` (no latency model:
    ``arrival_t`` is when a decoded frame reached us) for ``seconds`` of frames
    (after waiting up to ``wait_s`` for the first), read each frame's render
    stamp and summarise arrival - render (``latency_summary``)."""
    cam = OpenCVCamera(url, "latency-probe", retry_s=0.5, latency_s=0.0)
    cam.start()
    latencies: list[float] = []
    seen: set[int] = set()
    last = -1
    start = time.monotonic()
    end = start + wait_s
    try:
        while time.monotonic() < end:
            f = cam.latest()
            if f is not None and f.seq != last:
                last = f.seq
                st = read_stamp(f.image)
                if st is not None and st[1] not in seen:
                    seen.add(st[1])
                    if not latencies:
                        end = time.monotonic() + seconds  # measure for `seconds` from the first frame
                    latencies.append(f.arrival_t - st[0])
            time.sleep(0.002)
    finally:
        cam.close()
    return latency_summary(latencies)


class GCS:
    """The ground station (system 255, component 190) on ``url``. ``autopilot``: HEARTBEAT.autopilot of the
    SITL (MAV_AUTOPILOT: 3 ArduPilot, 12 PX4), for mode names; ``heartbeat``: send a GCS HEARTBEAT every
    second (PX4's UDP GCS instance sends only to a peer it has heard from)."""

    def __init__(self, url: str, autopilot: int = 3, heartbeat: bool = False) -> None:
        # PX4: the "all" dialect, for CURRENT_MODE (436: development.xml, not ardupilotmega's)
        dialect = "all" if autopilot == mv.MAV_AUTOPILOT_PX4 else None
        self.m = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect=dialect)
        self.autopilot = autopilot
        self.heartbeat = heartbeat
        self._last_hb = -math.inf
        self.texts: list[tuple[float, str]] = []
        self._whole = StatusTextAssembler()  # chunked texts, joined
        self.state: dict[str, Any] = {}
        self.sticks_centred = False
        self._last_rc = 0.0
        self.custom_mode = -1  # the newest HEARTBEAT's or CURRENT_MODE's custom_mode (-1: none yet)
        self.rc_extra: dict[int, int] = {}  # channel 5..8 -> PWM (µs) overridden with the sticks (--engage rc)
        self.origin: Origin | None = None  # PX4 SIH's local origin: truth_ned() is its ground truth
        self.targets_echoed = 0  # PX4's LANDING_TARGETs with a position (its target estimator's)

    def pump(self, timeout: float = 0.1) -> Any:
        if self.heartbeat and time.monotonic() - self._last_hb >= 1.0:
            self.m.mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, ACTIVE
            self._last_hb = time.monotonic()
        if self.sticks_centred and time.monotonic() - self._last_rc > 0.5:
            # the pilot's sticks at centre: LOITER then holds position and height
            # (without RC input SITL's throttle reads low and LOITER descends)
            rest = [self.rc_extra.get(ch, 65535) for ch in range(5, 9)]  # 65535: not overridden
            self.m.mav.rc_channels_override_send(1, 1, 1500, 1500, 1500, 1500, *rest)
            self._last_rc = time.monotonic()
        msg = self.m.recv_match(blocking=True, timeout=timeout)
        while msg is not None:
            kind = msg.get_type()
            if kind == "STATUSTEXT":
                src = (msg.get_srcSystem(), msg.get_srcComponent())
                text = self._whole.add(src, msg.text, int(getattr(msg, "id", 0)))
                if text is not None:
                    self.texts.append((time.monotonic(), text))
                    print(f"  [{src[0]}/{src[1]}] {text}", file=sys.stderr, flush=True)
            elif msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1:
                self.state[kind] = msg
                if kind in ("HEARTBEAT", "CURRENT_MODE"):
                    self.custom_mode = int(msg.custom_mode)  # PX4: CURRENT_MODE at each change, HEARTBEAT at 1 Hz
                elif kind == "LANDING_TARGET" and msg.position_valid:
                    self.targets_echoed += 1  # PX4's landing_target_estimator has the pad
            msg = self.m.recv_match(blocking=False)
        return None

    def wait(self, pred: Any, timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pump()
            if pred():
                return
        raise TimeoutError(f"{what}: not within {timeout:g} s")

    def idle(self, seconds: float) -> None:
        """Keep reading (and the sticks centred) for ``seconds``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.pump()

    def command(self, cmd: int, *p: float, comp: int = 1) -> None:
        q = [*p, *([0.0] * (7 - len(p)))]
        self.m.mav.command_long_send(1, comp, cmd, 0, *q)

    def mode(self) -> int:
        return self.custom_mode

    def armed(self) -> bool:
        hb = self.state.get("HEARTBEAT")
        return hb is not None and bool(hb.base_mode & 128)

    def set_mode(self, mode: int | str) -> None:
        """DO_SET_MODE: ``mode`` an ArduPilot custom mode number, or a mode name of this autopilot
        (``touchdownd.vehicle.mavlink.mode_name``: PX4's main/sub modes)."""
        if isinstance(mode, str):
            f = mv.set_mode(self.autopilot, mode, self.armed(), 1)
            self.command(176, *(f[f"param{i}"] for i in range(1, 8)))
        else:
            self.command(176, 1 | (128 if self.armed() else 0), mode)

    def mode_name(self) -> str:
        """The autopilot's mode by name ("" before its first heartbeat)."""
        return "" if self.custom_mode < 0 else mv.mode_name(self.autopilot, self.custom_mode)

    def param_set(self, name: str, value: float, timeout: float = 10.0) -> None:
        """PARAM_SET (REAL32) until the autopilot echoes the value in PARAM_VALUE."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.m.mav.param_set_send(1, 1, name.encode(), float(value), 9)
            t = time.monotonic()
            while time.monotonic() - t < 1.0:
                pv = self.m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
                if pv is not None and pv.param_id == name and abs(pv.param_value - value) < 1e-3:
                    return
                self.pump(0.0)
        raise TimeoutError(f"PARAM_SET {name} {value:g}: no echo within {timeout:g} s")

    def ned(self) -> tuple[float, float, float]:
        p = self.state.get("LOCAL_POSITION_NED")
        return (math.nan, math.nan, math.nan) if p is None else (p.x, p.y, p.z)

    def truth_ned(self) -> tuple[float, float, float]:
        """Where the vehicle really is (m, north/east/down): PX4 SIH's ground truth once ``origin`` is
        read (``touchdownd.sitl.truth``), else the autopilot's estimate (ArduPilot SITL's, whose GPS
        is simulated without noise by default)."""
        h = self.state.get("HIL_STATE_QUATERNION")
        if self.origin is None or h is None:
            return self.ned()
        return truth_pose(h, self.origin)[:3]

    def landed(self) -> bool:
        e = self.state.get("EXTENDED_SYS_STATE")
        return (e is not None and e.landed_state == 1) or not self.armed()


def _has_zoom(args: argparse.Namespace) -> bool:
    """The camera model has a zoom range (the bridge then plays the vehicle's MAVLink zoom camera)."""
    if getattr(args, "terrain", False):
        return False  # the unmarked-ground flight's camera is a fixed wide one
    cam = load_config().cameras[args.camera]
    return cam.zoom_max > cam.zoom_min


def _config(
    path: Path,
    args: argparse.Namespace,
    socket_path: Path,
    flights: Path,
    latency: dict[str, Any] | None = None,
    daemon_extra: str = "",
    extra: str = "",
) -> None:
    """Write the daemon's config; ``latency`` (``latency_summary``) sets the camera's measured latency;
    ``daemon_extra`` (lines of the ``daemon`` section) and ``extra`` (top-level sections) add to it."""
    default = CONFIG_DIR
    engage_extra, safety_extra = engage_by.daemon_settings(args)
    modes = ""
    if getattr(args, "handover_mode", "GUIDED") != "GUIDED":  # PX4's names (ArduPilot's are the defaults)
        modes = f", handover_mode: {args.handover_mode}, fallback_mode: {args.fallback_mode}"
    timing = ""
    if latency and "latency_s" in latency:
        timing = f", latency_s: {latency['latency_s']}, latency_jitter_s: {latency['latency_jitter_s']}"
    text = f"""include: [{default / "default.yaml"}]
daemon:
  connection: {args.daemon_connection}
  connect_timeout_s: 30
  allowed_systems: [255]
  status_socket: {socket_path}
  camera: {{source: "http://127.0.0.1:{args.bridge_port}/stream.mjpg", model: {args.camera},
            zoom_control: {str(_has_zoom(args)).lower()}, zoom_component: 100, fixed_zoom: {args.zoom}{timing}}}
  recorder: {{dir: {flights}}}
  safety: {{max_distance_m: 100, max_altitude_m: 60{modes}{safety_extra}}}
{daemon_extra}{engage_extra}  commit: {args.commit}
pad: {args.pad}
{extra}"""
    path.write_text(text)


def camera_yaml(name: str, size: tuple[int, int], base: str = "h20t-wide") -> str:
    """A camera entry (the lines under ``cameras:``) with the optics of the configured camera
    ``base`` (its kind, sensor, focal length and zoom range) at ``size`` (w, h px), streamed and
    processed at that size: the simulated camera at a frame size this machine renders in time."""
    cam = load_config().cameras[base]
    w, h = size
    zoom = ""
    if cam.zoom_max > cam.zoom_min:
        zoom = f"""    zoom_min: {cam.zoom_min}
    zoom_max: {cam.zoom_max}
    zoom_rate_per_s: {cam.zoom_rate_per_s}
"""
    return f"""  {name}:
    kind: {cam.kind}
    sensor_width_mm: {cam.sensor_width_mm}
    sensor_height_mm: {cam.sensor_height_mm}
    focal_length_mm: {cam.focal_length_mm}
{zoom}    resolution: [{w}, {h}]
    processing_resolution: [{w}, {h}]
"""


def _terrain_config(
    path: Path, args: argparse.Namespace, socket_path: Path, flights: Path, latency: dict[str, Any]
) -> None:
    """The daemon's config for the unmarked-ground flight: the gimbal camera model at the bridge's
    frame size, the classifier, the geometric check on the bridge's depth stream.

    What differs from a vehicle's config, and why: the D455's imager at ``TERRAIN_DEPTH`` (what the
    bridge renders in time); its ``attitude: vehicle`` (the simulated camera is fixed to SITL's
    frame, whose attitude the autopilot reports; a real D455 with its IMU needs a source the daemon
    does not have yet); ``altitude_max_age_s`` / ``verdict_max_age_s`` sized for the ~5 Hz depth
    stream here (the defaults assume the D455's 30 Hz); ``candidate_max_age_s``,
    ``detection_hold_s`` / ``detection_lost_s``
    for the rendered camera's 0.3-0.5 s from pose to frame (its measured latency; the default hold,
    0.3 s, would leave every tracked point too old to steer by)."""
    w, h = TERRAIN_FRAME
    dw, dh = TERRAIN_DEPTH
    daemon_extra = f"""  classifier: {{enabled: true}}
  geometric: {{enabled: true, stereo_camera: d455, source: "http://127.0.0.1:{args.depth_port}/stream.mjpg"}}
"""
    depth = f"  d455-depth: {{resolution: [{dw}, {dh}], processing_resolution: [{dw}, {dh}]}}"
    extra = f"""cameras:
{camera_yaml(TERRAIN_CAMERA, (w, h))}{depth}
stereo_cameras:
  d455: {{attitude: vehicle}}
policy:
  unmarked: {{altitude_max_age_s: 0.8, verdict_max_age_s: 1.0, candidate_max_age_s: 1.2}}
  recovery: {{detection_hold_s: {TERRAIN_HOLD_S}, detection_lost_s: {TERRAIN_LOST_S}}}
"""
    _config(path, args, socket_path, flights, latency, daemon_extra, extra)


def _terrain_bridge_args(a: argparse.Namespace) -> list[str]:
    """The bridge's command line for the survey (``touchdownd.sitl.bridge --survey``)."""
    out = ["--survey", a.survey, "--home-crs", a.home_crs, "--size", ",".join(map(str, TERRAIN_FRAME))]
    out += ["--depth-size", ",".join(map(str, TERRAIN_DEPTH))]
    for flag, v in (("--ortho", a.ortho), ("--ortho-world", a.ortho_world), ("--water", a.water), ("--units", a.units)):
        if v:
            out += [flag, v]
    return [*out, "--depth-port", str(a.depth_port), "--rate", "10", "--depth-rate", "10", "--streams", "camera"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="touchdownd-sitl-fly", description="one SITL landing; prints a JSON summary")
    p.add_argument(
        "--autopilot",
        choices=sorted(AUTOPILOTS),
        default="ardupilot",
        help="which SITL runs (run-ardupilot.sh / run-px4.sh): the links' defaults and the mode names",
    )
    p.add_argument("--gcs", default=None, help="the ground station's pymavlink URL (default: the autopilot's)")
    p.add_argument("--bridge-mavlink", default=None, help="the camera bridge's pymavlink URL")
    p.add_argument("--daemon-connection", default=None, help="touchdownd's daemon.connection")
    p.add_argument("--seed", type=int, default=1, help="the rendered camera's noise seed (the bridge's --seed)")
    p.add_argument("--bridge-port", type=int, default=8554)
    p.add_argument("--camera", default="h20t-zoom")
    p.add_argument(
        "--zoom", type=float, default=3.0, help="the operator's zoom at hand-over (the bridge is the camera)"
    )
    p.add_argument("--pad", default="visual-concentric")
    p.add_argument("--pad-north", type=float, default=30.0)
    p.add_argument("--pad-east", type=float, default=0.0)
    p.add_argument("--alt", type=float, default=15.0)
    p.add_argument("--timeout", type=float, default=400.0, help="engage to touchdown (s)")
    p.add_argument(
        "--pilot-takeover-s", type=float, default=None, help="the pilot takes the vehicle back (in LOITER / HOLD)"
    )
    p.add_argument(
        "--abort-s", type=float, default=None, help="the ground station aborts (MAV_CMD_USER_1 to 191) S s after engage"
    )
    p.add_argument(
        "--kill-daemon-s",
        type=float,
        default=None,
        help="SIGKILL touchdownd S s after engage: how the autopilot's offboard-loss failsafe answers",
    )
    p.add_argument(
        "--no-aim", action="store_true", help="hand over with the camera as it is (do not aim it at the pad first)"
    )
    p.add_argument("--workdir", default=None)
    p.add_argument(
        "--commit",
        choices=("touchdownd", "precland"),
        default="touchdownd",
        help="daemon.commit: the plain LAND, or the autopilot's precision landing from LANDING_TARGET "
        "(ArduPilot's LAND with PLND_*, PX4's PRECLAND)",
    )
    p.add_argument(
        "--commit-pixel-size",
        type=float,
        default=None,
        help="policy.descent.commit_min_pixel_size (the pad's share of the image at the commit; "
        "default the config's, 0.32): larger commits lower",
    )
    p.add_argument("--sitl-logs", default=None, help="SITL's dataflash log directory (for the PL records)")
    engage_by.add_arguments(p)
    t = p.add_argument_group("unmarked ground (--terrain)")
    t.add_argument("--terrain", action="store_true", help="land on unmarked ground in a survey's terrain")
    t.add_argument("--survey", help="survey point cloud (LAS/LAZ)")
    t.add_argument("--ortho")
    t.add_argument("--ortho-world")
    t.add_argument("--water")
    t.add_argument("--units")
    t.add_argument("--home-crs", help="SITL's home in the survey's CRS: X,Y (its units)")
    t.add_argument("--start-north", type=float, default=0.0, help="where the engage happens, north of home (m)")
    t.add_argument("--start-east", type=float, default=0.0)
    t.add_argument("--depth-port", type=int, default=8555)
    t.add_argument("--depth-bridge-mavlink", default="tcp:127.0.0.1:5765", help="the depth bridge's SITL port")
    a = p.parse_args(argv)
    if a.terrain and not (a.survey and a.home_crs):
        p.error("--terrain needs --survey SURVEY.laz and --home-crs X,Y")
    ap = AUTOPILOTS[a.autopilot]
    px4 = ap.name == "px4"
    if px4 and (a.terrain or a.engage == "rc"):
        p.error("--autopilot px4: --terrain and --engage rc are rehearsed on ArduPilot only")
    a.gcs = a.gcs or ap.gcs
    a.bridge_mavlink = a.bridge_mavlink or ap.bridge
    a.daemon_connection = a.daemon_connection or ap.daemon
    a.handover_mode, a.fallback_mode = ap.handover, ap.fallback
    if a.terrain:
        a.camera, a.zoom = TERRAIN_CAMERA, 1.0
    work = Path(a.workdir or tempfile.mkdtemp(prefix="touchdownd-sitl-"))
    work.mkdir(parents=True, exist_ok=True)
    procs: list[subprocess.Popen[bytes]] = []
    summary: dict[str, Any] = {
        "landed": False,
        "error_m": None,
        "time_s": None,
        "mode_sequence": [],
        "commit": a.commit,
    }
    try:
        if a.terrain:
            # build the terrain model's cache now, before any timer runs: the two bridges only load
            # it then (a first run after new survey files otherwise builds it twice, concurrently,
            # inside the camera's start-up deadline)
            from touchdownd.bench_terrain import cached_terrain

            cached_terrain(a.survey, a.ortho, a.ortho_world, a.water, a.units)
        gcs = GCS(a.gcs, ap.kind, heartbeat=px4)
        gcs.wait(lambda: "HEARTBEAT" in gcs.state, 60, "the autopilot's heartbeat")
        px4_ids = [(436, 5.0), (HIL_STATE_QUATERNION, 10.0), (149, 5.0)] if px4 else []  # 149: LANDING_TARGET
        for msg_id, hz in ((32, 5.0), (245, 2.0), (0, 5.0), (30, 5.0), *px4_ids):
            gcs.command(511, msg_id, 1e6 / hz)  # PX4: HEARTBEAT stays 1 Hz; CURRENT_MODE (436) shows each change
        if px4:  # the landing is judged by SIH's truth, not by PX4's estimate (touchdownd.sitl.truth)
            gcs.origin = read_origin(gcs.m, 30.0)
        gcs.wait(lambda: gcs.mode() >= 0, 30, "heartbeat")
        if px4:
            _px4_takeoff(gcs, a.alt)
        else:
            # EKF ready = arming works: retry until it does (about 40 s after boot)
            end = time.monotonic() + 180
            while not gcs.armed():
                if time.monotonic() > end:
                    raise TimeoutError("could not arm within 180 s (EKF not ready?)")
                gcs.set_mode(GUIDED)
                gcs.command(400, 1)
                gcs.idle(2.0)
            gcs.command(22, 0, 0, 0, 0, 0, 0, a.alt)
        gcs.wait(lambda: -gcs.ned()[2] > a.alt - 0.5, 60, f"takeoff to {a.alt} m")
        if a.terrain and (a.start_north or a.start_east):
            # to the start point, as a pilot would fly there before handing over (position target, GUIDED)
            gcs.m.mav.set_position_target_local_ned_send(
                0, 1, 1, 1, 0b110111111000, a.start_north, a.start_east, -a.alt, 0, 0, 0, 0, 0, 0, 0, 0
            )
            gcs.wait(
                lambda: math.hypot(gcs.ned()[0] - a.start_north, gcs.ned()[1] - a.start_east) < 1.0,
                90,
                f"the start point {a.start_north:g} m N, {a.start_east:g} m E",
            )
        gcs.sticks_centred = not px4  # ArduPilot's LOITER reads the sticks; PX4's HOLD needs none
        gcs.idle(3.0)
        gcs.set_mode(ap.hold)  # the pilot holds position before handing over
        gcs.wait(lambda: gcs.mode_name() == ap.hold, 10, ap.hold)
        if px4:  # the simulated gimbal device PX4's gimbal manager drives (SIH has no gimbal)
            procs.append(
                subprocess.Popen(
                    [sys.executable, "-m", "touchdownd.sitl.gimbal_device", "--mavlink", PX4_GIMBAL_DEVICE],
                    stdout=(work / "gimbal.log").open("wb"),
                    stderr=subprocess.STDOUT,
                )
            )
        scene_args = (
            _terrain_bridge_args(a)
            if a.terrain
            else ["--pad", a.pad, "--pad-north", str(a.pad_north), "--pad-east", str(a.pad_east), "--zoom-camera"]
        )
        bridge = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "touchdownd.sitl.bridge",
                "--mavlink",
                a.bridge_mavlink,
                "--camera",
                a.camera if not a.terrain else "h20t-wide",
                "--port",
                str(a.bridge_port),
                "--zoom",
                str(a.zoom),
                "--seed",
                str(a.seed),
                *scene_args,
                *(["--truth"] if px4 else []),
            ],
            stdout=(work / "bridge.log").open("wb"),
            stderr=subprocess.STDOUT,
        )
        procs.append(bridge)
        if a.terrain:  # the depth stream in a process of its own: another core
            depth_cmd = list(bridge.args)  # type: ignore[arg-type]
            depth_cmd[depth_cmd.index("--streams") + 1] = "depth"
            depth_cmd[depth_cmd.index("--mavlink") + 1] = a.depth_bridge_mavlink  # SITL's SERIAL5
            procs.append(
                subprocess.Popen(depth_cmd, stdout=(work / "bridge-depth.log").open("wb"), stderr=subprocess.STDOUT)
            )
        # the MJPEG path's real latency, as the daemon will see it (no latency model: arrival - render)
        # measured in a thread while the ground station goes on pumping: its
        # centred-sticks RC override stops, LOITER reads a low throttle and descends
        with cf.ThreadPoolExecutor(1) as ex:
            fut = ex.submit(measure_mjpeg_latency, f"http://127.0.0.1:{a.bridge_port}/stream.mjpg", 5.0)
            while not fut.done():
                gcs.pump()
            latency = fut.result()
        summary["mjpeg_latency_ms"] = {k: v for k, v in latency.items() if not k.startswith("latency")}
        print(f"bridge MJPEG latency: {latency}", file=sys.stderr, flush=True)
        cfg_path, sock, flights = work / "touchdownd.yaml", work / "status.sock", work / "flights"
        if a.terrain:
            _terrain_config(cfg_path, a, sock, flights, latency)
        else:
            size = a.commit_pixel_size
            pol = f"policy:\n  descent: {{commit_min_pixel_size: {size}}}\n" if size else ""
            _config(cfg_path, a, sock, flights, latency, extra=pol)
        daemon = subprocess.Popen(
            [sys.executable, "-m", "touchdownd.cli", "--config", str(cfg_path), "run"],
            stdout=(work / "touchdownd.log").open("wb"),
            stderr=subprocess.STDOUT,
        )
        procs.append(daemon)
        gcs.wait(lambda: any("touchdownd: ready" in t for _, t in gcs.texts), 90, "touchdownd ready")
        # as an operator would: engage once the status shows camera frames and a worker
        try:
            gcs.wait(lambda: _camera_ready(sock, a.terrain), 90, "touchdownd camera frames")
        except TimeoutError as ex:
            raise TimeoutError(f"{ex}; missing: {getattr(_camera_ready, 'missing', '?')}") from None
        # the operator aims the camera at the pad before handing over (as in the source's flights)
        if a.terrain:
            gcs.command(1000, -20.0, 0.0, math.nan, math.nan, 0, 0, 0)  # ahead, a little down: nothing is aimed at
        elif not a.no_aim:
            if px4:  # PX4's gimbal manager obeys only the component in control: take it, as QGroundControl does
                gcs.command(1001, 255, 190, -1, -1, 0, 0, 0)
                gcs.idle(0.5)
            aim_pitch = -math.degrees(math.atan2(a.alt, math.hypot(a.pad_north, a.pad_east)))
            aim_yaw = math.degrees(math.atan2(a.pad_east, a.pad_north)) - _heading(gcs)
            gcs.command(1000, aim_pitch, (aim_yaw + 180) % 360 - 180, math.nan, math.nan, 0, 0, 0)
        gcs.idle(2.0)
        t_engage = time.monotonic()
        if a.engage == "rc":
            summary["engage"] = engage_by.rc_engage(gcs, a)
        elif a.engage == "gcs":
            summary["engage"] = engage_by.gcs_engage(gcs, a)
        else:
            gcs.command(21, 0, 0, -1.0 if a.terrain else 0.0, comp=191)  # param3 -1: unmarked ground
            gcs.wait(lambda: any("engaged" in t for ts, t in gcs.texts if ts >= t_engage), 15, "engaged")
        t_engage = time.monotonic() if a.engage != "mavlink" else t_engage
        takeover_t = abort_t = kill_t = None
        commit_ne: tuple[float, float, float] | None = None
        modes_seen: list[tuple[float, str]] = []  # (monotonic s, the autopilot's mode) at each change
        end = t_engage + a.timeout
        while time.monotonic() < end:
            gcs.pump()
            now = time.monotonic()
            if not modes_seen or modes_seen[-1][1] != gcs.mode_name():
                modes_seen.append((now, gcs.mode_name()))
            if commit_ne is None and any(t.startswith("touchdownd: commit") for ts, t in gcs.texts if ts >= t_engage):
                commit_ne = gcs.truth_ned()  # where the autopilot's LAND took over (this station's newest position)
            if a.pilot_takeover_s is not None and takeover_t is None and now - t_engage > a.pilot_takeover_s:
                takeover_t = now
                gcs.set_mode(ap.hold if px4 else LOITER)
            if takeover_t is not None and any("aborted: pilot" in t for ts, t in gcs.texts if ts >= takeover_t):
                gcs.idle(2.0)
                break
            if a.abort_s is not None and abort_t is None and now - t_engage > a.abort_s:
                abort_t = now
                gcs.command(mv.MAV_CMD_USER_1, comp=191)  # the ground station's abort
            if abort_t is not None and now - abort_t > 15.0:
                break  # time for the hold, the fallback and its confirmation
            if a.kill_daemon_s is not None and kill_t is None and now - t_engage > a.kill_daemon_s:
                kill_t = now
                daemon.kill()  # SIGKILL: no shutdown, no hand-back; the setpoints just stop
            if kill_t is not None and now - kill_t > 15.0:
                break  # time for the offboard-loss failsafe
            if gcs.landed() and gcs.mode_name() in LANDING_MODES:
                break
            if px4 and any("touchdownd: released" in t for ts, t in gcs.texts if ts >= t_engage):
                gcs.idle(2.0)
                break  # it handed the vehicle back (a fault's hold, an abort): nothing more will happen
            if a.terrain and any("touchdownd: released" in t for ts, t in gcs.texts if ts >= t_engage):
                gcs.idle(1.0)
                break  # it gave up (or held after a fault) and handed the vehicle back
        n, e, _ = gcs.truth_ned()
        est_ne = gcs.ned()[:2]  # the autopilot's own estimate of the same moment
        t_end = time.monotonic()  # the loop's end (touchdown): before any wait for reports

        def said_landed() -> bool:
            return any("touchdownd: landed" in t for _, t in gcs.texts)

        if takeover_t is None and gcs.landed():
            # touchdownd says "landed" on its next tick after the autopilot does: wait for it
            with contextlib.suppress(TimeoutError):
                gcs.wait(said_landed, 5.0, "touchdownd landed")
        modes = []
        for _, t in gcs.texts:
            if t.startswith("touchdownd: ") and " (" in t:
                modes.append(t[len("touchdownd: ") :].split(" (")[0])
        summary.update(
            mode_sequence=["static_search", *[m for m in modes if m.replace("_", "").isalpha()]],
            statustext=[t for _, t in gcs.texts if t.startswith("touchdownd")],
        )
        if a.terrain:
            summary.update(_terrain_summary(a, gcs, t_engage, (n, e)))
        if takeover_t is not None:
            summary["pilot_takeover"] = _takeover(flights, takeover_t, gcs, ap.hold if px4 else "LOITER")
        elif abort_t is not None:
            summary["abort"] = _after(modes_seen, abort_t, gcs, a.fallback_mode)
            summary["abort"]["statustext"] = [t for ts, t in gcs.texts if ts >= abort_t and t.startswith("touchdownd")]
        elif kill_t is not None:
            # PX4: its offboard-loss failsafe (COM_OBL_RC_ACT 5: Hold) after COM_OF_LOSS_T; ArduPilot's
            # GUIDED just stops without setpoints (no mode change expected)
            summary["daemon_killed"] = _after(modes_seen, kill_t, gcs, ap.fallback if px4 else None)
            held = [d for d, m in summary["daemon_killed"]["modes_after"] if px4 and m == ap.fallback]
            summary["daemon_killed"]["fallback_after_s"] = held[0] if held else None
            summary["daemon_killed"]["autopilot_texts"] = [
                t for ts, t in gcs.texts if ts >= kill_t and not t.startswith("touchdownd")
            ]
        elif gcs.landed():
            err = math.hypot(n - a.pad_north, e - a.pad_east) if not a.terrain else math.nan
            # touchdown through touchdownd's commit (the autopilot's LAND, or PX4's PRECLAND)
            committed = gcs.mode_name() in LANDING_MODES
            summary.update(
                landed=True,
                committed=committed,
                error_m=round(err, 3) if math.isfinite(err) else None,
                time_s=round(t_end - t_engage, 1),
            )
            if gcs.origin is not None and not a.terrain:  # PX4 SIH: error_m is the truth's; the EKF's beside it
                est = math.hypot(est_ne[0] - a.pad_north, est_ne[1] - a.pad_east)
                summary["error_estimate_m"] = round(est, 3) if math.isfinite(est) else None
            if committed and said_landed():
                summary["mode_sequence"].append("landed")
            if commit_ne is not None and not a.terrain:
                # how far off the pad the autopilot's LAND began, and its height: the rest of error_m is the LAND's
                summary["at_commit"] = {
                    "error_m": round(math.hypot(commit_ne[0] - a.pad_north, commit_ne[1] - a.pad_east), 3),
                    "height_m": round(-commit_ne[2], 2),
                }
        if a.commit == "precland" and px4:
            summary["precland"] = _precland_px4(flights, gcs, t_engage, modes_seen)
        elif a.commit == "precland":
            summary["precland"] = _precland(flights, gcs, t_engage, Path(a.sitl_logs) if a.sitl_logs else None)
    except (TimeoutError, OSError, ConnectionError) as ex:
        summary["error"] = str(ex)
    finally:
        for pr in reversed(procs):
            pr.terminate()
            try:
                pr.wait(20)
            except subprocess.TimeoutExpired:
                pr.kill()
        summary["workdir"] = str(work)
    print(json.dumps(summary, indent=2))
    if "pilot_takeover" in summary:
        return 0 if summary["pilot_takeover"].get("ok") else 1
    for part in ("abort", "daemon_killed"):
        if part in summary:
            return 0 if summary[part].get("ok", True) else 1
    if a.terrain:
        td = summary.get("touchdown") or {}
        return 0 if summary["landed"] and summary.get("committed") and td.get("label_safe") else 1
    ok = summary["landed"] and summary.get("committed") and summary["error_m"] is not None
    return 0 if ok and summary["error_m"] <= 0.5 else 1


def _terrain_summary(a: argparse.Namespace, gcs: GCS, t_engage: float, ne: tuple[float, float]) -> dict[str, Any]:
    """What the unmarked-ground flight adds to the summary (the module docstring)."""
    from touchdownd.bench_terrain import cached_terrain
    from touchdownd.sitl.bridge import TerrainScene

    texts = [t for ts, t in gcs.texts if ts >= t_engage and t.startswith("touchdownd: ")]
    out: dict[str, Any] = {
        "scenario": "unmarked",
        "home_crs": a.home_crs,
        "start_ne_m": [a.start_north, a.start_east],
        "candidates_picked": sum(" (candidate " in t and "(candidate lost" not in t for t in texts),
        "rejections": sum("site rejected" in t for t in texts),
        "gave_up": next((t[len("touchdownd: ") :] for t in texts if t.startswith("touchdownd: gave_up")), None),
        "touchdown": None,
    }
    if gcs.landed() and all(math.isfinite(v) for v in ne):
        model = cached_terrain(a.survey, a.ortho, a.ortho_world, a.water, a.units)
        home = tuple(float(v) for v in a.home_crs.split(","))
        scene = TerrainScene(load_config(), model, home, "h20t-wide", TERRAIN_FRAME)  # type: ignore[arg-type]
        out["touchdown"] = {"north_m": round(ne[0], 2), "east_m": round(ne[1], 2), **scene.truth(ne[0], ne[1], 0.0)}
    return out


def _precland(flights: Path, gcs: GCS, t_engage: float, sitl_logs: Path | None) -> dict[str, Any]:
    """Whether ArduPilot used touchdownd's LANDING_TARGETs (see the module docstring)."""
    out: dict[str, Any] = {
        "autopilot_texts": [t for ts, t in gcs.texts if ts >= t_engage and ("PrecLand" in t or "Plnd" in t)],
        "touchdownd_texts": [t for ts, t in gcs.texts if ts >= t_engage and t.startswith("touchdownd") and "prec" in t],
    }
    ages = _landing_target_ages(flights)
    out["landing_targets_sent"] = len(ages)
    if ages:
        out["detection_age_s"] = {
            "p50": round(ages[len(ages) // 2], 3),
            "p99": round(ages[min(len(ages) - 1, int(0.99 * len(ages)))], 3),
            "max": round(ages[-1], 3),
        }
    out["pl_log"] = _pl_records(sitl_logs) if sitl_logs is not None else None
    out["used"] = bool(
        any("PrecLand: Init Complete" in t or "PrecLand: Target Found" in t for t in out["autopilot_texts"])
        and out["pl_log"]
        and out["pl_log"].get("acquired_in_land", 0) > 0
    )
    return out


def _landing_target_ages(flights: Path) -> list[float]:
    """The detection ages (s) of the LANDING_TARGETs touchdownd sent (its newest flight log), sorted."""
    logs = sorted(flights.glob("flight-*.jsonl"))
    if not logs:
        return []
    return sorted(float(r["age_s"]) for r in read_log(logs[-1]) if r["type"] == "landing_target")


def _precland_px4(flights: Path, gcs: GCS, t_engage: float, modes: list[tuple[float, str]]) -> dict[str, Any]:
    """Whether PX4 landed on touchdownd's LANDING_TARGETs: touchdownd's commit words (PRECLAND only
    on an echoed estimate), how many it sent, how many estimates PX4 echoed (LANDING_TARGET,
    position_valid 1: landing_target_estimator tracked the pad) and the modes after the engage."""
    ages = _landing_target_ages(flights)
    return {
        "touchdownd_texts": [t for ts, t in gcs.texts if ts >= t_engage and t.startswith("touchdownd: commit")],
        "landing_targets_sent": len(ages),
        "estimates_echoed": gcs.targets_echoed,
        "modes": [m for t, m in modes if t >= t_engage],
        "used": any(m == "PRECLAND" for t, m in modes if t >= t_engage) and gcs.targets_echoed > 0,
    }


def _pl_records(logs: Path) -> dict[str, Any]:
    """SITL's newest dataflash log: PL records (25 Hz) after the last switch to LAND, and how many had TAcq."""
    bins = sorted(logs.glob("*.BIN"), key=lambda q: q.stat().st_mtime)
    if not bins:
        return {"error": f"no dataflash log in {logs}"}
    try:
        r = mavutil.mavlink_connection(str(bins[-1]))
        land_us = None
        pl: list[tuple[int, int]] = []
        while True:
            m = r.recv_match(type=["MODE", "PL"])
            if m is None:
                break
            if m.get_type() == "MODE":
                land_us = int(m.TimeUS) if int(m.Mode) == LAND else land_us
            else:
                pl.append((int(m.TimeUS), int(m.TAcq)))
    except Exception as e:  # a log still being written may end mid-record
        return {"error": f"{bins[-1].name}: {e}"}
    in_land = [acq for t, acq in pl if land_us is not None and t >= land_us]
    return {
        "log": bins[-1].name,
        "records_in_land": len(in_land),
        "acquired_in_land": sum(in_land),
        "acquired_fraction": round(sum(in_land) / len(in_land), 3) if in_land else None,
    }


def _heading(gcs: GCS) -> float:
    att = gcs.state.get("ATTITUDE")
    return 0.0 if att is None else math.degrees(att.yaw)


def _camera_ready(sock: Path, terrain: bool = False) -> bool:
    """The daemon's status shows camera frames, its workers alive and the vehicle link (with
    ``terrain``: the classifier's and the geometric check's workers and the depth stream too).
    What is missing is kept in ``_camera_ready.missing`` for the time-out's words."""
    import asyncio

    from touchdownd.daemon.status import request

    try:
        st = asyncio.run(request(str(sock), {"cmd": "status"}, 2.0))
    except (OSError, ValueError, TimeoutError) as e:
        _camera_ready.missing = f"no status ({e})"  # type: ignore[attr-defined]
        return False
    want = {
        "camera frames > 10": st["camera"]["frames"] > 10,
        "detection worker": st["worker"]["alive"],
        "vehicle link": st["vehicle"]["link"],
    }
    if terrain:
        cl, geo = st.get("classifier") or {}, st.get("geometric") or {}
        want.update(
            {
                "classifier worker": bool(cl.get("alive")),
                "geometric worker": bool(geo.get("alive")),
                "depth stream open": bool((geo.get("source") or {}).get("open")),
                f"a checked pair (skipped: {geo.get('skipped')})": (geo.get("frames") or 0) > 0,
            }
        )
    _camera_ready.missing = ", ".join(k for k, ok in want.items() if not ok)  # type: ignore[attr-defined]
    return all(want.values())


def _px4_takeoff(gcs: GCS, alt: float, timeout: float = 120.0) -> None:
    """PX4: MIS_TAKEOFF_ALT = ``alt`` (m above home), then MAV_CMD_NAV_TAKEOFF with NaN (its param7 is an
    AMSL altitude: NaN takes MIS_TAKEOFF_ALT) and arm, both again each second until armed (the position
    estimate comes about 3 s after start; ../shared/MAVLINK-NOTES.md). PX4 then holds (AUTO_LOITER)."""
    gcs.param_set("MIS_TAKEOFF_ALT", alt)
    nan = math.nan
    end = time.monotonic() + timeout
    while not gcs.armed():
        if time.monotonic() > end:
            raise TimeoutError(f"PX4 did not arm within {timeout:g} s")
        gcs.command(22, 0, 0, 0, nan, nan, nan, nan)
        gcs.command(400, 1)
        gcs.idle(1.0)
    gcs.command(22, 0, 0, 0, nan, nan, nan, nan)


def _after(modes_seen: list[tuple[float, str]], t0: float, gcs: GCS, want: str | None) -> dict[str, Any]:
    """The autopilot's modes from ``t0`` on (each with its delay, s, from the heartbeats this ground station
    read), the last one, and (``want``) whether it ended there."""
    after = [(round(t - t0, 2), m) for t, m in modes_seen if t >= t0]
    out: dict[str, Any] = {"modes_after": after, "mode_after": gcs.mode_name()}
    if want is not None:
        out["want"] = want
        out["ok"] = gcs.mode_name() == want
    return out


def _takeover(flights: Path, takeover_t: float, gcs: GCS, hold: str = "LOITER") -> dict[str, Any]:
    """How long setpoints went on after the pilot's switch to ``hold`` (monotonic clocks agree across
    processes)."""
    logs = sorted(flights.glob("flight-*.jsonl"))
    if not logs:
        return {"ok": False, "why": "no flight log"}
    last_cmd_t = -math.inf
    end_reason = ""
    for rec in read_log(logs[-1]):
        if rec["type"] == "command":
            last_cmd_t = max(last_cmd_t, float(rec["t"]))
        elif rec["type"] == "end":
            end_reason = rec["reason"]
    after = last_cmd_t - takeover_t
    said = any("aborted: pilot" in t for ts, t in gcs.texts if ts >= takeover_t)
    return {
        "ok": said and end_reason == "aborted: pilot" and after <= 0.5 and gcs.mode_name() == hold,
        "setpoints_after_takeover_s": round(after, 3),
        "log_reason": end_reason,
        "statustext": said,
        "mode_after": gcs.mode() if hold == "LOITER" else gcs.mode_name(),
    }


if __name__ == "__main__":
    sys.exit(main())
