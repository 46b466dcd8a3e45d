"""Flight-log plots: control signals over time, coloured by policy mode.

In the manner of the dissertation's Fig. 27/42: one panel each for the
commanded velocities, yaw rate, gimbal attitude, zoom and pad pixel size,
with the background shaded by the mode the policy was in. Uses matplotlib's
non-interactive Agg backend (no display needed).

matplotlib is the ``plot`` extra (``pip install 'touchdownd[plot]'``; ``touchdownd.extras``),
not part of the aircraft's install: it is imported when a plot is drawn, so this module imports
without it. ``plot_log`` and ``plot_map`` raise ``MissingExtra`` then (``touchdownd plot``: one
line, exit 2); ``plot_run``, the demos' ``plot.png``, skips the plot with a note instead.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from touchdownd.extras import MissingExtra, require
from touchdownd.flightlog import read_log
from touchdownd.records import Mode


def pyplot(what: str = "drawing a flight log's plot") -> Any:
    """``matplotlib.pyplot`` on the Agg backend; without the ``plot`` extra, ``MissingExtra``
    saying ``what`` needs it."""
    matplotlib = require("matplotlib", "plot", what)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colours(plt: Any) -> dict[str, Any]:
    """The background colour of each policy mode."""
    return dict(zip([m.value for m in Mode], plt.get_cmap("tab20").colors[: len(Mode)], strict=False))


def plot_run(out: Path) -> Path | None:
    """The run folder's ``plot.png`` from its ``flight.jsonl`` (the demos': ``touchdownd demo``,
    its PSDK-emulator and unmarked variants); returns its path. Without the ``plot`` extra it
    prints a one-line note on stderr and returns None: the demo flies, and writes the rest of its
    run folder, without matplotlib."""
    try:
        return plot_log(out / "flight.jsonl", out / "plot.png")
    except MissingExtra as e:
        print(f"touchdownd demo: note: no plot.png: {e}", file=sys.stderr, flush=True)
        return None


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
    plt = pyplot()
    colours = _colours(plt)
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
            ax.axvspan(a, b, color=colours.get(m, (0.9, 0.9, 0.9)), alpha=0.35, lw=0)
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
    handles = [plt.Rectangle((0, 0), 1, 1, color=colours.get(m, (0.9, 0.9, 0.9)), alpha=0.5) for m in seen]
    fig.legend(handles, seen, loc="upper center", ncol=min(len(seen), 5), fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return out_path


def plot_map(log_path: Path, out_path: Path) -> Path | None:
    """Write a PNG of the flight log's last ground-map snapshot (issue 28; ``ground_map`` records):
    P(safe) of the fused classifier votes (red unsafe .. green safe, grey unknown), the fused depth
    heights as contours, the vehicle's path (the simulator's ``vehicle`` records, or the daemon's
    displacement from the engagement's origin), where each check began (white), each shift began
    (yellow), each rejection (red x) and the commit (blue). Returns ``out_path``, or None when the
    log holds no snapshot. North up, metres in the local frame."""
    import numpy as np

    plt = pyplot()
    records = list(read_log(log_path))
    snaps = [r for r in records if r["type"] == "ground_map"]
    if not snaps:
        return None
    s = snaps[-1]
    n, block = int(s["side"]), float(s["block_m"])
    on, oe = (float(v) for v in s["origin_ne_m"])
    p = np.array(s["p_safe_pct"], float).reshape(n, n) / 100.0
    h = np.array([np.nan if v is None else v / 100.0 for v in s["height_cm"]], float).reshape(n, n)
    extent = (oe, oe + n * block, on, on + n * block)  # east left..right, north bottom..top (row 0 south)
    fig, ax = plt.subplots(figsize=(8, 8))
    rgb = plt.get_cmap("RdYlGn")(p)[..., :3]
    rgb[np.abs(p - 0.5) < 0.02] = 0.75  # unknown: grey
    ax.imshow(rgb, origin="lower", extent=extent, interpolation="nearest")
    if np.isfinite(h).sum() >= 4:
        e = oe + (np.arange(n) + 0.5) * block
        nn = on + (np.arange(n) + 0.5) * block
        cs = ax.contour(e, nn, np.ma.masked_invalid(h), levels=8, colors="k", linewidths=0.6)
        ax.clabel(cs, fontsize=6, fmt="%.1f")
    # the path and the events, north/east
    path = [(r["t"], r["y_m"], r["x_m"]) for r in records if r["type"] == "vehicle"]
    if not path:
        o = s.get("engaged_origin_ned_m")
        if o is not None and all(v is not None for v in o):
            path = [(r["t"], o[0] + r["displacement_ned_m"][0], o[1] + r["displacement_ned_m"][1])
                    for r in records if r["type"] == "terrain_inputs"]  # fmt: skip
    if path:
        ts = np.array([q[0] for q in path])
        ax.plot([q[2] for q in path], [q[1] for q in path], "-", color="tab:blue", lw=1.2, label="path")

        def at(t: float) -> tuple[float, float]:
            k = int(np.clip(np.searchsorted(ts, t), 0, len(path) - 1))
            return path[k][2], path[k][1]

        marks = {
            "site_check": ("o", "white", "check"),
            "site_shift": ("s", "gold", "shift"),
            "site_rejected": ("x", "red", "rejected"),
            "commit": ("*", "tab:blue", "commit"),
        }
        shown: set[str] = set()
        for r in records:
            if r["type"] != "mode_change" or r["mode"] not in marks or r.get("previous") == r["mode"]:
                continue  # (a change to the same mode: a lost site held, not a new check)
            mk, col, name = marks[r["mode"]]
            x, y = at(r["t"])
            ax.plot(x, y, mk, color=col, mec="k", ms=9, label=None if name in shown else name)
            shown.add(name)
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"ground map at t={s['t']:.1f} s: {s['known']} cells known, {s['with_depth']} with depth")
    fig.tight_layout()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return out_path
