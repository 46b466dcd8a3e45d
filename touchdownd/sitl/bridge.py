"""SITL camera bridge: render the simulated gimbal camera from SITL's MAVLink.

ArduPilot SITL simulates the vehicle and a servo gimbal but no camera (PX4
SIH neither a camera nor a gimbal: ``touchdownd.sitl.gimbal_device`` is its
MAVLink gimbal device, whose GIMBAL_DEVICE_ATTITUDE_STATUS comes from
component 154 through PX4's forwarding). The bridge reads the vehicle's local position (LOCAL_POSITION_NED), attitude
(ATTITUDE) and gimbal attitude (GIMBAL_DEVICE_ATTITUDE_STATUS, yaw relative to
the vehicle) over its own MAVLink link, renders what the camera would see with
the simulator's renderer (a pad at a given north/east position on textured
ground), and serves the frames as an HTTP MJPEG stream, which the daemon
opens like any network camera (``daemon.camera.source:
http://127.0.0.1:PORT/stream.mjpg``).

Frames: ``rate_hz`` (default 15), grayscale rendered at the camera model's
stream ``resolution`` (as the real camera delivers it: the daemon's worker
rescales to the processing resolution), JPEG quality 90. Telemetry older
than 1 s renders nothing (the stream pauses), so a dead SITL looks like a
dead camera. Ground truth for the SITL summary is the same
LOCAL_POSITION_NED stream; with ``--truth`` (PX4 SIH, whose estimate wanders
by its simulated GPS noise) both are SIH's own state instead
(HIL_STATE_QUATERNION, ``touchdownd.sitl.truth``).

Each frame carries its render time (``time.monotonic()``, the clock the
daemon uses on the same machine) and sequence number in its top-left
corner (``stamp`` / ``read_stamp``), so the MJPEG path's latency can be
measured from the daemon's side (``touchdownd.sitl.fly``).

**Unmarked ground** (``--survey``): the scene is a terrain model of a real
survey (``touchdownd.sim.terrain_world``, the simulator's), SITL's home at
the survey's CRS point ``--home-crs X,Y`` and SITL's flat ground at the
survey's surface height there (SITL knows no terrain: choose a home whose
surroundings are flat and clear of tall structures, ``sitl/README.md``).
Two streams: the gimbal camera (grey, ``--size``, stamped) on ``--port``,
and the frame-fixed downward depth camera's rectified pair (``--stereo``,
its imager's resolution, side by side or stacked as the stereo camera's
``arrangement`` says, not stamped: the stamp would cover the first image's
top rows) on ``--depth-port``. ``TerrainScene.truth`` is the touchdown's
label, for the SITL summary.
"""

from __future__ import annotations

import argparse
import binascii
import math
import os
import socketserver
import sys
import threading
import time
from dataclasses import dataclass
from http import server
from typing import Any

import cv2
import numpy as np

from touchdownd.config import Config, load_config
from touchdownd.geometry import lens_step
from touchdownd.sim.render import Appearance, CameraPose, Renderer
from touchdownd.sim.world import PadPlacement, make_pad_textures
from touchdownd.sitl import truth as truth_mod
from touchdownd.vehicle.mavlink import gimbal_from_device_status

BOUNDARY = b"touchdownd-frame"
JPEG_QUALITY = 90

# The frame stamp: 2 rows of 56 blocks of 8x8 px (448 x 16 px), each block
# black (0) or white (1), aligned to JPEG's 8x8 grid so that a block is one
# flat DCT block and survives compression. Bits, most significant first:
# 16 sync (a fixed pattern), 48 render time (microseconds of
# time.monotonic()), 32 sequence number, 16 CRC-16/CCITT of time and
# sequence.
STAMP_BLOCK = 8
STAMP_COLS = 56
STAMP_ROWS = 2
STAMP_SYNC = 0xB38E
STAMP_SIZE_PX = (STAMP_COLS * STAMP_BLOCK, STAMP_ROWS * STAMP_BLOCK)  # width, height


def _stamp_payload(t: float, seq: int) -> bytes:
    return int(round(t * 1e6)).to_bytes(6, "big") + (seq & 0xFFFFFFFF).to_bytes(4, "big")


def stamp(img: np.ndarray, t: float, seq: int) -> None:
    """Write render time ``t`` (s, >= 0, ``time.monotonic()``) and ``seq`` into
    ``img`` (uint8, gray or BGR, at least 448 x 16 px) in place.

    The code takes the top-left 448 x 16 px: in normal flight that is far
    ground or sky at the top of the view, never the pad, which the policy
    keeps near the image centre (a pad seen only in that corner, at the very
    start of a search, may be partly hidden: harmless in SITL).
    """
    w, h = STAMP_SIZE_PX
    if img.shape[0] < h or img.shape[1] < w:
        raise ValueError(f"stamp: a {img.shape[1]}x{img.shape[0]} frame is smaller than the {w}x{h} px stamp")
    data = _stamp_payload(t, seq)
    word = (STAMP_SYNC << 96) | (int.from_bytes(data, "big") << 16) | binascii.crc_hqx(data, 0xFFFF)
    n = STAMP_COLS * STAMP_ROWS  # 112 bits
    bits = [(word >> (n - 1 - k)) & 1 for k in range(n)]
    b = STAMP_BLOCK
    for k, bit in enumerate(bits):
        r, c = divmod(k, STAMP_COLS)
        img[r * b : (r + 1) * b, c * b : (c + 1) * b] = 255 if bit else 0


def read_stamp(img: np.ndarray) -> tuple[float, int] | None:
    """The (render time s, sequence) ``stamp`` wrote into ``img``, or None when
    there is none (no sync pattern, a bad checksum, too small an image)."""
    w, h = STAMP_SIZE_PX
    if img.ndim not in (2, 3) or img.shape[0] < h or img.shape[1] < w:
        return None
    gray = img[:h, :w] if img.ndim == 2 else img[:h, :w].mean(axis=2)
    b = STAMP_BLOCK
    # the centre 4x4 px of each block (its edges may ring after JPEG), thresholded at mid grey
    cells = gray.reshape(STAMP_ROWS, b, STAMP_COLS, b)[:, 2:6, :, 2:6].mean(axis=(1, 3))
    word = 0
    for bit in (cells.reshape(-1) > 127.5).tolist():
        word = (word << 1) | int(bit)
    if word >> 96 != STAMP_SYNC:
        return None
    data = ((word >> 16) & ((1 << 80) - 1)).to_bytes(10, "big")
    if binascii.crc_hqx(data, 0xFFFF) != word & 0xFFFF:
        return None
    return int.from_bytes(data[:6], "big") / 1e6, int.from_bytes(data[6:], "big")


@dataclass
class Pose:
    t: float = -math.inf
    north: float = math.nan
    east: float = math.nan
    down: float = math.nan
    heading_deg: float = math.nan
    gimbal_t: float = -math.inf
    pan_deg: float = 0.0
    tilt_deg: float = -45.0


class TelemetryReader(threading.Thread):
    """Keeps the newest vehicle and gimbal pose from a pymavlink connection.

    With ``zoom_range`` it is also the vehicle's MAVLink camera (system 1,
    component 100, as a camera on the vehicle would be): it takes
    MAV_CMD_SET_CAMERA_ZOOM (range type), moves its zoom toward the target at
    ``zoom_rate_per_s`` (a factor per second, like a real lens) and reports
    CAMERA_SETTINGS.zoomLevel at 5 Hz; ArduPilot routes both ways.

    With ``truth`` (PX4 SIH) the vehicle's position and heading are SIH's
    ground truth (HIL_STATE_QUATERNION, ``touchdownd.sitl.truth``), not the
    EKF's estimate: the camera sees where the vehicle really is.
    """

    def __init__(
        self,
        url: str,
        zoom_range: tuple[float, float] | None = None,
        zoom: float = 1.0,
        zoom_rate_per_s: float = 2.0,
        truth: bool = False,
    ) -> None:
        super().__init__(daemon=True, name="bridge-telemetry")
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        self.mavutil = mavutil
        self.url = url
        self.pose = Pose()
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.zoom_range = zoom_range
        self.zoom = zoom
        self.zoom_target = zoom
        self.zoom_rate = zoom_rate_per_s
        self.truth = truth
        self.origin: truth_mod.Origin | None = None

    def run(self) -> None:
        conn: Any = None
        last_hb = last_settings = last_step = 0.0
        pose_kinds = ["HIL_STATE_QUATERNION"] if self.truth else ["LOCAL_POSITION_NED", "ATTITUDE"]
        kinds = [*pose_kinds, "GIMBAL_DEVICE_ATTITUDE_STATUS", "COMMAND_LONG"]
        while not self.stop.is_set():
            try:
                if conn is None:
                    comp = 100 if self.zoom_range else 191
                    conn = self.mavutil.mavlink_connection(
                        self.url, source_system=1 if self.zoom_range else 250, source_component=comp
                    )
                    conn.wait_heartbeat(timeout=5)
                    if self.truth and self.origin is None:
                        self.origin = truth_mod.read_origin(conn)
                    pose_ids = (truth_mod.HIL_STATE_QUATERNION,) if self.truth else (32, 30)
                    for msg_id, hz in [*((i, 20.0) for i in pose_ids), (285, 20.0)]:
                        conn.mav.command_long_send(1, 1, 511, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
                now = time.monotonic()
                if self.zoom_range is not None:
                    if now - last_hb >= 1.0:
                        conn.mav.heartbeat_send(30, 8, 0, 0, 4)  # MAV_TYPE_CAMERA, no autopilot
                        last_hb = now
                    self._step_zoom(now - last_step if last_step else 0.0)
                    last_step = now
                    if now - last_settings >= 0.2:
                        lo, hi = self.zoom_range
                        pct = 100.0 * (self.zoom - lo) / (hi - lo) if hi > lo else 0.0
                        conn.mav.camera_settings_send(0, 0, pct, math.nan)
                        last_settings = now
                msg = conn.recv_match(type=kinds, blocking=True, timeout=0.05)
            except (OSError, ConnectionError, TimeoutError) as ex:
                if isinstance(ex, TimeoutError):
                    print(f"bridge: {ex}", flush=True)
                conn = None
                time.sleep(1.0)
                continue
            if msg is None:
                continue
            if msg.get_type() == "COMMAND_LONG":
                self._command(conn, msg)
                continue
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            if src != (1, 1) and not (msg.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS" and src[0] == 1):
                continue  # the vehicle's pose from the autopilot; the gimbal's also from a gimbal device (PX4)
            now = time.monotonic()
            with self.lock:
                p = self.pose
                kind = msg.get_type()
                if kind == "HIL_STATE_QUATERNION" and self.origin is not None:
                    p.north, p.east, p.down, p.heading_deg = truth_mod.truth_pose(msg, self.origin)
                    p.t = now
                elif kind == "LOCAL_POSITION_NED":
                    p.north, p.east, p.down, p.t = msg.x, msg.y, msg.z, now
                elif kind == "ATTITUDE":
                    p.heading_deg = math.degrees(msg.yaw) % 360.0
                elif kind == "GIMBAL_DEVICE_ATTITUDE_STATUS":
                    g = gimbal_from_device_status(msg.to_dict(), p.heading_deg)
                    if g is not None:
                        p.pan_deg, p.tilt_deg, p.gimbal_t = g[0], g[1], now

    def _step_zoom(self, dt: float) -> None:
        with self.lock:
            self.zoom = lens_step(self.zoom, self.zoom_target, self.zoom_rate, dt)

    def _command(self, conn: Any, msg: Any) -> None:
        if self.zoom_range is None or msg.target_system != 1 or msg.target_component != 100:
            return
        result = 3  # UNSUPPORTED
        if msg.command == 531 and int(msg.param1) == 2 and math.isfinite(msg.param2):
            lo, hi = self.zoom_range
            with self.lock:
                self.zoom_target = lo + (hi - lo) * max(0.0, min(100.0, msg.param2)) / 100.0
            result = 0
        conn.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def current_zoom(self) -> float:
        with self.lock:
            return self.zoom

    def snapshot(self) -> Pose:
        with self.lock:
            return Pose(**vars(self.pose))


# what a bridge renders: the vehicle's pose and the zoom -> the frame (uint8) or None (nothing to show)
Scene = Any


class PadScene:
    """The pad on textured ground (the marked-pad flights): the gimbal camera at its stream size."""

    def __init__(
        self,
        cfg: Config,
        camera: str,
        pad: str,
        pad_ne: tuple[float, float],
        pad_heading_deg: float,
        ground: str,
        seed: int = 1,
        camera_height_m: float = 0.0,
    ) -> None:
        self.cam = cfg.cameras[camera]
        pad_spec = cfg.pads[pad]
        self.renderer = Renderer(
            pad_spec, make_pad_textures(pad_spec), ground, np.random.default_rng(seed), Appearance(noise_sigma=2.0)
        )
        self.placement = PadPlacement(pad_ne[1], pad_ne[0], pad_heading_deg)
        self.camera_height_m = camera_height_m

    def __call__(self, p: Pose, zoom: float) -> np.ndarray:
        pose = CameraPose(
            p.east,
            p.north,
            -p.down + self.camera_height_m,
            p.heading_deg + p.pan_deg,
            max(-90.0, min(0.0, p.tilt_deg)),
        )
        return self.renderer.render(self.cam, zoom, pose, self.placement)  # at the stream's resolution


class TerrainScene:
    """A survey's terrain model seen from SITL (module docstring): home at CRS ``home_crs`` (the
    survey's units), SITL's down 0 at the surface there. Renders the gimbal camera (``camera``,
    at ``size``) and the depth camera's pair (``stereo``, each image ``depth_size``: by default
    its imager's resolution)."""

    def __init__(
        self,
        cfg: Config,
        model: Any,
        home_crs: tuple[float, float],
        camera: str,
        size: tuple[int, int],
        stereo: str = "d455",
        seed: int = 1,
        camera_height_m: float = 0.0,
        depth_size: tuple[int, int] | None = None,
    ) -> None:
        from touchdownd.sim.terrain_world import TerrainWorld

        self.cfg = cfg
        self.world = TerrainWorld(model)
        col, row = model.cell_of(*home_crs)
        self.x0, self.y0 = float(col) * model.resolution_m, -float(row) * model.resolution_m
        h, w = model.height_m.shape
        if not (0 <= float(col) < w and 0 <= float(row) < h):
            raise ValueError(f"--home-crs {home_crs}: outside the survey's terrain model ({w}x{h} cells)")
        self.z0 = self.world.ground_m(self.x0, self.y0)
        self.cam = cfg.cameras[camera]
        self.size = size
        self.stereo = cfg.stereo_cameras[stereo]
        self.imager = cfg.cameras[self.stereo.imager]
        self.depth_size = tuple(depth_size or self.imager.resolution)
        self.camera_height_m = camera_height_m
        self._rng = np.random.default_rng(seed)
        self._pair_rng = np.random.default_rng(seed + 1)

    def position(self, p: Pose) -> tuple[float, float, float]:
        """The vehicle's (x, y, z) in the terrain model's frame (m) from SITL's local NED."""
        return self.x0 + p.east, self.y0 + p.north, self.z0 - p.down

    def __call__(self, p: Pose, zoom: float) -> np.ndarray:
        x, y, z = self.position(p)
        pose = CameraPose(x, y, z + self.camera_height_m, p.heading_deg + p.pan_deg, max(-90.0, min(0.0, p.tilt_deg)))
        return self.world.gimbal_view(self.cam, zoom, pose, self.size, self._rng).grey

    def pair(self, p: Pose, zoom: float) -> np.ndarray:
        """The depth camera's rectified pair as one frame (``arrangement``: first left or on top)."""
        x, y, z = self.position(p)
        pair = self.world.depth_pair(self.stereo, self.imager, x, y, z, p.heading_deg, self.depth_size, self._pair_rng)
        join = np.hstack if self.stereo.arrangement == "horizontal" else np.vstack
        return np.ascontiguousarray(join([pair.first.grey, pair.second]))

    def truth(self, north: float, east: float, down: float) -> dict[str, Any]:
        """The touchdown's ground truth at SITL's local position (m): its label and the vehicle's."""
        x, y, _ = self.position(Pose(north=north, east=east, down=down))
        td = self.world.touchdown(x, y, self.world.ground_m(x, y), (0.0, 0.0, 0.0))
        col, row = x / self.world.model.resolution_m, -y / self.world.model.resolution_m
        cx, cy = self.world.model.crs_of(col, row)
        return {
            "label_safe": bool(td.label_safe),
            "vehicle_safe": bool(td.vehicle_safe),
            "crs": [round(float(cx), 2), round(float(cy), 2)],
            "survey_ground_m": round(self.world.ground_m(x, y) - self.z0, 2),
        }


class Bridge:
    """Renders frames of ``scene`` from the reader's pose; the newest JPEG is served. ``stamped``:
    write the render time and sequence into each frame (``stamp``)."""

    def __init__(
        self,
        reader: TelemetryReader,
        scene: Scene,
        rate_hz: float,
        zoom: float = 1.0,
        stamped: bool = True,
        quality: int = JPEG_QUALITY,
        name: str = "camera",
    ) -> None:
        self.scene = scene
        self.reader = reader
        self.period = 1.0 / rate_hz
        self.zoom = zoom
        self.stamped = stamped
        self.quality = quality
        self.name = name
        self.jpeg: bytes | None = None
        self.seq = 0
        self.cond = threading.Condition()
        self.stop = threading.Event()

    def render_once(self) -> bytes | None:
        p = self.reader.snapshot()
        now = time.monotonic()
        if now - p.t > 1.0 or not math.isfinite(p.heading_deg):
            return None
        zoom = self.reader.current_zoom() if self.reader.zoom_range is not None else self.zoom
        img = self.scene(p, zoom)
        if self.stamped:
            stamp(img, now, self.seq + 1)  # the pose's time: what the frame shows
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        return buf.tobytes() if ok else None

    def run(self) -> None:
        nxt = time.monotonic()
        last_log = 0.0
        while not self.stop.is_set():
            if time.monotonic() - last_log > 2.0:
                p = self.reader.snapshot()
                z = self.reader.current_zoom() if self.reader.zoom_range is not None else self.zoom
                print(
                    f"bridge {self.name}: pose N {p.north:.1f} E {p.east:.1f} D {p.down:.1f} hdg {p.heading_deg:.1f} "
                    f"pan {p.pan_deg:.1f} tilt {p.tilt_deg:.1f} zoom {z:.2f} frames {self.seq}",
                    flush=True,
                )
                last_log = time.monotonic()
            jpg = self.render_once()
            if jpg is not None:
                with self.cond:
                    self.jpeg, self.seq = jpg, self.seq + 1
                    self.cond.notify_all()
            nxt += self.period
            time.sleep(max(0.0, nxt - time.monotonic()))

    def handler(self) -> type[server.BaseHTTPRequestHandler]:
        bridge = self

        class Handler(server.BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:
                pass

            def do_GET(self) -> None:  # noqa: N802 (http.server API)
                if self.path != "/stream.mjpg":
                    self.send_error(404, "the stream is /stream.mjpg")
                    return
                self.send_response(200)
                self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY.decode()}")
                self.end_headers()
                last = -1
                try:
                    while not bridge.stop.is_set():
                        with bridge.cond:
                            bridge.cond.wait_for(lambda seen=last: bridge.seq != seen or bridge.stop.is_set(), 1.0)
                            jpg, last = bridge.jpeg, bridge.seq
                        if jpg is None:
                            continue
                        self.wfile.write(b"--" + BOUNDARY + b"\r\nContent-Type: image/jpeg\r\n")
                        self.wfile.write(f"Content-Length: {len(jpg)}\r\n\r\n".encode() + jpg + b"\r\n")
                except (BrokenPipeError, ConnectionResetError):
                    return

        return Handler


class _Server(socketserver.ThreadingMixIn, server.HTTPServer):
    daemon_threads = True
    allow_reuse_address = True


def serve(bridge: Bridge, host: str, port: int) -> _Server:
    httpd = _Server((host, port), bridge.handler())
    threading.Thread(target=httpd.serve_forever, daemon=True, name="bridge-http").start()
    threading.Thread(target=bridge.run, daemon=True, name="bridge-render").start()
    return httpd


def _pair_of(text: str, what: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise SystemExit(f"{what} {text!r}: expected two numbers, X,Y") from None
    return a, b


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="touchdownd-sitl-bridge", description=__doc__.splitlines()[0])
    p.add_argument("--mavlink", default="tcp:127.0.0.1:5762", help="pymavlink URL of a SITL serial port")
    p.add_argument("--camera", default="h20t-wide", help="camera model in the config")
    p.add_argument("--pad", default="visual-concentric")
    p.add_argument("--pad-north", type=float, default=30.0, help="pad position north of home (m)")
    p.add_argument("--pad-east", type=float, default=0.0)
    p.add_argument("--pad-heading", type=float, default=0.0)
    p.add_argument("--ground", default="grass", choices=["grass", "gravel", "lava"])
    p.add_argument("--camera-height", type=float, default=0.0, help="camera above the vehicle's origin (m)")
    p.add_argument("--seed", type=int, default=1, help="the rendered sensor noise's random seed")
    p.add_argument("--rate", type=float, default=15.0)
    p.add_argument("--zoom", type=float, default=1.0, help="zoom factor of the simulated lens (at start)")
    p.add_argument(
        "--zoom-camera", action="store_true", help="be the vehicle's MAVLink camera (component 100): take zoom commands"
    )
    p.add_argument(
        "--truth",
        action="store_true",
        help="PX4 SIH: render from SIH's ground truth (HIL_STATE_QUATERNION), not the EKF's estimate",
    )
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8554)
    p.add_argument("--config")
    t = p.add_argument_group("unmarked ground (a survey's terrain instead of the pad)")
    t.add_argument("--survey", help="survey point cloud (LAS/LAZ): render its terrain model")
    t.add_argument("--ortho")
    t.add_argument("--ortho-world")
    t.add_argument("--water")
    t.add_argument("--units", help="the survey CRS's unit if the file does not say (m, ft, us-ft)")
    t.add_argument("--home-crs", help="SITL's home in the survey's CRS: X,Y (its units)")
    t.add_argument("--size", help="gimbal camera frames W,H (default: the camera's processing resolution)")
    t.add_argument("--stereo", default="d455", help="the depth camera (stereo_cameras in the config)")
    t.add_argument("--depth-size", help="each image of the pair W,H (default: the imager's resolution)")
    t.add_argument("--depth-port", type=int, default=8555)
    t.add_argument("--depth-rate", type=float, default=10.0)
    t.add_argument(
        "--streams",
        choices=("both", "camera", "depth"),
        default="both",
        help="which to serve (one bridge process per stream renders on its own core)",
    )
    a = p.parse_args(argv)
    cfg = load_config(a.config)
    cam = cfg.cameras[a.camera]
    zr = (cam.zoom_min, cam.zoom_max) if a.zoom_camera and cam.zoom_max > cam.zoom_min else None
    reader = TelemetryReader(a.mavlink, zr, a.zoom, cam.zoom_rate_per_s, truth=a.truth)
    reader.start()
    bridges: list[tuple[Bridge, int]] = []
    if a.survey:
        from touchdownd.bench_terrain import cached_terrain

        if not a.home_crs:
            raise SystemExit("--survey needs --home-crs X,Y: where SITL's home lies in the survey")
        size = tuple(int(v) for v in _pair_of(a.size, "--size")) if a.size else tuple(cam.processing_resolution)
        if size[0] < STAMP_SIZE_PX[0] or size[1] < STAMP_SIZE_PX[1]:
            raise SystemExit(f"--size {size}: frames must hold the {STAMP_SIZE_PX[0]}x{STAMP_SIZE_PX[1]} px stamp")
        model = cached_terrain(a.survey, a.ortho, a.ortho_world, a.water, a.units)
        home = _pair_of(a.home_crs, "--home-crs")
        dsize = tuple(int(v) for v in _pair_of(a.depth_size, "--depth-size")) if a.depth_size else None
        scene = TerrainScene(
            cfg,
            model,
            home,
            a.camera,
            size,
            a.stereo,
            camera_height_m=a.camera_height,
            depth_size=dsize,  # type: ignore[arg-type]
        )
        if a.streams in ("both", "camera"):
            bridges.append((Bridge(reader, scene, a.rate, zoom=a.zoom), a.port))
        if a.streams in ("both", "depth"):
            depth = Bridge(reader, scene.pair, a.depth_rate, stamped=False, quality=95, name="depth")
            bridges.append((depth, a.depth_port))
    else:
        ne = (a.pad_north, a.pad_east)
        pads = PadScene(cfg, a.camera, a.pad, ne, a.pad_heading, a.ground, seed=a.seed, camera_height_m=a.camera_height)
        bridges.append((Bridge(reader, pads, a.rate, zoom=a.zoom), a.port))
    for b, port in bridges:
        serve(b, a.host, port)
        print(f"bridge: {b.name} on http://{a.host}:{port}/stream.mjpg from {a.mavlink}", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
