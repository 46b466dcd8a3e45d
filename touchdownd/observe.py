"""Detection + gimbal telemetry -> the angles the policy steers by.

``observe`` pairs a pad detection with the telemetry sampled when its frame
was captured (gimbal attitude, zoom, camera source, heading) to get the pad's
direction in the heading frame, then carries that direction forward to
``now``: the vehicle's yaw since the frame is taken out (from the heading),
and the pixel offsets (phi_u, theta_v) are recomputed against the gimbal
attitude *now*. This removes the gimbal's and the body's own motion during
the camera-to-command latency from the tracking loops; it uses no altitude
and no position.

Two helpers decide which telemetry a frame is paired with (the daemon's
detect loop and ``Controller.at``): ``telemetry_at`` interpolates the
recorded telemetry to the frame's capture time, and ``straddle`` refuses a
frame whose capture-time window may contain a gimbal or heading move larger
than the pad itself (the pairing would then be wrong by more than the pad's
size, whatever the interpolation).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

from touchdownd.config import CameraModel
from touchdownd.geometry import (
    angles_of_direction,
    fov_deg,
    pad_direction,
    relative_yaw_deg,
    rotate_heading,
    wrap_deg,
)
from touchdownd.records import Detection, Observation, Telemetry


def telemetry_at(samples: Sequence[Telemetry], t: float) -> Telemetry | None:
    """The telemetry at time ``t`` (s), linearly interpolated between the two
    samples around it (``samples`` in time order).

    Interpolated: gimbal pan and tilt and heading (deg, the short way round),
    and zoom (geometrically, a factor); the rest (mode, armed, altitude, the
    source...) comes from the nearer sample, as does everything when the two
    samples are of different camera sources or a value is not finite.
    Nearest-before would lag a moving gimbal by up to one telemetry period;
    the interpolation is unbiased for a steady move, and a jump between two
    samples is caught by ``straddle``. Before the first sample: None; at or
    after the newest: the newest (never extrapolated).
    """
    if not samples or t < samples[0].t:
        return None
    if t >= samples[-1].t:
        return samples[-1]
    hi = next(k for k, s in enumerate(samples) if s.t > t)
    a, b = samples[hi - 1], samples[hi]
    f = (t - a.t) / (b.t - a.t) if b.t > a.t else 0.0
    near = a if f <= 0.5 else b
    if a.source != b.source:
        return replace(near, t=t)

    def angle(x: float, y: float) -> float:
        if not (math.isfinite(x) and math.isfinite(y)):
            return x if near is a else y
        return x + f * wrap_deg(y - x)

    zoom = a.zoom * (b.zoom / a.zoom) ** f if a.zoom > 0.0 and b.zoom > 0.0 else near.zoom
    heading = angle(a.heading_deg, b.heading_deg)
    return replace(
        near,
        t=t,
        gimbal_pan_deg=angle(a.gimbal_pan_deg, b.gimbal_pan_deg),
        gimbal_tilt_deg=angle(a.gimbal_tilt_deg, b.gimbal_tilt_deg),
        heading_deg=heading % 360.0 if math.isfinite(heading) else heading,
        zoom=zoom,
    )


@dataclass(frozen=True)
class AttitudeSpread:
    """The largest change (deg) of gimbal pan, gimbal tilt and vehicle heading
    the telemetry allows within a time window; ``inf`` where unknown."""

    pan_deg: float
    tilt_deg: float
    heading_deg: float
    covered: bool  # telemetry exists at or before the window's start and at or after its end


def attitude_spread(samples: Sequence[Telemetry], t0: float, t1: float) -> AttitudeSpread:
    """How much the attitude may have changed within [t0, t1] (s).

    Taken over the samples inside the window plus the last one at or before
    ``t0`` and the first at or after ``t1``: the attitude at the window's
    edges lies between those, so a move between two samples is counted even
    when no sample falls inside the window. Angles are compared the short way
    round (350 -> 10 deg is 20 deg). Where the telemetry does not reach (no
    sample after ``t1``: a very fresh frame; none before ``t0``) or a value is
    not finite, the change is unknown and counted as ``inf`` (conservative:
    anything may have happened there).
    """
    before = [s for s in samples if s.t <= t0]
    after = [s for s in samples if s.t >= t1]
    inside = [s for s in samples if t0 < s.t < t1]
    covered = bool(before) and bool(after)
    used = ([before[-1]] if before else []) + inside + ([after[0]] if after else [])

    def spread(values: list[float]) -> float:
        if not covered or not values or not all(math.isfinite(v) for v in values):
            return math.inf
        d = [wrap_deg(v - values[0]) for v in values]
        return max(d) - min(d)

    return AttitudeSpread(
        spread([s.gimbal_pan_deg for s in used]),
        spread([s.gimbal_tilt_deg for s in used]),
        spread([s.heading_deg for s in used]),
        covered,
    )


def pad_angular_size_deg(detection: Detection, camera: CameraModel, zoom: float) -> float:
    """The pad's angular extent (deg): ``pixel_size`` (a fraction of the frame)
    times the camera's horizontal FOV at ``zoom``."""
    return detection.pixel_size * fov_deg(camera, zoom)[0]


def straddle(samples: Sequence[Telemetry], t: float, jitter_s: float, pad_deg: float) -> str | None:
    """Why a frame captured at ``t`` +- ``jitter_s`` (s) must not be paired with
    the telemetry, or None when it may.

    Refused when the gimbal pan, gimbal tilt or vehicle heading may have
    changed by more than ``pad_deg`` (deg, the pad's angular size in that
    frame) within the window (``attitude_spread``; exposure time is
    negligible beside the capture time's uncertainty): the attitude paired
    with the frame could then be off by more than the pad itself.
    """
    sp = attitude_spread(samples, t - jitter_s, t + jitter_s)
    window = f"within +-{jitter_s * 1000:.0f} ms of the frame's capture"
    if not sp.covered:
        side = "before" if not samples or samples[0].t > t - jitter_s else "yet after"
        return f"no telemetry {side} the frame's capture window (+-{jitter_s * 1000:.0f} ms)"
    for name, d in (("gimbal pan", sp.pan_deg), ("gimbal tilt", sp.tilt_deg), ("heading", sp.heading_deg)):
        if not math.isfinite(d):
            return f"{name} unknown {window}"
        if d > pad_deg:
            return f"{name} moved {d:.1f} deg {window} (pad {pad_deg:.1f} deg)"
    return None


def observe(
    detection: Detection | None,
    at_frame: Telemetry | None,
    now: Telemetry,
    camera: CameraModel | None,
) -> Observation:
    """The policy's view at ``now.t`` of the newest ``detection`` (or of none).

    ``at_frame`` is the telemetry at the detection's capture time and
    ``camera`` the model of the camera that took it.
    """
    if detection is None or at_frame is None or camera is None:
        return Observation.nothing(now.t, now)
    d = pad_direction(
        detection.center_px[0],
        detection.center_px[1],
        detection.frame_size,
        camera,
        at_frame.zoom,
        at_frame.gimbal_pan_deg,
        at_frame.gimbal_tilt_deg,
    )
    yawed = wrap_deg(now.heading_deg - at_frame.heading_deg)
    d = rotate_heading(d, yawed)
    a = angles_of_direction(d, now.gimbal_pan_deg, now.gimbal_tilt_deg)
    psi = wrap_deg(relative_yaw_deg(detection.rotation_deg, at_frame.gimbal_pan_deg) - yawed)
    return Observation(
        t=now.t,
        detected=True,
        detection_t=detection.t,
        age_s=now.t - detection.t,
        pad_pan_deg=a.pan,
        pad_tilt_deg=a.tilt,
        nadir_forward_deg=a.nadir_forward,
        nadir_right_deg=a.nadir_right,
        offset_u_deg=a.offset_u,
        offset_v_deg=a.offset_v,
        pixel_size=detection.pixel_size,
        relative_yaw_deg=psi,
        gimbal_pan_deg=now.gimbal_pan_deg,
        gimbal_tilt_deg=now.gimbal_tilt_deg,
        zoom=at_frame.zoom,
        source=at_frame.source,
        landed=now.landed,
        heading_deg=now.heading_deg,
        yaw_rate_deg_s=now.yaw_rate_deg_s,
        zoom_now=now.zoom if now.source == at_frame.source else float("nan"),
    )
