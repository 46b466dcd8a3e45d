"""Flight-log plots: control signals over time, coloured by policy mode.

In the manner of the dissertation's Fig. 27/42: one panel each for the
commanded velocities, yaw rate, gimbal attitude, zoom and pad pixel size,
with the background shaded by the mode the policy was in. Uses matplotlib's
non-interactive Agg backend (no display needed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from touchdownd.flightlog import read_log  # noqa: E402
from touchdownd.records import Mode  # noqa: E402

_COLOURS = dict(
    zip(
        [m.value for m in Mode],
        plt.get_cmap("tab20").colors[: len(Mode)],
        strict=False,
    )
)


def _series(records: list[dict[str, Any]], kind: str, *keys: str) -> tuple[list[float], list[list[float]]]:
    ts: list[float] = []
    cols: list[list[float]] = [[] for _ in keys]
    for r in records:
        if r["type"] != kind:
            continue
        ts.append(r["t"])
        for c, k in zip(cols, keys, strict=True):
            v = r
            for part in k.split("."):
                v = v.get(part) if isinstance(v, dict) else None
            c.append(float("nan") if v is None else float(v))
    return ts, cols


def plot_log(log_path: Path, out_path: Path) -> Path:
    """Write a PNG of the flight log's control signals; returns ``out_path``."""
    records = list(read_log(log_path))
    if not any(r["type"] == "command" for r in records):
        raise ValueError(f"{log_path}: no command records to plot")
    t_cmd, (fwd, right, up, yaw) = _series(records, "command", "forward_m_s", "right_m_s", "up_m_s", "yaw_rate_deg_s")
    t_tel, (pan, tilt, zoom) = _series(records, "telemetry", "gimbal_pan_deg", "gimbal_tilt_deg", "zoom")
    t_det, (sp,) = _series(records, "detection", "pixel_size")
    modes = [(r["t"], r["mode"]) for r in records if r["type"] == "command"]
    fig, axes = plt.subplots(5, 1, figsize=(11, 11), sharex=True)
    spans: list[tuple[float, float, str]] = []
    start_t, cur = modes[0]
    for t, m in modes[1:]:
        if m != cur:
            spans.append((start_t, t, cur))
            start_t, cur = t, m
    spans.append((start_t, modes[-1][0], cur))
    for ax in axes:
        for a, b, m in spans:
            ax.axvspan(a, b, color=_COLOURS.get(m, (0.9, 0.9, 0.9)), alpha=0.35, lw=0)
        ax.grid(alpha=0.3)
    axes[0].plot(t_cmd, fwd, label="forward")
    axes[0].plot(t_cmd, right, label="right")
    axes[0].plot(t_cmd, up, label="up")
    axes[0].set_ylabel("velocity cmd (m/s)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].plot(t_cmd, yaw, color="k")
    axes[1].set_ylabel("yaw rate cmd (deg/s)")
    axes[2].plot(t_tel, pan, label="pan")
    axes[2].plot(t_tel, tilt, label="tilt")
    axes[2].set_ylabel("gimbal (deg)")
    axes[2].legend(loc="upper right", fontsize=8)
    axes[3].plot(t_tel, zoom, color="tab:purple")
    axes[3].set_ylabel("zoom factor")
    axes[4].plot(t_det, sp, ".", ms=2, color="tab:green")
    axes[4].set_ylabel("pad size S_p")
    axes[4].set_xlabel("time (s)")
    seen = list(dict.fromkeys(m for _, _, m in spans))
    handles = [plt.Rectangle((0, 0), 1, 1, color=_COLOURS.get(m, (0.9, 0.9, 0.9)), alpha=0.5) for m in seen]
    fig.legend(handles, seen, loc="upper center", ncol=min(len(seen), 5), fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return out_path
