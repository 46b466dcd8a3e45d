"""Command line: ``touchdownd demo``, ``touchdownd bench landing``, ``touchdownd plot``.

Thin on purpose: argument parsing and printing; the work is in
``touchdownd.sim``, ``touchdownd.bench`` and ``touchdownd.plot``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from touchdownd.config import ConfigError, load_config


def _demo(args: argparse.Namespace) -> int:
    from touchdownd.plot import plot_log
    from touchdownd.records import ModeChange
    from touchdownd.sim.runner import run
    from touchdownd.sim.scenarios import get_scenario

    scenario = get_scenario(args.scenario)
    cfg = load_config(args.config)
    out = Path(args.out) if args.out else Path("runs") / f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    print(f"touchdownd demo: scenario {scenario.name} (seed {args.seed}): {scenario.description}", flush=True)

    def progress(c: ModeChange) -> None:
        print(f"  {c.t:7.2f} s  {c.previous.value:>20} -> {c.mode.value:<20} {c.reason}", flush=True)

    res = run(scenario, args.seed, cfg, out_dir=out, on_mode=progress, video=not args.no_video)
    plot_log(out / "flight.jsonl", out / "plot.png")
    summary = {
        "landed": res.landed,
        "success": res.success,
        "error_m": None if res.error_m is None else round(res.error_m, 4),
        "time_s": res.time_s,
        "mode_sequence": res.mode_sequence,
        "reason": res.reason,
        "scenario": res.scenario,
        "seed": res.seed,
        "start": res.start,
        "frames_processed": res.frames_processed,
        "frames_dropped": res.frames_dropped,
        "sim_speedup": round(res.time_s / res.wall_s, 2) if res.wall_s > 0 else None,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    err = "n/a" if res.error_m is None else f"{res.error_m:.3f} m"
    print(f"{'landed' if res.landed else 'did not land'}: error {err}, {res.time_s:.1f} s simulated ({res.reason})")
    print(out.resolve())
    return 0 if res.success else 1


def _bench(args: argparse.Namespace) -> int:
    from touchdownd.bench import bench_landing

    summary = bench_landing(args.scenario, args.runs, args.seed, args.jobs, args.config)
    text = json.dumps(summary, indent=2)
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    return 0


def _plot(args: argparse.Namespace) -> int:
    from touchdownd.plot import plot_log

    log = Path(args.log)
    out = Path(args.out) if args.out else log.with_suffix(".png")
    print(plot_log(log, out))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from touchdownd.sim.scenarios import SCENARIOS

    p = argparse.ArgumentParser(prog="touchdownd", description="Autonomous multirotor landing on marked pads.")
    p.add_argument("--config", default=None, help="configuration YAML (default: config/default.yaml)")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="fly one simulated landing and write a run folder")
    d.add_argument("--out", help="run folder (default runs/<scenario>-<time>)")
    d.add_argument("--scenario", default="demo", choices=sorted(SCENARIOS))
    d.add_argument("--seed", type=int, default=1)
    d.add_argument("--no-video", action="store_true", help="skip camera.mp4 (the frame strip is always written)")
    d.set_defaults(func=_demo)
    b = sub.add_parser("bench", help="benchmarks that print a JSON summary")
    bsub = b.add_subparsers(dest="bench", required=True)
    bl = bsub.add_parser("landing", help="N seeded closed-loop landings of a scenario")
    bl.add_argument("--runs", type=int, default=10)
    bl.add_argument("--seed", type=int, default=0)
    bl.add_argument("--scenario", default="nominal", choices=sorted(SCENARIOS))
    bl.add_argument("--jobs", type=int, default=None, help="parallel processes (default: all cores)")
    bl.add_argument("--json", help="also write the summary here")
    bl.set_defaults(func=_bench)
    pl = sub.add_parser("plot", help="PNG of a flight log's control signals by mode")
    pl.add_argument("log")
    pl.add_argument("--out")
    pl.set_defaults(func=_plot)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "runs", 1) < 1:
        print("touchdownd: error: --runs must be at least 1", file=sys.stderr)
        return 2
    try:
        return int(args.func(args))
    except ConfigError as e:
        print(f"touchdownd: config error: {e}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as e:
        print(f"touchdownd: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
