"""A multirotor, its gimbal and zoom lens, and the wind, integrated in time.

World frame: x east, y north, z up (m); ``z`` is the height of the landing
gear above the flat ground. Heading clockwise from north (deg).

The autopilot is modelled as a velocity controller: the ground velocity
follows the commanded heading-frame velocity through a first-order lag
(``tau_s``) with acceleration limits; yaw rate likewise. Wind acts as the
part the velocity controller has not yet rejected: the integrator of a real
autopilot cancels steady wind, gusts push the vehicle until it catches up.
We model that as ``wind_susceptibility * (w - w_slow)``, where ``w_slow`` is
the wind low-passed with the controller's integral time, plus a small
residual of the steady wind. It acts in every phase, including the blind
commit descent, where LAND's position hold (a P loop on the position at
which LAND began) pulls the vehicle back after a gust.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from touchdownd.geometry import lens_step
from touchdownd.records import Command, GimbalControl, GimbalSetpoint


@dataclass(frozen=True)
class VehicleParams:
    tau_s: float = 0.6
    yaw_tau_s: float = 0.3
    max_accel_m_s2: float = 3.0
    max_vertical_accel_m_s2: float = 2.0
    max_yaw_accel_deg_s2: float = 90.0
    land_speed_m_s: float = 0.5
    # LAND holds the horizontal position where it began, like ArduPilot's
    # position controller (PSC_POSXY_P default 1.0 /s): drift is corrected
    land_position_gain: float = 1.0
    camera_height_m: float = 0.3
    gimbal_rate_limit_deg_s: float = 60.0
    gimbal_tilt_limits_deg: tuple[float, float] = (-90.0, 0.0)
    gimbal_pan_limits_deg: tuple[float, float] = (-120.0, 120.0)
    gimbal_jitter_deg: float = 0.05


@dataclass(frozen=True)
class WindParams:
    """Steady wind (m/s, from a random direction) and discrete 1-cosine gusts."""

    steady_m_s: float = 0.0
    gust_m_s: float = 0.0
    gust_rate_per_s: float = 0.1
    gust_duration_s: tuple[float, float] = (2.0, 5.0)
    susceptibility: float = 0.08
    integral_time_s: float = 2.0
    steady_residual: float = 0.01


@dataclass
class Wind:
    params: WindParams
    rng: np.random.Generator
    direction_rad: float = 0.0
    slow: np.ndarray = field(default_factory=lambda: np.zeros(2))
    gusts: list[tuple[float, float, np.ndarray]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.direction_rad = float(self.rng.uniform(0, 2 * math.pi))
        self.slow = self.steady()

    def steady(self) -> np.ndarray:
        d = self.direction_rad
        return self.params.steady_m_s * np.array([math.sin(d), math.cos(d)])

    def velocity(self, t: float) -> np.ndarray:
        w = self.steady()
        for t0, dur, vec in self.gusts:
            if t0 <= t <= t0 + dur:
                w = w + vec * 0.5 * (1 - math.cos(2 * math.pi * (t - t0) / dur))
        return w

    def step(self, t: float, dt: float) -> np.ndarray:
        """Advance; returns the disturbance velocity (m/s, world x/y)."""
        p = self.params
        if p.gust_m_s > 0 and self.rng.random() < p.gust_rate_per_s * dt:
            dur = float(self.rng.uniform(*p.gust_duration_s))
            ang = self.direction_rad + float(self.rng.normal(0, 0.5))
            amp = float(self.rng.uniform(0.5, 1.0)) * p.gust_m_s
            self.gusts.append((t, dur, amp * np.array([math.sin(ang), math.cos(ang)])))
        self.gusts = [g for g in self.gusts if t <= g[0] + g[1]]
        w = self.velocity(t)
        self.slow = self.slow + (w - self.slow) * min(1.0, dt / p.integral_time_s)
        return p.susceptibility * (w - self.slow) + p.steady_residual * self.steady()


@dataclass
class GimbalState:
    pan_deg: float = 0.0
    tilt_deg: float = -45.0
    pan_cmd: GimbalSetpoint | None = None
    tilt_cmd: GimbalSetpoint | None = None


def _step_axis(
    angle: float, cmd: GimbalSetpoint | None, dt: float, rate_limit: float, lims: tuple[float, float]
) -> float:
    if cmd is None:
        return angle
    if cmd.control is GimbalControl.ANGLE:
        err = cmd.value - angle
        step = max(-rate_limit * dt, min(rate_limit * dt, err))
    else:
        step = max(-rate_limit, min(rate_limit, cmd.value)) * dt
    return max(lims[0], min(lims[1], angle + step))


@dataclass
class Vehicle:
    """Simulated vehicle state; ``step`` integrates ``dt`` seconds."""

    params: VehicleParams
    wind: Wind
    x: float = 0.0
    y: float = 0.0
    z: float = 10.0
    heading_deg: float = 0.0
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rate_deg_s: float = 0.0
    gimbal: GimbalState = field(default_factory=GimbalState)
    zoom: float = 1.0
    zoom_target: float = 1.0
    source: str = ""
    landing: bool = False
    land_hold: tuple[float, float] | None = None
    landed: bool = False
    command: Command | None = None
    t: float = 0.0
    # the ground's height (m, z up) under (x, y); None: the flat plane z = 0
    ground_m: Callable[[float, float], float] | None = None
    # the velocity (m/s, x east, y north, z up) at touchdown: a landing sets down slowly and
    # vertically, a vehicle that meets rising ground while flying hits it
    touchdown_velocity: tuple[float, float, float] | None = None

    def apply(self, cmd: Command) -> None:
        """Latch a command (what an autopilot does with a setpoint)."""
        self.command = cmd
        if cmd.pan is not None:
            self.gimbal.pan_cmd = cmd.pan
        if cmd.tilt is not None:
            self.gimbal.tilt_cmd = cmd.tilt
        if cmd.zoom is not None:
            self.zoom_target = cmd.zoom
        if cmd.land and not self.landing:
            self.landing = True
            self.land_hold = (self.x, self.y)

    def camera_position(self) -> tuple[float, float, float]:
        return self.x, self.y, self.z + self.params.camera_height_m

    def step(self, dt: float, zoom_limits: tuple[float, float], zoom_rate_per_s: float) -> None:
        p = self.params
        self.t += dt
        if self.landed:
            return
        h = math.radians(self.heading_deg)
        fwd = np.array([math.sin(h), math.cos(h), 0.0])
        right = np.array([math.cos(h), -math.sin(h), 0.0])
        c = self.command
        if self.landing:
            hx, hy = self.land_hold if self.land_hold is not None else (self.x, self.y)
            k = p.land_position_gain
            target = np.array([k * (hx - self.x), k * (hy - self.y), -p.land_speed_m_s])
            yaw_target = 0.0
        elif c is None:
            target, yaw_target = np.zeros(3), 0.0
        else:
            target = c.forward_m_s * fwd + c.right_m_s * right + np.array([0.0, 0.0, c.up_m_s])
            yaw_target = c.yaw_rate_deg_s
        acc = (target - self.velocity) / p.tau_s
        ah = acc[:2]
        n = float(np.hypot(*ah))
        if n > p.max_accel_m_s2:
            acc[:2] = ah * (p.max_accel_m_s2 / n)
        acc[2] = max(-p.max_vertical_accel_m_s2, min(p.max_vertical_accel_m_s2, acc[2]))
        self.velocity = self.velocity + acc * dt
        yacc = (yaw_target - self.yaw_rate_deg_s) / p.yaw_tau_s
        yacc = max(-p.max_yaw_accel_deg_s2, min(p.max_yaw_accel_deg_s2, yacc))
        self.yaw_rate_deg_s += yacc * dt
        disturbance = self.wind.step(self.t, dt)
        self.x += (self.velocity[0] + disturbance[0]) * dt
        self.y += (self.velocity[1] + disturbance[1]) * dt
        self.z += self.velocity[2] * dt
        self.heading_deg = (self.heading_deg + self.yaw_rate_deg_s * dt) % 360.0
        g = self.gimbal
        g.pan_deg = _step_axis(g.pan_deg, g.pan_cmd, dt, p.gimbal_rate_limit_deg_s, p.gimbal_pan_limits_deg)
        g.tilt_deg = _step_axis(g.tilt_deg, g.tilt_cmd, dt, p.gimbal_rate_limit_deg_s, p.gimbal_tilt_limits_deg)
        zt = max(zoom_limits[0], min(zoom_limits[1], self.zoom_target))
        self.zoom = lens_step(self.zoom, zt, zoom_rate_per_s, dt)
        ground = 0.0 if self.ground_m is None else self.ground_m(self.x, self.y)
        if self.z <= ground:
            self.z = ground
            self.touchdown_velocity = (float(self.velocity[0]), float(self.velocity[1]), float(self.velocity[2]))
            self.velocity = np.zeros(3)
            self.landed = True
