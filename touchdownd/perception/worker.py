"""Perception in worker subprocesses: frames in through shared memory, one mechanism for every kind.

A ``FrameWorker`` runs one *processor* in a subprocess: ``markers`` (the
pad detector, ``DetectionWorker``), ``terrain`` (the terrain classifier
and its post-processing, ``ClassifierWorker``) or ``geometric`` (the stereo
site check, ``GeometricWorker``: a rectified pair travels as one image, the
first imager's rows above the second's, and the gravity direction with the
frame's header). The caller owns the worker:
``submit(frame)`` copies the image
into a shared-memory slot and sends a small header down a pipe;
``result(timeout)`` waits for the answer. There is one slot and the caller
submits only when the worker is idle, so nothing queues up: a caller that
gets frames faster than the worker keeps just the newest and drops the rest
(stale results are never computed, let alone queued).

The worker process validates nothing itself; frames are validated before
``submit`` (``touchdownd.perception.markers.validate_frame``). Frames are
detected at the size they arrive in (the stream's full resolution: the
detector decimates its whole-frame search itself and tracks the pad in
full-resolution windows). The shared slot holds the largest stream of the
cameras it serves. A worker that dies is reported by ``alive`` and
replaced by ``restart()``.

An answer that cannot be read (it does not unpickle, it is not a
``("result", WorkerResult)``) is returned by ``result`` as a
``WorkerResult`` with an ``error`` saying so (the pipe is still in step:
the message was read whole); ``result_problem`` says whether a
``WorkerResult`` can be used at all (types, lengths, finite numbers), for
the loops that read answers (``touchdownd.daemon.workerloop``,
``touchdownd.daemon.detection``) to count and skip one that cannot.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing as mp
import numbers
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import numpy as np

from touchdownd.config import CameraModel, Config, DetectorConfig, PadSpec
from touchdownd.perception.candidates import Candidate, CandidateRule
from touchdownd.perception.classifier import PostProcessing
from touchdownd.perception.markers import to_gray
from touchdownd.perception.track import CameraView
from touchdownd.records import Detection, Frame, GeometricEstimate, GeometricVerdict, PadPose, SiteEstimate

MAX_FRAME_BYTES = 1920 * 1440  # the slot's least size: an H20T frame, grayscale


def slot_bytes(cameras: dict[str, CameraModel]) -> int:
    """Shared-memory slot size (bytes) for grayscale frames of the largest stream among ``cameras``."""
    return max([MAX_FRAME_BYTES, *(c.resolution[0] * c.resolution[1] for c in cameras.values())])


@dataclass(frozen=True)
class WorkerResult:
    """Answer for frame ``seq`` and how long it took (s).

    Markers: ``detection`` (or None) and the markers decoded; for a frame
    submitted with its zoom (``DetectionWorker.submit_pose``), also the pad's
    ``pose`` (the pose-based baseline's input only). Terrain:
    ``site`` (the classifier's verdict) and ``safe_mask``, the safe-pixel
    mask at the model's input size, bit-packed (``np.unpackbits``, row-major);
    with a view (``SiteOp``), ``candidates`` (best first); a tracking frame's
    ``detection`` is the tracked ground point (None: lost, or no track).
    """

    seq: int
    detection: Detection | None
    marker_count: int
    compute_s: float
    error: str | None = None
    site: SiteEstimate | None = None
    safe_mask: np.ndarray | None = None
    geometric: GeometricEstimate | None = None
    candidates: tuple[Candidate, ...] | None = None
    ground: Any = None  # a geometric frame's touchdownd.groundmap.depth.DepthGround (None: from too high)
    pose: PadPose | None = None


def _finite(v: object) -> bool:
    """``v`` is a finite real number (not a bool; an integer too large for a float is not)."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def _integer(v: object) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))


def _finite_seq(v: object, n: int) -> bool:
    """``v`` is a tuple or list of ``n`` finite numbers."""
    return isinstance(v, (tuple, list)) and len(v) == n and all(_finite(x) for x in v)


def detection_problem(det: object) -> str | None:
    """Why ``det`` is no usable ``Detection`` (None: it is one): finite time, centre (px), size and
    rotation (deg), a positive integer frame size, string source and pad."""
    if not isinstance(det, Detection):
        return f"detection is a {type(det).__name__}, not a Detection"
    if not (_finite(det.t) and _integer(det.seq)):
        return f"detection time {det.t!r} or frame number {det.seq!r} is not a finite number"
    fs = det.frame_size
    if not (isinstance(fs, (tuple, list)) and len(fs) == 2 and all(_integer(x) and x > 0 for x in fs)):
        return f"detection frame size {fs!r} is not two positive integers"
    if not _finite_seq(det.center_px, 2):
        return f"detection centre {det.center_px!r} is not two finite numbers (px)"
    if not (_finite(det.pixel_size) and det.pixel_size >= 0 and _finite(det.rotation_deg)):
        return f"detection size {det.pixel_size!r} or rotation {det.rotation_deg!r} is not finite"
    if not (isinstance(det.source, str) and isinstance(det.pad, str) and isinstance(det.marker_ids, tuple)):
        return "detection source, pad or marker ids of the wrong type"
    return None


def _parts_problem(res: WorkerResult) -> str | None:
    """Why one of an answer's parts (site, mask, geometric estimate, candidates, pose) cannot be used."""
    site = res.site
    if site is not None:
        if not isinstance(site, SiteEstimate):
            return f"site is a {type(site).__name__}, not a SiteEstimate"
        shares = (site.central_share, site.safe_share)
        if not (_finite(site.t) and isinstance(site.central_safe, (bool, np.bool_))):
            return f"site time {site.t!r} not finite or central_safe {site.central_safe!r} not a bool"
        if not all(_finite(x) and 0.0 <= x <= 1.0 for x in shares):
            return f"site shares {shares!r} are not in [0, 1]"
    if res.safe_mask is not None and not (isinstance(res.safe_mask, np.ndarray) and res.safe_mask.dtype == np.uint8):
        return f"safe mask is a {type(res.safe_mask).__name__}, not a packed uint8 array"
    geo = res.geometric
    if geo is not None:
        if not (isinstance(geo, GeometricEstimate) and isinstance(geo.verdict, GeometricVerdict)):
            return f"geometric is a {type(geo).__name__}, not a GeometricEstimate with a verdict"
        if not (_finite(geo.t) and isinstance(geo.verdict.safe, (bool, np.bool_))):
            return f"geometric time {geo.t!r} not finite or verdict safe {geo.verdict.safe!r} not a bool"
    if res.candidates is not None:
        if not isinstance(res.candidates, tuple):
            return f"candidates are a {type(res.candidates).__name__}, not a tuple"
        for c in res.candidates:
            if not isinstance(c, Candidate):
                return f"a candidate is a {type(c).__name__}, not a Candidate"
            values = (c.u, c.v, c.pan_deg, c.tilt_deg, c.rho_deg)
            if not (all(_finite(x) for x in values) and _finite_seq(c.direction, 3)):
                return f"candidate at ({c.u!r}, {c.v!r}): a pixel, an angle or its direction is not finite"
    if res.ground is not None:
        from touchdownd.groundmap.depth import ground_problem

        why = ground_problem(res.ground)
        if why is not None:
            return why
    if res.pose is not None and not (isinstance(res.pose, PadPose) and _finite(res.pose.t)):
        return f"pose is a {type(res.pose).__name__} without a finite time, not a PadPose"
    return None


def result_problem(res: object, seq: int | None = None) -> str | None:
    """Why a worker's answer cannot be used, or None when it can: a ``WorkerResult`` (for frame
    ``seq``, when given) with an integer frame number and marker count, a finite compute time (s)
    and, unless it is an error answer (``error`` a string, nothing else read), parts of their
    types with finite numbers (``detection_problem``, and the site, mask, geometric estimate,
    candidates and pose)."""
    if not isinstance(res, WorkerResult):
        return f"the answer is a {type(res).__name__}, not a WorkerResult"
    if not _integer(res.seq) or (seq is not None and res.seq != seq):
        return f"the answer's frame {res.seq!r} is not the frame submitted ({seq})"
    if not (_integer(res.marker_count) and res.marker_count >= 0 and _finite(res.compute_s) and res.compute_s >= 0):
        return f"marker count {res.marker_count!r} or compute time {res.compute_s!r} s is not a number >= 0"
    if res.error is not None:
        return None if isinstance(res.error, str) else f"error is a {type(res.error).__name__}, not a string"
    if res.detection is not None:
        why = detection_problem(res.detection)
        if why is not None:
            return why
    return _parts_problem(res)


# The terrain worker's operations, first number of a frame's header extra (``ClassifierWorker``):
# classify (and find candidates), track the point, start tracking a candidate then track
SITE_CLASSIFY, SITE_TRACK, SITE_START = 1.0, 2.0, 3.0


# (image, seq, t, source, extra): ``extra`` the header's numbers (the geometric worker's gravity)
Process = Callable[[np.ndarray, int, float, str, tuple[float, ...]], WorkerResult]


def _processor(kind: str, args: tuple[Any, ...]) -> tuple[Process, Callable[[], None], dict[str, Any]]:
    """(process a frame, reset state, what it runs on) for a worker of ``kind``: built in the subprocess."""
    if kind == "markers":
        from touchdownd.perception.markers import PadDetector

        pad, cfg, cameras = args
        detector = PadDetector(pad, cfg)

        def markers(img: np.ndarray, seq: int, t: float, source: str, extra: tuple[float, ...]) -> WorkerResult:
            if len(extra) > 1:
                raise ValueError(f"marker frame: header {extra!r} is not (zoom,)")
            zoom = extra[0] if extra else None  # a zoom asks for the pad's pose too
            det, found = detector.detect(img, cameras[source], t, seq, source, zoom=zoom)
            pose = detector.pad_pose(found, t, seq, source, zoom) if zoom is not None and det is not None else None
            return WorkerResult(seq, det, len(found), 0.0, pose=pose)

        return markers, detector.reset, {"kind": kind, "pad": pad.name}
    if kind == "terrain":
        from touchdownd.perception.classifier import FrameDecider, TerrainClassifier
        from touchdownd.perception.site import SiteTracker, to_track, track_size

        model_path, edgetpu, threads, post, camera, rule = args
        clf = TerrainClassifier(model_path, edgetpu, threads)
        decide = FrameDecider(post)
        sites = SiteTracker(camera, rule, decide.reset) if camera is not None else None

        def terrain(frame: np.ndarray, seq: int, t: float, source: str, extra: tuple[float, ...]) -> WorkerResult:
            # a colour model is handed BGR frames (``FrameWorker.colour``); tracking reads the grey
            img = to_gray(frame) if frame.ndim == 3 else frame
            size = (img.shape[1], img.shape[0])
            if extra and sites is None:
                raise ValueError("terrain worker: a site operation, but the worker was started without a camera")
            view = _site_view(extra)
            if extra and extra[0] in (SITE_TRACK, SITE_START):
                assert sites is not None and view is not None
                small = to_track(img, track_size(size))
                if extra[0] == SITE_START:
                    from_seq, u, v, rho = _start_args(extra)
                    det = sites.start(from_seq, (u, v), rho, size, t, seq, source, small, view)
                else:
                    det = sites.track_scaled(t, seq, source, small, view, size)
                return WorkerResult(seq, det, 0, 0.0)
            if view is not None:
                assert sites is not None
                sites.before_classify(view)
            p_safe = clf.predict(frame if clf.channels == 3 else img)
            ok, share, safe = decide(p_safe)
            site = SiteEstimate.from_mask(t, seq, source, size, clf.path.name, ok, share, safe)
            found = None
            if view is not None:
                assert sites is not None
                found = tuple(sites.classified(seq, img, safe, view))
            return WorkerResult(seq, None, 0, 0.0, site=site, safe_mask=np.packbits(safe), candidates=found)

        def reset() -> None:
            decide.reset()
            if sites is not None:
                sites.stop()

        info = {"kind": kind, "model": clf.path.name, "runtime": clf.runtime, "device": clf.device,
                "channels": clf.channels}  # fmt: skip
        return terrain, reset, info
    if kind == "geometric":
        from touchdownd.groundmap.depth import depth_ground
        from touchdownd.perception.geometric import GeometricCheck

        stereo, imager, size, geo, near_m = args
        check = GeometricCheck(geo, stereo, imager, size, near_m)

        def geometric(img: np.ndarray, seq: int, t: float, source: str, extra: tuple[float, ...]) -> WorkerResult:
            w, h = size
            if img.shape != (2 * h, w):
                raise ValueError(f"stereo frame {img.shape[1]}x{img.shape[0]}: expected the pair {w}x{h} stacked")
            if len(extra) != 3 or not all(math.isfinite(v) for v in extra) or not any(extra):
                raise ValueError(f"stereo frame: gravity {extra!r} is not a finite non-zero 3-vector")
            gravity = np.array(extra)
            verdict, _, drop = check(img[:h], img[h:], gravity)
            ground = depth_ground(drop, check.intrinsics, gravity, verdict.altitude_m)
            return WorkerResult(seq, None, 0, 0.0, geometric=check.estimate(t, seq, source, verdict), ground=ground)

        info = {"kind": kind, "stereo_camera": stereo.name, "size": list(size), "rule": geo.rule}
        return geometric, check.reset, info
    raise ValueError(f"worker kind {kind!r}: expected markers, terrain or geometric")


def _site_view(extra: tuple[float, ...]) -> CameraView | None:
    """The camera's view of a terrain frame's header (None: an advisory frame, no view)."""
    if not extra:
        return None
    if len(extra) < 5 or extra[0] not in (SITE_CLASSIFY, SITE_TRACK, SITE_START):
        raise ValueError(f"terrain frame: header {extra!r} is not a site operation")
    zoom, pan, tilt, heading = extra[1:5]
    if not all(math.isfinite(v) for v in (zoom, pan, tilt, heading)) or zoom <= 0:
        raise ValueError(f"terrain frame: view (zoom, pan, tilt, heading) {extra[1:5]!r} is not finite")
    return CameraView(zoom, pan, tilt, heading)


def _start_args(extra: tuple[float, ...]) -> tuple[int, float, float, float]:
    """(frame it was found in, u, v (px), disc radius (deg)) of a start header."""
    if len(extra) != 9 or not all(math.isfinite(v) for v in extra[5:]):
        raise ValueError(f"terrain frame: start header {extra!r} needs the frame, u, v, radius")
    return int(extra[5]), extra[6], extra[7], extra[8]


def site_header(op: float, view: CameraView, start: tuple[int, float, float, float] | None = None) -> tuple[float, ...]:
    """A terrain frame's header extra for ``op`` (``SITE_CLASSIFY``, ``SITE_TRACK``, ``SITE_START``
    with ``start`` = (the frame it was found in, u, v px, disc radius deg))."""
    head = (op, view.zoom, view.gimbal_pan_deg, view.gimbal_tilt_deg, view.heading_deg)
    if op == SITE_START:
        if start is None:
            raise ValueError("site_header: SITE_START needs the candidate")
        return (*head, *(float(v) for v in start))
    return head


def _serve(conn: Connection, shm_name: str, kind: str, args: tuple[Any, ...]) -> None:
    import signal

    # a Ctrl-C to the terminal's process group is the daemon's to handle: it
    # stops the worker through the pipe once the vehicle is safe
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    shm = SharedMemory(name=shm_name)
    try:
        try:
            process, reset, info = _processor(kind, args)
        except Exception as e:  # a model that will not load: say why, then end
            conn.send(("failed", f"{type(e).__name__}: {e}"))
            return
        conn.send(("ready", info))
        while True:
            msg = conn.recv()
            if msg[0] == "stop":
                return
            if msg[0] == "reset":
                reset()
                continue
            _, seq, t, source, shape, extra = msg
            t0 = time.perf_counter()
            try:
                n = int(np.prod(shape))
                img = np.ndarray(shape, dtype=np.uint8, buffer=shm.buf[:n]).copy()
                res = process(img, seq, t, source, extra)
                conn.send(("result", dataclasses.replace(res, compute_s=time.perf_counter() - t0)))
            except (BrokenPipeError, EOFError):
                raise
            except Exception as e:  # report, keep serving: one bad frame is not fatal
                conn.send(("result", WorkerResult(seq, None, 0, time.perf_counter() - t0, f"{type(e).__name__}: {e}")))
                traceback.print_exc()
    except (EOFError, BrokenPipeError, KeyboardInterrupt):
        return  # the daemon closed the pipe (shutdown or restart): leave quietly
    finally:
        shm.close()


class FrameWorker:
    """A perception subprocess of one ``kind`` behind submit/result (see the module docstring)."""

    def __init__(self, kind: str, args: tuple[Any, ...], slot: int) -> None:
        self.kind = kind
        self._args = args
        self._ctx = mp.get_context("spawn")
        self.slot_bytes = slot
        self.info: dict[str, Any] = {}
        self._shm = SharedMemory(create=True, size=self.slot_bytes)
        self._proc: Any = None
        self._conn: Connection | None = None
        self.busy = False
        self.restarts = 0
        self.unreadable = 0  # answers that did not unpickle or were not a ("result", WorkerResult)
        self.colour = False  # hand colour frames over as BGR (a processor that asks for 3 channels)
        self._seq = -1  # the frame submitted last
        self._start()

    def _start(self) -> None:
        parent, child = self._ctx.Pipe()
        self._proc = self._ctx.Process(
            target=_serve,
            args=(child, self._shm.name, self.kind, self._args),
            daemon=True,
            name=f"touchdownd-{self.kind}",
        )
        self._proc.start()
        child.close()
        self._conn = parent
        self.busy = False
        try:
            if not parent.poll(60.0):
                raise RuntimeError(f"{self.kind} worker did not start within 60 s")
            msg = parent.recv()
        except (EOFError, OSError) as e:
            raise RuntimeError(f"{self.kind} worker exited during start-up (exit code {self._proc.exitcode})") from e
        if msg[0] != "ready":
            self._proc.join(5.0)
            raise RuntimeError(f"{self.kind} worker failed to start: {msg[1] if len(msg) > 1 else msg!r}")
        self.info = dict(msg[1]) if len(msg) > 1 else {}
        self.colour = self.info.get("channels") == 3

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def restart(self) -> None:
        """Replace a dead (or wedged) worker with a fresh one."""
        self._kill()
        self.restarts += 1
        self._start()

    def reset(self) -> None:
        """Forget tracking state (a new flight)."""
        assert self._conn is not None
        self._conn.send(("reset",))

    def submit(self, frame: Frame, extra: tuple[float, ...] = ()) -> None:
        """Hand a validated frame to the idle worker (as grayscale: a third of a BGR frame's bytes to
        copy; as BGR to a worker whose processor takes colour, ``colour``); ``extra``: numbers for
        the processor that travel with the header (the gravity of a stereo frame)."""
        if self.busy:
            raise RuntimeError("worker busy: submit only when idle (keep the newest frame instead)")
        keep = self.colour and frame.image.ndim == 3 and frame.image.shape[2] == 3
        img = np.ascontiguousarray(frame.image if keep else to_gray(frame.image))
        if img.nbytes > self.slot_bytes:
            raise ValueError(f"frame of {img.nbytes} bytes exceeds the {self.slot_bytes}-byte slot")
        np.ndarray(img.shape, dtype=np.uint8, buffer=self._shm.buf[: img.nbytes])[...] = img
        assert self._conn is not None
        self._seq = frame.seq
        try:
            self._conn.send(("detect", frame.seq, frame.t, frame.source, img.shape, tuple(float(v) for v in extra)))
        except (OSError, ValueError) as e:  # broken pipe: the process is gone
            if self._proc is not None:
                self._proc.join(2.0)
            code = None if self._proc is None else self._proc.exitcode
            raise RuntimeError(f"{self.kind} worker died (exit code {code}; {e})") from e
        self.busy = True

    def result(self, timeout: float) -> WorkerResult | None:
        """The answer to the submitted frame, or None if not ready within ``timeout`` s. An answer
        that cannot be read is an error answer (the module docstring; counted in ``unreadable``).

        Raises ``RuntimeError`` if the worker died.
        """
        assert self._conn is not None
        try:
            if not self._conn.poll(timeout):
                if not self.alive:
                    raise RuntimeError(f"{self.kind} worker died (exit code {self._proc.exitcode})")
                return None
            msg = self._conn.recv()
        except (EOFError, OSError) as e:
            if self._proc is not None:
                self._proc.join(2.0)  # reap it, so `alive` is truthful at once
            code = None if self._proc is None else self._proc.exitcode
            raise RuntimeError(f"{self.kind} worker died (exit code {code}; {e or 'pipe closed'})") from e
        except Exception as e:  # read whole, but it does not unpickle: the pipe is still in step
            msg = ("unreadable", f"{type(e).__name__}: {e}")
        self.busy = False
        if isinstance(msg, tuple) and len(msg) == 2 and msg[0] == "result" and isinstance(msg[1], WorkerResult):
            if msg[1].seq == self._seq:
                return msg[1]
            msg = ("unreadable", f"the answer to frame {msg[1].seq!r}, not to frame {self._seq}")
        self.unreadable += 1
        what = msg[1] if isinstance(msg, tuple) and len(msg) == 2 and msg[0] == "unreadable" else f"{msg!r}"[:200]
        return WorkerResult(self._seq, None, 0, 0.0, f"unreadable answer from the {self.kind} worker: {what}")

    def crash_for_test(self) -> None:
        """Kill the process with SIGKILL, the way a segfaulting native library ends it."""
        assert self._proc is not None
        self._proc.kill()

    def _kill(self) -> None:
        if self._conn is not None:
            try:
                self._conn.send(("stop",))
            except (OSError, ValueError):
                pass
            self._conn.close()
            self._conn = None
        if self._proc is not None:
            self._proc.join(2.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(2.0)
            self._proc = None

    def close(self) -> None:
        self._kill()
        self._shm.close()
        try:
            self._shm.unlink()
        except FileNotFoundError:
            pass

    def __enter__(self) -> FrameWorker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class DetectionWorker(FrameWorker):
    """The marker-detection worker: the pad detector for ``cameras``' frames."""

    def __init__(self, pad: PadSpec, cfg: DetectorConfig, cameras: dict[str, CameraModel]) -> None:
        super().__init__("markers", (pad, cfg, cameras), slot_bytes(cameras))

    def submit_pose(self, frame: Frame, zoom: float) -> None:
        """Hand a frame to the idle worker asking also for the pad's 6-DoF pose (``WorkerResult.pose``),
        at the lens's ``zoom`` at capture: the pose-based baseline policy's input, never the angle-only
        landing's."""
        if not (math.isfinite(zoom) and zoom > 0):
            raise ValueError(f"marker frame: zoom {zoom!r} is not a finite zoom > 0")
        self.submit(frame, (zoom,))

    def __enter__(self) -> DetectionWorker:
        return self


class ClassifierWorker(FrameWorker):
    """The terrain-classifier worker: the TFLite model, then the post-processing, per frame.

    ``model_path`` None: the model shipped in the package. ``info`` says which
    runtime and device it runs on (``device`` is ``cpu`` when an asked-for
    Edge TPU did not load). With ``camera`` (the gimbal camera's model) and
    ``rule`` it also serves the unmarked landing (``touchdownd.perception.site``):
    ``submit_site`` frames carry the camera's view and an operation
    (``SITE_CLASSIFY``: classify and find candidates; ``SITE_START``: begin
    tracking a candidate from the classified frame it came from; ``SITE_TRACK``).
    """

    def __init__(
        self,
        model_path: str | None = None,
        edgetpu: bool = False,
        threads: int = 1,
        post: PostProcessing | None = None,
        max_frame: tuple[int, int] = (1920, 1440),
        camera: CameraModel | None = None,
        rule: CandidateRule | None = None,
    ) -> None:
        args = (model_path, edgetpu, threads, post or PostProcessing(), camera, rule or CandidateRule())
        super().__init__("terrain", args, max_frame[0] * max_frame[1] * 3)  # a colour model's BGR frames

    def submit_site(
        self, frame: Frame, op: float, view: CameraView, start: tuple[int, float, float, float] | None = None
    ) -> None:
        """Hand a frame with its ``view`` (at capture) for ``op`` (``site_header``) to the idle worker."""
        self.submit(frame, site_header(op, view, start))

    def __enter__(self) -> ClassifierWorker:
        return self


class GeometricWorker(FrameWorker):
    """The stereo geometric-check worker: ``GeometricCheck`` (SGBM depth, the height map, the
    decision and the site window) per rectified pair (``submit_pair``)."""

    def __init__(self, cfg: Config, stereo_camera: str, size: tuple[int, int] | None = None) -> None:
        stereo = cfg.stereo_cameras[stereo_camera]
        imager = cfg.cameras[stereo.imager]
        self.size = tuple(size or imager.resolution)
        # the matcher's near limit: GeometricCheck's default (what a descent through the window needs)
        super().__init__("geometric", (stereo, imager, self.size, cfg.geometric, None), 2 * self.size[0] * self.size[1])

    def submit_pair(
        self, t: float, seq: int, source: str, first: np.ndarray, second: np.ndarray, gravity: np.ndarray
    ) -> None:
        """Hand a rectified pair (grey, ``size``) and gravity's direction in the first imager's
        camera frame (x right, y down, z forward) to the idle worker."""
        w, h = self.size
        for name, img in (("first", first), ("second", second)):
            if not isinstance(img, np.ndarray) or img.shape != (h, w) or img.dtype != np.uint8:
                got = f"{img.dtype} {img.shape}" if isinstance(img, np.ndarray) else type(img).__name__
                raise ValueError(f"stereo pair: {name} image is {got}, expected uint8 ({h}, {w})")
        g = np.asarray(gravity, float)
        if g.shape != (3,) or not np.isfinite(g).all() or not g.any():
            raise ValueError(f"stereo pair: gravity {gravity!r} is not a finite non-zero 3-vector")
        self.submit(Frame(t, seq, source, np.vstack([first, second])), tuple(g))

    def __enter__(self) -> GeometricWorker:
        return self
