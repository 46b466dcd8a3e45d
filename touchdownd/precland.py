"""Hand-off to the autopilot's precision landing: LANDING_TARGET from pad detections.

With ``daemon.commit: precland`` the daemon streams, from the policy's
descent on, one MAVLink LANDING_TARGET per fresh pad detection (pure
functions here; the sending is in ``daemon/control.py``). What ArduPilot
does with it (Copter 4.7-dev source, AC_PrecLand.cpp and
AC_PrecLand_MAVLink.cpp; the older AC_PrecLand_Companion.cpp alike):

* angle-only (position_valid 0): the line of sight is the body-frame vector
  ``(-tan(angle_y), tan(angle_x), 1)`` (x forward, y right, z down), so
  ``+angle_x`` = target to the right, ``+angle_y`` = target *behind*;
* frame: 4.7 accepts MAV_FRAME_BODY_FRD (12) and MAV_FRAME_LOCAL_FRD (20)
  only and says "Plnd: Frame not supported" once for anything else; the
  older Companion backend ignores the frame and always takes body axes. So
  we send BODY_FRD (right on both) and rotate our level-frame angles into
  the body with the vehicle's roll and pitch at the frame's capture time;
  ArduPilot rotates them back with its attitude PLND_LAG ago;
* ``distance`` 0 (unknown: touchdownd never measures range): the autopilot
  then needs its own downward rangefinder to turn the angles into a
  position;
* ``time_usec`` is run through ArduPilot's per-link jitter correction
  (``correct_offboard_timestamp_usec_to_ms``), which maps the sender's clock
  onto its own by the smallest (receive - sent) difference seen; the result
  only ages the measurement out (valid for 1 s) and marks it new. The lag
  compensation itself is the fixed PLND_LAG (0.02..0.25 s). We send the
  frame's capture time on the daemon's clock (``time.monotonic``:
  CLOCK_MONOTONIC, the companion's time since boot) in microseconds: one
  steady time base, as the jitter correction needs;
* no measurement for 2 s -> "PrecLand: Target Lost" and the LAND goes on as
  PLND_STRICT says.

PX4 (main, mid-2026 source: mavlink_receiver.cpp, landing_target_estimator,
navigator/precland.cpp) reads the same message:

* angle-only LANDING_TARGET becomes an ``irlock_report`` (pos_x = angle_x,
  pos_y = angle_y; the frame field is not read); landing_target_estimator
  takes ``(pos_x, pos_y, 1)`` as the line of sight in the sensor frame,
  rotates it by LTEST_SENS_ROT and the vehicle's attitude, and scales it by
  the downward rangefinder's distance (``dist_bottom``: it needs one). With
  LTEST_SENS_ROT 2 (yaw 90, its default) the body ray is
  ``(-angle_y, angle_x, 1)``: ArduPilot's convention with tan(a) ~ a, which
  near the nadir (the commit is aligned within 2 deg) is the same to 0.1 %;
  any other LTEST_SENS_ROT would turn the pad's direction, so the daemon
  commits to PX4's precision landing only with 2;
* the module is not started by default (airframes with an IR-LOCK start it):
  ``landing_target_estimator start`` in the SD card's ``etc/extras.txt``;
* its estimate comes back as LANDING_TARGET (position_valid 1, relative
  position in local NED) when the stream is asked for: the daemon asks, and
  commits with PRECLAND (DO_SET_MODE AUTO/9; ``Required`` mode) only when an
  estimate came within ``PX4_TARGET_FRESH_S``; otherwise a plain LAND;
* PRECLAND flies over the estimated target, descends above it (within
  PLD_HACC_RAD), and lands; a target lost for PLD_BTOUT s makes it search
  (climbing to PLD_SRCH_ALT) for PLD_SRCH_TOUT s, or with PLD_SRCH_TOUT 0
  land where it is (``sitl/px4-touchdownd.params``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from touchdownd.config import CameraModel
from touchdownd.observe import observe
from touchdownd.records import Detection, Telemetry

MAV_FRAME_BODY_FRD = 12
LANDING_TARGET_TYPE_VISION_FIDUCIAL = 2
# policy modes from which LANDING_TARGET streams (precland): the alignment and
# the descent above the pad warm the autopilot's estimator up (ArduPilot's
# Kalman filter needs 2 s of data before the target counts as acquired; PX4's
# publishes from its second measurement and forgets the target after 2 s
# without one), the commit is where it steers the landing. The alignment is
# in: on PX4 SITL the policy went horizontal_alignment -> descent -> commit
# within 0.05 s (the commit's test already met on entering the descent), and
# with the descent alone PX4's estimator had only one fresh measurement
STREAM_MODES = ("horizontal_alignment", "descent", "commit")
# PX4: the sensor rotation under which landing_target_estimator reads our angles as meant (yaw 90)
PX4_LTEST_SENS_ROT = 2
PX4_PRECLAND = "PRECLAND"  # its precision-landing mode (AUTO, sub mode 9)
PX4_TARGET_HZ = 10.0  # the rate we ask PX4 for its target estimate (LANDING_TARGET)
PX4_TARGET_FRESH_S = 1.0  # an estimate at most this old (s) at the commit: PRECLAND; else a plain LAND


@dataclass(frozen=True)
class LandingTarget:
    """One LANDING_TARGET as touchdownd sends it.

    ``capture_t``: the detection's frame capture time (s, daemon monotonic
    clock). ``angle_x_rad`` / ``angle_y_rad``: the pad's direction in the
    vehicle's body FRD frame as ArduPilot reads them (+x right, +y behind),
    rad. ``seq``: the detection's frame number (each is sent once).
    ``age_s``: how old the detection was when chosen (s).
    """

    capture_t: float
    angle_x_rad: float
    angle_y_rad: float
    seq: int
    age_s: float


def body_frd_angles(
    nadir_forward_deg: float, nadir_right_deg: float, roll_deg: float, pitch_deg: float
) -> tuple[float, float] | None:
    """Level-frame nadir angles -> LANDING_TARGET (angle_x, angle_y) in body FRD (rad).

    ``nadir_forward_deg`` / ``nadir_right_deg``: the pad's direction as angles
    from the nadir toward the heading and toward the right, in the level
    heading frame (deg; ``Observation``'s). ``roll_deg`` (right wing down
    positive) and ``pitch_deg`` (nose up positive): the vehicle's attitude
    (deg, MAVLink ATTITUDE). The level direction ``(tan nf, tan nr, 1)`` is
    rotated into the body (v_body = R_x(roll)^T R_y(pitch)^T v_level); then
    angle_x = atan(y/z), angle_y = atan(-x/z). None when the direction is not
    below the body's x-y plane (ArduPilot would reject it) or an input is not
    finite.
    """
    vals = (nadir_forward_deg, nadir_right_deg, roll_deg, pitch_deg)
    if not all(math.isfinite(v) for v in vals) or max(abs(nadir_forward_deg), abs(nadir_right_deg)) >= 90.0:
        return None
    x, y, z = math.tan(math.radians(nadir_forward_deg)), math.tan(math.radians(nadir_right_deg)), 1.0
    cp, sp = math.cos(math.radians(pitch_deg)), math.sin(math.radians(pitch_deg))
    x, z = cp * x - sp * z, sp * x + cp * z  # undo the pitch
    cr, sr = math.cos(math.radians(roll_deg)), math.sin(math.radians(roll_deg))
    y, z = cr * y + sr * z, -sr * y + cr * z  # undo the roll
    if z <= 1e-6:
        return None
    return math.atan(y / z), math.atan(-x / z)


def landing_target(
    detection: Detection | None,
    at_frame: Telemetry | None,
    camera: CameraModel | None,
    now: float,
    hold_s: float,
    last_seq: int = -1,
) -> LandingTarget | None:
    """The LANDING_TARGET for ``detection``, or None when it must not be sent.

    ``at_frame``: the telemetry at the detection's capture time (gimbal,
    zoom, heading, roll, pitch); ``now`` (s, daemon clock); ``hold_s``: the
    policy's ``detection_hold_s`` (an older detection is stale: never sent);
    ``last_seq``: the frame of the last one sent (a detection is sent once:
    a repeat would reach ArduPilot as a new measurement with a later lag).
    The direction is the one at the capture time (not carried forward: the
    autopilot pairs it with its own attitude PLND_LAG ago).
    """
    if detection is None or at_frame is None or camera is None:
        return None
    if detection.seq == last_seq or now - detection.t > hold_s or detection.t > now:
        return None
    obs = observe(detection, at_frame, at_frame, camera)  # in the level heading frame of the frame's time
    if not obs.detected:
        return None
    angles = body_frd_angles(obs.nadir_forward_deg, obs.nadir_right_deg, at_frame.roll_deg, at_frame.pitch_deg)
    if angles is None:
        return None
    return LandingTarget(detection.t, angles[0], angles[1], detection.seq, now - detection.t)
