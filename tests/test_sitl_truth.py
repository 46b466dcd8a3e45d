"""touchdownd.sitl.truth: PX4 SIH's ground truth (HIL_STATE_QUATERNION) in SIH's local frame."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from touchdownd.sitl.truth import EARTH_RADIUS_M, Origin, read_origin, truth_pose
from touchdownd.vehicle.mavlink import quaternion_from_euler_deg

ORIGIN = Origin(47.397742, 8.545594, 489.4)  # SIH's defaults


def test_a_point_15_m_south_and_3_m_east_and_2_m_up_is_that_in_ned():
    lat = ORIGIN.lat_deg - math.degrees(15.0 / EARTH_RADIUS_M)
    lon = ORIGIN.lon_deg + math.degrees(3.0 / (EARTH_RADIUS_M * math.cos(math.radians(ORIGIN.lat_deg))))
    n, e, d = ORIGIN.ned(lat, lon, ORIGIN.alt_m + 2.0)
    assert n == pytest.approx(-15.0, abs=1e-3) and e == pytest.approx(3.0, abs=1e-3) and d == pytest.approx(-2.0)
    assert ORIGIN.ned(ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


@pytest.mark.parametrize("yaw", [0.0, 45.0, 179.0, -90.0])
def test_the_pose_of_a_hil_state_quaternion(yaw):
    lat = ORIGIN.lat_deg + math.degrees(10.0 / EARTH_RADIUS_M)
    msg = SimpleNamespace(
        lat=round(lat * 1e7),
        lon=round(ORIGIN.lon_deg * 1e7),
        alt=round((ORIGIN.alt_m + 15.0) * 1e3),
        attitude_quaternion=quaternion_from_euler_deg(3.0, -2.0, yaw),
    )
    n, e, d, heading = truth_pose(msg, ORIGIN)
    # 1e-7 deg of latitude is 1.1 cm: the message's own resolution
    assert n == pytest.approx(10.0, abs=0.012) and abs(e) < 0.012 and d == pytest.approx(-15.0, abs=1e-3)
    assert heading == pytest.approx(yaw % 360.0, abs=1e-6)


class _Conn:
    """A pymavlink connection stand-in answering PARAM_REQUEST_READ from ``params`` (float32 values)."""

    def __init__(self, params: dict[str, float]) -> None:
        self.params, self.queue, self.asked = params, [], []
        self.mav = SimpleNamespace(param_request_read_send=self._ask)

    def _ask(self, sysid: int, compid: int, name: bytes, index: int) -> None:
        self.asked.append(name.decode())
        if name.decode() in self.params:
            self.queue.append(SimpleNamespace(param_id=name.decode(), param_value=self.params[name.decode()]))

    def recv_match(self, type: str, blocking: bool, timeout: float):  # noqa: A002 (pymavlink's name)
        return self.queue.pop(0) if self.queue else None


def test_the_origin_is_read_from_sihs_parameters():
    c = _Conn({"SIH_LOC_LAT0": 47.4, "SIH_LOC_LON0": 8.5, "SIH_LOC_H0": 400.0})
    assert read_origin(c, timeout_s=2.0) == Origin(47.4, 8.5, 400.0)


def test_a_px4_that_is_not_sih_has_no_truth_and_says_which_parameters_were_missing():
    c = _Conn({"SIH_LOC_LAT0": 47.4})
    with pytest.raises(TimeoutError, match="SIH_LOC_LON0, SIH_LOC_H0.*SIH"):
        read_origin(c, timeout_s=1.5)
