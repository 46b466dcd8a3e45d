"""Configuration: YAML validated against typed dataclasses.

The defaults ship in the package (``touchdownd/defaults/*.yaml``, package
data: a wheel carries them). ``load_config`` reads them, then the vehicle's
own file ``/etc/touchdownd/touchdownd.yaml`` if it exists, then the file it is
given (``touchdownd --config FILE``), each merged over the one before, section
by section (``config_layers``).

The schema *is* the dataclasses below (plus ``CameraModel``, which lives in
``touchdownd.camera_model`` so that the geometry need not import this loader,
and is re-exported here): every field has a type, and numeric fields carry
bounds in their metadata (``touchdownd.schema``). ``load_config`` raises
``ConfigError("policy.approach.forward_gain = 'fast': expected a number")``
naming the key path, the value and what was expected; unknown keys are
errors too (a typo must not silently fall back to a default).

A file may start with ``include: [other.yaml, ...]`` (paths relative to it);
included mappings are merged section by section before the file's own keys.
In the files over the defaults, an include of a packaged defaults file (the
older way of writing a vehicle's file: ``include: [.../default.yaml]``) is
skipped: the defaults are underneath already.

Units: metres, seconds, degrees, m/s, deg/s, as each field's name says.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from touchdownd.camera_model import CameraModel, StereoCameraModel  # re-exported: from touchdownd.config import ...
from touchdownd.schema import num, span

# the packaged defaults (package data: present in a wheel and a non-editable install)
CONFIG_DIR = Path(__file__).resolve().parent / "defaults"
DEFAULT_CONFIG = CONFIG_DIR / "default.yaml"
# the vehicle's own settings, merged over the defaults when the file exists;
# $TOUCHDOWND_SYSTEM_CONFIG names another file instead ("" = none: the tests)
SYSTEM_CONFIG = Path("/etc/touchdownd/touchdownd.yaml")
SYSTEM_CONFIG_ENV = "TOUCHDOWND_SYSTEM_CONFIG"


class ConfigError(ValueError):
    """A configuration problem: key path, offending value, expectation."""


# ---------------------------------------------------------------- cameras
@dataclass(frozen=True)
class CameraRig:
    """Cameras sharing one gimbal (e.g. the H20T). Names refer to ``cameras``.

    ``wide``/``zoom`` may be empty strings where the rig has no such camera.
    """

    name: str
    cameras: tuple[str, ...]
    wide: str = ""
    zoom: str = ""
    ir: str = ""


# ------------------------------------------------------------------- pads
@dataclass(frozen=True)
class MarkerSpec:
    """One fiducial of a pad. ``size_m``: the tag's total printed width
    (``total_width`` cells, including the white margin of tag36h11).
    ``offset_m``: (forward, right) of the tag centre in the pad frame;
    ``rotation_deg``: the tag's up axis from the pad's forward, clockwise.
    ``spectrum``: visual|ir. ``inverted``: the tag appears with black and
    white swapped (passive aluminium IR pad reflecting the cold sky)."""

    family: str
    id: int
    size_m: float = num(1.0, 0.005, 20.0)
    offset_m: tuple[float, float] = span((0.0, 0.0), -100.0, 100.0, "forward, right of the pad centre (m)", False)
    rotation_deg: float = num(0.0, -360.0, 360.0)
    spectrum: str = "visual"
    inverted: bool = False

    SPECTRA: typing.ClassVar[tuple[str, ...]] = ("visual", "ir")


@dataclass(frozen=True)
class PadSpec:
    """A landing pad = a set of markers in one rigid pad frame.

    ``heated``: an active IR pad (warm where the tag is white); used by the
    simulator's IR renderer only.
    """

    name: str
    markers: tuple[MarkerSpec, ...]
    heated: bool = False

    @property
    def extent_m(self) -> float:
        """Largest width of the pad (m): the outer size of its markers."""
        return max(2 * math.hypot(*m.offset_m) + m.size_m for m in self.markers)

    def markers_for(self, spectrum: str) -> tuple[MarkerSpec, ...]:
        return tuple(m for m in self.markers if m.spectrum == spectrum)


# ----------------------------------------------------------------- policy
@dataclass(frozen=True)
class SearchConfig:
    static_duration_s: float = num(2.0, 0.0, 60.0, "static search hold")
    static_tilt_deg: float = num(-45.0, -90.0, 0.0, "OCR lost it; forward-and-down")
    static_pan_deg: float = num(0.0, -90.0, 90.0)
    hold_gimbal_at_engage: bool = True
    yaw_rate_deg_s: float = num(5.0, -30.0, 30.0, "clockwise spin while sweeping")
    tilt_rate_deg_s: float = num(10.0, 0.0, 60.0)
    down_max_s: float = num(10.0, 0.1, 120.0)
    up_max_s: float = num(9.5, 0.1, 120.0)
    rate_reference_fov_deg: float = num(0.0, 0.0, 180.0, "rates apply to this horizontal view; 0: fixed rates")
    pan_scan_deg: float = num(0.0, 0.0, 90.0, "static search ends panning to P against the spin; 0: none")
    pan_scan_rate_deg_s: float = num(30.0, 0.0, 60.0, "pan scan rate for the reference view")
    stare_period_s: float = num(0.0, 0.0, 10.0, "slowed sweeps tilt in steps (move + still) of this period; 0: smooth")
    tilt_min_deg: float = num(-90.0, -90.0, 0.0)
    tilt_max_deg: float = num(0.0, -90.0, 30.0)
    slow_after_turns: float = num(1.0, 0.0, 100.0, "sweep turns without the pad before slowing; 0: never")
    slow_min_k: float = num(1.5, 1.0, 10.0, "... slowed (and stepped) by at least this factor")
    last_bearing_first: bool = True  # a search after a loss first looks where the pad was last seen


@dataclass(frozen=True)
class AimConfig:
    camera_gain: float = num(1.2, 0.0, 5.0, "aim camera: angle step = gain x offset")
    camera_interval_s: float = num(1.0, 0.05, 10.0, "aim camera: at most one step per interval")
    aimed_deg: float = num(3.0, 0.1, 30.0, "|phi_u|, |theta_v| below this: aimed")
    drone_yaw_gain: float = num(1.0, 0.0, 10.0, "aim drone yaw rate (deg/s) per deg of pan to pad")
    aligned_deg: float = num(3.0, 0.1, 30.0, "aim drone -> approach when |pan to pad| < this")
    tracking_gain: float = num(5.0, 0.0, 20.0, "gimbal rate (deg/s) per deg of pixel offset")
    yaw_feedforward: bool = True  # pan rate also cancels the reported body yaw rate (body-relative pan)


@dataclass(frozen=True)
class ApproachConfig:
    forward_gain: float = num(2.82, 0.0, 10.0, "forward = gain * cos(tilt to pad)")
    right_gain: float = num(1.41, 0.0, 10.0, "right = gain * sin(pan to pad)")
    close_deg: float = num(3.0, 0.1, 30.0, "pad within this of the nadir: above it")
    descend_within_deg: float = num(
        10.0, 0.0, 45.0, "descend at descent.up_m_s while the pad is within this of the nadir (0: never)"
    )
    descend_max_pad_deg: float = num(7.0, 0.0, 90.0, "... and spans less than this angle (deg)")


@dataclass(frozen=True)
class AlignConfig:
    yaw_gain: float = num(1.0, 0.0, 10.0, "yaw alignment rate (deg/s) per deg of psi")
    yaw_aligned_deg: float = num(1.0, 0.05, 30.0)
    yaw_hold_gain: float = num(1.0, 0.0, 5.0, "yaw alignment: forward = g cos(tilt), right = g sin(pan)")
    horizontal_gain: float = num(0.10, 0.0, 2.0, "m/s per deg of nadir offset")
    horizontal_aligned_deg: float = num(2.0, 0.05, 30.0)
    heading_modulo_deg: float = num(360.0, 1.0, 360.0, "land at any multiple of this from the pad's forward axis")


@dataclass(frozen=True)
class DescentConfig:
    horizontal_gain: float = num(0.10, 0.0, 2.0, "m/s per deg of nadir offset while descending (source 0.05)")
    up_m_s: float = num(-0.5, -3.0, 0.0)
    fast_up_m_s: float = num(-1.0, -3.0, 0.0, "descent (and the approach's) while the pad spans < fast_max_pad_deg")
    fast_max_pad_deg: float = num(7.0, 0.0, 90.0, "0: always up_m_s (the source's single speed)")
    realign_deg: float = num(3.0, 0.05, 30.0, "offset that stops the descent (source: 2; a little hysteresis)")
    commit_max_zoom: float = num(2.0, 1.0, 200.0, "commit needs zoom <= this (OCR: 'Z = 2')")
    commit_min_pixel_size: float = num(0.32, 0.01, 1.0, "and S_p >= this (OCR: 'S_p = 32%')")


@dataclass(frozen=True)
class RecoveryConfig:
    detection_lost_s: float = num(1.0, 0.05, 10.0, "no detection for this long = lost")
    detection_hold_s: float = num(0.3, 0.0, 2.0, "a detection this old still steers; older: hold still")
    memory_s: float = num(
        3.0, 0.0, 10.0, "aim camera, aim drone, approach: the last bearing steers this long; then the pad is lost"
    )
    reacquire_window_s: float = num(3.0, 0.0, 30.0, "zoom out 1: back to the previous mode if seen within")
    zoom_out_max_s: float = num(5.0, 0.1, 60.0)
    zoom_out_step_factor: float = num(0.7, 0.05, 1.0, "each control step, zoom out aims at this x the zoom now")
    ascent_up_m_s: float = num(0.5, 0.0, 3.0)
    ascent_max_s: float = num(5.0, 0.1, 60.0)


@dataclass(frozen=True)
class ZoomConfig:
    min_pixel_size: float = num(0.20, 0.01, 1.0, "auto zoom keeps S_p above this")
    max_pixel_size: float = num(0.80, 0.01, 1.0, "and below this")
    target_pixel_size: float = num(0.40, 0.01, 1.0, "a change aims here, so changes stay rare")
    look_down_fill: float = num(0.5, 0.05, 1.0, "looking down, zoom so the pad centre is within this of the half-FOV")
    look_down_fill_max: float = num(0.7, 0.05, 1.0, "... and zoom out only once it is beyond this")


@dataclass(frozen=True)
class ClampConfig:
    """Table 4 clamps (m/s, deg/s), then the outer safety clamps of the flight code."""

    forward_m_s: tuple[float, float] = span((-0.5, 2.0), -20.0, 20.0, "low, high (m/s); low <= 0 <= high")
    right_m_s: tuple[float, float] = span((-1.0, 1.0), -20.0, 20.0, "low, high (m/s); low <= 0 <= high")
    up_m_s: tuple[float, float] = span((-0.5, 1.0), -20.0, 20.0, "low, high (m/s); low <= 0 <= high")
    yaw_rate_deg_s: tuple[float, float] = span((-10.0, 10.0), -180.0, 180.0, "low, high (deg/s); low <= 0 <= high")
    max_speed_m_s: float = num(2.0, 0.1, 20.0, "outer clamp on every velocity axis")
    max_speed_ir_m_s: float = num(1.0, 0.1, 20.0, "outer clamp on the IR camera")
    max_yaw_rate_deg_s: float = num(30.0, 1.0, 180.0)
    gimbal_rate_deg_s: float = num(30.0, 1.0, 360.0)
    gimbal_tilt_deg: tuple[float, float] = span((-90.0, 0.0), -90.0, 30.0, "low, high (deg; 0 level, -90 down)")
    gimbal_pan_deg: tuple[float, float] = span((-90.0, 90.0), -360.0, 360.0, "low, high (deg clockwise from the nose)")


@dataclass(frozen=True)
class PoseBaselineConfig:
    """The pose-based baseline policy (``touchdownd.policy.pose``, source §3.5.3): simulator only."""

    gain_per_s: float = num(0.5, 0.0, 5.0, "horizontal speed (m/s) per m of the pose's offset to the pad")
    max_speed_m_s: float = num(1.0, 0.0, 5.0, "horizontal speed limit (the source's VirtualStick [-1, 1])")
    dead_zone_m: float = num(0.2, 0.0, 5.0, "no planar movement while the pose puts the pad this near")
    yaw_dead_zone_deg: float = num(5.0, 0.1, 45.0, "yaw alignment done within this of the pad's heading")
    commit_height_m: float = num(2.0, 0.3, 50.0, "commit at or below this height above the pad (the pose's)")
    look_down_within_deg: float = num(10.0, 0.0, 45.0, "approach: gimbal straight down within this of the nadir")


@dataclass(frozen=True)
class UnmarkedConfig:
    """The unmarked-ground landing (``touchdownd.policy.unmarked``; m, s, deg; vertical speeds negative
    down). Candidates (``touchdownd.perception.candidates``): ``need_radius_m``,
    ``max_range_m``, ``min_depression_deg``, ``exclude_deg``; a classifier frame older than
    ``candidate_max_age_s`` picks none. The descent to the geometric check's window
    (``geometric.eval_altitude_m``) at ``descent_m_s`` (``descent_fast_m_s`` above
    ``fast_above_m``), through it at ``check_m_s``, both by the functional altitude (depth
    camera or rangefinder): older than ``altitude_max_age_s`` it holds height; stale that long
    or a verdict older than ``verdict_max_age_s`` for ``no_data_timeout_s`` rejects the site.
    The verdict needs ``check_min_frames`` frames of the window. A rejected site: climb
    ``reject_climb_m_s`` for ``reject_climb_s``, and ground within ``reject_radius_m`` of it is
    not tried again; after ``max_rejections``, or ``max_time_s`` engaged, give up (hold, then
    the daemon's fallback mode), never land blind. A spot the check rejects is first *shifted*
    (at most ``max_shifts`` times a site): to the nearest disc the ground map's fused depth
    calls level within ``shift_max_m``, at ``shift_speed_m_s`` by the displacement, arrived
    within ``shift_arrive_m`` (else rejected after ``shift_timeout_s``), and checked again
    from the window's top. A site the tracker loses in the site descent or check, last seen
    within ``lost_hold_m`` of the point below the vehicle, is held by the displacement
    instead (the check reads the ground under the airframe, not the tracked point). A search
    ``explore_after_s`` without a pick flies at most
    ``explore_speed_m_s`` toward the ground map's exploration target, within
    ``explore_radius_m`` of the engagement point. While a candidate is tracked, the gimbal's
    angle setpoints move it at most ``gimbal_slew_deg_s`` (a servo gimbal jumps to an angle at
    once, and the tracker cannot follow a jump of tens of degrees between two frames)."""

    need_radius_m: float = num(3.0, 0.3, 20.0, "ground disc a candidate must be able to hold (m)")
    max_range_m: float = num(80.0, 5.0, 500.0, "farthest range a candidate is judged at (m)")
    min_depression_deg: float = num(10.0, 0.0, 89.0, "no candidates shallower than this below the horizon")
    exclude_deg: float = num(3.0, 0.0, 45.0, "candidates this near a rejected direction are skipped")
    lost_memory_s: float = num(30.0, 0.0, 600.0, "a candidate lost before the descent is not picked again this long")
    lost_exclude_deg: float = num(5.0, 0.0, 45.0, "... nor anything this near its direction")
    candidate_max_age_s: float = num(0.5, 0.05, 5.0, "an older classifier frame picks no candidate")
    descent_m_s: float = num(-0.8, -3.0, -0.05, "down to the check window (m/s)")
    descent_fast_m_s: float = num(
        -1.5, -3.0, -0.05, "down to the check window while higher than fast_above_m (to max_descent_m_s)"
    )
    fast_above_m: float = num(12.0, 5.5, 200.0, "functional altitude above which the descent is fast (m)")
    check_m_s: float = num(-0.4, -2.0, -0.05, "through the check window (m/s)")
    max_descent_m_s: float = num(
        1.5, 0.1, 5.0, "in this policy's own modes: down at most this (m/s; Table 4 bounds the pad)"
    )
    max_climb_m_s: float = num(2.0, 0.1, 5.0, "in this policy's own modes: up at most this (m/s)")
    altitude_max_age_s: float = num(0.5, 0.02, 5.0, "older functional altitude: hold height")
    verdict_max_age_s: float = num(0.5, 0.02, 5.0, "older geometric verdict: no verdict")
    no_data_timeout_s: float = num(3.0, 0.1, 60.0, "stale altitude or verdict this long in descent/check: reject")
    check_min_frames: int = 10
    reject_climb_m_s: float = num(2.0, 0.1, 3.0, "climb after a rejection (m/s, up; to max_climb_m_s)")
    reject_climb_s: float = num(
        8.0, 0.0, 60.0, "at least this long, and back to the height the candidate was picked at"
    )
    reject_climb_max_s: float = num(90.0, 1.0, 600.0, "at most this long")
    obstacle_m: float = num(
        1.5, 0.2, 10.0, "in the check: anything under the airframe this high above the ground: reject"
    )
    commit_min_safety: float = num(0.75, 0.0, 1.0, "commit needs a site safety above this (and the check's own)")
    reject_radius_m: float = num(5.0, 0.5, 50.0, "ground this near a rejected site is not tried again (m)")
    max_rejections: int = 3
    approach_gain_scale: float = num(
        2.5, 0.1, 10.0, "the marked approach's gains times this for ground (speeds stay clamped)"
    )
    map_min_p_safe: float = num(
        0.5, 0.0, 1.0, "a frame's candidate whose ground the map's fused votes call less safe than this: skipped"
    )
    shift_max_m: float = num(
        4.0, 0.0, 20.0, "a spot the check rejects: move at most this far to ground depth saw level (m; 0: off)"
    )
    max_shifts: int = 3
    lost_hold_m: float = num(
        3.0,
        0.0,
        20.0,
        "the site lost by the tracker in the site descent or check, last seen this near below: held by the "
        "displacement, the check decides (m; 0: reject at once)",
    )
    shift_speed_m_s: float = num(1.0, 0.1, 5.0, "horizontal speed limit while shifting (m/s)")
    shift_arrive_m: float = num(0.3, 0.05, 2.0, "a shift has arrived within this of its target (m)")
    shift_timeout_s: float = num(20.0, 1.0, 120.0, "a shift not arrived within this: the site is rejected")
    explore_after_s: float = num(
        20.0, 0.0, 600.0, "a search this long without a pick flies toward the map's exploration target (s)"
    )
    explore_speed_m_s: float = num(2.0, 0.0, 5.0, "horizontal speed limit while exploring (m/s; 0: never explore)")
    explore_radius_m: float = num(
        60.0, 0.0, 500.0, "explore only within this of the engagement point (m): the area handed over"
    )
    max_time_s: float = num(300.0, 10.0, 3600.0, "give up after this long engaged (s)")
    gimbal_slew_deg_s: float = num(
        40.0, 0.0, 360.0, "while a candidate is tracked: gimbal angle steps at most this fast (deg/s; 0: off)"
    )


@dataclass(frozen=True)
class PolicyConfig:
    """Every gain, threshold, timer and clamp of the marked-pad policy (and ``unmarked``: the
    unmarked-ground landing's)."""

    control_rate_hz: float = num(20.0, 1.0, 200.0)
    search: SearchConfig = field(default_factory=SearchConfig)
    aim: AimConfig = field(default_factory=AimConfig)
    approach: ApproachConfig = field(default_factory=ApproachConfig)
    align: AlignConfig = field(default_factory=AlignConfig)
    descent: DescentConfig = field(default_factory=DescentConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    zoom: ZoomConfig = field(default_factory=ZoomConfig)
    clamps: ClampConfig = field(default_factory=ClampConfig)
    unmarked: UnmarkedConfig = field(default_factory=UnmarkedConfig)
    pose: PoseBaselineConfig = field(default_factory=PoseBaselineConfig)


@dataclass(frozen=True)
class DetectorConfig:
    search_decimate: tuple[float, ...] = (1.0, 2.0)
    min_white_black_diff: int = 25
    threads: int = 1
    max_hamming: int = 1
    min_decision_margin: float = num(20.0, 0.0, 255.0)
    roi_scale: float = num(3.0, 1.5, 20.0, "track in a window this many marker sizes around the last hit")
    track_px: float = num(100.0, 30.0, 400.0, "tracking window rescaled so the largest marker spans this")
    track_min_half_px: float = num(64.0, 16.0, 2000.0, "tracking window: at least this half-width (full-res px)")
    search_tile_overlap_px: float = num(96.0, 0.0, 1000.0, "whole-frame search tiles overlap by this (full-res px)")
    track_timeout_s: float = num(1.0, 0.05, 10.0, "a track older than this is forgotten: search the whole frame")
    ir_equalize: bool = True
    # the pose-based baseline only (touchdownd.policy.pose): how a WhyCode marker's two pose
    # solutions are told apart (touchdownd.perception.whycode.choose); AprilTags use IPPE's
    whycode_choice: str = "orig"

    WHYCODE_CHOICES: typing.ClassVar[tuple[str, ...]] = ("orig", "ellipse")


@dataclass(frozen=True)
class SafetyConfig:
    """Engagement limits (see ``touchdownd.daemon.supervisor``). m, s, percent."""

    telemetry_timeout_s: float = num(1.0, 0.1, 10.0, "older telemetry is no telemetry: hold")
    camera_timeout_s: float = num(2.0, 0.1, 30.0, "no frames this long: camera lost, hold")
    gimbal_timeout_s: float = num(1.0, 0.1, 10.0, "older gimbal attitude: observations are not made")
    engage_timeout_s: float = num(5.0, 0.5, 60.0, "the hand-over mode must show within this")
    hold_s: float = num(2.0, 0.0, 30.0, "zero-velocity hold before the fallback mode")
    max_distance_m: float = num(200.0, 1.0, 5000.0, "horizontal distance from the engage point")
    min_altitude_m: float = num(-1.0, -1000.0, 1000.0, "above home; not applied after commit")
    max_altitude_m: float = num(150.0, 1.0, 10000.0)
    max_duration_s: float = num(900.0, 10.0, 7200.0)
    min_battery_pct: float = num(20.0, 0.0, 100.0)
    handover_mode: str = "GUIDED"  # PX4: OFFBOARD
    land_mode: str = "LAND"
    fallback_mode: str = "LOITER"  # LOITER (hold position), RTL, LAND, or "" (stay, stopped)
    worker_timeout_s: float = num(2.0, 0.1, 30.0, "a detection taking longer: the worker is wedged, restart it")
    mode_retry_s: float = num(0.5, 0.1, 5.0, "a mode change (or LAND) not yet seen in the heartbeat is sent again")
    mode_confirm_s: float = num(3.0, 0.5, 30.0, "a mode change not seen within this has failed (reported)")
    max_tick_gap_s: float = num(1.0, 0.2, 10.0, "control ticks further apart (the daemon starved): hold")
    # the flight modes an engage (any source: MAVLink, the status socket, the RC switch) is taken
    # from; empty: any mode. Required with daemon.engage.rc_channel (touchdownd.daemon.rc_engage)
    engage_modes: tuple[str, ...] = ()


@dataclass(frozen=True)
class CameraSourceConfig:
    """Where frames come from: ``source`` is a V4L2 device (/dev/video0 or 0),
    an OpenCV/FFmpeg URL or file, or a GStreamer pipeline (contains '!');
    ``model`` names the camera model in ``cameras``.

    ``latency_s`` (s): capture -> arrival at the daemon; a frame's time is its
    arrival minus this. Null: V4L2 buffer timestamps where the driver gives
    plausible ones, else a default per source kind
    (``touchdownd.daemon.camera.DEFAULT_LATENCY_S``), to be measured per
    camera. ``latency_jitter_s`` (s): how far off that capture time may be
    (either way); a detection whose frame may straddle a gimbal or heading
    move within it is not used (``touchdownd.observe.straddle``).
    """

    source: str = "/dev/video0"
    model: str = "generic-1080p"
    zoom_control: bool = False  # MAV_CMD_SET_CAMERA_ZOOM; false: the policy runs at fixed_zoom
    zoom_component: int = 1  # who takes the zoom command: 1 = the autopilot's own camera driver, 100 = a MAVLink camera
    fixed_zoom: float = num(1.0, 1.0, 200.0)
    retry_s: float = num(2.0, 0.1, 60.0, "reopen a missing or dead camera this often")
    latency_s: float | None = num(
        None, 0.0, 2.0, "capture -> arrival (s); null: the default for the source kind (daemon.camera)"
    )
    latency_jitter_s: float | None = num(
        None, 0.0, 1.0, "uncertainty of the capture time (s, +-); null: max(latency / 2, one frame period)"
    )


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 message signing of the autopilot link (``docs/signing.md``).

    ``key_file`` "" = signing off. The file holds 64 hex digits or
    ``passphrase:...`` (key = SHA-256 of it, as MAVProxy's ``signing setup``),
    readable by the daemon only; ``$VARS`` are expanded (systemd:
    ``${CREDENTIALS_DIRECTORY}/signing.key`` with ``LoadCredential=``).
    ``link_id``: the id our signatures carry (0..255). ``timestamp_file``: where
    the signing timestamp persists across restarts ("" = wall clock only).
    ``allow_unsigned``: message names accepted unsigned (e.g. RADIO_STATUS
    from a SiK radio). ``require_signed`` false accepts unsigned frames (bench
    only: a forged heartbeat or command is then obeyed again).
    """

    key_file: str = ""
    link_id: int = 0
    timestamp_file: str = ""
    allow_unsigned: tuple[str, ...] = ()
    require_signed: bool = True


@dataclass(frozen=True)
class RecorderConfig:
    dir: str = "/var/lib/touchdownd/flights"
    keep: int = 50  # newest engagements kept


@dataclass(frozen=True)
class ClassifierConfig:
    """The terrain classifier worker (``touchdownd.perception.classifier``), off unless ``enabled``.

    ``model`` "" = the model shipped in the package (``touchdownd/models``);
    ``edgetpu`` tries a Coral Edge TPU and runs on the CPU, saying so once,
    when it cannot load; ``threads``: the CPU interpreter's; ``max_rate_hz``:
    frames per second it takes at most (the newest frame whenever it is
    free, never a queue).
    """

    enabled: bool = False
    model: str = ""
    edgetpu: bool = False
    threads: int = 1
    max_rate_hz: float = num(5.0, 0.1, 60.0, "frames per second the classifier takes at most")


@dataclass(frozen=True)
class GeometricSourceConfig:
    """The stereo geometric-check worker in the daemon (``touchdownd.daemon.geometric``), off unless
    ``enabled``; it reports (status socket ``geometric``, flight-log ``geometric_estimate``), and the
    unmarked-ground landing reads its functional altitude and verdicts (it needs it enabled).

    ``stereo_camera`` names one in ``stereo_cameras``; its ``attitude`` must be ``vehicle`` (gravity
    from the autopilot's attitude at each frame's capture time: no daemon source delivers a
    camera IMU yet). ``source``: a camera source as ``daemon.camera.source`` (device, URL, file or
    GStreamer pipeline) delivering both rectified images in one frame: side by side (first imager
    left) for a horizontal pair, stacked (first imager on top) for a vertical one, each the
    imager's ``resolution``. ``latency_s``: capture -> arrival (s; null: the source kind's
    default). ``max_rate_hz``: pairs per second the worker takes at most (the newest pair
    whenever it is free). ``attitude_max_age_s``: a pair whose capture time lies further than
    this past the newest attitude is not checked (stale attitude is no attitude).
    """

    enabled: bool = False
    stereo_camera: str = "m350-down"
    source: str = ""
    latency_s: float | None = num(None, 0.0, 2.0, "capture -> arrival (s); null: the source kind's default")
    retry_s: float = num(2.0, 0.1, 60.0, "reopen a missing or dead stereo source this often")
    max_rate_hz: float = num(15.0, 0.5, 60.0, "stereo pairs per second the check takes at most")
    attitude_max_age_s: float = num(0.25, 0.01, 2.0, "older attitude than this at a pair's capture: not checked")


@dataclass(frozen=True)
class RcBandsConfig:
    """The RC switch's positions as PWM bands ([low, high] µs, inclusive; they must not overlap):
    a value in none of them is no position (the switch is moving, or the channel is not a switch).
    ``idle`` is the switch's off position (not ``off``: YAML reads an unquoted off as false)."""

    idle: tuple[int, int] = span((800, 1300), 800, 2200, "the switch's off position: nothing (µs)")
    land: tuple[int, int] = span((1400, 1600), 800, 2200, "engage (only right after idle) (µs)")
    abort: tuple[int, int] = span((1700, 2200), 800, 2200, "abort: the ground station's abort path (µs)")


@dataclass(frozen=True)
class EngageConfig:
    """Engaging without a ground station: an RC switch (``touchdownd.daemon.rc_engage``).

    ``rc_channel`` 0 = off; 1..18: the RC channel (RC_CHANNELS.chanN_raw from the autopilot)
    whose switch engages (idle -> land, edge-triggered) and aborts. A position counts once its
    band has held for ``rc_hold_messages`` consecutive RC_CHANNELS and ``rc_hold_s``; RC data
    older than ``rc_stale_s`` (or the autopilot reporting its receiver unhealthy) is no data,
    and the switch must pass through idle again. ``rc_pad``: what "land" lands on, as NAV_LAND
    param3 (0 the configured pad, N daemon.pads[N-1], -1 unmarked ground). ``rc_rate_hz``: the
    RC_CHANNELS rate asked of the autopilot.
    """

    rc_channel: int = num(0, 0, 18, "0 = off; the RC channel of the engage switch")
    rc_bands: RcBandsConfig = field(default_factory=RcBandsConfig)
    rc_hold_s: float = num(0.3, 0.05, 5.0, "a switch position counts after holding this long (s)")
    rc_hold_messages: int = num(3, 1, 50, "... and for this many consecutive RC_CHANNELS")
    rc_stale_s: float = num(0.5, 0.1, 5.0, "older RC data is no data: the switch must pass through idle (s)")
    rc_rate_hz: float = num(10.0, 2.0, 50.0, "RC_CHANNELS rate asked of the autopilot (Hz)")
    rc_pad: int = num(0, -1, 255, "what 'land' lands on, as NAV_LAND param3 (-1: unmarked ground)")


@dataclass(frozen=True)
class DaemonConfig:
    """``touchdownd run``: the vehicle link, commands, socket, recorder, safety."""

    # "mavlink": ArduPilot/PX4 through MAVSDK; "psdk": a DJI aircraft through the PSDK bridge
    # (psdk/PROTOCOL.md), whose connection is psdk:///PATH/TO/BRIDGE.sock
    vehicle: str = "mavlink"
    # loopback only: mavlink-router on this machine sends to 127.0.0.1:14540 (0.0.0.0 listened on every interface)
    connection: str = "udpin://127.0.0.1:14540"
    connect_timeout_s: float = num(30.0, 1.0, 600.0)
    component_id: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER: commands must be addressed here (broadcasts: ignored)
    allowed_systems: tuple[int, ...] = (255,)  # ground-station system ids whose commands are obeyed
    gimbal_protocol: str = "v2"  # v2 (GIMBAL_MANAGER_SET_PITCHYAW) or mount (DO_MOUNT_CONTROL)
    pads: tuple[str, ...] = ()  # NAV_LAND param3 = N picks pads[N-1]; 0 or empty list: the top-level pad
    status_socket: str = "/run/touchdownd/status.sock"
    socket_group: str = ""  # group owning the socket (mode 0660); "" = the daemon's own
    camera: CameraSourceConfig = field(default_factory=CameraSourceConfig)
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    signing: SigningConfig = field(default_factory=SigningConfig)
    classifier: ClassifierConfig = field(default_factory=ClassifierConfig)
    geometric: GeometricSourceConfig = field(default_factory=GeometricSourceConfig)
    engage: EngageConfig = field(default_factory=EngageConfig)
    # who finishes the landing after the policy's commit: "touchdownd" asks for the
    # autopilot's LAND (a blind vertical descent); "precland" streams LANDING_TARGET
    # (from the alignment over the pad on) for the autopilot's precision landing:
    # ArduPilot's LAND with PLND_ENABLED 1, PLND_TYPE 1; PX4's PRECLAND with
    # landing_target_estimator running (LTEST_SENS_ROT 2); both need a downward rangefinder
    commit: str = "touchdownd"

    COMMITS: typing.ClassVar[tuple[str, ...]] = ("touchdownd", "precland")
    VEHICLES: typing.ClassVar[tuple[str, ...]] = ("mavlink", "psdk")


@dataclass(frozen=True)
class GeometricConfig:
    """The geometric site check (SPEC.md §4.1; ``touchdownd.perception.geometric``): metres, shares.

    ``tolerance_m``: the flood fill's height tolerance around the seed (10 cm: what the source's
    Matrice 350 landed on safely). ``rule`` ``source``: every pixel of the ``footprint_radius_m``
    circle must lie in the flood mask (the source's 1 m); ``two-radii`` (the G4S fix the source
    proposed): ground that drops away is tolerated outside ``contact_radius_m`` (the skids'),
    ground that rises above the seed must stay outside ``propeller_radius_m``. ``circle_share``:
    the share of the circle that must be in the mask (90 %); ``protrusion_share_max``: the share of
    the propeller disc that may rise above it (noise). ``eval_altitude_m``: the descent window the
    site verdict counts frames in (3.5-5.5 m functional altitude); ``site_safe_fraction``: safe when
    more of its frames were. ``central_share``: the side of the central region (share of the
    image's) whose mean height is the functional altitude. ``mask_history`` frames of the mask and
    ``circle_alpha`` (EMA weight of the newest circle position) filter over time; the circle may
    sit at most ``max_shift_m`` (on the ground) from the image centre. The default is 0: the check
    judges the spot straight below, where the landing (``policy.unmarked``) sets down; a shifted
    circle vouches for ground the vehicle does not land on (in the closed loop over a rock field
    the check passed a spot 0.5 m off while the vehicle set down beside rocks). Only a landing
    that flies to the circle may let it move. Before the flood
    fill the drop map is averaged over a square ``depth_filter_m`` on the ground (NaN-aware; the
    matcher's disparities lock to whole pixels in patches, ±0.5 px is ±20 cm at 4.5 m on a D455)
    and over the last ``depth_history`` frames (a descent's uniform change of drop does not
    matter: the fill compares with the seed).

    Defaults are a DJI Matrice 350 RTK's: landing-gear skids about 0.35 m from the centre, plus
    0.2 m for where the vehicle really touches down (the marked-pad landings' error is 0.19 m
    mean in the source) makes the contact radius 0.55 m, so a drop-off is never closer than that;
    21-inch propellers on a 0.895 m wheelbase reach about 0.72 m (0.4475 + 0.267), and the same
    0.2 m for where the vehicle really touches down, plus a little for the matcher's noise at the
    disc's edge, makes the propeller disc 1.0 m (it was 0.8 m until the closed loop set a vehicle
    down 2 m from a hedge whose foot, 0.1 m high, reached 0.8 m from the touchdown: the check had
    looked at a disc that ended just short of it); measure yours.
    """

    tolerance_m: float = num(0.10, 0.01, 1.0)
    rule: str = "two-radii"
    footprint_radius_m: float = num(1.0, 0.1, 10.0)
    contact_radius_m: float = num(0.55, 0.05, 10.0)
    propeller_radius_m: float = num(1.0, 0.1, 10.0)
    circle_share: float = num(0.9, 0.5, 1.0)
    protrusion_share_max: float = num(0.01, 0.0, 0.5)
    eval_altitude_m: tuple[float, float] = span((3.5, 5.5), 0.5, 50.0, "low, high (m)")
    site_safe_fraction: float = num(0.5, 0.0, 1.0)
    central_share: float = num(0.2, 0.02, 1.0)
    mask_history: int = num(3, 1, 30)
    circle_alpha: float = num(0.5, 0.05, 1.0)
    spatial_filter_px: int = num(5, 1, 31)
    depth_filter_m: float = num(0.15, 0.0, 2.0)
    max_shift_m: float = num(0.0, 0.0, 10.0, "how far the circle may move from the spot below (m)")
    depth_history: int = num(3, 1, 30)

    RULES: typing.ClassVar[tuple[str, ...]] = ("source", "two-radii")


@dataclass(frozen=True)
class Config:
    """The whole configuration: cameras, rigs, pads, policy, detector."""

    cameras: dict[str, CameraModel]
    rigs: dict[str, CameraRig]
    pads: dict[str, PadSpec]
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    daemon: DaemonConfig = field(default_factory=DaemonConfig)
    stereo_cameras: dict[str, StereoCameraModel] = field(default_factory=dict)
    geometric: GeometricConfig = field(default_factory=GeometricConfig)
    rig: str = "h20t"
    pad: str = "visual-concentric"

    @property
    def camera_rig(self) -> CameraRig:
        return self.rigs[self.rig]

    @property
    def landing_pad(self) -> PadSpec:
        return self.pads[self.pad]


# ---------------------------------------------------------------- loading
def _describe(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    return getattr(tp, "__name__", str(tp))


def _outside(value: float, meta: dict[str, Any] | None) -> str:
    """``"[lo, hi]"`` if ``value`` lies outside the field's bounds (``touchdownd.schema``), else ``""``."""
    lo, hi = (meta or {}).get("lo"), (meta or {}).get("hi")
    return f"[{lo}, {hi}]" if (lo is not None and value < lo) or (hi is not None and value > hi) else ""


def _convert(value: Any, tp: Any, path: str, meta: dict[str, Any] | None = None) -> Any:
    """``value`` as schema type ``tp``; ``meta`` bounds a number, or each number of a tuple."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, path)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ConfigError(f"{path} = {value!r}: expected a finite number")
        value = float(value)
        if within := _outside(value, meta):
            raise ConfigError(f"{path} = {value!r}: expected a number in {within}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path} = {value!r}: expected an integer")
        if within := _outside(value, meta):
            raise ConfigError(f"{path} = {value!r}: expected an integer in {within}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path} = {value!r}: expected true or false")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path} = {value!r}: expected a string")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{path} = {value!r}: expected a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{path}[{i}]", meta) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{path} = {value!r}: expected a list of {len(args)} items")
        out = tuple(_convert(v, a, f"{path}[{i}]", meta) for i, (v, a) in enumerate(zip(value, args, strict=True)))
        ordered = (meta or {}).get("ordered", True)
        if ordered and len(args) == 2 and all(a is float for a in args) and out[0] > out[1]:
            raise ConfigError(f"{path} = {value!r}: expected [low, high] with low <= high")
        return out
    if origin is dict:
        _, vt = typing.get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(f"{path} = {value!r}: expected a mapping of name: {_describe(vt)}")
        out_d = {}
        for k, v in value.items():
            if not isinstance(v, dict):
                raise ConfigError(f"{path}.{k} = {v!r}: expected a mapping")
            out_d[str(k)] = _convert({"name": str(k), **v}, vt, f"{path}.{k}")
        return out_d
    if isinstance(tp, types.UnionType):
        args = typing.get_args(tp)
        if len(args) == 2 and type(None) in args:  # ``X | None``: null (or absent) means "not set"
            if value is None:
                return None
            return _convert(value, next(a for a in args if a is not type(None)), path, meta)
        raise ConfigError(f"{path}: unsupported schema type {tp}")
    raise ConfigError(f"{path}: unsupported schema type {tp}")


def _build(cls: Any, data: Any, path: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{path or '<top>'} = {data!r}: expected a mapping")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f"{path}." if path else ""
        raise ConfigError(
            f"{where}{unknown[0]} = {data[unknown[0]]!r}: unknown key; expected one of {', '.join(fields)}"
        )
    kwargs = {}
    for name, f in fields.items():
        key = f"{path}.{name}" if path else name
        if name in data:
            kwargs[name] = _convert(data[name], hints[name], key, dict(f.metadata) or None)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{key}: missing; expected {_describe(hints[name])}")
    return cls(**kwargs)


_MODE_NAME = re.compile(r"[A-Z0-9_]+")


def _validate(cfg: Config) -> None:
    from touchdownd.perception.tags import FAMILIES, family_info
    from touchdownd.perception.whycode import FAMILIES as WHYCODE
    from touchdownd.perception.whycode import id_count

    for name, cam in cfg.cameras.items():
        p = f"cameras.{name}"
        if cam.kind not in CameraModel.KINDS:
            raise ConfigError(f"{p}.kind = {cam.kind!r}: expected one of {', '.join(CameraModel.KINDS)}")
        if cam.zoom_max < cam.zoom_min:
            raise ConfigError(f"{p}.zoom_max = {cam.zoom_max}: expected >= zoom_min ({cam.zoom_min})")
        if cam.kind == "ir" and cam.zoom_max != 1.0:
            raise ConfigError(f"{p}.zoom_max = {cam.zoom_max}: an IR camera has no zoom (expected 1)")
    for name, st in cfg.stereo_cameras.items():
        p = f"stereo_cameras.{name}"
        if st.imager not in cfg.cameras or cfg.cameras[st.imager].kind != "depth":
            depth = [n for n, c in cfg.cameras.items() if c.kind == "depth"]
            raise ConfigError(
                f"{p}.imager = {st.imager!r}: expected a camera of kind depth ({', '.join(depth) or 'none'})"
            )
        if st.arrangement not in StereoCameraModel.ARRANGEMENTS:
            raise ConfigError(
                f"{p}.arrangement = {st.arrangement!r}: expected one of {', '.join(StereoCameraModel.ARRANGEMENTS)}"
            )
        if st.attitude not in StereoCameraModel.ATTITUDES:
            raise ConfigError(
                f"{p}.attitude = {st.attitude!r}: expected one of {', '.join(StereoCameraModel.ATTITUDES)}"
            )
        if not st.depth_range_m[0] < st.depth_range_m[1]:
            raise ConfigError(f"{p}.depth_range_m = {list(st.depth_range_m)}: expected near < far")
    g = cfg.geometric
    if g.contact_radius_m > g.propeller_radius_m:
        raise ConfigError(
            f"geometric.contact_radius_m = {g.contact_radius_m}:"
            f" expected <= propeller_radius_m ({g.propeller_radius_m})"
        )
    if cfg.detector.whycode_choice not in DetectorConfig.WHYCODE_CHOICES:
        raise ConfigError(
            f"detector.whycode_choice = {cfg.detector.whycode_choice!r}: expected one of "
            f"{', '.join(DetectorConfig.WHYCODE_CHOICES)}"
        )
    if g.rule not in GeometricConfig.RULES:
        raise ConfigError(f"geometric.rule = {g.rule!r}: expected one of {', '.join(GeometricConfig.RULES)}")
    for name, rig in cfg.rigs.items():
        for i, c in enumerate(rig.cameras):
            if c not in cfg.cameras:
                raise ConfigError(f"rigs.{name}.cameras[{i}] = {c!r}: no such camera in cameras")
        for role in ("wide", "zoom", "ir"):
            c = getattr(rig, role)
            if c and c not in rig.cameras:
                raise ConfigError(f"rigs.{name}.{role} = {c!r}: expected one of the rig's cameras")
        if not rig.cameras:
            raise ConfigError(f"rigs.{name}.cameras = []: expected at least one camera")
    for name, pad in cfg.pads.items():
        if not pad.markers:
            raise ConfigError(f"pads.{name}.markers = []: expected at least one marker")
        for i, m in enumerate(pad.markers):
            p = f"pads.{name}.markers[{i}]"
            if m.family in WHYCODE:
                n = id_count(WHYCODE[m.family])
                if not 1 <= m.id <= n:
                    raise ConfigError(f"{p}.id = {m.id}: expected 1..{n} for {m.family}")
            elif m.family not in FAMILIES:
                raise ConfigError(f"{p}.family = {m.family!r}: expected one of {', '.join((*FAMILIES, *WHYCODE))}")
            else:
                n = int(family_info(m.family)["ncodes"])
                if not 0 <= m.id < n:
                    raise ConfigError(f"{p}.id = {m.id}: expected 0..{n - 1} for {m.family}")
            if m.spectrum not in MarkerSpec.SPECTRA:
                raise ConfigError(f"{p}.spectrum = {m.spectrum!r}: expected visual or ir")
        seen: set[tuple[str, int]] = set()
        for m in pad.markers:
            if (m.family, m.id) in seen:
                raise ConfigError(f"pads.{name}.markers: {m.family} id {m.id} appears twice")
            seen.add((m.family, m.id))
    d = cfg.detector
    if not d.search_decimate or any(not 1.0 <= x <= 4.0 for x in d.search_decimate):
        raise ConfigError(f"detector.search_decimate = {list(d.search_decimate)}: expected a list of numbers in [1, 4]")
    if not 1 <= d.threads <= 8:
        raise ConfigError(f"detector.threads = {d.threads}: expected 1..8")
    if not 1 <= d.min_white_black_diff <= 128:
        raise ConfigError(f"detector.min_white_black_diff = {d.min_white_black_diff}: expected 1..128 (DN)")
    if not 0 <= d.max_hamming <= 3:
        raise ConfigError(f"detector.max_hamming = {d.max_hamming}: expected 0..3")
    if cfg.rig not in cfg.rigs:
        raise ConfigError(f"rig = {cfg.rig!r}: expected one of {', '.join(cfg.rigs)}")
    if cfg.pad not in cfg.pads:
        raise ConfigError(f"pad = {cfg.pad!r}: unknown pad; expected one of {', '.join(cfg.pads)}")
    dm = cfg.daemon
    if not 1 <= dm.component_id <= 255:
        raise ConfigError(f"daemon.component_id = {dm.component_id}: expected 1..255 (default 191)")
    for i, sysid in enumerate(dm.allowed_systems):
        if not 1 <= sysid <= 255:
            raise ConfigError(f"daemon.allowed_systems[{i}] = {sysid}: expected a system id 1..255")
    if dm.gimbal_protocol not in ("v2", "mount"):
        raise ConfigError(f"daemon.gimbal_protocol = {dm.gimbal_protocol!r}: expected v2 or mount")
    if dm.commit not in DaemonConfig.COMMITS:
        raise ConfigError(f"daemon.commit = {dm.commit!r}: expected one of {', '.join(DaemonConfig.COMMITS)}")
    if dm.vehicle not in DaemonConfig.VEHICLES:
        raise ConfigError(f"daemon.vehicle = {dm.vehicle!r}: expected one of {', '.join(DaemonConfig.VEHICLES)}")
    if (dm.vehicle == "psdk") != dm.connection.startswith("psdk://"):
        raise ConfigError(
            f"daemon.connection = {dm.connection!r} with daemon.vehicle = {dm.vehicle!r}: a DJI aircraft is reached "
            "at psdk:///PATH/TO/BRIDGE.sock, and only with daemon.vehicle: psdk"
        )
    if dm.vehicle == "psdk" and dm.commit == "precland":
        raise ConfigError("daemon.commit = 'precland' with daemon.vehicle = 'psdk': DJI has no precision-landing input")
    for i, name in enumerate(dm.pads):
        if name not in cfg.pads:
            raise ConfigError(f"daemon.pads[{i}] = {name!r}: unknown pad; expected one of {', '.join(cfg.pads)}")
    if dm.camera.model not in cfg.cameras:
        raise ConfigError(
            f"daemon.camera.model = {dm.camera.model!r}: unknown camera; expected one of {', '.join(cfg.cameras)}"
        )
    if not dm.camera.zoom_control and dm.camera.fixed_zoom > cfg.policy.descent.commit_max_zoom:
        raise ConfigError(
            f"daemon.camera.fixed_zoom = {dm.camera.fixed_zoom}: a fixed zoom above policy.descent.commit_max_zoom "
            f"({cfg.policy.descent.commit_max_zoom}) can never commit; expected <= it, or zoom_control: true"
        )
    if not 1 <= dm.camera.zoom_component <= 255:
        raise ConfigError(f"daemon.camera.zoom_component = {dm.camera.zoom_component}: expected 1..255")
    if not 1 <= dm.classifier.threads <= 8:
        raise ConfigError(f"daemon.classifier.threads = {dm.classifier.threads}: expected 1..8")
    if dm.classifier.model and not Path(dm.classifier.model).is_file():
        raise ConfigError(f"daemon.classifier.model = {dm.classifier.model!r}: no such file")
    gs = dm.geometric
    if gs.enabled:
        if gs.stereo_camera not in cfg.stereo_cameras:
            raise ConfigError(
                f"daemon.geometric.stereo_camera = {gs.stereo_camera!r}: unknown stereo camera; "
                f"expected one of {', '.join(cfg.stereo_cameras)}"
            )
        if cfg.stereo_cameras[gs.stereo_camera].attitude != "vehicle":
            raise ConfigError(
                f"daemon.geometric.stereo_camera = {gs.stereo_camera!r}: its attitude is "
                f"{cfg.stereo_cameras[gs.stereo_camera].attitude!r}, but the daemon has no camera-IMU source "
                "yet; expected a stereo camera with attitude: vehicle (fixed to the frame)"
            )
        if not gs.source:
            raise ConfigError(
                "daemon.geometric.source = '': expected the stereo pair's camera source (device, URL, file or pipeline)"
            )
    if dm.recorder.keep < 1:
        raise ConfigError(f"daemon.recorder.keep = {dm.recorder.keep}: expected at least 1")
    sg = dm.signing
    if not 0 <= sg.link_id <= 255:
        raise ConfigError(f"daemon.signing.link_id = {sg.link_id}: expected 0..255")
    for i, name in enumerate(sg.allow_unsigned):
        if not name or not name.replace("_", "").isalnum() or name != name.upper():
            raise ConfigError(f"daemon.signing.allow_unsigned[{i}] = {name!r}: expected a MAVLink message name")
    # syntax only: which names exist depends on the autopilot, known once it is connected (the vehicle checks)
    for key in ("handover_mode", "land_mode", "fallback_mode"):
        mode = getattr(dm.safety, key)
        if not _MODE_NAME.fullmatch(mode) and not (key == "fallback_mode" and mode == ""):
            empty = ', or "" to stay stopped' if key == "fallback_mode" else ""
            raise ConfigError(
                f"daemon.safety.{key} = {mode!r}: expected a flight mode name of A-Z, 0-9 and _ "
                f"(e.g. GUIDED, OFFBOARD, LOITER){empty}"
            )
    _check_pairs(cfg)
    _check_engage(cfg)
    z = cfg.policy.zoom
    if not z.min_pixel_size < z.target_pixel_size < z.max_pixel_size:
        raise ConfigError(
            f"policy.zoom.target_pixel_size = {z.target_pixel_size}: expected between "
            f"min_pixel_size ({z.min_pixel_size}) and max_pixel_size ({z.max_pixel_size})"
        )
    if z.look_down_fill > z.look_down_fill_max:
        raise ConfigError(
            f"policy.zoom.look_down_fill = {z.look_down_fill}: expected <= look_down_fill_max ({z.look_down_fill_max})"
        )


def _ordered(key: str, value: float, relation: str, other_key: str, other: float, why: str) -> None:
    """Raise naming both keys unless ``value relation other`` (``<``, ``<=`` or ``>=``)."""
    ok = {"<": value < other, "<=": value <= other, ">=": value >= other}[relation]
    if not ok:
        words = {"<": "below", "<=": "<=", ">=": ">="}[relation]
        raise ConfigError(f"{key} = {value}: expected {words} {other_key} ({other}); otherwise {why}")


def _check_pairs(cfg: Config) -> None:
    """Fields that only make sense together: low/high pairs, and zero inside the command clamps."""
    p, sf = cfg.policy, cfg.daemon.safety
    _ordered(
        "daemon.safety.min_altitude_m",
        sf.min_altitude_m,
        "<",
        "daemon.safety.max_altitude_m",
        sf.max_altitude_m,
        "no altitude is allowed and every engagement is refused",
    )
    _ordered(
        "policy.search.tilt_min_deg",
        p.search.tilt_min_deg,
        "<=",
        "policy.search.tilt_max_deg",
        p.search.tilt_max_deg,
        "the sweep's tilt range is empty",
    )
    _ordered(
        "policy.recovery.detection_hold_s",
        p.recovery.detection_hold_s,
        "<=",
        "policy.recovery.detection_lost_s",
        p.recovery.detection_lost_s,
        "a detection of a pad already lost still steers",
    )
    lat = cfg.daemon.camera.latency_s
    if lat is not None:
        _ordered(
            "daemon.camera.latency_s",
            lat,
            "<",
            "policy.recovery.detection_hold_s",
            p.recovery.detection_hold_s,
            "every detection is older than the hold when it arrives: nothing would ever steer the vehicle",
        )
    _ordered(  # descent starts below horizontal_aligned_deg and stops above realign_deg: hysteresis
        "policy.descent.realign_deg",
        p.descent.realign_deg,
        ">=",
        "policy.align.horizontal_aligned_deg",
        p.align.horizontal_aligned_deg,
        "the descent starts and stops on alternate ticks",
    )
    c = p.clamps
    for key in ("forward_m_s", "right_m_s", "up_m_s", "yaw_rate_deg_s"):
        low, high = getattr(c, key)
        if not low <= 0.0 <= high:
            raise ConfigError(
                f"policy.clamps.{key} = [{low}, {high}]: expected low <= 0 <= high "
                "(a zero command, the hold, must pass the clamp unchanged)"
            )


def _check_engage(cfg: Config) -> None:
    """``daemon.safety.engage_modes`` and ``daemon.engage`` (the RC switch): names, bands, what it needs."""
    dm = cfg.daemon
    for i, mode in enumerate(dm.safety.engage_modes):
        if not _MODE_NAME.fullmatch(mode):
            raise ConfigError(
                f"daemon.safety.engage_modes[{i}] = {mode!r}: expected a flight mode name of A-Z, 0-9 and _ "
                "(e.g. LOITER, POSHOLD, ALT_HOLD; PX4: POSCTL)"
            )
    en = dm.engage
    bands = sorted(
        ((name, getattr(en.rc_bands, name)) for name in ("idle", "land", "abort")), key=lambda b: (b[1][0], b[1][1])
    )
    for name, (lo, hi) in bands:
        if lo >= hi:
            raise ConfigError(f"daemon.engage.rc_bands.{name} = [{lo}, {hi}]: expected [low, high], low < high (µs)")
    for (a, (_, a_hi)), (b, (b_lo, _)) in zip(bands, bands[1:], strict=False):
        if b_lo <= a_hi:
            raise ConfigError(
                f"daemon.engage.rc_bands.{b} = {list(getattr(en.rc_bands, b))} overlaps "
                f"daemon.engage.rc_bands.{a} = {list(getattr(en.rc_bands, a))}: expected bands that do not overlap "
                "(one PWM value must mean one switch position)"
            )
    if not en.rc_channel:
        return
    if dm.vehicle != "mavlink":
        raise ConfigError(
            f"daemon.engage.rc_channel = {en.rc_channel} with daemon.vehicle = {dm.vehicle!r}: the RC switch is read "
            "from the autopilot's RC_CHANNELS (MAVLink only); expected 0"
        )
    if not dm.safety.engage_modes:
        raise ConfigError(
            f"daemon.engage.rc_channel = {en.rc_channel} with daemon.safety.engage_modes = []: a switch engages from "
            "any mode unless told which; expected the modes it may engage from (e.g. [LOITER, POSHOLD])"
        )
    if en.rc_pad == -1 and not (dm.classifier.enabled and dm.geometric.enabled):
        raise ConfigError(
            "daemon.engage.rc_pad = -1 (unmarked ground): needs daemon.classifier.enabled and "
            "daemon.geometric.enabled; expected 0 or a pad number"
        )
    if en.rc_pad > len(dm.pads):
        raise ConfigError(
            f"daemon.engage.rc_pad = {en.rc_pad}: expected 0 (the configured pad), -1 or 1..{len(dm.pads)} "
            "(daemon.pads)"
        )


def _node_paths(root: yaml.Node) -> dict[int, str]:
    """Key-path prefix (``policy.clamps.``, ``pads.x.markers[0].``) of every node, by ``id``."""
    paths: dict[int, str] = {}
    todo: list[tuple[yaml.Node, str]] = [(root, "")]
    while todo:
        node, prefix = todo.pop()
        if id(node) in paths:  # an alias: named where it was first reached
            continue
        paths[id(node)] = prefix
        if isinstance(node, yaml.MappingNode):
            todo.extend((v, f"{prefix}{k.value}.") for k, v in node.value if isinstance(k, yaml.ScalarNode))
        elif isinstance(node, yaml.SequenceNode):
            todo.extend((v, f"{prefix.rstrip('.')}[{i}].") for i, v in enumerate(node.value))
    return paths


class _StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` whose mappings reject a key given twice.

    Plain YAML keeps the last value silently: a second ``daemon:`` block
    replaced the first, and with it ``allowed_systems``. Keys brought in by a
    merge key (``<<: *anchor``) may be overridden, as YAML means them to be;
    so may keys of an included file (``include:`` merges files on purpose).
    """

    _MERGE_TAG = "tag:yaml.org,2002:merge"

    def construct_document(self, node: yaml.Node) -> Any:
        self._paths = _node_paths(node)
        return super().construct_document(node)

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        if isinstance(node, yaml.MappingNode):
            prefix = getattr(self, "_paths", {}).get(id(node), "")
            first_line: dict[Any, int] = {}
            for key_node, _ in node.value:
                if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == self._MERGE_TAG:
                    continue
                key = self.construct_object(key_node)
                line = key_node.start_mark.line + 1
                if key in first_line:
                    raise ConfigError(
                        f"{prefix}{key}: duplicate key at line {line} (first at line {first_line[key]}); "
                        "expected each key once per mapping (the second would silently replace the first)"
                    )
                first_line[key] = line
        return super().construct_mapping(node, deep)


def _yaml_problem(e: yaml.YAMLError) -> str:
    """A YAML error on one line: where (line, column) and what (PyYAML's own text spans lines)."""
    if isinstance(e, yaml.MarkedYAMLError) and e.problem_mark is not None:
        m = e.problem_mark
        what = e.problem or "error"
        if e.context:
            what += f", {e.context}"
        return f"line {m.line + 1}, column {m.column + 1}: {what}"
    return " ".join(str(e).split())


def _read_yaml(path: Path, stack: tuple[Path, ...] = (), above_defaults: bool = False) -> dict[str, Any]:
    """``path`` merged with its includes. ``above_defaults`` (a layer over the packaged defaults):
    an include of a packaged defaults file is skipped, since they are underneath already; merged
    again here, they would undo the layers between (the system file's settings)."""
    if path in stack:
        raise ConfigError(f"{path}: include cycle through {' -> '.join(map(str, stack))}")
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read config file ({e.strerror or e})") from e
    try:
        data = yaml.load(text, Loader=_StrictLoader)  # a SafeLoader
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({_yaml_problem(e)})") from e
    except ConfigError as e:  # a duplicate key
        raise ConfigError(f"{path}: {e}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    merged: dict[str, Any] = {}
    includes = data.pop("include", [])
    if isinstance(includes, str):
        includes = [includes]
    if not isinstance(includes, list):
        raise ConfigError(f"{path}: include = {includes!r}: expected a list of file names")
    for inc in includes:
        inc_path = (path.parent / str(inc)).resolve()
        if above_defaults and inc_path.parent == CONFIG_DIR:
            continue
        sub = _read_yaml(inc_path, (*stack, path), above_defaults)
        _merge(merged, sub)
    _merge(merged, data)
    return merged


def _merge(into: dict[str, Any], new: dict[str, Any]) -> None:
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            _merge(into[k], v)
        else:
            into[k] = v


def config_from_dict(data: dict[str, Any], source: str = "<dict>") -> Config:
    """Validate a configuration mapping (as read from YAML)."""
    try:
        cfg = _build(Config, data, "")
        _validate(cfg)
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from None
    return cfg


def system_config() -> Path | None:
    """The vehicle's own file, if there is one: ``$TOUCHDOWND_SYSTEM_CONFIG`` when set ("" = none),
    else ``/etc/touchdownd/touchdownd.yaml``. A file that exists but cannot be read is returned
    (reading it then fails, naming it): a vehicle's settings are never skipped silently."""
    env = os.environ.get(SYSTEM_CONFIG_ENV)
    if env == "":
        return None
    p = Path(env) if env is not None else SYSTEM_CONFIG
    try:
        p.stat()
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError:  # e.g. a directory this user may not enter: reading it says so
        return p
    return p


def config_layers(path: str | Path | None = None) -> list[Path]:
    """The files ``load_config(path)`` merges, lowest precedence first: the packaged defaults,
    the system file (``system_config``), then ``path`` (once, even if it is the system file)."""
    layers = [DEFAULT_CONFIG]
    sys_p = system_config()
    if sys_p is not None:
        layers.append(sys_p)
    if path is not None:
        p = Path(path)
        if all(p.resolve() != q.resolve() for q in layers):
            layers.append(p)
    return layers


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> Config:
    """Load and validate the configuration: the packaged defaults, overridden by the system file
    (``/etc/touchdownd/touchdownd.yaml``) if it exists, then by ``path``, then by ``overrides``
    (each merged section by section over the ones before; ``config_layers``). A missing ``path``
    is a ``ConfigError`` naming it; errors name the files above the defaults."""
    layers = config_layers(path)
    data: dict[str, Any] = {}
    for i, p in enumerate(layers):
        _merge(data, _read_yaml(p.resolve(), above_defaults=i > 0))
    if overrides:
        _merge(data, overrides)
    source = " + ".join(str(p) for p in layers[1:]) or str(DEFAULT_CONFIG)
    return config_from_dict(data, source)
