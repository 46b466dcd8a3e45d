"""Pad recognition from AprilTag markers (tag36h11, tagCustom48h12).

A pad is recognised from *whichever* of its markers are visible: the image
corners of every decoded marker of the pad are paired with their known
positions in the pad frame and one plane-to-image homography is fitted
(``cv2.findHomography``). From it come the pad centre in pixels, its pixel
size S_p and its in-image rotation. The homography is a 2-D projective map:
no 6-DoF pose (and so no orientation ambiguity) is ever computed.

IR frames are preprocessed per marker spectrum: inverted for a passive
(reflective) pad, histogram-equalised (source Fig. 39).

Frames arrive at the stream's full resolution (``CameraModel.resolution``,
e.g. 1920x1440 for the H20T) and are never shrunk before decoding:

* **tracking**: after a hit, the next frame is searched first in a window
  around the pad's predicted position (its last position moved on by its
  pixel velocity over the last two hits), ``DetectorConfig.roi_scale``
  marker sizes wide plus the distance that velocity may carry it, cut from
  the full-resolution frame and rescaled so that the largest marker spans
  about ``track_px`` pixels (up for a small pad, down for a large one);
* **search** (no track, or the window missed), alternating: the whole
  frame with apriltag's quad search decimated to about the camera's
  ``processing_resolution`` (``search_decimate`` factors apply to that
  size: 1 = a quad search at the processing resolution), and one
  processing-sized tile of the full-resolution frame, undecimated, the
  tiles taken in turn. ``touchdownd bench decode-range`` measured why:
  a decimated quad search loses small pads as a shrunk frame does (both
  need ~50 px), full-resolution pixels decode ~30 px.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass

import cv2
import numpy as np
import pyapriltags

from touchdownd.config import CameraModel, DetectorConfig, MarkerSpec, PadSpec
from touchdownd.geometry import pinhole
from touchdownd.perception.marker_pose import carried, square_object, square_solutions, to_solution
from touchdownd.perception.tags import CUSTOM, FAMILIES, family_info, new_family
from touchdownd.perception.whycode import FAMILIES as WHYCODE
from touchdownd.perception.whycode import SHEET as WHYCODE_SHEET
from touchdownd.perception.whycode import WhyCodeDetector, choose
from touchdownd.records import Detection, MarkerDetection, PadPose


class _QuadThreshParams(ctypes.Structure):
    """``struct apriltag_quad_thresh_params`` of libapriltag 3.4.3."""

    _fields_ = [
        ("min_cluster_pixels", ctypes.c_int),
        ("max_nmaxima", ctypes.c_int),
        ("critical_rad", ctypes.c_float),
        ("cos_critical_rad", ctypes.c_float),
        ("max_line_fit_mse", ctypes.c_float),
        ("min_white_black_diff", ctypes.c_int),
        ("deglitch", ctypes.c_int),
    ]


class _DetectorStruct(ctypes.Structure):
    """``apriltag_detector_t`` of the libapriltag 3.4.3 in pyapriltags 3.4.3.1, up to ``qtp``.

    pyapriltags' own view stops before ``qtp`` and declares ``refine_edges``
    and ``debug`` ``int`` (they are ``bool`` since apriltag 3.3; the offsets
    are the same). The layout is checked in ``tests/test_perception.py`` by
    reading the library's documented defaults.
    """

    _fields_ = [
        ("nthreads", ctypes.c_int),
        ("quad_decimate", ctypes.c_float),
        ("quad_sigma", ctypes.c_float),
        ("refine_edges", ctypes.c_bool),
        ("decode_sharpening", ctypes.c_double),
        ("debug", ctypes.c_bool),
        ("qtp", _QuadThreshParams),
    ]


def detector_struct(det: pyapriltags.Detector) -> _DetectorStruct:
    """The C detector's parameters, including the quad thresholds (valid while ``det`` lives)."""
    return ctypes.cast(det.tag_detector_ptr, ctypes.POINTER(_DetectorStruct)).contents


def make_detector(family: str, bits_corrected: int, threads: int) -> pyapriltags.Detector:
    """A pyapriltags Detector for one family, correcting up to ``bits_corrected`` bits.

    pyapriltags registers each family it is given with 2 corrected bits; for
    tagCustom48h12 that decoder table takes 4.6 GB (measured peak RSS, 12 s
    to build on a desktop CPU), far beyond a Raspberry Pi; with 1 bit it is
    ~100 MB. So the Detector is created with no family (``families=""``)
    and the wanted one is registered through libapriltag's own
    ``apriltag_detector_add_family_bits``. Listed in ``tag_families``, it is
    destroyed by pyapriltags' ``__del__`` after the detector (3.4.3.1 tears
    down in that order; libapriltag frees the decode table with the detector).

    pyapriltags writes ``int(decode_sharpening)``, i.e. 0: the library's
    intended 0.25 is restored here.
    """
    if family not in FAMILIES:
        raise ValueError(f"unknown tag family {family!r}; expected one of {', '.join(FAMILIES)}")
    det = pyapriltags.Detector(families="", nthreads=threads, quad_decimate=1.0, refine_edges=1)
    if family in CUSTOM:
        # ours (tags.CUSTOM): held by the detector, outliving it (its __del__ destroys only the
        # library's own families), and one per detector (the decode table lives in it)
        fam = new_family(family)
        det._td_family = fam  # type: ignore[attr-defined]
    else:
        fam = getattr(det.libc, f"{family}_create")()  # restype set by pyapriltags for its families
        det.tag_families[family] = fam
    det.libc.apriltag_detector_add_family_bits(det.tag_detector_ptr, fam, int(bits_corrected))
    detector_struct(det).decode_sharpening = 0.25
    return det


# Tag-frame corner order of apriltag's detections (x right, y up, units of
# half the border width): bottom-left, bottom-right, top-right, top-left.
_TAG_CORNERS = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


def validate_frame(image: object, expected: tuple[tuple[int, int], ...]) -> str | None:
    """Return why ``image`` cannot be used, or None when it is fine.

    ``expected``: acceptable (width, height) sizes.
    """
    if image is None:
        return "empty frame (None)"
    if not isinstance(image, np.ndarray):
        return f"not an image array ({type(image).__name__})"
    if image.size == 0:
        return "empty frame (0 pixels)"
    if image.dtype != np.uint8:
        return f"wrong pixel type {image.dtype} (expected uint8)"
    if image.ndim == 3 and image.shape[2] not in (1, 3, 4):
        return f"wrong channel count {image.shape[2]}"
    if image.ndim not in (2, 3):
        return f"wrong array shape {image.shape}"
    size = (image.shape[1], image.shape[0])
    if size not in expected:
        return f"wrong size {size[0]}x{size[1]} (expected {' or '.join(f'{w}x{h}' for w, h in expected)})"
    return None


def to_gray(image: np.ndarray) -> np.ndarray:
    """uint8 grayscale view of a validated frame."""
    if image.ndim == 2:
        return image
    if image.shape[2] == 1:
        return image[:, :, 0]
    code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
    return cv2.cvtColor(image, code)


def quad_half_m(marker: MarkerSpec) -> float:
    """Half the side (m) of the square the detector reports a marker by: a tag's border square,
    a WhyCode disc's bounding square (its affine corners, ``WhyCodeMarker.affine_axes``)."""
    if marker.family in WHYCODE:
        return marker.size_m / (2.0 * WHYCODE_SHEET)
    info = family_info(marker.family)
    return marker.size_m * int(info["width_at_border"]) / (2.0 * int(info["total_width"]))


def marker_corners_pad(marker: MarkerSpec) -> np.ndarray:
    """The marker's four detected-quad corners in the pad frame (forward, right), m.

    apriltag's quad is the border square (``width_at_border`` of the tag's
    ``total_width`` cells), in the detection corner order.
    """
    half = quad_half_m(marker)
    r = math.radians(marker.rotation_deg)
    out = []
    for x, y in _TAG_CORNERS * half:
        # tag x = right, y = up(=forward) before the marker's rotation in the pad
        fwd = y * math.cos(r) - x * math.sin(r)
        right = y * math.sin(r) + x * math.cos(r)
        out.append((marker.offset_m[0] + fwd, marker.offset_m[1] + right))
    return np.array(out)


def _pad_to_image(points_fr: np.ndarray) -> np.ndarray:
    """Pad-frame (forward, right) -> a plane chart (x = right, y = -forward)."""
    return np.column_stack([points_fr[:, 1], -points_fr[:, 0]])


@dataclass
class _Track:
    """Where the pad's markers were last seen (full-resolution pixels).

    ``center``: centre of the decoded markers' box; ``size_px``: the largest
    marker's side; ``velocity``: the centre's pixel velocity (px/s) over the
    last two hits, (0, 0) when unknown.
    """

    t: float
    center: tuple[float, float]
    size_px: float
    velocity: tuple[float, float] = (0.0, 0.0)


# a pad moving faster than this across the image (px/s at full resolution)
# is not extrapolated: the two hits were probably not the same pad position
_MAX_TRACK_SPEED_PX_S = 4000.0


def quad_decimates(frame_width: int, camera: CameraModel, factors: tuple[float, ...]) -> tuple[float, ...]:
    """apriltag ``quad_decimate`` values for whole-frame searches of a frame ``frame_width`` px wide.

    ``factors`` are relative to the camera's ``processing_resolution``: 1 is
    a quad search at about that size. libapriltag decimates by an integer
    factor (or exactly 1.5) and scales the quads back by the float it was
    given, so other values would misplace every corner: each is rounded
    down to the nearest it supports (at least 1).
    """
    scale = frame_width / float(camera.processing_resolution[0])
    out = []
    for f in factors:
        d = f * scale
        out.append(1.0 if d < 1.5 else 1.5 if d < 2.0 else float(math.floor(d)))
    return tuple(out)


def track_window(
    centre: tuple[float, float],
    size_px: float,
    drift_px: float,
    frame_size: tuple[int, int],
    config: DetectorConfig,
) -> tuple[int, int, int, int] | None:
    """The tracking window (x0, y0, x1, y1), full-resolution px, around ``centre`` (px).

    Half-width ``roi_scale`` / 2 marker sizes (``size_px``, the largest
    marker's side; at least ``track_min_half_px``) plus ``drift_px``, the
    distance the pad may have moved since it was seen; clipped to the frame.
    None when less than 16 px of it lies inside the frame.
    """
    half = max(config.track_min_half_px, size_px * config.roi_scale / 2.0) + drift_px
    w, h = frame_size
    x0, x1 = int(max(0, centre[0] - half)), int(min(w, centre[0] + half))
    y0, y1 = int(max(0, centre[1] - half)), int(min(h, centre[1] + half))
    if x1 - x0 < 16 or y1 - y0 < 16:
        return None
    return x0, y0, x1, y1


def search_tiles(
    frame_size: tuple[int, int], camera: CameraModel, config: DetectorConfig
) -> list[tuple[int, int, int, int]]:
    """The full-resolution tiles (x0, y0, x1, y1) a whole-frame search visits in turn.

    About ``processing_resolution`` each (the cost of one processing-size
    search), overlapping by ``search_tile_overlap_px`` so that a pad too
    small for the decimated whole-frame search lies whole inside one tile.
    One tile (the frame itself) when the frame is no larger than that.
    """
    w, h = frame_size
    pw, ph = camera.processing_resolution
    nx, ny = max(1, round(w / pw)), max(1, round(h / ph))
    if nx * ny == 1:
        return [(0, 0, w, h)]
    ov = int(config.search_tile_overlap_px)
    out = []
    for j in range(ny):
        for i in range(nx):
            x0, x1 = i * w // nx, (i + 1) * w // nx
            y0, y1 = j * h // ny, (j + 1) * h // ny
            out.append((max(0, x0 - ov // 2), max(0, y0 - ov // 2), min(w, x1 + ov // 2), min(h, y1 + ov // 2)))
    return out


class PadDetector:
    """Finds one configured pad in frames from one camera rig.

    Stateful only for window tracking; ``reset()`` forgets the track.
    ``last_path`` says how the last frame was searched: ``"window"``,
    ``"tile"`` or ``"frame"``.
    """

    def __init__(self, pad: PadSpec, config: DetectorConfig) -> None:
        self.pad = pad
        self.config = config
        families = sorted({m.family for m in pad.markers if m.family not in WHYCODE})
        # WhyCode markers (touchdownd.perception.whycode): one detector per bit count
        self._whycode = {f: WhyCodeDetector(bits=WHYCODE[f]) for f in {m.family for m in pad.markers} & set(WHYCODE)}
        # One detector per family, so that a frame is decoded only against
        # the families of the markers looked for in it; quad_decimate is
        # switched per call on the C struct, the same field pyapriltags
        # writes at construction.
        self._detectors = {f: make_detector(f, config.max_hamming, config.threads) for f in families}
        for det in self._detectors.values():
            c = detector_struct(det)
            # Ignore image tiles with less local contrast than this (DN):
            # noise on smooth ground otherwise becomes thousands of clusters.
            c.qtp.min_white_black_diff = int(config.min_white_black_diff)
        self._search_count = 0
        self._by_key = {(m.family, m.id): m for m in pad.markers}
        self._track: _Track | None = None
        self.last_path = ""
        # while a frame asked for poses: the pinhole matrix of its full frame (px)
        self._K: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the track and every WhyCode detector's adapted threshold (a new flight)."""
        self._track = None
        for w in self._whycode.values():
            w.reset()

    # -- preprocessing ------------------------------------------------------
    def _variants(self, gray: np.ndarray, camera: CameraModel) -> list[tuple[np.ndarray, tuple[MarkerSpec, ...]]]:
        """(image, markers to look for) pairs for this camera's spectrum."""
        spectrum = "ir" if camera.kind == "ir" else "visual"
        markers = self.pad.markers_for(spectrum)
        if not markers:
            return []
        out = []
        for inverted in (False, True):
            group = tuple(m for m in markers if m.inverted == inverted)
            if not group:
                continue
            out.append((cv2.bitwise_not(gray) if inverted else gray, group))
        return out

    def _equalized(
        self, variants: list[tuple[np.ndarray, tuple[MarkerSpec, ...]]]
    ) -> list[tuple[np.ndarray, tuple[MarkerSpec, ...]]]:
        # Equalisation lifts a faint thermal pad out of a flat scene (source
        # Fig. 39) but amplifies ground texture, which on a cut-metal pad
        # *is* the tag's black cells: so it is a second try, not the first.
        return [(cv2.equalizeHist(img), group) for img, group in variants]

    # -- detection ----------------------------------------------------------
    def _decode(
        self,
        img: np.ndarray,
        markers: tuple[MarkerSpec, ...],
        offset: tuple[float, float],
        scale: float,
        decimate: float = 1.0,
    ) -> list[MarkerDetection]:
        wanted = {(m.family, m.id) for m in markers}
        found = []
        K = self._roi_K(offset, scale)
        for family in sorted({m.family for m in markers} & set(self._whycode)):
            for w in self._whycode[family].detect(img):
                if (family, w.marker_id) not in wanted:
                    continue
                margin = w.white - w.black
                if margin < self.config.min_decision_margin:
                    continue
                solutions = ()
                if K is not None:
                    disc_radius = self._by_key[(family, w.marker_id)].size_m / (2.0 * WHYCODE_SHEET)
                    pair = choose(img, w, K, disc_radius, self.config.whycode_choice)
                    solutions = tuple(to_solution(p) for p in pair)
                u, v = w.affine_axes()
                c = np.asarray(w.centre_px)
                quad = [(c + x * u + y * v) / scale + np.asarray(offset) for x, y in _TAG_CORNERS]  # the tags' order
                found.append(
                    MarkerDetection(
                        family=family,
                        tag_id=int(w.marker_id),  # type: ignore[arg-type]
                        center_px=(float(c[0] / scale + offset[0]), float(c[1] / scale + offset[1])),
                        corners_px=tuple((float(q[0]), float(q[1])) for q in quad),
                        hamming=0,
                        decision_margin=float(margin),
                        solutions=solutions,
                    )
                )
        for family in sorted({m.family for m in markers} - set(self._whycode)):
            detector = self._detectors[family]
            detector.tag_detector_ptr.contents.quad_decimate = float(decimate)
            for d in detector.detect(img):
                if (family, d.tag_id) not in wanted:
                    continue
                if d.hamming > self.config.max_hamming or d.decision_margin < self.config.min_decision_margin:
                    continue
                corners = tuple((float(x / scale + offset[0]), float(y / scale + offset[1])) for x, y in d.corners)
                solutions = ()
                if K is not None:
                    half = quad_half_m(self._by_key[(family, int(d.tag_id))])
                    pair = square_solutions(d.corners, square_object(half), K)
                    solutions = () if pair is None else tuple(to_solution(p) for p in pair if p is not None)
                found.append(
                    MarkerDetection(
                        family=family,
                        tag_id=int(d.tag_id),
                        center_px=(float(d.center[0] / scale + offset[0]), float(d.center[1] / scale + offset[1])),
                        corners_px=corners,
                        hamming=int(d.hamming),
                        decision_margin=float(d.decision_margin),
                        solutions=solutions,
                    )
                )
        return found

    def _roi_K(self, offset: tuple[float, float], scale: float) -> np.ndarray | None:
        """The pinhole matrix of a searched image cut at ``offset`` (full-frame px) from the frame
        and resized by ``scale`` (None: no poses asked for)."""
        if self._K is None:
            return None
        cut = np.array([[scale, 0.0, -scale * offset[0]], [0.0, scale, -scale * offset[1]], [0.0, 0.0, 1.0]])
        return cut @ self._K

    def window(self, t: float, frame_size: tuple[int, int]) -> tuple[int, int, int, int] | None:
        """The tracking window (x0, y0, x1, y1) for a frame at ``t`` (s), or None (no recent track).

        Centred on the predicted position (the last hit carried on by its
        pixel velocity), sized by :func:`track_window` with the distance
        that velocity carries the pad since the last hit as drift.
        """
        tr = self._track
        if tr is None or not 0.0 <= t - tr.t < self.config.track_timeout_s:
            return None
        dt = t - tr.t
        centre = (tr.center[0] + tr.velocity[0] * dt, tr.center[1] + tr.velocity[1] * dt)
        return track_window(centre, tr.size_px, math.hypot(*tr.velocity) * dt, frame_size, self.config)

    def detect_window(
        self, gray: np.ndarray, camera: CameraModel, box: tuple[int, int, int, int], size_px: float
    ) -> list[MarkerDetection]:
        """Decode the markers inside ``box`` of a full-resolution frame.

        The window is rescaled so that a marker ``size_px`` wide spans about
        ``track_px`` (x0.2 .. x4): a small pad decodes better upsampled, a
        large one as well and faster downsampled.
        """
        scale = float(np.clip(self.config.track_px / max(size_px, 1.0), 0.2, 4.0))
        return self._decode_box(gray, camera, box, 1.0 if abs(scale - 1.0) <= 0.05 else scale)

    def detect_tile(
        self, gray: np.ndarray, camera: CameraModel, box: tuple[int, int, int, int]
    ) -> list[MarkerDetection]:
        """Decode the markers inside ``box`` at full resolution, undecimated, not rescaled."""
        return self._decode_box(gray, camera, box, 1.0)

    def _decode_box(
        self, gray: np.ndarray, camera: CameraModel, box: tuple[int, int, int, int], scale: float
    ) -> list[MarkerDetection]:
        """Decode the markers inside ``box`` (full-resolution px), the box resized by ``scale`` first."""
        x0, y0, x1, y1 = box
        hits: list[MarkerDetection] = []
        for img, markers in self._variants(gray, camera):
            roi = img[y0:y1, x0:x1]
            if scale != 1.0:
                interp = cv2.INTER_LINEAR if scale > 1.0 else cv2.INTER_AREA
                roi = cv2.resize(roi, None, fx=scale, fy=scale, interpolation=interp)
            hits += self._decode(roi, markers, (x0, y0), scale)
        return hits

    def detect_frame(self, gray: np.ndarray, camera: CameraModel, decimate: float) -> list[MarkerDetection]:
        """Decode the whole frame with apriltag's quad search decimated by ``decimate``
        (an integer or 1.5); IR frames get the equalised second try."""
        variants = self._variants(gray, camera)
        hits: list[MarkerDetection] = []
        for img, markers in variants:
            hits += self._decode(img, markers, (0.0, 0.0), 1.0, decimate)
        if not hits and camera.kind == "ir" and self.config.ir_equalize:
            for img, markers in self._equalized(variants):
                hits += self._decode(img, markers, (0.0, 0.0), 1.0, decimate)
        return hits

    def _search(self, gray: np.ndarray, camera: CameraModel, t: float) -> list[MarkerDetection]:
        h, w = gray.shape
        box = self.window(t, (w, h))
        if box is not None:
            assert self._track is not None
            self.last_path = "window"
            hits = self.detect_window(gray, camera, box, self._track.size_px)
            if hits:
                return hits
        # Whole-frame search. Every other frame: the whole frame with the quad
        # search decimated (cycling through search_decimate), which finds a
        # pad of ~50 px and more; in between, one tile of the frame at full
        # resolution, undecimated, in turn, which finds pads down to ~30 px
        # (``touchdownd bench decode-range``) at the cost of one tile.
        k = self._search_count
        self._search_count += 1
        tiles = search_tiles((w, h), camera, self.config)
        if len(tiles) > 1 and k % 2 == 1:
            self.last_path = "tile"
            return self.detect_tile(gray, camera, tiles[(k // 2) % len(tiles)])
        decs = quad_decimates(w, camera, self.config.search_decimate)
        self.last_path = "frame"
        return self.detect_frame(gray, camera, decs[(k // 2) % len(decs)])

    def detect(
        self, image: np.ndarray, camera: CameraModel, t: float, seq: int, source: str, zoom: float | None = None
    ) -> tuple[Detection | None, list[MarkerDetection]]:
        """Find the pad in a validated frame, at the size it arrived in (the
        stream's full resolution, or the processing resolution).

        ``t``: the frame's capture time (s), used for the track's motion.
        Returns (pad detection or None, the pad's markers that decoded);
        pixel coordinates are the frame's. With ``zoom`` (the lens's at
        capture) every decoded marker also carries its pose solutions
        (``MarkerDetection.solutions``; for ``pad_pose``, the pose-based
        baseline's only): the angle-only landing never asks for them.
        """
        gray = to_gray(image)
        if zoom is not None:
            if not (math.isfinite(zoom) and zoom > 0):
                raise ValueError(f"pose asked at zoom {zoom!r}: expected a finite zoom > 0")
            self._K = pinhole(camera, zoom, (gray.shape[1], gray.shape[0]))
        try:
            markers = self._search(gray, camera, t)
        finally:
            self._K = None
        det = self.recognise(markers, (gray.shape[1], gray.shape[0]), t, seq, source)
        if det is None:
            return None, markers
        own = [m for m in markers if (m.family, m.tag_id) in self._by_key]
        corners = np.vstack([np.array(m.corners_px) for m in own])
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        largest = max(float(np.ptp(np.array(m.corners_px), axis=0).max()) for m in own)
        center = (float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2))
        velocity = (0.0, 0.0)
        prev = self._track
        if prev is not None and 0.0 < t - prev.t <= 0.5:
            vx, vy = (center[0] - prev.center[0]) / (t - prev.t), (center[1] - prev.center[1]) / (t - prev.t)
            if math.hypot(vx, vy) <= _MAX_TRACK_SPEED_PX_S:
                velocity = (vx, vy)
        self._track = _Track(t=t, center=center, size_px=largest, velocity=velocity)
        return det, markers

    def recognise(
        self,
        markers: list[MarkerDetection],
        frame_size: tuple[int, int],
        t: float,
        seq: int,
        source: str,
    ) -> Detection | None:
        """Fit the pad from its decoded markers (one homography for all)."""
        own = [m for m in markers if (m.family, m.tag_id) in self._by_key]
        if not own:
            return None
        src = np.vstack([_pad_to_image(marker_corners_pad(self._by_key[(m.family, m.tag_id)])) for m in own])
        dst = np.vstack([np.array(m.corners_px) for m in own])
        H, _ = cv2.findHomography(src.astype(np.float64), dst.astype(np.float64), 0)
        if H is None or not np.all(np.isfinite(H)):
            return None
        e = self.pad.extent_m / 2.0
        chart = np.array([[0.0, 0.0], [0.0, -0.25 * e], [-e, -e], [e, -e], [e, e], [-e, e]], dtype=np.float64).reshape(
            -1, 1, 2
        )
        pts = cv2.perspectiveTransform(chart, H).reshape(-1, 2)
        if not np.all(np.isfinite(pts)):
            return None
        center, fwd = pts[0], pts[1]
        box = pts[2:]
        w, h = frame_size
        pixel_size = float(max(np.ptp(box[:, 0]) / w, np.ptp(box[:, 1]) / h))
        du, dv = fwd - center
        rotation = math.degrees(math.atan2(du, -dv))
        return Detection(
            t=t,
            seq=seq,
            source=source,
            frame_size=frame_size,
            pad=self.pad.name,
            center_px=(float(center[0]), float(center[1])),
            pixel_size=pixel_size,
            rotation_deg=rotation,
            marker_ids=tuple(sorted(m.tag_id for m in own)),
            decision_margin=max(m.decision_margin for m in own),
        )

    def pad_pose(self, markers: list[MarkerDetection], t: float, seq: int, source: str, zoom: float) -> PadPose | None:
        """The pad's pose from the largest of its decoded markers that carries pose solutions
        (``detect`` with a zoom), carried into the pad frame (x right, y forward, z up) by the
        marker's place on the pad (``offset_m``, ``rotation_deg``). None: no marker with a pose."""
        own = [m for m in markers if m.solutions and (m.family, m.tag_id) in self._by_key]
        if not own:
            return None
        best = max(own, key=lambda m: float(np.ptp(np.array(m.corners_px), axis=0).max()))
        spec = self._by_key[(best.family, best.tag_id)]
        r = math.radians(spec.rotation_deg)
        # the marker's x (printed right), y (printed up) and z in the pad frame (right, forward, up)
        M = np.array([[math.cos(r), math.sin(r), 0.0], [-math.sin(r), math.cos(r), 0.0], [0.0, 0.0, 1.0]])
        at = np.array([spec.offset_m[1], spec.offset_m[0], 0.0])
        sols = [carried(s, M, at) for s in best.solutions]
        return PadPose(t, seq, source, zoom, best.family, best.tag_id, sols[0], sols[1] if len(sols) > 1 else None)
