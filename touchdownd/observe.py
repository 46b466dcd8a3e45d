"""Detection + gimbal telemetry -> the angles the policy steers by.

``observe`` pairs a pad detection with the telemetry sampled when its frame
was captured (gimbal attitude, zoom, camera source, heading) to get the pad's
direction in the heading frame, then carries that direction forward to
``now``: the vehicle's yaw since the frame is taken out (from the heading),
and the pixel offsets (phi_u, theta_v) are recomputed against the gimbal
attitude *now*. This removes the gimbal's and the body's own motion during
the camera-to-command latency from the tracking loops; it uses no altitude
and no position.
"""

from __future__ import annotations

from touchdownd.config import CameraModel
from touchdownd.geometry import angles_of_direction, pad_direction, relative_yaw_deg, rotate_heading, wrap_deg
from touchdownd.records import Detection, Observation, Telemetry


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
