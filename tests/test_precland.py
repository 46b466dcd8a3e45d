"""LANDING_TARGET angles for ArduPilot's precision landing (touchdownd/precland.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from touchdownd.precland import body_frd_angles, landing_target
from touchdownd.records import Detection, Telemetry
from touchdownd.vehicle import mavlink as mv


def _ardupilot_los(angle_x: float, angle_y: float) -> np.ndarray:
    """AC_PrecLand_MAVLink::handle_msg: the body-frame unit vector ArduPilot makes of the angles."""
    v = np.array([-math.tan(angle_y), math.tan(angle_x), 1.0])
    return v / np.linalg.norm(v)


def _body_to_level(v: np.ndarray, roll_deg: float, pitch_deg: float) -> np.ndarray:
    """Tbn without the yaw: v_level = R_y(pitch) R_x(roll) v_body (ArduPilot's Tbn * v with yaw 0)."""
    r, p = math.radians(roll_deg), math.radians(pitch_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    return ry @ rx @ v


def test_level_vehicle_pad_ahead_and_right():
    # level: body = heading frame; the pad 20 deg ahead of the nadir -> "in front" = negative angle_y
    ax, ay = body_frd_angles(20.0, 5.0, 0.0, 0.0)
    assert math.degrees(ax) == pytest.approx(5.0) and math.degrees(ay) == pytest.approx(-20.0)


def test_ten_degrees_pitch_up_and_the_pad_straight_below_is_ten_degrees_behind():
    ax, ay = body_frd_angles(0.0, 0.0, 0.0, 10.0)
    # nose up: the body's down axis points ahead of the nadir, so the pad is behind it: +angle_y, 10 deg
    assert math.degrees(ay) == pytest.approx(10.0, abs=1e-9)
    assert ax == pytest.approx(0.0, abs=1e-12)
    # and pitched down it is ahead
    assert math.degrees(body_frd_angles(0.0, 0.0, 0.0, -10.0)[1]) == pytest.approx(-10.0)


def test_ten_degrees_roll_right_and_the_pad_straight_below_is_to_the_right():
    ax, ay = body_frd_angles(0.0, 0.0, 10.0, 0.0)
    assert math.degrees(ax) == pytest.approx(10.0) and ay == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(
    "nf,nr,roll,pitch", [(12.0, -7.0, 8.0, -15.0), (-30.0, 25.0, -20.0, 12.0), (3.0, 1.0, 0.0, 0.0)]
)
def test_ardupilot_rotating_the_angles_back_gets_the_level_direction(nf, nr, roll, pitch):
    """Round trip through ArduPilot's own reading: its line of sight, rotated by the attitude,
    is the level-frame direction we measured."""
    ax, ay = body_frd_angles(nf, nr, roll, pitch)
    level = _body_to_level(_ardupilot_los(ax, ay), roll, pitch)
    want = np.array([math.tan(math.radians(nf)), math.tan(math.radians(nr)), 1.0])
    assert level == pytest.approx(want / np.linalg.norm(want), abs=1e-9)


def test_a_direction_not_below_the_body_or_unknown_is_not_sent():
    # 10 deg below the horizon with the nose 30 deg down: above the body's x-y plane
    assert body_frd_angles(80.0, 0.0, 0.0, -30.0) is None
    assert body_frd_angles(5.0, 0.0, math.nan, 0.0) is None
    assert body_frd_angles(math.nan, 0.0, 0.0, 0.0) is None


def _det(t: float, seq: int, cam) -> Detection:
    w, h = cam.processing_resolution
    return Detection(t, seq, cam.name, (w, h), "visual-concentric", (w / 2, h / 2), 0.4, 0.0, (1,), 50.0)


def _tel(t: float, cam, roll: float = 0.0, pitch: float = 0.0, tilt: float = -90.0) -> Telemetry:
    return Telemetry(t, 0.0, tilt, 1.0, cam.name, 30.0, roll_deg=roll, pitch_deg=pitch)


def test_a_fresh_detection_is_sent_once_with_its_capture_time(cfg):
    cam = cfg.cameras["h20t-wide"]
    hold = cfg.policy.recovery.detection_hold_s
    d = _det(10.0, 7, cam)
    lt = landing_target(d, _tel(9.99, cam, pitch=10.0), cam, 10.05, hold)
    assert lt is not None and lt.capture_t == 10.0 and lt.seq == 7 and lt.age_s == pytest.approx(0.05)
    # the centre pixel with the gimbal straight down, 10 deg nose up: 10 deg behind
    assert math.degrees(lt.angle_y_rad) == pytest.approx(10.0, abs=0.01)
    assert abs(lt.angle_x_rad) < 1e-6
    assert landing_target(d, _tel(9.99, cam), cam, 10.06, hold, last_seq=7) is None  # already sent
    # the gimbal 45 deg down: the pad 45 deg ahead of the nadir, in front (negative angle_y)
    lt45 = landing_target(_det(10.0, 8, cam), _tel(9.99, cam, tilt=-45.0), cam, 10.05, hold)
    assert math.degrees(lt45.angle_y_rad) == pytest.approx(-45.0, abs=0.01)


def test_a_stale_detection_or_one_without_telemetry_is_never_sent(cfg):
    cam = cfg.cameras["h20t-wide"]
    hold = cfg.policy.recovery.detection_hold_s
    d = _det(10.0, 7, cam)
    assert landing_target(d, _tel(9.99, cam), cam, 10.0 + hold + 0.01, hold) is None
    assert landing_target(d, None, cam, 10.05, hold) is None
    assert landing_target(None, _tel(9.99, cam), cam, 10.05, hold) is None
    assert landing_target(d, _tel(9.99, cam, roll=math.nan), cam, 10.05, hold) is None  # no attitude: no bearing


def test_landing_target_fields_on_the_wire():
    f = mv.landing_target(1234.5678905, 0.1, -0.2)
    assert f["time_usec"] == 1234567890 and f["frame"] == 12 and f["position_valid"] == 0
    assert (f["angle_x"], f["angle_y"], f["distance"]) == (0.1, -0.2, 0.0)
    assert f["type"] == 2 and f["q"] == [1.0, 0.0, 0.0, 0.0]
