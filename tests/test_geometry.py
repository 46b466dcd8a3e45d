"""Eq. 12-17 and the exact ray form, against closed-form projections."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from touchdownd.geometry import (
    angles_linear_deg,
    angles_of_direction,
    camera_to_heading,
    fov_deg,
    offsets_linear_deg,
    pad_direction,
    relative_yaw_deg,
    rotate_heading,
    wrap_deg,
)
from touchdownd.sim.render import CameraPose, intrinsics, project


def test_fov_matches_eq_16_17(cfg):
    wide = cfg.cameras["h20t-wide"]
    h, v = fov_deg(wide)
    assert h == pytest.approx(math.degrees(2 * math.atan(6.29 / 9.0)))
    assert v == pytest.approx(math.degrees(2 * math.atan(4.71 / 9.0)))
    zoom = cfg.cameras["h20t-zoom"]
    assert fov_deg(zoom, 10.0)[0] == pytest.approx(math.degrees(2 * math.atan(7.41 / (2 * 68.3))))
    assert fov_deg(zoom, 100.0) == fov_deg(zoom, zoom.zoom_max)  # clipped to the lens


@given(
    pan=st.floats(-90, 90),
    tilt=st.floats(-89.5, -5),
    heading=st.floats(0, 360),
    x=st.floats(-40, 40),
    y=st.floats(-40, 40),
    h=st.floats(2, 100),
    zoom=st.floats(1, 17.5),
)
@settings(max_examples=200, deadline=None)
def test_exact_direction_recovers_a_projected_point(cfg, pan, tilt, heading, x, y, h, zoom):
    """Project a ground point with the renderer, recover its direction from the pixel."""
    cam = cfg.cameras["h20t-zoom"]
    pose = CameraPose(0.0, 0.0, h, heading + pan, tilt)
    uv, depth = project(np.array([[x, y, 0.0]]), pose, intrinsics(cam, zoom))
    if depth[0] <= 0:
        return
    d = pad_direction(uv[0, 0], uv[0, 1], cam.resolution, cam, zoom, pan, tilt)
    # truth in the heading frame (forward, right, down)
    hd = math.radians(heading)
    fwd = x * math.sin(hd) + y * math.cos(hd)
    right = x * math.cos(hd) - y * math.sin(hd)
    truth = np.array([fwd, right, h]) / math.sqrt(fwd**2 + right**2 + h**2)
    assert np.allclose(d, truth, atol=1e-9)
    a = angles_of_direction(d, pan, tilt)
    assert a.nadir_forward == pytest.approx(math.degrees(math.atan2(fwd, h)), abs=1e-6)
    assert a.nadir_right == pytest.approx(math.degrees(math.atan2(right, h)), abs=1e-6)
    assert a.tilt == pytest.approx(-math.degrees(math.atan2(h, math.hypot(fwd, right))), abs=1e-6)


@given(pan=st.floats(-80, 80), tilt=st.floats(-80, -10), du=st.floats(-40, 40), dv=st.floats(-30, 30))
@settings(max_examples=200, deadline=None)
def test_linear_eq_12_15_agrees_with_exact_for_small_offsets(cfg, pan, tilt, du, dv):
    cam = cfg.cameras["h20t-wide"]
    w, h = cam.processing_resolution
    u, v = w / 2 + du, h / 2 + dv
    lin_pan, lin_tilt = angles_linear_deg(pan, tilt, offsets_linear_deg(u, v, (w, h), fov_deg(cam)))
    exact = pad_direction(u, v, (w, h), cam, 1.0, pan, tilt)
    p, t = math.radians(lin_pan), math.radians(lin_tilt)
    linear = np.array([math.cos(t) * math.cos(p), math.cos(t) * math.sin(p), -math.sin(t)])
    # Eq. 12 adds a horizontal image offset phi_u to the pan, but at tilt theta that offset is
    # a pan change of about phi_u / cos(theta): the sum errs by ~|phi_u| (1 - cos theta), plus a
    # little for the linear pixel-to-angle map of Eq. 14-15.
    phi_u, theta_v = offsets_linear_deg(u, v, (w, h), fov_deg(cam))
    # Eq. 14 is exact at the frame edge and reads ~13 % low near the centre of this 70 deg lens
    bound = abs(phi_u) * (1 - math.cos(math.radians(tilt))) + 0.15 * (abs(phi_u) + abs(theta_v)) + 0.02
    assert math.degrees(math.acos(min(1.0, float(linear @ exact)))) < bound


def test_offsets_sign_conventions(cfg):
    cam = cfg.cameras["h20t-wide"]
    w, h = cam.processing_resolution
    fov = fov_deg(cam)
    assert offsets_linear_deg(w, h / 2, (w, h), fov) == pytest.approx((fov[0] / 2, 0.0))  # right edge: +phi_u
    assert offsets_linear_deg(w / 2, 0, (w, h), fov) == pytest.approx((0.0, fov[1] / 2))  # top edge: +theta_v (up)
    # straight down, top of the image is forward
    d = pad_direction(w / 2, 0, (w, h), cam, 1.0, 0.0, -90.0)
    assert d[0] > 0 and abs(d[1]) < 1e-12


def test_camera_axes_are_orthonormal_and_level_has_image_down_equal_to_down():
    R = camera_to_heading(30.0, -20.0)
    assert np.allclose(R.T @ R, np.eye(3))
    assert np.allclose(camera_to_heading(0.0, 0.0) @ np.array([0, 1, 0]), [0, 0, 1])


@given(rot=st.floats(-179, 179), pan=st.floats(-90, 90))
def test_relative_yaw_adds_pan_and_in_image_rotation(rot, pan):
    assert relative_yaw_deg(rot, pan) == pytest.approx(wrap_deg(pan + rot))


@given(a=st.floats(-1e4, 1e4))
def test_wrap_deg_range(a):
    w = wrap_deg(a)
    assert -180 < w <= 180
    assert math.isclose(math.cos(math.radians(w)), math.cos(math.radians(a)), abs_tol=1e-6)


def test_clockwise_yaw_decreases_pan_to_a_fixed_point():
    d = np.array([1.0, 0.0, 1.0])
    after = rotate_heading(d, 30.0)
    assert math.degrees(math.atan2(after[1], after[0])) == pytest.approx(-30.0)
