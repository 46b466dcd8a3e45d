"""The geometric site check: attitude, height maps, the flood-fill decision and the G4S fix."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from touchdownd.config import GeometricConfig
from touchdownd.perception.geometric import (
    GeometricDecider,
    GeometricVerdict,
    ImuAttitude,
    Intrinsics,
    SiteWindow,
    angles_from_gravity,
    displacements,
    drop_map,
    drop_map_small_angle,
    gravity_from_angles,
    range_of,
)

W, H = 640, 480
F_PX = 400.0  # about 77 x 62 deg
K = Intrinsics.centred(F_PX, F_PX, (W, H))


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _plane_depth(gravity: np.ndarray, drop_m: float) -> np.ndarray:
    """Z of every pixel of a level plane ``drop_m`` below the camera (rays . g = drop)."""
    xn = (np.arange(W) - K.cx) / K.fx
    yn = (np.arange(H) - K.cy) / K.fy
    dot = xn[None, :] * gravity[0] + yn[:, None] * gravity[1] + gravity[2]
    z = np.where(dot > 1e-3, drop_m / np.maximum(dot, 1e-3), np.nan)
    return z.astype(np.float32)


@pytest.mark.parametrize(("pitch", "roll"), [(0.0, 0.0), (12.0, 0.0), (-8.0, 15.0), (20.0, -10.0)])
def test_gravity_angles_round_trip(pitch, roll):
    g = gravity_from_angles(pitch, roll)
    assert np.linalg.norm(g) == pytest.approx(1.0)
    assert angles_from_gravity(g) == pytest.approx((pitch, roll), abs=1e-9)


def test_gravity_of_a_known_tilt():
    # pitched 30 deg toward the image top: the image's bottom half looks nearer the nadir
    g = gravity_from_angles(30.0, 0.0)
    np.testing.assert_allclose(g, [0.0, 0.5, math.sqrt(3) / 2], atol=1e-12)
    g = gravity_from_angles(0.0, 30.0)  # rolled toward the right edge: gravity toward -x
    np.testing.assert_allclose(g, [-0.5, 0.0, math.sqrt(3) / 2], atol=1e-12)


def test_imu_attitude_static_tilt_from_the_accelerometer():
    truth = gravity_from_angles(10.0, -5.0)
    att = ImuAttitude(alpha=0.98)
    rng = np.random.default_rng(0)
    for _ in range(400):
        accel = -9.81 * truth + rng.normal(0, 0.2, 3)  # at rest the specific force points up
        att.update(accel, rng.normal(0, 0.002, 3), 0.005)
    pitch, roll = angles_from_gravity(att.gravity)
    assert pitch == pytest.approx(10.0, abs=0.5) and roll == pytest.approx(-5.0, abs=0.5)


def test_imu_attitude_follows_the_gyroscope_then_the_accelerometer():
    """Turning about the camera's x axis at 20 deg/s for 1 s: with a consistent accelerometer the
    fused pitch tracks the turn; with one stuck at level it settles at the complementary filter's
    lag, rate x tau with tau = dt alpha / (1 - alpha) (0.245 s at 200 Hz and alpha 0.98): the
    gyroscope's weight sets how long a wrong accelerometer (vibration, acceleration) takes to pull."""
    att = ImuAttitude(alpha=0.98)
    att.update(np.array([0.0, 0.0, -9.81]), np.zeros(3), 0.0)
    rate = math.radians(20.0)
    for _ in range(200):
        att.update(np.array([0.0, 0.0, -9.81]), np.array([rate, 0.0, 0.0]), 0.005)
    pitch_stuck_accel = angles_from_gravity(att.gravity)[0]
    att2 = ImuAttitude(alpha=0.98)
    att2.update(np.array([0.0, 0.0, -9.81]), np.zeros(3), 0.0)
    for i in range(200):
        truth = gravity_from_angles(math.degrees(rate * (i + 1) * 0.005), 0.0)
        att2.update(-9.81 * truth, np.array([rate, 0.0, 0.0]), 0.005)
    assert angles_from_gravity(att2.gravity)[0] == pytest.approx(20.0, abs=0.2)
    tau = 0.005 * 0.98 / 0.02
    assert pitch_stuck_accel == pytest.approx(20.0 * tau, abs=0.3)
    with pytest.raises(ValueError, match="3 finite"):
        att.update(np.array([np.nan, 0, 0]), np.zeros(3), 0.01)


@pytest.mark.parametrize(("pitch", "roll"), [(0.0, 0.0), (15.0, 0.0), (10.0, 12.0), (-20.0, -8.0)])
def test_drop_map_of_a_level_plane_is_flat(pitch, roll):
    g = gravity_from_angles(pitch, roll)
    z = _plane_depth(g, 4.5)
    drop = drop_map(z, K, g)
    ok = np.isfinite(drop)
    assert ok.mean() > 0.95
    np.testing.assert_allclose(drop[ok], 4.5, rtol=1e-5)


def test_small_angle_form_is_close_to_the_exact_one_near_the_centre():
    """Eq. 18-23 ignore each ray's angle across the tilt direction and take every pixel as an
    equal share of the FOV. With tilts up to 28 deg (20 + 20): exact at the centre pixel, within
    2.5 % in the central region (20 % of each side, what the functional altitude averages;
    measured: up to 2.05 %), and far off toward the corners (measured: 17-41 %), which is why
    the height map uses the exact rotation."""
    vfov = math.degrees(2 * math.atan(H / 2 / F_PX))
    for pitch, roll in [(0.0, 0.0), (10.0, 0.0), (8.0, 10.0), (-15.0, 5.0), (0.0, -15.0), (20.0, 20.0)]:
        g = gravity_from_angles(pitch, roll)
        z = _plane_depth(g, 4.5)
        exact = drop_map(z, K, g)
        approx = drop_map_small_angle(range_of(z, K), g, vfov)
        rel = np.abs(approx - exact) / exact
        c = rel[H * 2 // 5 : H * 3 // 5, W * 2 // 5 : W * 3 // 5]
        assert rel[H // 2, W // 2] < 1e-3, (pitch, roll)
        assert np.nanmax(c) < 0.025, (pitch, roll, np.nanmax(c))
        assert np.nanmax(rel) > 0.10


def test_displacements_of_a_nadir_camera():
    g = gravity_from_angles(0.0, 0.0)
    z = _plane_depth(g, 5.0)
    fwd, right = displacements(z, K, g)
    # the top-centre pixel lies ahead, the right-centre pixel to the right, by Z * offset / f
    assert fwd[0, W // 2] == pytest.approx(5.0 * K.cy / F_PX, rel=1e-4)
    assert right[H // 2, W - 1] == pytest.approx(5.0 * (W - 1 - K.cx) / F_PX, rel=1e-4)
    assert abs(fwd[H // 2, W // 2]) < 0.01 and abs(right[H // 2, W // 2]) < 0.01
    # pitched 20 deg toward the top: the centre pixel lies 5 tan(20 deg) ahead
    g = gravity_from_angles(20.0, 0.0)
    z = _plane_depth(g, 5.0)
    fwd, _ = displacements(z, K, g)
    # (the pixel nearest the centre: half a pixel off it)
    assert float(fwd[int(K.cy), int(K.cx)]) == pytest.approx(5.0 * math.tan(math.radians(20.0)), rel=1e-2)
    # level offsets and drop make up the ray's length: |P|^2 = fwd^2 + right^2 + drop^2
    fwd, right = displacements(z, K, g)
    length2 = range_of(z, K) ** 2
    np.testing.assert_allclose(fwd**2 + right**2 + drop_map(z, K, g) ** 2, length2, rtol=1e-4)


# ---------------------------------------------------------------- decision
def _ground_drop(height_fn, altitude_m: float) -> np.ndarray:
    """Drop map of a nadir camera at ``altitude_m`` over the surface ``height_fn(x_m, y_m)`` (m up,
    x right, y toward the image bottom): each ray's surface point found by fixed-point iteration."""
    xn = (np.arange(W) - K.cx) / K.fx
    yn = (np.arange(H) - K.cy) / K.fy
    xx, yy = np.meshgrid(xn, yn)
    z = np.full((H, W), altitude_m)
    for _ in range(6):
        z = altitude_m - height_fn(xx * z, yy * z)
    return z.astype(np.float32)


def _cfg(**kw) -> GeometricConfig:
    return dataclasses.replace(GeometricConfig(), mask_history=1, circle_alpha=1.0, **kw)


def _decide(cfg: GeometricConfig, drop: np.ndarray) -> GeometricVerdict:
    return GeometricDecider(cfg, F_PX)(drop)[0]


def flat(x, y):
    return np.zeros_like(x)


def pedestal(half_m: float, drop_m: float = 1.0):
    """A flat square top (2 half_m wide) with the ground ``drop_m`` lower all round: the G4S ledge."""

    def fn(x, y):
        return np.where((np.abs(x) <= half_m) & (np.abs(y) <= half_m), 0.0, -drop_m)

    return fn


def with_rock(fn, at: tuple[float, float], radius_m: float = 0.12, height_m: float = 0.25):
    def g(x, y):
        return np.where((x - at[0]) ** 2 + (y - at[1]) ** 2 <= radius_m**2, height_m, fn(x, y))

    return g


def test_level_ground_is_safe_under_both_rules():
    drop = _ground_drop(flat, 4.5)
    for rule in ("source", "two-radii"):
        v = _decide(_cfg(rule=rule), drop)
        assert v.safe, (rule, v.reason)
        assert v.altitude_m == pytest.approx(4.5, abs=1e-3)
        assert v.radius_px == pytest.approx(F_PX * (1.0 if rule == "source" else 0.55) / 4.5, rel=1e-3)


def test_g4s_ledge_source_rule_rejects_two_radii_accepts():
    """A flat top 1.4 m across (drop-offs 0.7 m from the centre: inside the source's 1 m circle,
    outside the 0.55 m contact circle, the skids' 0.35 m plus 0.2 m of landing error): too
    cautious under the source's rule, accepted by the fix."""
    drop = _ground_drop(pedestal(0.7), 4.5)
    src = _decide(_cfg(rule="source"), drop)
    two = _decide(_cfg(rule="two-radii"), drop)
    assert not src.safe and "1 m circle" in src.reason
    assert two.safe, two.reason
    assert two.protrusion_share == 0.0


def test_a_rock_under_the_propeller_disc_is_still_rejected():
    """The 1.4 m ledge (the 0.55 m contact circle fits, drop-offs all round: safe under the fix) with
    a 25 cm rock 0.42 m from its centre: no place for the contact circle keeps the rock outside the
    0.8 m propeller disc."""
    assert _decide(_cfg(rule="two-radii"), _ground_drop(pedestal(0.7), 4.5)).safe
    drop = _ground_drop(with_rock(pedestal(0.7), (0.3, 0.3)), 4.5)
    two = _decide(_cfg(rule="two-radii"), drop)
    assert not two.safe and "propeller disc" in two.reason


def test_a_step_inside_the_skids_is_rejected_by_both():
    # a 0.3 m step 0.2 m from the centre on a narrow top: no level place for even the skids
    drop = _ground_drop(lambda x, y: np.where(x > 0.2, 0.3, 0.0) + pedestal(0.5)(x, y), 4.5)
    for rule in ("source", "two-radii"):
        assert not _decide(_cfg(rule=rule), drop).safe, rule


def test_the_circle_moves_away_from_an_obstacle_but_only_so_far():
    """With a shift allowed (max_shift_m 0.5 m, for a landing that flies to the circle), a rock
    0.6 m from the site only moves the landing circle until the rock is outside the propeller
    disc; a rock 0.3 m from it cannot be escaped within that shift: the site below is not safe.
    By default (no shift: the vehicle lands straight below) the 0.6 m rock rejects the site."""
    v = _decide(_cfg(rule="two-radii"), _ground_drop(with_rock(flat, (0.6, 0.0)), 4.5))
    assert not v.safe and "propeller disc" in v.reason
    assert v.centre_px == (K.cx, K.cy)
    cfg = _cfg(rule="two-radii", max_shift_m=0.5)
    v = _decide(cfg, _ground_drop(with_rock(flat, (0.6, 0.0)), 4.5))
    assert v.safe, v.reason
    rock_px = (K.cx + 0.6 * F_PX / 4.5, K.cy)
    assert math.dist(v.centre_px, rock_px) >= v.outer_radius_px
    assert math.dist(v.centre_px, (K.cx, K.cy)) <= F_PX * cfg.max_shift_m / 4.5 + 1
    v = _decide(cfg, _ground_drop(with_rock(flat, (0.3, 0.0)), 4.5))
    assert not v.safe and "propeller disc" in v.reason


def test_no_depth_is_unsafe_and_says_why():
    drop = np.full((H, W), np.nan, np.float32)
    v = _decide(_cfg(), drop)
    assert not v.safe and "no depth" in v.reason
    with pytest.raises(ValueError, match="2-D"):
        GeometricDecider(_cfg(), F_PX)(np.zeros(5, np.float32))
    with pytest.raises(ValueError, match="focal length"):
        GeometricDecider(_cfg(), 0.0)


def test_site_window_counts_descending_frames_in_the_window():
    cfg = GeometricConfig()
    win = SiteWindow(cfg)

    def v(alt, safe):
        return GeometricVerdict(safe, alt, (0.0, 0.0), 1.0, 1.0, 1.0, 0.0, "")

    counted = [win.add(v(a, s)) for a, s in [(8.0, False), (5.4, True), (5.0, True), (4.5, False), (4.0, True)]]
    assert counted == [False, True, True, True, True]
    assert not win.add(v(4.8, False))  # climbing back up: not counted
    assert not win.add(v(3.0, False))  # below the window
    assert win.frames == 4 and win.safety == pytest.approx(0.75) and win.safe
    empty = SiteWindow(cfg)
    assert math.isnan(empty.safety) and not empty.safe


def test_the_mask_history_outvotes_one_bad_frame():
    """One frame whose depth is missing around the centre's right (a matching dropout) does not
    shrink the mask when the two frames before it were whole (history 3: a majority vote)."""
    cfg = dataclasses.replace(GeometricConfig(), mask_history=3, circle_alpha=0.5, rule="source")
    good = _ground_drop(flat, 4.5)
    bad = good.copy()
    bad[:, W // 2 + 20 :] = np.nan
    dec = GeometricDecider(cfg, F_PX)
    assert dec(good)[0].safe and dec(good)[0].safe
    v, mask = dec(bad)
    assert v.safe, v.reason
    assert mask[:, W // 2 + 40].all()
    alone = GeometricDecider(dataclasses.replace(cfg, mask_history=1), F_PX)
    assert not alone(bad)[1][:, W // 2 + 40].any()


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@pytest.mark.parametrize(
    ("roll", "pitch", "mount"),
    [(0.0, 0.0, 0.0), (0.0, 10.0, 0.0), (-7.0, 0.0, 0.0), (12.0, -5.0, 90.0), (3.0, 8.0, -135.0)],
)
def test_gravity_from_the_vehicle_attitude_of_a_frame_fixed_camera(roll, pitch, mount):
    """A camera fixed to the airframe looking down: gravity by rotation matrices (body = Rx(roll)
    after Ry(pitch) from NED; the camera's axes in the body by its mount yaw) equals the closed
    form; with the image top toward the nose it is gravity_from_angles(pitch, -roll)."""
    from touchdownd.perception.geometric import gravity_from_vehicle

    body_to_ned = _rot_y(math.radians(pitch)) @ _rot_x(math.radians(roll))
    g_body = body_to_ned.T @ np.array([0.0, 0.0, 1.0])
    m = math.radians(mount)
    top = _rot_z(m) @ np.array([1.0, 0.0, 0.0])  # the image top edge's direction in body axes
    down = np.array([0.0, 0.0, 1.0])
    cam_y = -top
    cam_x = np.cross(cam_y, down)
    want = np.array([cam_x @ g_body, cam_y @ g_body, down @ g_body])
    np.testing.assert_allclose(gravity_from_vehicle(roll, pitch, mount), want, atol=1e-12)
    if mount == 0.0:
        np.testing.assert_allclose(gravity_from_vehicle(roll, pitch), gravity_from_angles(pitch, -roll), atol=1e-12)
    # a known tilt: nose up 30 deg, image top to the nose -> gravity toward the image bottom
    np.testing.assert_allclose(gravity_from_vehicle(0.0, 30.0), [0.0, 0.5, math.sqrt(3) / 2], atol=1e-12)


def test_the_clearance_is_the_nearest_surface_under_the_airframe():
    """Level ground 4.5 m down: clearance 4.5 m. A roof edge 1.5 m high from 0.7 m to the right
    (inside the propeller radius + margin, 1.1 m) takes it to 3.0 m, well below the functional
    altitude; the same edge 3 m off leaves it at 4.5 m."""
    v = _decide(_cfg(), _ground_drop(flat, 4.5))
    assert v.clearance_m == pytest.approx(4.5, abs=0.02)

    def edge(off_m: float):
        return lambda x, y: np.where(x > off_m, 1.5, 0.0)

    near = _decide(_cfg(), _ground_drop(edge(0.7), 4.5))
    assert near.clearance_m == pytest.approx(3.0, abs=0.05)
    assert near.altitude_m - near.clearance_m > 1.0
    far = _decide(_cfg(), _ground_drop(edge(3.0), 4.5))
    assert far.clearance_m == pytest.approx(4.5, abs=0.02)
