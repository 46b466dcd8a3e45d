"""The pipeline's vocabulary: small immutable records in SI units.

Conventions used everywhere in touchdownd (see also docs/architecture.md "Conventions"):

* Time ``t``: seconds on one monotonic clock (simulation time in the
  simulator, ``time.monotonic()`` in the daemon).
* Image: pixel ``u`` to the right, ``v`` down, origin at the top-left pixel's
  top-left corner; ``u_c = width / 2``, ``v_c = height / 2``.
* Gimbal: ``pan_deg`` relative to the vehicle's nose, positive clockwise
  (to the right) seen from above; ``tilt_deg`` relative to the horizon,
  0 = level, -90 = straight down. Roll is stabilised to 0.
* Vehicle commands follow the source method: ``forward``, ``right``, ``up`` in
  m/s in the vehicle's *heading* frame (level: heading-forward, right, up)
  and ``yaw_rate_deg_s`` positive clockwise seen from above. Adapters convert
  (e.g. MAVLink BODY_NED: vz = -up, yaw rate in rad/s).
* Angles to the pad (``Observation``): ``pad_pan_deg`` = horizontal angle from
  the heading to the pad, clockwise positive; ``pad_tilt_deg`` = elevation of
  the pad, 0 at the horizon, -90 straight below; ``nadir_forward_deg`` /
  ``nadir_right_deg`` = the same direction expressed as angles from the
  nadir toward forward / right (well defined directly above the pad, where
  pan is not).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np


class Mode(enum.StrEnum):
    """Policy modes of Fig. 38 / Table 4 of the source method, and the unmarked-ground landing's."""

    STATIC_SEARCH = "static_search"
    SEARCH_DOWN = "search_down"
    SEARCH_UP = "search_up"
    AIM_CAMERA = "aim_camera"
    AIM_DRONE = "aim_drone"
    APPROACH = "approach"
    YAW_ALIGNMENT = "yaw_alignment"
    HORIZONTAL_ALIGNMENT = "horizontal_alignment"
    DESCENT = "descent"
    COMMIT = "commit"
    LANDED = "landed"
    ZOOM_OUT_1 = "zoom_out_1"
    ZOOM_OUT_2 = "zoom_out_2"
    ASCENT = "ascent"
    # the unmarked-ground landing's own (touchdownd.policy.unmarked)
    SITE_DESCENT = "site_descent"
    SITE_CHECK = "site_check"
    SITE_SHIFT = "site_shift"
    SITE_REJECTED = "site_rejected"
    GAVE_UP = "gave_up"


class GimbalControl(enum.StrEnum):
    """How a gimbal axis setpoint is meant: an absolute angle or a rate."""

    ANGLE = "angle"
    RATE = "rate"


@dataclass(frozen=True, eq=False)
class Frame:
    """One camera image as it left the camera.

    ``image`` is uint8, grayscale (H, W) or BGR (H, W, 3). ``t`` is the
    capture time (s): in the daemon an estimate, the driver's buffer
    timestamp or the arrival minus the source's latency
    (``touchdownd.daemon.camera``). ``arrival_t`` is when the daemon got the
    decoded frame (s, same clock); it defaults to ``t`` (no latency known).
    ``source`` names the camera model in the config.
    """

    t: float
    seq: int
    source: str
    image: np.ndarray
    arrival_t: float = math.nan

    def __post_init__(self) -> None:
        if math.isnan(self.arrival_t):
            object.__setattr__(self, "arrival_t", self.t)


@dataclass(frozen=True)
class Telemetry:
    """What the autopilot reports, sampled at time ``t`` (s).

    ``heading_deg`` is the compass heading (clockwise from north), used only
    to carry an observation forward across a short latency, never to locate
    the pad. ``altitude_m`` is logged for analysis; the policy never reads it.
    """

    t: float
    gimbal_pan_deg: float
    gimbal_tilt_deg: float
    zoom: float
    source: str
    heading_deg: float
    flight_mode: str = "GUIDED"
    armed: bool = True
    landed: bool = False
    altitude_m: float = float("nan")
    yaw_rate_deg_s: float = float("nan")  # body yaw rate, clockwise positive; NaN: not reported
    # the vehicle's attitude (deg, MAVLink ATTITUDE: roll right wing down +, pitch nose up +);
    # used only to express a pad direction in body axes (LANDING_TARGET); NaN: not reported
    roll_deg: float = float("nan")
    pitch_deg: float = float("nan")


@dataclass(frozen=True)
class MarkerDetection:
    """One decoded fiducial in image pixels (u right, v down).

    ``corners_px`` follow the apriltag convention: counter-clockwise in the
    image starting at the tag's bottom-left (tag frame: x right, y up).
    """

    family: str
    tag_id: int
    center_px: tuple[float, float]
    corners_px: tuple[tuple[float, float], ...]
    hamming: int
    decision_margin: float
    # the marker's 6-DoF pose solutions in its own frame, the chosen one first, when the
    # detector was asked for poses (``PadDetector.detect(..., zoom=...)``); else empty
    solutions: tuple[PoseSolution, ...] = ()


@dataclass(frozen=True)
class PoseSolution:
    """One 6-DoF solution of a marker's (or a pad's) pose.

    ``rotation``: the object frame's axes as the columns of a 3x3 matrix in the camera frame
    (x right, y down, z forward), row-major (9 numbers). ``camera_m``: the camera's position in
    the object frame (m). A pad's frame is x right, y forward, z up (a marker lying flat with
    its printed top toward the pad's forward has the same axes); a marker's is x right, y up
    (printed), z out of its face.
    """

    rotation: tuple[float, ...]
    camera_m: tuple[float, float, float]

    def matrix(self) -> np.ndarray:
        return np.asarray(self.rotation, float).reshape(3, 3)


@dataclass(frozen=True)
class PadPose:
    """The pad's 6-DoF pose in one frame, from one of its markers (the largest with a pose).

    Only the pose-based baseline policy (``touchdownd.policy.pose``) reads it: the angle-only
    landing never computes a pose. ``chosen``: the solution the marker system picked;
    ``alternative``: the other one (None where the method has none). ``t``, ``seq``,
    ``source``: the frame's; ``zoom``: the lens zoom the pose was computed at.
    """

    t: float
    seq: int
    source: str
    zoom: float
    family: str
    marker_id: int
    chosen: PoseSolution
    alternative: PoseSolution | None


@dataclass(frozen=True)
class Detection:
    """A recognised pad in one frame (result of the detection worker).

    ``center_px``: the pad centre (u, v) in pixels, computed from whichever of
    the pad's markers were seen. ``pixel_size``: the pad's extent as a
    fraction of the frame, max(bbox width / frame width, bbox height / frame
    height) (S_p in the source method). ``rotation_deg``: the in-image
    rotation of the pad's forward axis from image-up, clockwise positive.
    """

    t: float
    seq: int
    source: str
    frame_size: tuple[int, int]
    pad: str
    center_px: tuple[float, float]
    pixel_size: float
    rotation_deg: float
    marker_ids: tuple[int, ...]
    decision_margin: float


@dataclass(frozen=True)
class SiteEstimate:
    """The terrain classifier's verdict on one frame (result of the classifier worker).

    ``central_safe``: the central region (100x100 px of a 512x512 map) is
    safe in this frame (more than half of it; SPEC.md §4.2), after the box
    blur, the 5-frame history and the 0.6/0.4 thresholds; ``central_share``:
    its safe share; ``safe_share``: the whole frame's. ``grid``: the safe
    share (percent, 0-100) of each cell of a ``grid_size`` x ``grid_size``
    grid over the frame, row-major from the top-left: where safe ground is,
    coarse enough for the flight log.
    """

    t: float
    seq: int
    source: str
    frame_size: tuple[int, int]
    model: str
    central_safe: bool
    central_share: float
    safe_share: float
    grid_size: int
    grid: tuple[int, ...]

    @classmethod
    def from_mask(
        cls,
        t: float,
        seq: int,
        source: str,
        frame_size: tuple[int, int],
        model: str,
        central_safe: bool,
        central_share: float,
        safe: np.ndarray,
        grid_size: int = 16,
    ) -> SiteEstimate:
        h, w = safe.shape
        gh, gw = h // grid_size, w // grid_size
        cells = safe[: gh * grid_size, : gw * grid_size].reshape(grid_size, gh, grid_size, gw).mean(axis=(1, 3))
        return cls(
            t=t,
            seq=seq,
            source=source,
            frame_size=frame_size,
            model=model,
            central_safe=bool(central_safe),
            central_share=round(float(central_share), 4),
            safe_share=round(float(safe.mean()), 4),
            grid_size=grid_size,
            grid=tuple(int(round(100 * v)) for v in cells.ravel()),
        )


@dataclass(frozen=True)
class GeometricVerdict:
    """One frame's geometric decision (``touchdownd.perception.geometric.GeometricDecider``; pixels
    of the depth image, metres).

    ``altitude_m`` the functional altitude (NaN: no depth in the central region); ``centre_px``
    the placed (smoothed) circle's centre (x, y); ``radius_px`` the circle that must lie in the
    mask (the contact circle under ``two-radii``, the footprint under ``source``) and
    ``outer_radius_px`` the propeller disc (== ``radius_px`` under ``source``);
    ``in_mask_share`` the share of the circle in the mask, ``protrusion_share`` of the outer disc
    rising above the seed; ``reason`` why it is unsafe ("" when safe); ``clearance_m`` the drop
    (m, along gravity) to the nearest surface under the airframe (2nd percentile over what lies
    within the propeller radius + 0.3 m horizontally of the optical axis; NaN: no depth there):
    what the vehicle would hit first going straight down.
    """

    safe: bool
    altitude_m: float
    centre_px: tuple[float, float]
    radius_px: float
    outer_radius_px: float
    in_mask_share: float
    protrusion_share: float
    reason: str
    clearance_m: float = math.nan


@dataclass(frozen=True)
class GeometricEstimate:
    """The stereo geometric check's verdict on one depth frame (result of the geometric worker;
    SPEC.md §4.1, ``touchdownd.perception.geometric``): the frame's ``verdict`` under ``rule``,
    and the site window so far: ``site_safety`` the share of safe frames in the descent window
    (NaN before any), over ``site_frames`` frames.
    """

    t: float
    seq: int
    source: str
    frame_size: tuple[int, int]
    rule: str
    verdict: GeometricVerdict
    site_safety: float
    site_frames: int


@dataclass(frozen=True)
class Observation:
    """Angles from the vehicle to the pad, as the policy sees them at ``t``.

    ``detected`` is True when ``detection_t`` is a real detection; otherwise
    the angle fields are NaN. ``age_s`` = t - detection_t. ``offset_u_deg`` and
    ``offset_v_deg`` are the pad's angular offsets from the optical axis
    (phi_u, theta_v of Eq. 14-15; +u right, +v up), carried forward to ``t``
    with the current gimbal attitude. ``relative_yaw_deg`` (psi) is the pad's
    heading minus the vehicle's heading, clockwise positive.
    """

    t: float
    detected: bool
    detection_t: float
    age_s: float
    pad_pan_deg: float
    pad_tilt_deg: float
    nadir_forward_deg: float
    nadir_right_deg: float
    offset_u_deg: float
    offset_v_deg: float
    pixel_size: float
    relative_yaw_deg: float
    gimbal_pan_deg: float
    gimbal_tilt_deg: float
    zoom: float
    source: str
    landed: bool
    heading_deg: float = float("nan")
    yaw_rate_deg_s: float = float("nan")
    zoom_now: float = float("nan")  # the lens's zoom at ``t`` (``zoom`` is the detection frame's)
    # capture time (s) of the newest detection *not* used to aim, because its
    # frame may straddle a gimbal or yaw move (touchdownd.observe.straddle):
    # the pad is there, its bearing unknown; it may stop a search, never steer
    glimpse_t: float = float("-inf")

    @staticmethod
    def nothing(t: float, telemetry: Telemetry, last_detection_t: float = float("-inf")) -> Observation:
        """An observation with no (usable) detection at time ``t``."""
        nan = float("nan")
        return Observation(
            t=t,
            detected=False,
            detection_t=last_detection_t,
            age_s=t - last_detection_t,
            pad_pan_deg=nan,
            pad_tilt_deg=nan,
            nadir_forward_deg=nan,
            nadir_right_deg=nan,
            offset_u_deg=nan,
            offset_v_deg=nan,
            pixel_size=nan,
            relative_yaw_deg=nan,
            gimbal_pan_deg=telemetry.gimbal_pan_deg,
            gimbal_tilt_deg=telemetry.gimbal_tilt_deg,
            zoom=telemetry.zoom,
            source=telemetry.source,
            landed=telemetry.landed,
            heading_deg=telemetry.heading_deg,
            yaw_rate_deg_s=telemetry.yaw_rate_deg_s,
            zoom_now=telemetry.zoom,
        )


@dataclass(frozen=True)
class GimbalSetpoint:
    """One gimbal axis: an angle (deg) or a rate (deg/s), per ``control``."""

    control: GimbalControl
    value: float


@dataclass(frozen=True)
class Command:
    """What the policy asks of the vehicle at ``t`` (clamped, SI units).

    Velocities in m/s in the heading frame (forward, right, up); yaw rate in
    deg/s clockwise. ``pan``/``tilt`` are gimbal setpoints (None = leave the
    gimbal alone). ``zoom`` is a target zoom factor (None = no change);
    ``source`` a camera to switch to (None = keep). ``land`` asks the
    autopilot's own LAND (commit).
    """

    t: float
    mode: Mode
    forward_m_s: float = 0.0
    right_m_s: float = 0.0
    up_m_s: float = 0.0
    yaw_rate_deg_s: float = 0.0
    pan: GimbalSetpoint | None = None
    tilt: GimbalSetpoint | None = None
    zoom: float | None = None
    source: str | None = None
    land: bool = False


@dataclass(frozen=True)
class ModeChange:
    """A named policy transition at ``t`` with a human-readable reason."""

    t: float
    previous: Mode
    mode: Mode
    reason: str


@dataclass(frozen=True)
class FrameDropped:
    """A frame the pipeline refused (empty, wrong size, corrupt), with why."""

    t: float
    seq: int
    source: str
    reason: str


@dataclass(frozen=True)
class DetectionDiscarded:
    """A detection not used to aim, with why (e.g. its frame may straddle a gimbal move).

    ``t`` is the frame's capture time (s), ``seq`` its sequence number,
    ``source`` the camera model.
    """

    t: float
    seq: int
    source: str
    reason: str


@dataclass
class DropCounter:
    """Counts dropped frames by reason (mutable: belongs to an adapter)."""

    counts: dict[str, int] = field(default_factory=dict)

    def add(self, reason: str) -> int:
        self.counts[reason] = self.counts.get(reason, 0) + 1
        return self.counts[reason]

    @property
    def total(self) -> int:
        return sum(self.counts.values())
