"""The ground tracker (touchdownd.perception.track) on rendered frames with known truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from touchdownd.config import load_config
from touchdownd.geometry import pad_direction, project_direction
from touchdownd.perception.track import CameraView, GroundTracker, TrackParams
from touchdownd.sim.render import CameraPose, project
from touchdownd.terrain.model import TerrainModel
from touchdownd.terrain.render import TerrainRenderer, view_intrinsics

SIZE = (640, 480)
RES = 0.25
TARGET = (100.0, -100.0)  # east, north (m)


@pytest.fixture(scope="module")
def world() -> TerrainModel:
    return rolling_world()


def rolling_world() -> TerrainModel:
    """200 x 200 m of gently rolling ground with a random texture at the cell scale."""
    import cv2

    rng = np.random.default_rng(7)
    n = int(200 / RES)
    h = cv2.GaussianBlur(rng.normal(0, 1, (n, n)).astype(np.float32), (0, 0), 40) * 40 + 50
    grey = cv2.GaussianBlur(rng.random((n, n)).astype(np.float32), (0, 0), 1.0)
    grey = (grey - grey.min()) / (grey.max() - grey.min())
    ones = np.ones((n, n), bool)
    return TerrainModel(h, grey.astype(np.float32), ones, ~ones, ones.astype(np.float32), RES, (0.0, 0.0), 1.0)


def _flight(world: TerrainModel, frames: int, swing_deg: float, zoom_to: float):
    """An approach toward the target at 3 m/s from 45 m out and 25 m up, descending 1 m/s, the
    vehicle yawing 20 deg/s while the gimbal pans back against it and swings +-``swing_deg`` at
    1 Hz, the zoom ramping from 1 to ``zoom_to``; 10 FPS. Yields (grey, view, true pixel)."""
    wide = load_config().cameras["h20t-wide"]
    renderer = TerrainRenderer(world)
    r, c = int(round(-TARGET[1] / RES)), int(round(TARGET[0] / RES))
    tgt = np.array([TARGET[0], TARGET[1], float(world.height_m[r, c])])
    rng = np.random.default_rng(0)
    az0 = 20.0  # the approach's compass azimuth
    for f in range(frames):
        t = f / 10.0
        dist = 45.0 - 3.0 * t
        up = 25.0 - 1.0 * t
        x = tgt[0] - dist * math.sin(math.radians(az0))
        y = tgt[1] - dist * math.cos(math.radians(az0))
        look_az = math.degrees(math.atan2(tgt[0] - x, tgt[1] - y))
        look_tilt = -math.degrees(math.atan2(up, dist))
        heading = 200.0 + 20.0 * t
        swing = swing_deg * math.sin(2 * math.pi * t)
        pan = ((look_az - heading + swing + 180.0) % 360.0) - 180.0
        tilt = look_tilt + 0.3 * swing
        zoom = 1.0 + (zoom_to - 1.0) * f / max(1, frames - 1)
        pose = CameraPose(x, y, tgt[2] + up, heading + pan, tilt)
        view = renderer.render(wide, zoom, pose, SIZE, rng, detail=0.15)
        uv, _ = project(tgt[None, :], pose, view_intrinsics(wide, zoom, SIZE))
        yield view.grey, CameraView(zoom, pan, tilt, heading), (float(uv[0, 0]), float(uv[0, 1]))


def _track(world: TerrainModel, params: TrackParams, swing_deg: float, zoom_to: float = 1.5, frames: int = 30):
    wide = load_config().cameras["h20t-wide"]
    tracker = GroundTracker(wide, params)
    errors: list[float] = []
    for k, (grey, view, truth) in enumerate(_flight(world, frames, swing_deg, zoom_to)):
        if k == 0:
            assert tracker.start(grey, truth, view)
            continue
        got = tracker.update(grey, view)
        if got is None:
            return errors, k
        errors.append(math.hypot(got[0] - truth[0], got[1] - truth[1]))
    return errors, None


def test_project_direction_inverts_pad_direction():
    wide = load_config().cameras["h20t-wide"]
    for u, v, pan, tilt in ((100.0, 50.0, 30.0, -20.0), (600.0, 400.0, -150.0, -85.0), (320.0, 240.0, 0.0, 0.0)):
        d = pad_direction(u, v, SIZE, wide, 1.7, pan, tilt)
        assert project_direction(d, SIZE, wide, 1.7, pan, tilt) == pytest.approx((u, v), abs=1e-9)
    assert project_direction(np.array([-1.0, 0.0, 0.0]), SIZE, wide, 1.0, 0.0, 0.0) is None


def test_the_rotation_prediction_keeps_the_track_through_a_fast_swinging_pan(world):
    """A +-12 deg gimbal swing at 1 Hz (up to 75 deg/s: ~70 px a frame) over a 20 deg/s yaw and a
    zoom from 1 to 1.5: predicted from the known rotation and refined by KLT, the point stays
    within a few pixels of the truth for all 3 s; KLT alone loses it or drifts off."""
    errors, lost_at = _track(world, TrackParams(), 12.0)
    assert lost_at is None, f"lost at frame {lost_at}"
    assert float(np.median(errors)) < 1.5 and max(errors) < 4.0, errors
    errors_klt, lost_klt = _track(world, TrackParams(predict_rotation=False), 12.0)
    assert lost_klt is not None or max(errors_klt) > 20.0, errors_klt


def test_a_steady_approach_tracks_with_or_without_the_prediction(world):
    """No swing: the rotation left is slow and KLT alone also holds (the prediction is for the
    fast part), both within a few pixels."""
    for params in (TrackParams(), TrackParams(predict_rotation=False)):
        errors, lost_at = _track(world, params, 0.0, zoom_to=1.0, frames=20)
        assert lost_at is None and max(errors) < 4.0, (params.predict_rotation, errors)


def test_a_blank_frame_cannot_start_a_track_and_bad_frames_are_refused():
    wide = load_config().cameras["h20t-wide"]
    tracker = GroundTracker(wide)
    view = CameraView(1.0, 0.0, -45.0, 0.0)
    assert not tracker.start(np.full((480, 640), 128, np.uint8), (320.0, 240.0), view)
    assert tracker.update(np.full((480, 640), 128, np.uint8), view) is None
    with pytest.raises(ValueError, match="2-D uint8 grey"):
        tracker.start(np.zeros((480, 640, 3), np.uint8), (320.0, 240.0), view)


def test_featureless_ground_is_not_trackable_however_its_noise_ranks(world):
    """goodFeaturesToTrack ranks corners against the best in the window: in a grey sky with
    sensor noise the best is noise, which no later frame repeats. The absolute floor
    (``min_eigen``) leaves such a window without features: not trackable, no start."""
    wide = load_config().cameras["h20t-wide"]
    rng = np.random.default_rng(3)
    sky = np.clip(128 + rng.normal(0, 1.0, (240, 320)), 0, 255).astype(np.uint8)
    view = CameraView(1.0, 0.0, -45.0, 0.0)
    t = GroundTracker(wide)
    assert not t.trackable(sky, (160.0, 120.0)) and not t.start(sky, (160.0, 120.0), view)
    # without the floor the noise alone would start a track
    assert GroundTracker(wide, TrackParams(min_eigen=0.0)).trackable(sky, (160.0, 120.0))
    # the rendered ground is trackable
    grey = next(iter(_flight(world, 1, 0.0, 1.0)))[0]
    h, w = grey.shape
    assert t.trackable(grey, (w / 2.0, h / 2.0))
