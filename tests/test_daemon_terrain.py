"""The daemon's unmarked-ground landing: the control tick with the classify and geometric loops
(touchdownd.daemon.control), without a link: engagement, what the loops are told, the
displacement, the check window, the commit and the give-up into the fallback."""

from __future__ import annotations

import dataclasses
import json
import math
from collections import deque
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from touchdownd.daemon.commands import Pending
from touchdownd.daemon.control import Controller
from touchdownd.daemon.recorder import Recorder
from touchdownd.daemon.supervisor import Engagement, Request
from touchdownd.perception.candidates import Candidate
from touchdownd.records import Detection, GeometricEstimate, GeometricVerdict, Mode
from touchdownd.vehicle.port import VehicleState


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class FakeVehicle:
    """Records what the controller sends; its state is what a test sets."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.mode = "GUIDED"
        self.north = self.east = 0.0
        self.alt = 20.0
        self.tilt = -45.0
        self.sent: list[tuple[str, Any]] = []

    def state(self) -> VehicleState:
        t = self.clock()
        return VehicleState(
            t=t,
            heartbeat_t=t,
            flight_mode=self.mode,
            armed=True,
            in_air=True,
            heading_deg=0.0,
            yaw_rate_deg_s=0.0,
            roll_deg=0.0,
            pitch_deg=0.0,
            altitude_m=self.alt,
            north_m=self.north,
            east_m=self.east,
            battery_pct=80.0,
            gimbal_t=t,
            gimbal_pan_deg=0.0,
            gimbal_tilt_deg=self.tilt,
        )

    async def send_velocity(self, *v: float) -> None:
        self.sent.append(("velocity", v))

    def overloaded(self, now: float) -> bool:
        return False

    def drain_reports(self) -> list[str]:
        return []

    async def send_gimbal(self, target: Any) -> None:
        self.sent.append(("gimbal", target))

    async def land(self) -> None:
        self.sent.append(("land", None))
        self.mode = "LAND"

    async def set_mode(self, mode: str) -> None:
        self.sent.append(("mode", mode))
        self.mode = mode

    async def release_gimbal(self) -> None:
        self.sent.append(("release", None))


class FakeSite:
    """The classify loop as the controller sees it."""

    def __init__(self) -> None:
        self.alive = True
        self.candidates: tuple[Candidate, ...] = ()
        self.candidates_t = -math.inf
        self.candidates_seq = -1
        self.classified: tuple[Any, Any] | None = None  # (SiteEstimate, Telemetry at its capture)
        self.point = None
        self.point_tel = None
        self.wants: list[tuple[bool, Any]] = []
        self.begun = self.ended = 0

    def begin_site(self, view_at: Any) -> None:
        self.begun += 1

    def end_site(self) -> None:
        self.ended += 1

    def want(self, classify: bool, track: Any) -> None:
        self.wants.append((classify, track))


class FakeGeometric:
    def __init__(self) -> None:
        self.alive = True
        self.estimate: GeometricEstimate | None = None
        self.resets = 0
        self.ground_map: Any = None  # the landing's GroundMap (the controller makes it)
        self.ground_frames = 0

    def reset_window(self) -> None:
        self.resets += 1


class Intake:
    def __init__(self) -> None:
        self.queue: deque[Pending] = deque()
        self.replies: list[tuple[bool, str]] = []

    def take(self, now: float, engages: bool = True) -> Pending | None:
        return self.queue.popleft() if self.queue else None

    def engage(self, terrain: bool, pad: str = "") -> None:
        def reply(ok: bool, reason: str, final: bool, late: bool = False) -> None:
            self.replies.append((ok, reason))

        self.queue.append(Pending(Request("engage", "test"), pad, reply, math.inf, terrain=terrain))


def rig(cfg, tmp_path, site: Any = "fake", geometric: Any = "fake") -> SimpleNamespace:
    clock = Clock()
    vehicle = FakeVehicle(clock)
    detect = SimpleNamespace(
        alive=True, last_valid_frame_t=math.inf, detection=None, detection_at=None, pad=cfg.pad, glimpse_t=-math.inf
    )
    detect.reset = lambda: None
    said: list[str] = []

    async def say(text: str, severity: int = 6) -> None:
        said.append(text)

    site = FakeSite() if site == "fake" else site
    geometric = FakeGeometric() if geometric == "fake" else geometric
    intake = Intake()
    c = Controller(
        cfg, vehicle, detect, intake, Recorder(tmp_path / "flights", 5), clock, say, deque(), site, geometric
    )  # type: ignore[arg-type]
    return SimpleNamespace(c=c, clock=clock, vehicle=vehicle, site=site, geo=geometric, intake=intake, said=said)


def tick(r: SimpleNamespace, n: int = 1, dt: float = 0.05) -> None:
    import asyncio

    for _ in range(n):
        asyncio.run(r.c.tick())
        r.clock.t += dt


def engaged(cfg, tmp_path) -> SimpleNamespace:
    """A rig engaged on unmarked ground (one tick after the engage)."""
    r = rig(cfg, tmp_path)
    r.intake.engage(terrain=True)
    tick(r)
    return r


def candidate(pan: float = 10.0, tilt: float = -40.0) -> Candidate:
    p, t = math.radians(pan), math.radians(tilt)
    d = (math.cos(t) * math.cos(p), math.cos(t) * math.sin(p), -math.sin(t))
    return Candidate(320.0, 300.0, d, pan, tilt, 2.0, 5.0, 0.1, 1.0)


def estimate(t: float, altitude_m: float, safety: float, frames: int, safe: bool = True) -> GeometricEstimate:
    v = GeometricVerdict(
        safe=safe,
        reason="",
        altitude_m=altitude_m,
        centre_px=(240.0, 320.0),
        radius_px=50.0,
        outer_radius_px=80.0,
        in_mask_share=1.0,
        protrusion_share=0.0,
        clearance_m=altitude_m,
    )
    return GeometricEstimate(t, 1, "d455", (848, 480), "two-radii", v, safety, frames)


def point_below(r: SimpleNamespace) -> None:
    """The tracked point: the image centre of the newest frame (the camera looks straight down)."""
    w, h = r.c.model.resolution
    tel = r.c.history[-1]
    r.site.point = Detection(tel.t, 1, r.c.model.name, (w, h), "site", (w / 2, h / 2), 0.2, 0.0, (), 100.0)
    r.site.point_tel = tel


def test_an_unmarked_engage_is_refused_without_a_classifier_or_a_depth_source(cfg, tmp_path):
    for site, geo, needle in (
        (None, "fake", "no classifier configured"),
        ("fake", None, "no depth source configured"),
    ):
        r = rig(cfg, tmp_path, site, geo)
        assert needle in (r.c.terrain_refusal() or "")
        r.intake.engage(terrain=True)
        tick(r)
        assert r.c.sup.engagement is Engagement.IDLE
        assert r.intake.replies == [(False, r.c.terrain_refusal())]
        assert any(needle in s for s in r.said)
        assert not [m for m in r.vehicle.sent if m[0] in ("velocity", "mode", "land")], "commanded on a refusal"


def test_an_unmarked_engage_is_refused_while_its_worker_is_down(cfg, tmp_path):
    r = rig(cfg, tmp_path)
    r.geo.alive = False
    r.intake.engage(terrain=True)
    tick(r)
    assert r.c.sup.engagement is Engagement.IDLE
    assert r.intake.replies == [(False, "geometric worker not running")]
    assert not r.vehicle.sent


def test_engaged_on_unmarked_ground_the_loops_hear_what_the_policy_needs(cfg, tmp_path):
    r = engaged(cfg, tmp_path)
    c = r.c
    assert c.sup.engagement is Engagement.ENGAGED and c.terrain
    assert c.policy is not None and c.policy.mode is Mode.STATIC_SEARCH
    assert r.site.begun == 1 and r.geo.resets == 1
    assert r.c.detect.paused  # no pad to look for: the detector takes no frames
    assert r.site.wants[-1] == (True, None)  # searching: classify, track nothing
    assert r.vehicle.sent and r.vehicle.sent[0][0] == "velocity"
    # a candidate in the newest classified frame (number 7): picked, then tracked from that frame
    cand = candidate()
    r.site.candidates, r.site.candidates_t, r.site.candidates_seq = (cand,), r.clock.t, 7
    tick(r)
    assert c.policy.mode is Mode.AIM_CAMERA and c.policy.candidate_id == 1
    assert r.site.wants[-1] == (False, (1, 7, cand))
    assert any("candidate 1 at pan 10" in s for s in r.said)
    # a newer classified frame must not move the track's start frame
    r.site.candidates_seq = 9
    tick(r)
    assert r.site.wants[-1][1][:2] == (1, 7)
    # the displacement is the local position since the engagement (NED)
    r.vehicle.north, r.vehicle.east, r.vehicle.alt = 3.0, -2.0, 18.5
    tick(r)
    assert c.last_inputs.displacement_ned_m == pytest.approx((3.0, -2.0, 1.5))
    # the log is an unmarked one: replay rebuilds this policy from it
    c._end_engagement()
    (log,) = (tmp_path / "flights").glob("flight-*.jsonl")
    recs = [json.loads(line) for line in log.read_text().splitlines()]
    start = next(x for x in recs if x["type"] == "policy_start")
    assert start["policy"] == "unmarked"
    kinds = {x["type"] for x in recs}
    assert {"terrain_inputs", "command", "observation", "mode_change"} <= kinds
    assert r.site.ended == 1
    assert not r.c.detect.paused


def test_each_new_check_starts_a_new_site_window_and_a_safe_verdict_commits(cfg, tmp_path):
    r = engaged(cfg, tmp_path)
    c = r.c
    u = cfg.policy.unmarked
    # put the policy straight into its site descent, the candidate tracked straight below
    pad = dataclasses.replace(c.policy.pad, last_seen_t=r.clock.t)
    c.policy = dataclasses.replace(
        c.policy, pad=pad, mode=Mode.SITE_DESCENT, mode_since=r.clock.t, candidate=candidate(), last_data_t=r.clock.t
    )
    r.vehicle.tilt = -90.0
    tick(r)
    point_below(r)
    resets = r.geo.resets
    lo, hi = cfg.geometric.eval_altitude_m
    r.geo.estimate = estimate(r.clock.t, hi - 0.2, 0.0, 0)
    tick(r)
    assert c.policy.mode is Mode.SITE_CHECK and r.geo.resets == resets + 1
    # through the window: a safe verdict over enough frames at the bottom commits (LAND)
    r.geo.estimate = estimate(r.clock.t, lo - 0.1, 0.95, u.check_min_frames + 2)
    point_below(r)
    tick(r, 3)
    assert c.policy.mode in (Mode.COMMIT, Mode.LANDED)
    assert ("land", None) in r.vehicle.sent
    assert any("geometric check: site safety 0.95" in s for s in r.said)


def test_giving_up_holds_still_then_hands_over_to_the_fallback_never_lands(cfg, tmp_path):
    r = engaged(cfg, tmp_path)
    c = r.c
    u = cfg.policy.unmarked
    r.clock.t += u.max_time_s + 1.0
    tick(r)
    assert c.sup.engagement is Engagement.HOLDING and "gave up" in c.sup.reason
    n = len(r.vehicle.sent)
    tick(r, int(cfg.daemon.safety.hold_s / 0.05) + 5)
    after = r.vehicle.sent[n:]
    assert ("mode", cfg.daemon.safety.fallback_mode) in after
    assert all(m[1] == (0.0, 0.0, 0.0, 0.0) for m in after if m[0] == "velocity"), "moved while giving up"
    assert ("land", None) not in r.vehicle.sent
    assert any("gave_up" in s for s in r.said)


def test_a_dead_classifier_worker_while_engaged_is_a_fault(cfg, tmp_path):
    r = engaged(cfg, tmp_path)
    r.site.alive = False
    tick(r)
    assert r.c.sup.engagement is Engagement.HOLDING
    assert r.vehicle.sent[-1] == ("velocity", (0.0, 0.0, 0.0, 0.0))


def test_a_marked_engage_is_unchanged_by_the_terrain_loops(cfg, tmp_path):
    r = rig(cfg, tmp_path)
    r.intake.engage(terrain=False, pad=cfg.pad)
    tick(r)
    assert r.c.sup.engagement is Engagement.ENGAGED and not r.c.terrain
    assert r.site.begun == 0 and not r.site.wants
    assert type(r.c.policy).__name__ == "PolicyState"


def test_the_displacement_ignores_a_missing_position(cfg, tmp_path):
    r = engaged(cfg, tmp_path)
    r.vehicle.north = math.nan
    tick(r)
    assert np.allclose(r.c.last_inputs.displacement_ned_m, (0.0, 0.0, 0.0))


def test_the_classifier_worker_classifies_with_a_view_then_starts_and_keeps_a_track(cfg):
    """The worker's site operations over its pipe: a classified frame with its view returns its
    candidates (a tuple, maybe empty) and is kept; a start from it finds the point in the next
    frame; tracking follows the ground as it shifts; an unknown start frame is no track."""
    from touchdownd.perception.classifier import DEFAULT_MODEL
    from touchdownd.perception.track import CameraView
    from touchdownd.perception.worker import SITE_CLASSIFY, SITE_START, SITE_TRACK, ClassifierWorker
    from touchdownd.records import Frame

    if not DEFAULT_MODEL.is_file():
        pytest.skip(f"no shipped classifier model at {DEFAULT_MODEL}")
    import cv2

    rng = np.random.default_rng(3)
    tex = cv2.GaussianBlur(rng.normal(0, 1, (520, 680)).astype(np.float32), (0, 0), 2.0)
    big = cv2.normalize(tex, None, 10, 245, cv2.NORM_MINMAX).astype(np.uint8)
    frame = lambda dx, seq: Frame(float(seq), seq, "h20t-wide", np.ascontiguousarray(big[20:500, 20 + dx : 660 + dx]))  # noqa: E731
    view = CameraView(1.0, 0.0, -45.0, 0.0)
    model = cfg.cameras["h20t-wide"]

    def ask(w: ClassifierWorker, f: Frame, op: float, start=None):
        w.submit_site(f, op, view, start)
        res = None
        while res is None:
            res = w.result(5.0)
        assert res.error is None, res.error
        return res

    with ClassifierWorker(camera=model) as w:
        res = ask(w, frame(0, 1), SITE_CLASSIFY)
        assert isinstance(res.candidates, tuple) and res.site is not None
        res = ask(w, frame(0, 2), SITE_START, (1, 320.0, 240.0, 3.0))
        det = res.detection
        assert det is not None and det.pad == "site" and det.frame_size == (640, 480)
        assert det.center_px == pytest.approx((320.0, 240.0), abs=1.0)
        assert det.pixel_size == pytest.approx(6.0 / 86.0, rel=0.3)  # the disc's 6 deg over the ~86 deg view
        # the ground moves 8 px left in the image (the view shifted right): so does the point
        det = ask(w, frame(8, 3), SITE_TRACK).detection
        assert det is not None and det.center_px == pytest.approx((312.0, 240.0), abs=1.5)
        # a start from a frame the worker never classified: no track, said by a None point
        assert ask(w, frame(8, 4), SITE_START, (99, 320.0, 240.0, 3.0)).detection is None
        assert ask(w, frame(8, 5), SITE_TRACK).detection is None


def test_a_tracked_point_on_a_stale_gimbal_attitude_is_no_observation(cfg, tmp_path):
    """Stale is no data: with the gimbal's attitude older than gimbal_timeout_s the tracked point
    gives the policy nothing, however fresh the point."""
    r = engaged(cfg, tmp_path)
    point_below(r)
    tel = r.c.history[-1]
    assert r.c.terrain_observation(tel, r.clock.t, r.vehicle.state()).detected
    stale = dataclasses.replace(r.vehicle.state(), gimbal_t=r.clock.t - cfg.daemon.safety.gimbal_timeout_s - 0.1)
    assert not r.c.terrain_observation(tel, r.clock.t, stale).detected


def test_the_daemon_runs_the_same_ground_map_votes_vetting_shifts_status_and_snapshots(cfg, tmp_path):
    """Issue 28, item 6: engaged on unmarked ground at (0, 0), 20 m up, heading north. The map is
    made at the first position. A classified frame looking straight down whose grid calls all of
    the ground unsafe is voted into the map at the position of its capture, and a candidate from
    that frame pointing straight down is dropped (the fused votes say unsafe) while nothing else is
    lost; depth heights of level ground 2 m east give the site check a level disc to shift to;
    the status socket's ``ground_map`` says what the map holds; the flight log carries its
    snapshots."""
    from touchdownd.groundmap.grid import GroundMap
    from touchdownd.records import SiteEstimate, Telemetry

    r = engaged(cfg, tmp_path)
    c = r.c
    r.vehicle.north, r.vehicle.east, r.vehicle.alt = 0.0, 0.0, 20.0
    tick(r, 3)
    gmap = r.geo.ground_map
    assert isinstance(gmap, GroundMap)
    # a classified frame, straight down, everything unsafe, and its candidate straight below
    t0 = r.clock.t - 0.05
    tel = Telemetry(t=t0, gimbal_pan_deg=0.0, gimbal_tilt_deg=-90.0, zoom=1.0, source=c.model.name,
                    heading_deg=0.0, altitude_m=20.0, roll_deg=0.0, pitch_deg=0.0)  # fmt: skip
    est = SiteEstimate(t0, 5, c.model.name, tuple(c.model.resolution), "m", False, 0.0, 0.0, 4, (0,) * 16)
    r.site.classified = (est, tel)
    below = candidate(0.0, -89.0)
    r.site.candidates, r.site.candidates_t, r.site.candidates_seq = (below,), t0, 5
    tick(r)
    assert gmap.frames >= 1 and float(gmap.p_safe()[gmap.cell_of(0.0, 0.0)]) < 0.2
    assert c.last_inputs.candidates == ()  # the map vetoed it
    assert c.policy.mode is not Mode.AIM_CAMERA
    # with no map evidence (a new frame, all safe) the candidate goes through
    est2 = dataclasses.replace(est, seq=6, t=r.clock.t - 0.05, grid=(100,) * 16)
    r.site.classified = (est2, dataclasses.replace(tel, t=est2.t))
    r.site.candidates, r.site.candidates_t, r.site.candidates_seq = (below,), est2.t, 6
    gmap.logodds[:] = 0.0
    tick(r)
    assert c.last_inputs.candidates == (below,)
    # depth: level ground 2 m east seen (the controller finds discs only while the depth camera runs)
    cn, ce = gmap.centres()
    level = np.hypot(cn, ce - 2.5) <= 2.0
    gmap.count[level], gmap.mean[level], gmap.looked[level] = 20, 0.0, 1
    r.geo.ground_frames += 1
    c.policy = dataclasses.replace(c.policy, mode=Mode.SITE_CHECK)
    inputs = c.terrain_inputs(r.vehicle.state(), r.clock.t)
    assert inputs.shifts_ne_m and all(math.hypot(*v) <= cfg.policy.unmarked.shift_max_m for v in inputs.shifts_ne_m)
    assert inputs.shifts_t == r.clock.t
    st = c.map_status(r.clock.t)
    assert st["frames"] >= 2 and st["with_depth"] == int(level.sum()) and st["level_discs"] >= 1
    c._end_engagement()
    (log,) = (tmp_path / "flights").glob("flight-*.jsonl")
    recs = [json.loads(line) for line in log.read_text().splitlines()]
    snaps = [x for x in recs if x["type"] == "ground_map"]
    assert snaps and snaps[0]["side"] == 48 and len(snaps[0]["p_safe_pct"]) == 48 * 48
