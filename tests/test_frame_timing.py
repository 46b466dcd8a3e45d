"""Frame timing: telemetry interpolated to the capture time, and no aiming from a frame that may straddle a move."""

from __future__ import annotations

import asyncio
import math
from collections import deque

import numpy as np
import pytest

from touchdownd.daemon.camera import CameraStatus
from touchdownd.daemon.control import Controller
from touchdownd.daemon.detection import DetectLoop
from touchdownd.flightlog import to_json
from touchdownd.geometry import fov_deg
from touchdownd.observe import attitude_spread, pad_angular_size_deg, straddle, telemetry_at
from touchdownd.records import Detection, DetectionDiscarded, Frame, Telemetry

CAM = "h20t-wide"


def tel(t: float, pan: float = 0.0, tilt: float = -45.0, heading: float = 30.0, zoom: float = 1.0, source: str = CAM):
    return Telemetry(t=t, gimbal_pan_deg=pan, gimbal_tilt_deg=tilt, zoom=zoom, source=source, heading_deg=heading)


def jumping(jump_t: float = 1.0, after: float = 40.0, until: float = 2.0) -> list[Telemetry]:
    """20 Hz telemetry of a servo gimbal that jumps from pan 0 to ``after`` deg between two ticks at ``jump_t``."""
    return [tel(k * 0.05, pan=0.0 if k * 0.05 < jump_t else after) for k in range(round(until / 0.05) + 1)]


def detection(t: float, pixel_size: float = 0.05, seq: int = 1) -> Detection:
    return Detection(t, seq, CAM, (800, 600), "visual-concentric", (400.0, 300.0), pixel_size, 0.0, (0,), 50.0)


# ------------------------------------------------------------------ interpolation
def test_telemetry_is_interpolated_to_the_capture_time_the_short_way_round():
    hist = [tel(1.0, pan=10.0, heading=350.0, zoom=2.0), tel(1.1, pan=20.0, heading=10.0, zoom=8.0)]
    mid = telemetry_at(hist, 1.075)
    assert mid is not None and mid.t == 1.075
    assert mid.gimbal_pan_deg == pytest.approx(17.5)
    assert mid.heading_deg == pytest.approx(5.0)  # 350 -> 10 through north, not through 180
    assert mid.zoom == pytest.approx(2.0 * 4.0**0.75)  # a zoom factor moves geometrically
    assert telemetry_at(hist, 0.99) is None  # before anything recorded
    assert telemetry_at(hist, 5.0) is hist[-1]  # never extrapolated
    switched = [tel(1.0, pan=10.0), tel(1.1, pan=20.0, source="h20t-zoom")]
    got = telemetry_at(switched, 1.02)
    assert got is not None and got.source == CAM and got.gimbal_pan_deg == 10.0  # another camera: the nearer sample


def test_controller_pairs_a_slewing_gimbal_without_the_one_tick_lag(cfg):
    """Nearest-before gave the pan of the tick before the capture: up to one tick (here 1 deg) behind."""
    c = Controller(cfg, None, None, None, None, lambda: 0.0, None, deque())  # type: ignore[arg-type]
    for k in range(10):
        c.history.append(tel(k * 0.05, pan=20.0 * k * 0.05))  # 20 deg/s
    at = c.at(0.2499)
    assert at is not None and at.gimbal_pan_deg == pytest.approx(4.998, abs=1e-3)


# ------------------------------------------------------------------ the straddle rule
def test_a_jump_between_two_ticks_is_seen_even_with_no_sample_inside_the_window():
    hist = jumping()
    sp = attitude_spread(hist, 0.96, 0.99)  # no sample inside; the jump lies between 0.95 and 1.0
    assert sp.covered and sp.pan_deg == pytest.approx(40.0) and sp.tilt_deg == 0.0 and sp.heading_deg == 0.0
    assert attitude_spread(hist, 0.80, 0.90).pan_deg == 0.0
    wrapped = [tel(0.0, heading=359.0), tel(0.05, heading=1.0), tel(0.1, heading=358.5)]
    assert attitude_spread(wrapped, 0.0, 0.1).heading_deg == pytest.approx(2.5)


def test_a_frame_that_may_straddle_a_jump_is_refused_and_the_others_are_not(cfg):
    hist = jumping()
    pad = 0.05 * fov_deg(cfg.cameras[CAM], 1.0)[0]  # a pad a twentieth of the frame wide: ~3.5 deg
    assert straddle(hist, 0.90, 0.05, pad) is None  # captured before the jump, window [0.85, 0.95]
    why = straddle(hist, 0.97, 0.05, pad)
    assert why is not None and "gimbal pan moved 40.0 deg" in why and "+-50 ms" in why
    assert straddle(hist, 1.06, 0.05, pad) is None  # after it
    # a wider uncertainty refuses more frames around the jump
    assert straddle(hist, 0.90, 0.15, pad) is not None
    # a slow slew smaller than the pad within the window is no straddle; a fast one is
    slew = [tel(k * 0.05, pan=10.0 * k * 0.05) for k in range(40)]
    assert straddle(slew, 1.0, 0.05, pad) is None  # 10 deg/s: 1.5 deg over the bracketing samples
    assert straddle([tel(k * 0.05, pan=50.0 * k * 0.05) for k in range(40)], 1.0, 0.05, pad) is not None


def test_where_the_telemetry_does_not_reach_the_change_counts_as_unknown():
    hist = jumping(until=1.0)
    sp = attitude_spread(hist, 0.97, 1.03)  # past the newest sample (1.0)
    assert not sp.covered and math.isinf(sp.pan_deg)
    assert "no telemetry yet after" in (straddle(hist, 0.98, 0.05, 90.0) or "")
    assert "no telemetry before" in (straddle(hist[3:], 0.17, 0.05, 90.0) or "")  # the history starts at 0.15
    nan_pan = [tel(0.0, pan=math.nan), tel(0.05, pan=math.nan)]
    assert "gimbal pan unknown" in (straddle(nan_pan, 0.02, 0.01, 90.0) or "")


def test_the_pads_angular_size_is_its_pixel_size_times_the_fov_at_the_frames_zoom(cfg):
    cam = cfg.cameras["h20t-zoom"]
    assert pad_angular_size_deg(detection(0.0, 0.1), cam, 4.0) == pytest.approx(0.1 * fov_deg(cam, 4.0)[0])


# ------------------------------------------------------------------ the detect loop
class _Camera:
    def __init__(self, jitter_s: float) -> None:
        self.jitter_s = jitter_s

    def status(self) -> CameraStatus:
        return CameraStatus(True, 1, 0.0, 20.0, "", "configured latency 0.2 s", self.jitter_s)


def _loop(cfg, hist: list[Telemetry], records: list, jitter_s: float = 0.05) -> DetectLoop:
    return DetectLoop(
        cfg,
        _Camera(jitter_s),
        lambda pad: None,  # type: ignore[arg-type,return-value]
        lambda: 0.0,
        lambda t: telemetry_at(hist, t),
        records.append,
        deque(),
        lambda: hist,
    )


def _frame(t: float, seq: int) -> Frame:
    return Frame(t, seq, CAM, np.zeros((600, 800), np.uint8), arrival_t=t + 0.2)


def test_the_detect_loop_pairs_by_capture_time_and_discards_a_straddling_frame(cfg):
    """DetectLoop-level (fake camera, no worker): the pairing and the discard, as the daemon does them."""
    hist, recs = jumping(), []
    loop = _loop(cfg, hist, recs)

    async def go() -> None:
        await loop.use(_frame(0.90, 1), detection(0.90, 0.05, 1))
        assert loop.detection_at is not None and loop.detection_at.gimbal_pan_deg == 0.0  # before the jump: pan 0
        await loop.use(_frame(0.98, 2), detection(0.98, 0.05, 2))  # may straddle it: not used
        assert loop.detection is not None and loop.detection.seq == 1 and loop.discarded == 1
        await loop.use(_frame(1.20, 3), detection(1.20, 0.05, 3))
        assert loop.detection.seq == 3 and loop.detection_at.gimbal_pan_deg == 40.0

    asyncio.run(go())
    assert [type(r).__name__ for r in recs] == ["Detection", "DetectionDiscarded", "Detection"]
    d = recs[1]
    assert (d.t, d.seq, d.source) == (0.98, 2, CAM) and "gimbal pan moved 40.0 deg" in d.reason
    assert to_json(d)["type"] == "detection_discarded"


def test_a_fresh_frame_waits_for_the_telemetry_to_pass_its_window(cfg):
    hist, recs = jumping(until=1.0), []
    loop = _loop(cfg, hist, recs)

    async def tick_later() -> None:
        await asyncio.sleep(0.03)
        hist.append(tel(1.05, pan=40.0))  # the next tick shows the jump

    async def go() -> None:
        task = asyncio.create_task(tick_later())
        await loop.use(_frame(0.99, 1), detection(0.99, 0.05, 1))  # window [0.94, 1.04] past the newest (1.0)
        await task
        assert loop.discarded == 1 and "gimbal pan moved" in recs[-1].reason  # seen once the tick came
        await loop.use(_frame(1.04, 2), detection(1.04, 0.05, 2))  # nothing newer ever comes
        assert loop.discarded == 2 and "no telemetry yet after" in recs[-1].reason

    asyncio.run(go())


def test_a_discard_is_a_flight_log_record_with_its_reason():
    rec = DetectionDiscarded(1.25, 7, CAM, "gimbal pan moved 40.0 deg")
    assert to_json(rec) == {"type": "detection_discarded", "t": 1.25, "seq": 7, "source": CAM, "reason": rec.reason}
