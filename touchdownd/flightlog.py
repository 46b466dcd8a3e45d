"""The flight log: the pipeline's records as JSON lines.

One line per record: ``{"type": "<record>", ...fields}`` with the record's
dataclass fields (SI units, degrees as named). Types: ``telemetry``,
``detection``, ``observation``, ``command``, ``mode_change``,
``frame_dropped``, ``detection_discarded``, ``site_estimate`` (the terrain
classifier's verdict on a frame), ``geometric_estimate`` (the stereo check's), plus ``meta``
(run description, first line), ``policy_start`` (what replay rebuilds the policy from;
``"policy": "unmarked"`` for the unmarked-ground one, whose ticks also carry
``terrain_inputs``: the candidates, verdict, functional altitude and displacement it read;
``"policy": "pose"`` for the simulator's pose-based baseline, whose ticks carry ``pose_inputs``)
and, in the simulator, ``truth`` / ``vehicle`` (ground truth, for analysis only; the policy
never sees it). NaN and infinities are written as null.
"""

from __future__ import annotations

import dataclasses
import enum
import gzip
import json
import math
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from touchdownd.records import (
    Command,
    Detection,
    DetectionDiscarded,
    FrameDropped,
    GeometricEstimate,
    GeometricVerdict,
    GimbalControl,
    GimbalSetpoint,
    Mode,
    ModeChange,
    Observation,
    SiteEstimate,
    Telemetry,
)

if TYPE_CHECKING:
    from touchdownd.policy.pose import PoseInputs
    from touchdownd.policy.unmarked import TerrainInputs

RECORD_TYPES: dict[type, str] = {
    Telemetry: "telemetry",
    Detection: "detection",
    Observation: "observation",
    Command: "command",
    ModeChange: "mode_change",
    FrameDropped: "frame_dropped",
    DetectionDiscarded: "detection_discarded",
    SiteEstimate: "site_estimate",
    GeometricEstimate: "geometric_estimate",
}


def json_ready(v: Any) -> Any:
    """``v`` with enums as their values, dataclasses as dicts, tuples as lists, NaN/inf as None."""
    if isinstance(v, enum.Enum):
        return v.value
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: json_ready(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, tuple | list):
        return [json_ready(x) for x in v]
    if isinstance(v, dict):
        return {str(k): json_ready(x) for k, x in v.items()}
    return v


def to_json(record: object) -> dict[str, Any]:
    """A record as a JSON-ready dict with its ``type``."""
    kind = RECORD_TYPES.get(type(record))
    if kind is None:
        raise TypeError(f"not a flight-log record: {type(record).__name__}")
    return {"type": kind, **json_ready(record)}


def _num(v: Any) -> float:
    return float("nan") if v is None else float(v)


def command_from_json(d: dict[str, Any]) -> Command:
    def gs(x: dict[str, Any] | None) -> GimbalSetpoint | None:
        return None if x is None else GimbalSetpoint(GimbalControl(x["control"]), float(x["value"]))

    return Command(
        t=float(d["t"]),
        mode=Mode(d["mode"]),
        forward_m_s=float(d["forward_m_s"]),
        right_m_s=float(d["right_m_s"]),
        up_m_s=float(d["up_m_s"]),
        yaw_rate_deg_s=float(d["yaw_rate_deg_s"]),
        pan=gs(d.get("pan")),
        tilt=gs(d.get("tilt")),
        zoom=None if d.get("zoom") is None else float(d["zoom"]),
        source=d.get("source"),
        land=bool(d.get("land", False)),
    )


def observation_from_json(d: dict[str, Any]) -> Observation:
    fields = {f.name: f for f in dataclasses.fields(Observation)}
    kw: dict[str, Any] = {}
    for name, f in fields.items():
        if name not in d and f.default is not dataclasses.MISSING:
            continue  # a log written before the field existed
        v = d[name]
        if name in ("detected", "landed"):
            kw[name] = bool(v)
        elif name == "source":
            kw[name] = str(v)
        else:
            kw[name] = _num(v) if name not in ("detection_t", "glimpse_t") or v is not None else float("-inf")
    return Observation(**kw)


class FlightLog:
    """Appends records to a JSON-lines file."""

    def __init__(self, path: Path, meta: dict[str, Any] | None = None) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[str] = path.open("w")
        if meta is not None:
            self.write_raw({"type": "meta", **meta})

    def write(self, record: object) -> None:
        self._f.write(json.dumps(to_json(record), separators=(",", ":")) + "\n")

    def write_raw(self, obj: dict[str, Any]) -> None:
        self._f.write(json.dumps(json_ready(obj), separators=(",", ":")) + "\n")

    def close(self) -> None:
        self._f.close()


def read_log(path: Path) -> Iterator[dict[str, Any]]:
    """Yield the log's records as dicts; a malformed line raises with its number.

    A name ending in ``.gz`` is read through gzip (the reference logs). What is no flight log
    raises ``ValueError`` naming the path: a directory, a file that is not text (or not gzip), a
    ``.gz`` cut short (a copy interrupted, a disk full).
    """
    if path.is_dir():
        inside = path / "flight.jsonl"
        hint = f" ({inside} is one)" if inside.is_file() else ""
        raise ValueError(f"{path}: a directory; expected a flight log file (.jsonl or .jsonl.gz){hint}")
    n = 0
    try:
        with gzip.open(path, "rt") if path.suffix == ".gz" else path.open() as f:
            for n, line in enumerate(f, 1):
                line = line.strip()
                if not line:
                    continue
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError as e:
                    raise ValueError(f"{path}:{n}: not JSON ({e.msg})") from None
                if not isinstance(rec, dict) or "type" not in rec:
                    raise ValueError(f"{path}:{n}: expected an object with a 'type'")
                yield rec
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a flight log (not text: a binary file?)") from None
    except gzip.BadGzipFile as e:
        raise ValueError(f"{path}: not a flight log ({e}; a .gz log is gzip-compressed JSON lines)") from None
    except (EOFError, zlib.error) as e:
        raise ValueError(f"{path}: cut short after line {n} (a truncated or damaged .gz: {e})") from None


def geometric_estimate_from_json(d: dict[str, Any]) -> GeometricEstimate:
    """A ``geometric_estimate`` record (or the same dict nested in another) back to the record."""
    v = d["verdict"]
    verdict = GeometricVerdict(
        safe=bool(v["safe"]),
        altitude_m=_num(v["altitude_m"]),
        centre_px=(_num(v["centre_px"][0]), _num(v["centre_px"][1])),
        radius_px=_num(v["radius_px"]),
        outer_radius_px=_num(v["outer_radius_px"]),
        in_mask_share=_num(v["in_mask_share"]),
        protrusion_share=_num(v["protrusion_share"]),
        reason=str(v["reason"]),
        clearance_m=_num(v.get("clearance_m")),
    )
    return GeometricEstimate(
        t=float(d["t"]),
        seq=int(d["seq"]),
        source=str(d["source"]),
        frame_size=(int(d["frame_size"][0]), int(d["frame_size"][1])),
        rule=str(d["rule"]),
        verdict=verdict,
        site_safety=_num(d["site_safety"]),
        site_frames=int(d["site_frames"]),
    )


def terrain_inputs_from_json(d: dict[str, Any]) -> TerrainInputs:
    """A ``terrain_inputs`` record (what the unmarked policy read at one tick) back to the inputs."""
    from touchdownd.perception.candidates import Candidate
    from touchdownd.policy.unmarked import TerrainInputs

    def t_or_never(v: Any) -> float:
        return float("-inf") if v is None else float(v)

    cands = tuple(
        Candidate(**{**c, "direction": tuple(float(x) for x in c["direction"])}) for c in d.get("candidates", [])
    )
    g = d.get("geometric")
    return TerrainInputs(
        candidates=cands,
        candidates_t=t_or_never(d.get("candidates_t")),
        geometric=None if g is None else geometric_estimate_from_json(g),
        altitude_m=_num(d.get("altitude_m")),
        altitude_t=t_or_never(d.get("altitude_t")),
        clearance_m=_num(d.get("clearance_m")),
        displacement_ned_m=tuple(float(x) for x in d["displacement_ned_m"]),  # type: ignore[arg-type]
        shifts_ne_m=tuple((float(v[0]), float(v[1])) for v in d.get("shifts_ne_m", ())),
        shifts_t=t_or_never(d.get("shifts_t")),
    )


def pose_inputs_from_json(d: dict[str, Any]) -> PoseInputs | None:
    """A ``pose_inputs`` record (what the pose baseline read at one tick) back to the inputs (None:
    no pose yet). A missing or non-numeric field is named."""
    from touchdownd.policy.pose import PoseInputs

    p = d.get("pose")
    if p is None:
        return None
    try:
        return PoseInputs(
            t=float(p["t"]),
            capture_t=float(p["capture_t"]),
            seq=int(p["seq"]),
            forward_m=float(p["forward_m"]),
            right_m=float(p["right_m"]),
            height_m=float(p["height_m"]),
            yaw_deg=float(p["yaw_deg"]),
        )
    except KeyError as e:
        raise ValueError(f"pose_inputs at t={d.get('t')}: no {e.args[0]!r}") from None
    except (TypeError, ValueError) as e:
        raise ValueError(f"pose_inputs at t={d.get('t')}: {e}") from None
