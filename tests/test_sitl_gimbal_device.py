"""The simulated MAVLink gimbal device run-px4.sh gives PX4's gimbal manager (SIH has no gimbal)."""

from __future__ import annotations

import math
import os
import socket
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from touchdownd.sitl.gimbal_device import GimbalDevice  # noqa: E402
from touchdownd.vehicle.mavlink import gimbal_from_device_status, quaternion_from_euler_deg  # noqa: E402


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def device_and_px4():
    """The device on udpin, and a stand-in for PX4's gimbal instance sending to it (system 1, component 1)."""
    port = _free_port()
    dev = GimbalDevice(f"udpin:127.0.0.1:{port}")
    px4 = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    stop = threading.Event()

    def loop() -> None:
        while not stop.is_set():
            dev.run(0.05)

    th = threading.Thread(target=loop, daemon=True)
    th.start()
    yield dev, px4
    stop.set()
    th.join(2.0)
    px4.close()
    dev.conn.close()


def _status(px4, timeout: float = 2.0):
    return px4.recv_match(type="GIMBAL_DEVICE_ATTITUDE_STATUS", blocking=True, timeout=timeout)


def test_it_answers_the_managers_information_request_from_its_own_component(device_and_px4):
    dev, px4 = device_and_px4
    px4.mav.heartbeat_send(2, 12, 0, 0, 4)  # the device learns where PX4 is (udpin answers the last sender)
    px4.mav.command_long_send(0, 0, 512, 0, 283, 0, 0, 0, 0, 0, 0)  # REQUEST_MESSAGE GIMBAL_DEVICE_INFORMATION
    info = px4.recv_match(type="GIMBAL_DEVICE_INFORMATION", blocking=True, timeout=3.0)
    assert info is not None and info.get_srcComponent() == 154
    assert math.degrees(info.pitch_min) == pytest.approx(-90.0) and math.degrees(info.pitch_max) == pytest.approx(30.0)
    ack = px4.recv_match(type="COMMAND_ACK", blocking=True, timeout=3.0)
    assert ack is not None and ack.command == 512 and ack.result == 0


def test_it_slews_to_the_set_attitude_and_reports_it_in_the_vehicle_frame(device_and_px4):
    dev, px4 = device_and_px4
    q = quaternion_from_euler_deg(0.0, -60.0, 30.0)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0:
        px4.mav.gimbal_device_set_attitude_send(1, 154, 4 | 8, q, math.nan, math.nan, math.nan)  # roll+pitch lock
        st = _status(px4, 0.1)
        if st is not None:
            pan, tilt = gimbal_from_device_status(st.to_dict(), math.nan)  # vehicle frame: no heading needed
            if abs(tilt + 60.0) < 0.5 and abs(pan - 30.0) < 0.5:
                break
    else:
        raise AssertionError(f"the device did not reach pitch -60, yaw 30 within 3 s (at {dev.pitch_deg, dev.yaw_deg})")
    assert 60.0 / 90.0 - 0.2 <= time.monotonic() - t0  # slewed at SLEW_DEG_S, not jumped
    assert st.flags == 44 and st.get_srcComponent() == 154


def test_rates_with_a_nan_attitude_are_integrated_within_the_pitch_limit(device_and_px4):
    dev, px4 = device_and_px4
    nan = [math.nan] * 4
    end = time.monotonic() + 1.5
    while time.monotonic() < end:
        px4.mav.gimbal_device_set_attitude_send(1, 154, 4 | 8, nan, 0.0, math.radians(-90.0), 0.0)
        time.sleep(0.05)
    assert dev.pitch_deg == pytest.approx(-90.0)  # -90 deg/s for 1.5 s, held at the limit
    assert dev.yaw_deg == pytest.approx(0.0)
