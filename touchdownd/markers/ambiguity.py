"""The orientation-ambiguity metric of the source (SPEC.md §3, Eq. 10-11) on a pose time series.

Frame i+1 is a **discontinuity** when both hold:

* Eq. 10, a linear flip: for some component k of the position, p[i+1, k] / p[i, k] < θ_l
  (θ_l = -0.8: the position jumped to about its opposite);
* Eq. 11, an angular spike: dist(q[i], q[i+1]) / Δt > θ_a (θ_a = 1 rad/s), dist being the angle
  between the two orientations.

The rate is r = d / n: d discontinuities over the n frames that have a pose. The position is the
camera's in the marker frame (m), so a flip of the pose solution shows as a sign flip of x or y;
the orientation any consistent quaternion (w, x, y, z) of the marker relative to the camera.
Consecutive samples are compared as they come (a frame without a pose is not in the series).

Input (``read_series``): CSV with a header naming ``t,x,y,z,qw,qx,qy,qz`` (any order, other
columns ignored), or JSON lines, each an object with ``t`` and either those keys or
``position`` [x, y, z] and ``quaternion`` [w, x, y, z]; lines with ``"pose": null`` or without a
position are frames with no pose and are skipped.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

THETA_L = -0.8
THETA_A = 1.0  # rad/s
KEYS = ("t", "x", "y", "z", "qw", "qx", "qy", "qz")


@dataclass(frozen=True)
class PoseSample:
    """One frame's pose: time (s), camera position in the marker frame (m), the orientation."""

    t: float
    p: tuple[float, float, float]
    q: tuple[float, float, float, float]


def quat_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """The unit quaternion (w, x, y, z) of a rotation matrix (w >= 0)."""
    m = np.asarray(R, float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    else:
        i = int(np.argmax([m[0, 0], m[1, 1], m[2, 2]]))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1e-12, 1.0 + m[i, i] - m[j, j] - m[k, k]))
        v = [0.0, 0.0, 0.0]
        v[i] = 0.25 * s
        v[j] = (m[j, i] + m[i, j]) / s
        v[k] = (m[k, i] + m[i, k]) / s
        w = (m[k, j] - m[j, k]) / s
        q = (w, v[0], v[1], v[2])
    n = math.sqrt(sum(c * c for c in q))
    q = tuple(c / n for c in q)
    return q if q[0] >= 0 else tuple(-c for c in q)  # type: ignore[return-value]


def quat_angle(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """The angle (rad) between two orientations."""
    dot = abs(sum(x * y for x, y in zip(a, b, strict=True)))
    dot /= math.sqrt(sum(x * x for x in a) * sum(y * y for y in b))
    return 2.0 * math.acos(min(1.0, dot))


def discontinuities(samples: list[PoseSample], theta_l: float = THETA_L, theta_a: float = THETA_A) -> list[int]:
    """The indices i+1 of the frames that are discontinuities (module docstring)."""
    out = []
    for i in range(len(samples) - 1):
        a, b = samples[i], samples[i + 1]
        flip = any(pa != 0.0 and pb / pa < theta_l for pa, pb in zip(a.p, b.p, strict=True))
        dt = b.t - a.t
        if flip and dt > 0 and quat_angle(a.q, b.q) / dt > theta_a:
            out.append(i + 1)
    return out


def summary(samples: list[PoseSample], theta_l: float = THETA_L, theta_a: float = THETA_A) -> dict[str, Any]:
    """n, d, r and when the discontinuities were (s)."""
    d = discontinuities(samples, theta_l, theta_a)
    n = len(samples)
    return {
        "frames": n,
        "discontinuities": len(d),
        "r": round(len(d) / n, 6) if n else None,
        "theta_l": theta_l,
        "theta_a_rad_s": theta_a,
        "at_s": [round(samples[i].t, 4) for i in d],
    }


def _finite(v: Any, what: str) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: {v!r} is not a number") from None
    if not math.isfinite(x):
        raise ValueError(f"{what}: {v!r} is not finite")
    return x


def _sample(rec: dict[str, Any], where: str) -> PoseSample | None:
    if rec.get("pose", True) is None:
        return None
    if "position" in rec:
        p, q = rec["position"], rec.get("quaternion")
        if not (isinstance(p, list) and len(p) == 3 and isinstance(q, list) and len(q) == 4):
            raise ValueError(f"{where}: expected position [x, y, z] and quaternion [w, x, y, z]")
        vals = [rec.get("t"), *p, *q]
    elif "x" in rec:
        missing = [k for k in KEYS if k not in rec]
        if missing:
            raise ValueError(f"{where}: missing {', '.join(missing)}")
        vals = [rec[k] for k in KEYS]
    else:
        return None  # a frame without a pose
    t, x, y, z, qw, qx, qy, qz = (_finite(v, f"{where} {k}") for v, k in zip(vals, KEYS, strict=True))
    if qw == qx == qy == qz == 0.0:
        raise ValueError(f"{where}: the quaternion is zero")
    return PoseSample(t, (x, y, z), (qw, qx, qy, qz))


def read_series(path: str | Path) -> list[PoseSample]:
    """A pose series from CSV or JSON lines (module docstring); errors name the line."""
    path = Path(path)
    text = path.read_text()
    out: list[PoseSample] = []
    first = text.lstrip()[:1]
    if first in ("{", ""):
        for n, line in enumerate(text.splitlines(), 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}:{n}: not JSON ({e.msg})") from None
            if not isinstance(rec, dict):
                raise ValueError(f"{path}:{n}: expected a JSON object")
            s = _sample(rec, f"{path}:{n}")
            if s is not None:
                out.append(s)
    else:
        rows = csv.DictReader(text.splitlines())
        missing = [k for k in KEYS if k not in (rows.fieldnames or [])]
        if missing:
            raise ValueError(f"{path}: the CSV header lacks {', '.join(missing)} (expected {','.join(KEYS)})")
        for n, row in enumerate(rows, 2):
            if all(not (row.get(k) or "").strip() for k in KEYS[1:]):
                continue  # a frame without a pose
            s = _sample(dict(row), f"{path}:{n}")
            if s is not None:
                out.append(s)
    for a, b in zip(out, out[1:], strict=False):
        if b.t < a.t:
            raise ValueError(f"{path}: time goes back from {a.t} to {b.t} s")
    return out


# ---------------------------------------------------------------- flips in a flight, by off-nadir
BAND_DEG = 10.0


def flips_by_off_nadir(paths: list[Path], band_deg: float = BAND_DEG, min_m: float = 0.3) -> dict[str, Any]:
    """Where the pose-based baseline's pose put the pad behind the vehicle, against truth.

    Reads simulator flight logs of ``--policy pose`` (their ``pose_inputs`` and ``truth``
    records of the same tick). A tick counts when the pad is at least ``min_m`` away horizontally
    (truth); it is a flip when the pose's offset to the pad points more than 90 deg from the
    true one. Ticks are binned by the pad's true angle from the vehicle's nadir (deg; the
    vehicle's height above the pad). Returns JSON-ready bands {``from_deg``, ``to_deg``,
    ``ticks``, ``flipped``, ``share``} and the totals. A log with no pose baseline ticks is named.
    """
    from touchdownd.flightlog import read_log
    from touchdownd.geometry import enu_to_heading

    bands: dict[int, list[int]] = {}
    for path in paths:
        pose_at: tuple[float, dict[str, Any]] | None = None
        used = 0
        for rec in read_log(path):
            kind = rec.get("type")
            if kind == "pose_inputs":
                pose_at = (rec["t"], rec["pose"]) if rec.get("pose") else None
            elif kind == "truth" and pose_at is not None and pose_at[0] == rec["t"]:
                dx, dy = rec["pad_x"] - rec["x"], rec["pad_y"] - rec["y"]
                d = math.hypot(dx, dy)
                if d < min_m:
                    continue
                fwd, right = enu_to_heading(dx, dy, rec["heading_deg"])
                p = pose_at[1]
                k = int(math.degrees(math.atan2(d, max(rec["z"], 1e-6))) // band_deg)
                b = bands.setdefault(k, [0, 0])
                b[0] += 1
                b[1] += (fwd * p["forward_m"] + right * p["right_m"]) < 0.0
                used += 1
        if used == 0:
            raise ValueError(f"{path}: no pose-baseline ticks with truth (a --policy pose log from the simulator?)")
    ticks = sum(b[0] for b in bands.values())
    flipped = sum(b[1] for b in bands.values())
    return {
        "logs": [str(p) for p in paths],
        "band_deg": band_deg,
        "ticks": ticks,
        "flipped": flipped,
        "bands": [
            {
                "from_deg": k * band_deg,
                "to_deg": (k + 1) * band_deg,
                "ticks": b[0],
                "flipped": b[1],
                "share": round(b[1] / b[0], 4),
            }
            for k, b in sorted(bands.items())
        ],
    }
