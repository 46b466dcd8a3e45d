"""``touchdownd replay LOG``: the recorded observations, through the policy again.

A flight log (``touchdownd demo`` or the daemon's recorder) holds, per control
tick, the observation the policy saw and the command it gave, and at the start
a ``policy_start`` record with the initial state's camera and zoom and the
cameras the policy had. Replay rebuilds that initial state, feeds every
recorded observation at its recorded time to ``step`` with the *current*
configuration and code, and reports every command (and mode change) that
differs: the openpilot "process replay" idea, for catching behaviour changes.

A log of the unmarked-ground policy (``policy_start`` with ``"policy":
"unmarked"``) also holds, per tick, the ``terrain_inputs`` it read
(candidates, the geometric verdict, the functional altitude, the
displacement); those go to ``touchdownd.policy.unmarked.step`` with the
observation.

A log of the pose-based baseline (``"policy": "pose"``, the simulator's
``--policy pose``) holds, per tick, the ``pose_inputs`` it read (None before
the first pose); those go to ``touchdownd.policy.pose.step``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from touchdownd.config import Config
from touchdownd.flightlog import (
    command_from_json,
    observation_from_json,
    pose_inputs_from_json,
    read_log,
    terrain_inputs_from_json,
)
from touchdownd.policy import pose, unmarked
from touchdownd.policy.machine import Cameras, Context, PolicyState, step
from touchdownd.records import Command, GimbalSetpoint

TOLERANCE = 1e-9


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) and math.isnan(b):
            return True
        return abs(a - b) <= TOLERANCE * max(1.0, abs(a), abs(b))
    if isinstance(a, GimbalSetpoint) and isinstance(b, GimbalSetpoint):
        return a.control is b.control and _same(float(a.value), float(b.value))
    if isinstance(a, int | float) and isinstance(b, int | float) and not isinstance(a, bool):
        return _same(float(a), float(b))
    return bool(a == b)


def command_diff(recorded: Command, replayed: Command) -> dict[str, tuple[Any, Any]]:
    """Fields that differ: name -> (recorded, replayed)."""
    out: dict[str, tuple[Any, Any]] = {}
    for name in (
        "mode",
        "forward_m_s",
        "right_m_s",
        "up_m_s",
        "yaw_rate_deg_s",
        "pan",
        "tilt",
        "zoom",
        "source",
        "land",
    ):
        a, b = getattr(recorded, name), getattr(replayed, name)
        if not _same(a, b):
            out[name] = (_show(a), _show(b))
    return out


def _show(v: Any) -> Any:
    if isinstance(v, GimbalSetpoint):
        return {"control": v.control.value, "value": v.value}
    if hasattr(v, "value"):
        return v.value
    return v


def _context(cfg: Config, start: dict[str, Any]) -> Context:
    rig = start.get("rig")
    if rig and rig in cfg.rigs:
        cams = Cameras.from_config(cfg, cfg.rigs[rig])
    else:
        names = [n for n in start.get("cameras", []) if n in cfg.cameras]
        if not names:
            raise ValueError("policy_start names no camera known to this configuration")
        cams = Cameras.single(cfg.cameras[names[0]])
    return Context(cfg.policy, cams)


def replay(path: Path, cfg: Config, max_differences: int = 20) -> dict[str, Any]:
    """Replay ``path``; returns a JSON-ready summary (``identical`` True/False)."""
    state: PolicyState | unmarked.UnmarkedState | None = None
    ctx: Context | None = None
    uctx: unmarked.UnmarkedContext | None = None
    obs = None
    inputs: unmarked.TerrainInputs | None = None
    inputs_t = math.nan
    pose_policy = False
    pose_in: pose.PoseInputs | None = None
    pose_t = math.nan
    commands = differing = 0
    first: list[dict[str, Any]] = []
    mode_changes = {"recorded": 0, "replayed": 0}
    for rec in read_log(path):
        kind = rec["type"]
        if kind == "policy_start":
            ctx = _context(cfg, rec)
            pose_policy = rec.get("policy") == "pose"
            if rec.get("policy") == "unmarked":
                uctx = unmarked.UnmarkedContext(ctx, cfg.policy.unmarked, cfg.geometric)
                state = unmarked.UnmarkedState.initial(float(rec["t"]), str(rec["source"]), rec.get("zoom"))
            else:
                uctx = None
                state = PolicyState.initial(float(rec["t"]), str(rec["source"]), rec.get("zoom"))
            obs = inputs = pose_in = None
            pose_t = math.nan
        elif kind == "observation" and state is not None:
            obs = observation_from_json(rec)
        elif kind == "terrain_inputs" and state is not None:
            inputs = terrain_inputs_from_json(rec)
            inputs_t = float(rec["t"])
        elif kind == "pose_inputs" and state is not None:
            pose_in = pose_inputs_from_json(rec)
            pose_t = float(rec["t"])
        elif kind == "mode_change" and state is not None:
            mode_changes["recorded"] += 1
        elif kind == "command" and state is not None and ctx is not None:
            if obs is None or obs.t != float(rec["t"]):
                raise ValueError(f"{path}: command at t={rec['t']} has no observation of the same tick")
            recorded = command_from_json(rec)
            if uctx is not None:
                if inputs is None or inputs_t != obs.t:
                    raise ValueError(f"{path}: command at t={rec['t']} has no terrain_inputs of the same tick")
                assert isinstance(state, unmarked.UnmarkedState)
                state, cmd, change = unmarked.step(state, obs, inputs, obs.t, uctx)
            elif pose_policy:
                if pose_t != obs.t:
                    raise ValueError(f"{path}: command at t={rec['t']} has no pose_inputs of the same tick")
                assert isinstance(state, PolicyState)
                state, cmd, change = pose.step(state, obs, pose_in, obs.t, ctx)
            else:
                assert isinstance(state, PolicyState)
                state, cmd, change = step(state, obs, obs.t, ctx)
            if change is not None:
                mode_changes["replayed"] += 1
            commands += 1
            diff = command_diff(recorded, cmd)
            if diff:
                differing += 1
                if len(first) < max_differences:
                    first.append({"t": recorded.t, "mode": recorded.mode.value, "differences": diff})
    if state is None:
        raise ValueError(f"{path}: no policy_start record (a log from before replay existed?)")
    return {
        "log": str(path),
        "commands": commands,
        "differing": differing,
        "identical": differing == 0 and mode_changes["recorded"] == mode_changes["replayed"],
        "mode_changes": mode_changes,
        "first_differences": first,
    }
