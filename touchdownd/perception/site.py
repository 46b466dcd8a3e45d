"""Ground sites from camera frames: classify -> candidates -> a tracked point, one object.

What the unmarked-ground landing (``touchdownd.policy.unmarked``) reads from
the gimbal camera, in the order it needs it:

* **classified frames** (``classified``): a frame's safe-pixel mask (the
  terrain classifier's, after its post-processing, or the simulator's labels)
  with the camera's view at the frame's capture (``CameraView``: zoom, gimbal
  pan/tilt, heading) gives the frame's candidates
  (``touchdownd.perception.candidates.find_candidates``), best first. The
  frame is kept (the last ``KEPT`` of them, at the tracker's size) so that a
  candidate picked from it can be tracked from that very frame;
* **the tracked point** (``start`` then ``track_scaled``): a ``GroundTracker``
  (KLT, corrected by the known rotation: ``touchdownd.perception.track``)
  begun at the picked candidate's pixel in the frame it came from, then
  carried through every new frame. A candidate without texture enough
  around it for the tracker to begin (``GroundTracker.trackable``) is
  dropped in ``classified``: its angles could not be followed. Each position is a ``Detection`` (the
  record the marked pad path uses: ``pad`` "site") of the stream frame's
  size, whose ``pixel_size`` is the candidate's inscribed disc (its angular
  diameter over the horizontal field of view) grown as the tracker's
  similarity scale grows, so ``touchdownd.observe`` turns it into the
  policy's Observation exactly as it does a pad.

``history_reset``: the classifier's E2 history averages maps of the same
ground; whenever the camera turned more than ``HISTORY_STILL_DEG`` between
two classified frames it is reset (``turned``).

The tracker works on frames scaled to ``TRACK_WIDTH`` px wide (the
simulator renders its tracking frames at that size; a stream frame is
resized with ``INTER_AREA``); positions are returned in the stream frame's
pixels (u right, v down). Used by the classifier worker in the daemon
(``touchdownd.perception.worker``, kind ``terrain``) and by the closed-loop
simulator (``touchdownd.sim.unmarked``): one implementation.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from touchdownd.camera_model import CameraModel
from touchdownd.geometry import fov_deg, wrap_deg
from touchdownd.perception.candidates import Candidate, CandidateRule, find_candidates
from touchdownd.perception.track import CameraView, GroundTracker
from touchdownd.records import Detection

HISTORY_STILL_DEG = 1.0  # a larger turn between classified frames resets the classifier's E2 history
TRACK_WIDTH = 320  # px: the tracker's frames
KEPT = 4  # classified frames remembered for a track to start from


def turned(a: CameraView, b: CameraView) -> float:
    """The largest change of pan, tilt or heading between two views (deg)."""
    dh = wrap_deg(b.heading_deg - a.heading_deg) if math.isfinite(a.heading_deg + b.heading_deg) else 0.0
    return max(abs(b.gimbal_pan_deg - a.gimbal_pan_deg), abs(b.gimbal_tilt_deg - a.gimbal_tilt_deg), abs(dh))


def track_size(frame_size: tuple[int, int]) -> tuple[int, int]:
    """The tracker's frame size (w, h) for stream frames of ``frame_size``: ``TRACK_WIDTH`` wide
    (never larger than the frame), the same aspect."""
    w, h = frame_size
    tw = min(TRACK_WIDTH, w)
    return tw, max(1, int(round(h * tw / w)))


def to_track(grey: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``grey`` at the tracker's ``size`` (unchanged when it already is)."""
    if (grey.shape[1], grey.shape[0]) == size:
        return grey
    return cv2.resize(grey, size, interpolation=cv2.INTER_AREA)


@dataclass(frozen=True)
class _Kept:
    grey: np.ndarray  # at the tracker's size
    view: CameraView


class SiteTracker:
    """Candidates of classified frames and the picked one's tracked point (module docstring).

    ``camera``: the gimbal camera's model; ``rule``: how candidates are judged; ``history_reset``:
    called when the camera turned between classified frames (the classifier's ``FrameDecider.reset``;
    None: nothing to reset, e.g. label masks)."""

    def __init__(
        self, camera: CameraModel, rule: CandidateRule, history_reset: Callable[[], None] | None = None
    ) -> None:
        self.camera = camera
        self.rule = rule
        self.history_reset = history_reset
        self._kept: OrderedDict[int, _Kept] = OrderedDict()
        self._last_view: CameraView | None = None
        self.tracker = GroundTracker(camera)
        self._size0 = 0.0  # the candidate's disc, share of the horizontal field of view
        self._scale = 1.0
        self.start_failures = 0
        self.losses = 0
        self.untrackable = 0  # candidates dropped for want of texture to track (``classified``)

    def before_classify(self, view: CameraView) -> None:
        """Call before classifying a frame seen with ``view``: resets the E2 history on a turn."""
        if self._last_view is not None and turned(self._last_view, view) > HISTORY_STILL_DEG:
            if self.history_reset is not None:
                self.history_reset()
        self._last_view = view

    def classified(self, seq: int, grey: np.ndarray, safe: np.ndarray, view: CameraView) -> list[Candidate]:
        """The candidates of frame ``seq`` (grey, stream size) given its ``safe`` mask (any size
        covering the whole frame) and its ``view``; the frame is kept for a track to start from."""
        size = (grey.shape[1], grey.shape[0])
        found = find_candidates(
            safe, size, self.camera, view.zoom, view.gimbal_pan_deg, view.gimbal_tilt_deg, self.rule
        )
        small = to_track(grey, track_size(size))
        self._kept[seq] = _Kept(small, view)
        while len(self._kept) > KEPT:
            self._kept.popitem(last=False)
        # a site the tracker cannot follow cannot be approached by its angles: featureless
        # ground (sky past the horizon, still water, an overexposed roof) is not a candidate
        k = small.shape[1] / size[0]
        keep = [c for c in found if self.tracker.trackable(small, (c.u * k, c.v * k))]
        self.untrackable += len(found) - len(keep)
        return keep

    def small(self, seq: int) -> np.ndarray | None:
        """Kept frame ``seq`` at the tracker's size (None: not kept)."""
        kept = self._kept.get(seq)
        return None if kept is None else kept.grey

    def stop(self) -> None:
        """Drop the track (the policy went back to searching, or rejected the site)."""
        self.tracker = GroundTracker(self.camera)

    def start(
        self,
        seq: int,
        point_px: tuple[float, float],
        rho_deg: float,
        frame_size: tuple[int, int],
        t: float,
        now_seq: int,
        source: str,
        small: np.ndarray,
        view: CameraView,
    ) -> Detection | None:
        """Begin following the candidate at ``point_px`` (stream pixels; its inscribed disc's
        angular radius ``rho_deg``) from the kept frame
        ``seq`` it was found in (stream frames of ``frame_size``), and find it in the frame
        ``now_seq`` at hand (``small``: at the tracker's size; captured at ``t``, s, seen with
        ``view``). Its Detection there, or None: that frame is no longer kept or has too little
        texture around the candidate (``start_failures``), or the point is lost at once
        (``losses``). The first position carries the candidate's own disc (``pixel_size``); later
        ones scale it."""
        self.stop()
        kept = self._kept.get(seq)
        tsize = track_size(frame_size)
        k = tsize[0] / frame_size[0]
        if kept is None or not self.tracker.start(kept.grey, (point_px[0] * k, point_px[1] * k), kept.view):
            self.start_failures += 1
            return None
        self._size0 = 2.0 * rho_deg / fov_deg(self.camera, kept.view.zoom)[0]
        self._scale = 1.0
        pt = self.tracker.update(small, view) if seq != now_seq else self.tracker.point
        if pt is None:
            self.losses += 1
            return None
        return self.detection(t, now_seq, source, pt, frame_size)

    @property
    def tracking(self) -> bool:
        return self.tracker.point is not None

    def track_scaled(
        self, t: float, seq: int, source: str, small: np.ndarray, view: CameraView, frame_size: tuple[int, int]
    ) -> Detection | None:
        """The tracked point in frame ``seq`` (``small``: at the tracker's size, of a stream frame of
        ``frame_size``; captured at ``t``, s, seen with ``view``) as a Detection, or None: no track,
        or lost now (counted in ``losses``)."""
        if self.tracker.point is None:
            return None
        pt = self.tracker.update(small, view)
        if pt is None:
            self.losses += 1
            return None
        self._scale *= self.tracker.last_scale
        return self.detection(t, seq, source, pt, frame_size)

    def detection(
        self, t: float, seq: int, source: str, pt_small: tuple[float, float], frame_size: tuple[int, int]
    ) -> Detection:
        """The tracked point ``pt_small`` (tracker pixels) as a Detection in the stream frame."""
        k = frame_size[0] / track_size(frame_size)[0]
        return Detection(
            t,
            seq,
            source,
            frame_size,
            "site",
            (float(pt_small[0] * k), float(pt_small[1] * k)),
            float(min(1.0, self._size0 * self._scale)),
            0.0,
            (),
            100.0,
        )
