"""WhyCode markers: generation, detection, identity and the two pose solutions (NumPy/OpenCV).

Written from the published method (Krajník et al. 2014, WhyCon; Lightbody et al. 2017, WhyCode;
Ulrich et al. 2022 and the source dissertation §3.4 for the choice between the two solutions).
No code of the reference implementations is used: they are licensed for non-commercial research.

**Geometry** (the marker frame: x right, y up seen from the printed side, z out of it toward
the viewer; lengths in units of the outer radius R, the printed size being the diameter 2R):

* a black disc of radius 1 (``OUTER``) with a white disc of radius 0.6 (``INNER``) in it;
* the ID teeth: the white disc's band between 0.343 (``CENTRE``) and 0.6 is cut into 2n equal
  sectors, alternately black ("short" white: the white ends at 0.343) and white ("tall"),
  Manchester coded: bit b of sector pair i is (black, white) for 0 and (white, black) for 1,
  going counterclockwise from the +x axis (seen from the front), the most significant bit first;
* the white central disc of radius 0.343 joins the tall sectors into one white region.

**IDs** are the binary necklaces of n bits that are aperiodic (Lyndon words: the smallest of
their rotations and equal to none of their other rotations), numbered from 1 in increasing
order of that smallest rotation: 9, 18 and 30 IDs for 6, 7 and 8 bits. A marker reads the same
from any starting sector, and the rotation that makes it smallest is its in-plane angle.

**Detection** (``WhyCodeDetector``): a dark threshold (the previous frame's marker intensities,
else Otsu, else a sweep), OpenCV contours with their holes, then for each dark region with a
hole the tests of WhyCon: the hole's share of the filled region (the teeth's expected area, with
a tolerance), circularity (the region against the ellipse of its second moments) and
concentricity (the hole's centroid against the region's). The ellipse of the outer edge comes
from the filled region's second moments; the ID from samples along the scaled ellipse through
the middle of the teeth band.

**Pose** (``circle_poses``): a circle of known radius seen as an ellipse has two solutions
(the plane's normal either way of the cone's axis, and a centre for each); both are returned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import cv2
import numpy as np

OUTER = 1.0
INNER = 0.6
CENTRE = 240.0 / 700.0  # 0.343
TEETH_MID = (INNER + CENTRE) / 2.0  # where the ID is read
# the white hole's share of the filled outer disc: the central disc and the tall half of the band
HOLE_SHARE = (CENTRE**2 + 0.5 * (INNER**2 - CENTRE**2)) / OUTER**2
BITS = (6, 7, 8)
FAMILIES = {"whycode6": 6, "whycode7": 7, "whycode8": 8}  # pads.yaml's names: IDs 1..id_count(bits)
SHEET = 1.3  # a pad's WhyCode sheet (its size_m) over the disc's diameter: marker_image's 15 % margins
EDGE_PX = 0.5  # a dark region's contour lies this far inside its edge (the edge pixels' centres)


def rotations(code: int, bits: int) -> list[int]:
    """Every rotation of an ``bits``-bit word (MSB first), starting with the word itself."""
    mask = (1 << bits) - 1
    return [((code << k) | (code >> (bits - k))) & mask for k in range(bits)]


@cache
def codes(bits: int) -> tuple[int, ...]:
    """The ID words for ``bits`` bits (module docstring): ``codes(bits)[id - 1]``."""
    if bits not in BITS:
        raise ValueError(f"WhyCode bits {bits}: expected one of {BITS}")
    out = []
    for c in range(1 << bits):
        rs = rotations(c, bits)
        if c == min(rs) and rs.count(c) == 1:
            out.append(c)
    return tuple(out)


def id_count(bits: int) -> int:
    return len(codes(bits))


@cache
def _ids(bits: int) -> dict[int, int]:
    """Word -> ID for ``bits`` bits."""
    return {c: i + 1 for i, c in enumerate(codes(bits))}


def decode_word(word: int, bits: int) -> tuple[int | None, int]:
    """The ID of a word read from any starting bit (None: not an ID, a periodic word) and the
    rotation k (bits) that makes it smallest (the word read starting k bits later)."""
    rs = rotations(word, bits)
    k = min(range(bits), key=lambda i: rs[i])
    return _ids(bits).get(rs[k]), k


def sectors(marker_id: int, bits: int) -> list[int]:
    """The 2n sectors' colours (1 white/tall, 0 black/short), counterclockwise from +x."""
    cs = codes(bits)
    if not 1 <= marker_id <= len(cs):
        raise ValueError(f"WhyCode ID {marker_id}: expected 1..{len(cs)} for {bits} bits")
    word = cs[marker_id - 1]
    out = []
    for i in range(bits):
        b = (word >> (bits - 1 - i)) & 1
        out += [1, 0] if b else [0, 1]
    return out


# ------------------------------------------------------------------ generation
def marker_image(marker_id: int, bits: int, size_px: int = 512, margin: float = 0.15) -> np.ndarray:
    """The marker as a grey uint8 image (white background, ``margin`` of the diameter around
    it), supersampled 4x so that edges are anti-aliased."""
    return _marker_image(marker_id, bits, size_px, margin).copy()


@cache
def _marker_image(marker_id: int, bits: int, size_px: int, margin: float) -> np.ndarray:
    ss = 4
    n = size_px * ss
    half = n / 2.0
    radius = half / (1.0 + 2.0 * margin)
    ys, xs = np.mgrid[0:n, 0:n].astype(np.float32)
    x = (xs + 0.5 - half) / radius
    y = -(ys + 0.5 - half) / radius  # rows down, marker y up
    r = np.hypot(x, y)
    ang = np.mod(np.arctan2(y, x), 2.0 * np.pi)
    sec = np.asarray(sectors(marker_id, bits), np.uint8)
    k = np.minimum((ang / (2.0 * np.pi) * 2 * bits).astype(np.int32), 2 * bits - 1)
    white = (r > OUTER) | (r < CENTRE) | ((r < INNER) & (sec[k] == 1))
    img = np.where(white, 255, 0).astype(np.float32)
    return cv2.resize(img, (size_px, size_px), interpolation=cv2.INTER_AREA).round().astype(np.uint8)


def marker_svg(marker_id: int, bits: int, diameter_mm: float = 200.0) -> str:
    """The marker as SVG, ``diameter_mm`` across the black disc (the printed size), with a white
    square margin of 15 % of it on each side."""
    sec = sectors(marker_id, bits)
    r = diameter_mm / 2.0
    side = diameter_mm * 1.3
    c = side / 2.0
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{side:g}mm" height="{side:g}mm" '
        f'viewBox="0 0 {side:g} {side:g}">',
        f"<!-- WhyCode {bits}-bit ID {marker_id} (touchdownd.perception.whycode) -->",
        f'<rect width="{side:g}" height="{side:g}" fill="#fff"/>',
        f'<circle cx="{c:g}" cy="{c:g}" r="{r * OUTER:g}" fill="#000"/>',
        f'<circle cx="{c:g}" cy="{c:g}" r="{r * INNER:g}" fill="#fff"/>',
    ]
    w = 2.0 * math.pi / (2 * bits)
    for k, s in enumerate(sec):
        if s == 1:
            continue
        a0, a1 = k * w, (k + 1) * w  # counterclockwise from +x, SVG's y is down
        p0 = (c + r * INNER * math.cos(a0), c - r * INNER * math.sin(a0))
        p1 = (c + r * INNER * math.cos(a1), c - r * INNER * math.sin(a1))
        parts.append(
            f'<path d="M{c:.4f},{c:.4f} L{p0[0]:.4f},{p0[1]:.4f} A{r * INNER:.4f},{r * INNER:.4f} 0 0 0 '
            f'{p1[0]:.4f},{p1[1]:.4f} Z" fill="#000"/>'
        )
    parts.append(f'<circle cx="{c:g}" cy="{c:g}" r="{r * CENTRE:g}" fill="#fff"/>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


# ------------------------------------------------------------------ the pose of a circle
def ellipse_conic(centre: tuple[float, float], cov: np.ndarray) -> np.ndarray:
    """The 3x3 conic (pixels, homogeneous) of the ellipse (x - c)^T cov^-1 (x - c) = 4: the edge
    of a filled ellipse whose second moments are ``cov``."""
    inv = np.linalg.inv(cov) / 4.0
    c = np.asarray(centre, float)
    q = np.zeros((3, 3))
    q[:2, :2] = inv
    q[:2, 2] = q[2, :2] = -inv @ c
    q[2, 2] = c @ inv @ c - 1.0
    return q


@dataclass(frozen=True)
class CirclePose:
    """One solution: the circle's centre (m) and unit normal (toward the camera) in the camera
    frame (x right, y down, z forward)."""

    centre: np.ndarray
    normal: np.ndarray


def circle_poses(conic_px: np.ndarray, K: np.ndarray, radius_m: float) -> tuple[CirclePose, CirclePose]:
    """The two poses of a circle of ``radius_m`` whose image is the conic ``conic_px``.

    The conic becomes a cone through the camera centre (``K^T C K``). In its eigenbasis
    (λ1 ≥ λ2 > 0 > λ3) the planes that cut it in a circle have the normals
    (±sqrt(λ1 − λ2), 0, sqrt(λ2 − λ3)) / sqrt(λ1 − λ3). For each, the section by the plane n·x = 1
    is a circle; its centre and radius, scaled to ``radius_m``, give the pose."""
    q = K.T @ conic_px @ K
    q = (q + q.T) / 2.0
    lam, vec = np.linalg.eigh(q)
    if np.sum(lam > 0) == 1:  # one positive: flip the sign so that two are
        lam, vec = -lam[::-1], vec[:, ::-1]
    order = np.argsort(lam)[::-1]
    lam, vec = lam[order], vec[:, order]
    l1, l2, l3 = lam
    if not (l1 >= l2 > 0 > l3):
        raise ValueError("not the image of a circle in front of the camera (the cone is degenerate)")
    a = math.sqrt(max(0.0, (l1 - l2) / (l1 - l3)))
    b = math.sqrt(max(0.0, (l2 - l3) / (l1 - l3)))
    out = []
    for s in (1.0, -1.0):
        n = vec @ np.array([s * a, 0.0, b])
        out.append(_section(q, n / np.linalg.norm(n), radius_m))
    return out[0], out[1]


def _section(q: np.ndarray, n: np.ndarray, radius_m: float) -> CirclePose:
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    E = np.stack([e1, e2], axis=1)
    A = E.T @ q @ E
    g = E.T @ q @ n
    h = n @ q @ n
    m = -np.linalg.solve(A, g)
    r2 = (m @ A @ m - h) / (np.trace(A) / 2.0)
    c1 = n + E @ m
    scale = radius_m / math.sqrt(max(r2, 1e-30))
    centre = c1 * scale
    if centre[2] < 0:
        centre = -centre
    normal = n if n @ centre < 0 else -n  # toward the camera: against the line of sight
    return CirclePose(centre, normal)


# ------------------------------------------------------------------ detection
@dataclass(frozen=True)
class WhyCodeMarker:
    """One detected marker: the outer edge's ellipse (centre px, semi-axes px, the major axis's
    angle in the image, rad), its ID (None: a WhyCon circle whose teeth did not read) and
    in-plane angle (rad, counterclockwise from the image's x axis on screen, of the marker's +x)."""

    centre_px: tuple[float, float]
    axes_px: tuple[float, float]
    angle_rad: float
    cov: np.ndarray
    marker_id: int | None
    bits: int
    rotation_rad: float
    black: float = 0.0
    white: float = 0.0
    x_px: tuple[float, float] = (math.nan, math.nan)  # the image of the marker's +x at the teeth's middle

    def conic(self) -> np.ndarray:
        return ellipse_conic(self.centre_px, self.cov)

    def affine_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """The images (px) of the marker's +x and +y at the disc's radius under the affine
        approximation: +x toward the read in-plane angle, +y its conjugate diameter of the
        ellipse, a quarter turn counterclockwise as seen from the front."""
        c = np.asarray(self.centre_px, float)
        u = (np.asarray(self.x_px, float) - c) / TEETH_MID
        M = np.linalg.inv(self.cov) / 4.0  # the outer edge: (p - c)^T M (p - c) = 1
        u /= math.sqrt(float(u @ M @ u))
        w = M @ u
        v = np.array([w[1], -w[0]])
        v /= math.sqrt(float(v @ M @ v))
        if v @ np.array([u[1], -u[0]]) < 0:  # counterclockwise on screen (rows down)
            v = -v
        return u, v


@dataclass
class WhyCodeDetector:
    """Finds WhyCode markers of ``bits`` bits in grey frames (module docstring). ``threshold``:
    the dark threshold it starts with and then adapts (None: Otsu on the first frame)."""

    bits: int = 6
    min_area_px: float = 60.0
    area_tolerance: float = 0.35  # the hole's share may differ from HOLE_SHARE by this fraction of it
    circularity_tolerance: float = 0.12
    concentricity: float = 0.15  # hole centroid off the region's, in semi-major axes
    samples_per_sector: int = 8
    threshold: float | None = None
    _sweep: int = 0

    def __post_init__(self) -> None:
        self._start = self.threshold

    def reset(self) -> None:
        """Forget the adapted threshold and the sweep: back to the starting threshold (a new flight)."""
        self.threshold = self._start
        self._sweep = 0

    def detect(self, grey: np.ndarray) -> list[WhyCodeMarker]:
        """Every marker in ``grey`` (uint8 H x W), nearest-the-centre first is not implied."""
        if grey.dtype != np.uint8 or grey.ndim != 2:
            raise ValueError(f"WhyCode detect: expected a grey uint8 image, got {grey.dtype} {grey.shape}")
        tries = []
        if self.threshold is not None:
            tries.append(self.threshold)
        otsu, _ = cv2.threshold(grey, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
        tries.append(float(otsu))
        for t in tries:
            found = self._detect_at(grey, t)
            if found:
                m = found[0]
                self.threshold = (m.black + m.white) / 2.0
                return found
        # nothing: sweep the threshold over the next frames, as WhyCon does
        self._sweep += 1
        k, j = self._sweep, 1
        while k >= j:
            k -= j
            j *= 2
        self.threshold = 255.0 * (2 * k + 1) / (2 * j)  # 1/2, 1/4, 3/4, 1/8, ...
        return []

    def _detect_at(self, grey: np.ndarray, t: float) -> list[WhyCodeMarker]:
        dark = (grey < t).astype(np.uint8)
        contours, hier = cv2.findContours(dark, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        if hier is None:
            return []
        hier = hier[0]
        out = []
        for i, c in enumerate(contours):
            if hier[i][3] != -1:  # a hole: visited from its parent
                continue
            child = hier[i][2]
            if child < 0:
                continue
            mo = cv2.moments(c)
            area = mo["m00"]
            if area < self.min_area_px:
                continue
            hole_m = None
            while child >= 0:  # the largest hole
                hm = cv2.moments(contours[child])
                if hole_m is None or hm["m00"] > hole_m["m00"]:
                    hole_m = hm
                child = hier[child][0]
            assert hole_m is not None
            share = hole_m["m00"] / area
            if abs(share - HOLE_SHARE) > self.area_tolerance * HOLE_SHARE:
                continue
            cx, cy = mo["m10"] / area, mo["m01"] / area
            cov = np.array([[mo["mu20"], mo["mu11"]], [mo["mu11"], mo["mu02"]]]) / area
            ev, evec = np.linalg.eigh(cov)
            if ev[0] <= 0:
                continue
            a, b = 2.0 * math.sqrt(ev[1]), 2.0 * math.sqrt(ev[0])
            if abs(area / (math.pi * a * b) - 1.0) > self.circularity_tolerance:
                continue
            # the contour runs through the edge pixels' centres: the edge is half a pixel outside
            a, b = a + EDGE_PX, b + EDGE_PX
            cov = evec @ np.diag([(b / 2.0) ** 2, (a / 2.0) ** 2]) @ evec.T
            hx, hy = hole_m["m10"] / hole_m["m00"], hole_m["m01"] / hole_m["m00"]
            if math.hypot(hx - cx, hy - cy) > self.concentricity * a:
                continue
            major = evec[:, 1]
            out.append(self._identify(grey, (cx, cy), a, b, major, cov, t))
        return out

    def _identify(
        self,
        grey: np.ndarray,
        c: tuple[float, float],
        a: float,
        b: float,
        major: np.ndarray,
        cov: np.ndarray,
        t: float,
    ) -> WhyCodeMarker:
        n = 2 * self.bits
        m = self.samples_per_sector
        ts = (np.arange(n * m) + 0.5) * (2.0 * np.pi / (n * m))
        ea = major
        eb = np.array([ea[1], -ea[0]])  # counterclockwise on screen (rows down)

        def along(scale: float) -> np.ndarray:  # the grey along the ellipse scaled by ``scale``
            pts = np.asarray(c)[None, :] + scale * (a * np.cos(ts)[:, None] * ea + b * np.sin(ts)[:, None] * eb)
            return _sample(grey, pts)

        vals = along(TEETH_MID)
        white = vals > t
        # black and white levels for the next threshold: the ring's middle and the tall sectors
        ring = along((OUTER + INNER) / 2.0)
        black_level = float(np.median(ring))
        white_level = float(np.percentile(vals, 90))
        best = None
        for phase in range(m):  # where the sectors start, in samples
            w = np.roll(white, -phase).reshape(n, m).mean(axis=1)
            agree = float(np.mean(np.abs(w - 0.5)))
            if best is None or agree > best[0]:
                best = (agree, phase, w > 0.5)
        assert best is not None
        _, phase, seg = best
        marker_id, rot, x_px = None, math.nan, (math.nan, math.nan)
        step = 2.0 * np.pi / (n * m)
        for start in (0, 1):  # which sector begins a bit's pair
            pairs = np.roll(seg, -start).reshape(self.bits, 2)
            if np.all(pairs[:, 0] != pairs[:, 1]):
                word = 0
                for bit in pairs[:, 0]:
                    word = (word << 1) | int(bit)
                mid, k = decode_word(word, self.bits)
                if mid is not None:
                    marker_id = mid
                    tb = (phase + m * (start + 2 * k)) * step  # where the smallest rotation's first pair begins
                    p = a * math.cos(tb) * ea + b * math.sin(tb) * eb
                    rot = math.atan2(-p[1], p[0])  # on screen, counterclockwise from the image's x axis
                    x_px = (c[0] + TEETH_MID * p[0], c[1] + TEETH_MID * p[1])
                break
        return WhyCodeMarker(
            (c[0], c[1]),
            (a, b),
            math.atan2(ea[1], ea[0]),
            cov,
            marker_id,
            self.bits,
            rot,
            black_level,
            white_level,
            x_px,
        )


# ------------------------------------------------------------------ full poses and the choice
@dataclass(frozen=True)
class MarkerPose:
    """A 6-DoF pose: the marker frame's axes (columns of ``R``) and centre ``t`` (m) in the camera
    frame (x right, y down, z forward)."""

    R: np.ndarray
    t: np.ndarray

    def camera_in_marker(self) -> np.ndarray:
        """The camera's position in the marker frame (m): a flip of the solution flips its sign
        in x or y (the ambiguity study's series)."""
        return -self.R.T @ self.t

    def project(self, xy: np.ndarray, radius_m: float, K: np.ndarray) -> np.ndarray:
        """Pixels of marker-plane points ``xy`` (N x 2, in marker radii)."""
        pts = self.t[None, :] + radius_m * (xy[:, :1] * self.R[:, 0][None, :] + xy[:, 1:2] * self.R[:, 1][None, :])
        uv = pts @ K.T
        return uv[:, :2] / uv[:, 2:3]


def full_pose(sol: CirclePose, x_px: tuple[float, float], K: np.ndarray) -> MarkerPose:
    """A solution with its in-plane angle: the marker's +x toward the plane point seen at ``x_px``
    (the detection's), +z the normal toward the camera."""
    z = sol.normal
    d = np.linalg.solve(K, np.array([x_px[0], x_px[1], 1.0]))
    lam = float(z @ sol.centre) / float(z @ d)
    x = lam * d - sol.centre
    x -= (x @ z) * z
    x /= np.linalg.norm(x)
    return MarkerPose(np.column_stack([x, np.cross(z, x), z]), sol.centre)


def solutions(m: WhyCodeMarker, K: np.ndarray, radius_m: float) -> tuple[MarkerPose, MarkerPose]:
    """Both 6-DoF solutions of a detection with an ID."""
    if m.marker_id is None:
        raise ValueError("the marker's ID did not read: its in-plane angle is unknown")
    a, b = circle_poses(m.conic(), K, radius_m)
    return full_pose(a, m.x_px, K), full_pose(b, m.x_px, K)


def _sample(grey: np.ndarray, uv: np.ndarray) -> np.ndarray:
    uv = uv.astype(np.float32)
    return cv2.remap(grey, uv[:, 0:1].copy(), uv[:, 1:2].copy(), cv2.INTER_LINEAR, borderValue=0)[:, 0].astype(float)


def phase_score(grey: np.ndarray, m: WhyCodeMarker, pose: MarkerPose, K: np.ndarray, radius_m: float) -> float:
    """**Orig**: how badly the teeth's edges, sampled along the teeth circle as ``pose`` projects
    it, miss the 2n-fold grid of the sectors (1 - the resultant of 2n x their angles; 0: on it)."""
    n = 2 * m.bits
    th = (np.arange(n * 24) + 0.5) * (2 * np.pi / (n * 24))
    xy = TEETH_MID * np.column_stack([np.cos(th), np.sin(th)])
    white = _sample(grey, pose.project(xy, radius_m, K)) > (m.black + m.white) / 2.0
    edges = np.nonzero(white != np.roll(white, 1))[0]
    if len(edges) < m.bits:
        return 1.0
    at = th[edges] - np.pi / (n * 24)
    return float(1.0 - abs(np.mean(np.exp(1j * n * at))))


def radial_score(grey: np.ndarray, m: WhyCodeMarker, pose: MarkerPose, K: np.ndarray, radius_m: float) -> float:
    """**Ellipse** (the source's variant): along a radius through the middle of each sector, the
    white-to-black edge near where ``pose`` expects it (0.6 in a tall sector, 0.343 in a short
    one); the variance of its offsets (marker radii squared; lower: the better centred)."""
    assert m.marker_id is not None
    sec = sectors(m.marker_id, m.bits)
    n = 2 * m.bits
    rs = np.linspace(-0.1, 0.1, 21)
    thr = (m.black + m.white) / 2.0
    offs = []
    for k in range(n):
        th = (k + 0.5) * 2 * np.pi / n
        r0 = INNER if sec[k] else CENTRE
        r = r0 + rs
        v = _sample(grey, pose.project(np.column_stack([r * np.cos(th), r * np.sin(th)]), radius_m, K))
        dark = np.nonzero(v < thr)[0]
        if len(dark) == 0 or dark[0] == 0:
            offs.append(rs[0] if len(dark) else rs[-1])  # no edge in the window: as far off as it can be
            continue
        j = dark[0]
        f = (v[j - 1] - thr) / max(v[j - 1] - v[j], 1e-6)  # the crossing between samples j-1 and j
        offs.append(rs[j - 1] + f * (rs[j] - rs[j - 1]))
    return float(np.var(offs))


METHODS = ("orig", "ellipse")


def choose(
    grey: np.ndarray, m: WhyCodeMarker, K: np.ndarray, radius_m: float, method: str = "ellipse"
) -> tuple[MarkerPose, MarkerPose]:
    """The chosen solution and the alternative, by ``method``: ``orig`` (``phase_score``) or
    ``ellipse`` (``radial_score``); a tie keeps the first."""
    if method not in METHODS:
        raise ValueError(f"WhyCode method {method!r}: expected one of {METHODS} (multi: choose_multi)")
    a, b = solutions(m, K, radius_m)
    score = phase_score if method == "orig" else radial_score
    return (a, b) if score(grey, m, a, K, radius_m) <= score(grey, m, b, K, radius_m) else (b, a)


def choose_multi(pairs: list[tuple[MarkerPose, MarkerPose]]) -> list[tuple[MarkerPose, MarkerPose]]:
    """**Multi**: the plane through three or more markers' centres (the mean of each one's two
    solutions) decides every marker: the solution whose normal is nearer the plane's."""
    if len(pairs) < 3:
        raise ValueError(f"WhyCode multi: {len(pairs)} markers; the plane needs at least 3")
    centres = np.array([(a.t + b.t) / 2.0 for a, b in pairs])
    _, _, vt = np.linalg.svd(centres - centres.mean(axis=0))
    normal = vt[2]
    if normal @ centres.mean(axis=0) > 0:
        normal = -normal  # toward the camera
    return [(a, b) if a.R[:, 2] @ normal >= b.R[:, 2] @ normal else (b, a) for a, b in pairs]
