"""Named closed-loop scenarios and their seeded random starts.

Start geometry follows the dissertation's flight protocol: 5-168 m
horizontally and 5-102 m above the pad. Distance and height are drawn
together (elevation 25-60 deg, height clipped to 5-102 m) because a pad seen
at a grazing angle from far away is invisible to any camera.

The operator's zoom: the source pilots set the zoom so the pad showed in
the frame before handing over. Starts within ``far_m`` (50 m) use zoom 1,
with any heading; beyond, the smallest zoom at which the pad spans at
least ``min_start_px`` pixels in its foreshortened (smaller) image extent
in the full-resolution frame (a 1 m pad decodes from ~30-40 px there:
``touchdownd bench decode-range``), facing the pad within +-30 deg with the
gimbal on it (the operator looked at the pad to set the zoom).

A scenario may fly several camera rigs (``rigs``): seed ``n`` flies
``rigs[n % len(rigs)]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from touchdownd.config import CameraModel, Config
from touchdownd.geometry import focal_px
from touchdownd.sim.render import Appearance
from touchdownd.sim.vehicle import VehicleParams, WindParams


@dataclass(frozen=True)
class Start:
    """Initial vehicle state relative to a pad at the origin (world ENU)."""

    x: float
    y: float
    z: float
    heading_deg: float
    gimbal_pan_deg: float
    gimbal_tilt_deg: float
    zoom: float
    source: str
    pad_heading_deg: float
    ground: str

    @property
    def distance_m(self) -> float:
        return math.hypot(self.x, self.y)


@dataclass(frozen=True)
class Scenario:
    """A family of closed-loop runs; ``sample`` draws one start per seed."""

    name: str
    description: str
    pad: str = "visual-concentric"
    night: bool = False
    distance_m: tuple[float, float] = (5.0, 168.0)
    height_m: tuple[float, float] = (5.0, 102.0)
    elevation_deg: tuple[float, float] = (25.0, 60.0)
    far_m: float = 50.0
    far_heading_spread_deg: float = 30.0
    min_start_px: float = 40.0
    rigs: tuple[str, ...] = ()  # camera rigs flown in turn by seed (empty: the config's rig)
    wind: WindParams = field(default_factory=WindParams)
    latency_s: float = 0.05
    detect_rate_hz: float = 15.0
    frame_rate_hz: float = 30.0
    appearance: Appearance = field(default_factory=Appearance)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    grounds: tuple[str, ...] = ("grass", "gravel", "lava")
    antagonistic: bool = False
    bad_frame_rate: float = 0.0  # fraction of frames replaced by empty / wrong-size / corrupt ones
    time_limit_s: float = 600.0
    fixed_start: tuple[float, float, float] | None = None  # (distance, height, heading offset)

    def sample(self, rng: np.random.Generator, cfg: Config) -> Start:
        rig = cfg.camera_rig
        ground = self.grounds[int(rng.integers(len(self.grounds)))]
        pad_heading = float(rng.uniform(0, 360))
        if self.fixed_start is not None:
            d, h, off = self.fixed_start
        else:
            d = float(rng.uniform(*self.distance_m))
            e = math.radians(float(rng.uniform(*self.elevation_deg)))
            h = float(np.clip(d * math.tan(e), *self.height_m))
            off = None
        bearing = float(rng.uniform(0, 360))  # from the pad to the vehicle
        x, y = d * math.sin(math.radians(bearing)), d * math.cos(math.radians(bearing))
        to_pad = (bearing + 180.0) % 360.0
        if self.night:
            source = rig.ir
        else:
            source = rig.zoom or rig.wide
        cam = cfg.cameras[source]
        z_cam = h + self.vehicle.camera_height_m
        tilt_to_pad = -math.degrees(math.atan2(z_cam, d))
        if off is not None:
            heading = (to_pad + off) % 360.0
        elif d > self.far_m:
            heading = (to_pad + float(rng.uniform(-self.far_heading_spread_deg, self.far_heading_spread_deg))) % 360.0
        else:
            heading = float(rng.uniform(0, 360))
        zoom = 1.0 if d <= self.far_m else operator_zoom(cam, d, z_cam, cfg.landing_pad.extent_m, self.min_start_px)
        if d > self.far_m and off is None:
            pan = ((to_pad - heading + 180.0) % 360.0) - 180.0
            pan_g, tilt_g = pan, tilt_to_pad
        else:
            pan_g, tilt_g = cfg.policy.search.static_pan_deg, cfg.policy.search.static_tilt_deg
        return Start(x, y, h, heading, pan_g, tilt_g, zoom, source, pad_heading, ground)


def operator_zoom(cam: CameraModel, distance_m: float, camera_height_m: float, pad_m: float, min_px: float) -> float:
    """Smallest zoom at which the pad spans ``min_px`` in its smaller image extent."""
    if cam.zoom_max <= 1.0:
        return 1.0
    rng_m = math.hypot(distance_m, camera_height_m)
    foreshortening = camera_height_m / rng_m
    fx, _ = focal_px(cam, 1.0, cam.resolution)
    px_at_1 = fx * pad_m / rng_m * foreshortening
    return float(np.clip(min_px / px_at_1, cam.zoom_min, cam.zoom_max))


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            name="demo",
            description="the README demo: 30 m from the pad at 15 m, facing away; visual pad, light noise",
            fixed_start=(30.0, 15.0, 150.0),
            grounds=("grass",),
        ),
        Scenario(
            name="nominal",
            description="5-168 m away, 5-102 m up, visual concentric pad, zoom + wide cameras, light noise",
        ),
        Scenario(
            name="close",
            description="nominal conditions, starts within 30 m and at most 15 m up, any heading",
            distance_m=(5.0, 30.0),
            height_m=(5.0, 15.0),
        ),
        Scenario(
            name="windy",
            description="nominal with 5 m/s wind, 3 m/s gusts, 150 ms latency, stronger noise and blur",
            wind=WindParams(steady_m_s=5.0, gust_m_s=3.0, gust_rate_per_s=0.15),
            latency_s=0.15,
            appearance=Appearance(noise_sigma=5.0, exposure_s=1.0 / 125.0),
            vehicle=VehicleParams(gimbal_jitter_deg=0.15),
        ),
        Scenario(
            name="ir-active",
            description="night, IR camera only, heated 36h11 pad (0.8 m), start <= 15 m away and <= 15 m up",
            pad="ir-active",
            night=True,
            distance_m=(3.0, 15.0),
            height_m=(5.0, 15.0),
            appearance=Appearance(noise_sigma=3.0, exposure_s=1.0 / 60.0),
            grounds=("grass", "gravel"),
        ),
        Scenario(
            name="ir-passive",
            description="night, IR camera only, unheated aluminium pad (inverted, occluded below ~2 m)",
            pad="ir-passive",
            night=True,
            distance_m=(3.0, 15.0),
            height_m=(5.0, 15.0),
            appearance=Appearance(noise_sigma=3.0, exposure_s=1.0 / 60.0),
            grounds=("grass", "gravel"),
        ),
        Scenario(
            name="fixed-lens",
            description="fixed 1080p cameras (62 and 81 deg, no zoom), 1 m pad, 20-45 m away, 10-25 m up, any heading",
            rigs=("fixed-62-1080p", "fixed-81-1080p"),
            distance_m=(20.0, 45.0),
            height_m=(10.0, 25.0),
        ),
        Scenario(
            name="bad-frames",
            description="the demo geometry with 10 % of frames empty, wrong-sized or corrupt",
            fixed_start=(20.0, 12.0, 20.0),
            bad_frame_rate=0.1,
        ),
        Scenario(
            name="antagonistic",
            description="pad hidden 2-8 s and moved up to 5 m, once during approach and once during descent",
            distance_m=(10.0, 40.0),
            height_m=(8.0, 25.0),
            antagonistic=True,
        ),
    )
}


def with_pad(scenario: Scenario, pad: str | None, cfg: Config) -> Scenario:
    """``scenario`` flying the config's pad ``pad`` instead of its own (None: as it is)."""
    if pad is None:
        return scenario
    if pad not in cfg.pads:
        raise ValueError(f"--pad {pad!r}: not in pads.yaml ({', '.join(sorted(cfg.pads))})")
    return replace(scenario, pad=pad)


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; expected one of {', '.join(SCENARIOS)}") from None
