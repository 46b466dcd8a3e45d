"""Command line: ``touchdownd demo``, ``touchdownd bench landing``, ``touchdownd check``, ``touchdownd plot``.

Thin on purpose: argument parsing and printing; the work is in
``touchdownd.sim``, ``touchdownd.bench``, ``touchdownd.check`` and ``touchdownd.plot``.

A user's mistake (a missing or unreadable file, a directory where a file was expected, a value
out of range: ``ValueError``, ``ConfigError``, ``FileNotFoundError``, ``PermissionError``,
``IsADirectoryError``, ``NotADirectoryError``) is one line, ``touchdownd: error: ...``, and exit
code 2 (``main``); so is a tooling command run without the optional extra it needs
(``touchdownd.extras.MissingExtra``: ``touchdownd terrain build: reading a LAS/LAZ survey needs the
'terrain' extra: pip install 'touchdownd[terrain]' ...``). Anything else is a bug and keeps its
traceback. Once ``touchdownd run`` hands control to the daemon's loop nothing is caught here: the
daemon's own handling decides, and what escapes it is shown whole.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

from touchdownd.config import ConfigError, load_config
from touchdownd.extras import MissingExtra


def _demo(args: argparse.Namespace) -> int:
    from touchdownd.plot import plot_run
    from touchdownd.records import ModeChange
    from touchdownd.sim.runner import run
    from touchdownd.sim.scenarios import get_scenario, with_pad

    if args.scenario == "unmarked":
        if args.vehicle != "sim":
            raise ValueError("--vehicle psdk-emulator flies marked pads only (not --scenario unmarked)")
        if args.policy != "angles":
            raise ValueError("--policy pose flies marked pads only (not --scenario unmarked)")
        return _demo_unmarked(args)
    for opt in ("survey", "ortho", "ortho_world", "water", "area", "val_of", "units", "model"):
        if getattr(args, opt) is not None:
            raise ValueError(f"--{opt.replace('_', '-')} is for --scenario unmarked only")
    scenario = get_scenario(args.scenario)
    if args.pad is not None and args.vehicle != "sim":
        raise ValueError("--pad is for the simulator's demo (--vehicle sim)")
    if args.policy != "angles" and args.vehicle != "sim":
        raise ValueError("--policy pose is the simulator's baseline (--vehicle sim)")
    if args.vehicle == "psdk-emulator":
        return _demo_psdk(args)
    cfg = load_config(args.config)
    scenario = with_pad(scenario, args.pad, cfg)
    out = Path(args.out) if args.out else Path("runs") / f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    print(f"touchdownd demo: scenario {scenario.name} (seed {args.seed}): {scenario.description}", flush=True)

    def progress(c: ModeChange) -> None:
        print(f"  {c.t:7.2f} s  {c.previous.value:>20} -> {c.mode.value:<20} {c.reason}", flush=True)

    res = run(scenario, args.seed, cfg, out_dir=out, on_mode=progress, video=not args.no_video, policy=args.policy)
    plot_run(out)  # plot.png; without the plot extra, a note instead
    summary = {
        "landed": res.landed,
        "success": res.success,
        "error_m": None if res.error_m is None else round(res.error_m, 4),
        "time_s": res.time_s,
        "mode_sequence": res.mode_sequence,
        "reason": res.reason,
        "scenario": res.scenario,
        "seed": res.seed,
        "policy": res.policy,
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


def _demo_psdk(args: argparse.Namespace) -> int:
    """The demo through the DJI shim (``touchdownd.psdk.demo``): the real daemon, the emulator, H.264."""
    import asyncio

    from touchdownd.psdk.demo import fly

    out = Path(args.out) if args.out else Path("runs") / f"psdk-{args.scenario}-{time.strftime('%Y%m%d-%H%M%S')}"
    print(
        f"touchdownd demo: scenario {args.scenario} (seed {args.seed}) through the PSDK shim "
        "(the daemon <-> bridge protocol <-> emulator, H.264 live view; real time)",
        flush=True,
    )
    prev = ["idle"]

    def progress(t: float, mode: str) -> None:
        print(f"  {t:7.2f} s  {prev[0]:>20} -> {mode:<20}", flush=True)
        prev[0] = mode

    s = asyncio.run(fly(args.seed, args.scenario, out, video=not args.no_video, on_mode=progress, config=args.config))
    err = "n/a" if s["error_m"] is None else f"{s['error_m']:.3f} m"
    print(f"{'landed' if s['landed'] else 'did not land'}: error {err}, {s['time_s']} s ({s['reason']})")
    print(out.resolve())
    return 0 if s["success"] else 1


def _demo_unmarked(args: argparse.Namespace) -> int:
    from touchdownd.bench_unmarked import SurveyArea, demo_unmarked
    from touchdownd.records import ModeChange

    _check_inputs(args)
    where = SurveyArea.from_args(args)
    out = Path(args.out) if args.out else Path("runs") / f"unmarked-{time.strftime('%Y%m%d-%H%M%S')}"
    print(f"touchdownd demo: unmarked ground on {args.survey} (seed {args.seed})", flush=True)

    def progress(c: ModeChange) -> None:
        print(f"  {c.t:7.2f} s  {c.previous.value:>20} -> {c.mode.value:<20} {c.reason}", flush=True)

    s = demo_unmarked(
        where, args.seed, out, args.model, args.config, video=not args.no_video, on_mode=progress,
        ground_map=args.ground_map,
    )  # fmt: skip
    td = s["touchdown"]
    where = (
        "no touchdown" if td is None else f"touchdown label_safe={td['label_safe']} vehicle_safe={td['vehicle_safe']}"
    )
    print(f"{s['outcome']}: {where}, {s['time_s']:.1f} s simulated ({s['reason']})")
    print(out.resolve())
    return 0 if s["safe_landing"] or s["outcome"] == "gave_up" else 1


def _survey_args(p: argparse.ArgumentParser, pre: str) -> None:
    """The unmarked-ground scenario's survey options (demo and bench landing)."""
    p.add_argument("--survey", help=pre + "the LAS/LAZ survey to land on (its first use: the terrain extra)")
    p.add_argument("--ortho", help=pre + "its orthophoto")
    p.add_argument("--ortho-world", help=pre + "the orthophoto's world file")
    p.add_argument("--water", help=pre + "GeoJSON water polygons (survey CRS units)")
    p.add_argument("--area", help=pre + "xmin,ymin,xmax,ymax (survey CRS units): start only there")
    p.add_argument("--val-of", help=pre + "a data set directory: start only in its validation blocks")
    p.add_argument("--units", choices=["m", "ft", "us-ft"], help=pre + "the survey's CRS unit, if not in the file")
    p.add_argument("--model", help=pre + "TFLite classifier (default: the shipped one)")
    p.add_argument(
        "--ground-map",
        action="store_true",
        help=pre + "experimental: candidates are the map's own safe discs in view, not each frame's candidates "
        "vetted by the map (the default)",
    )


def _markers_ambiguity(args: argparse.Namespace) -> int:
    from touchdownd.markers.ambiguity import read_series, summary

    out = summary(read_series(args.series), args.theta_l, args.theta_a)
    _print_json({"series": str(args.series), **out}, args.json)
    return 0


def _markers_flips(args: argparse.Namespace) -> int:
    from touchdownd.markers.ambiguity import flips_by_off_nadir

    _print_json(flips_by_off_nadir([Path(p) for p in args.logs], args.band_deg), args.json)
    return 0


def _markers_study(args: argparse.Namespace) -> int:
    from touchdownd.markers.study import run_study

    if not 0.2 <= args.seconds <= 6.0:
        raise ValueError("--seconds must be 0.2-6 (each trajectory takes 6 s)")
    _print_json(run_study(args.seed, args.seconds), args.json)
    return 0


def _markers_whycode(args: argparse.Namespace) -> int:
    import cv2

    from touchdownd.perception.whycode import id_count, marker_image, marker_svg

    n = id_count(args.bits)
    try:
        ids = list(range(1, n + 1)) if args.ids == "all" else [int(v) for v in args.ids.split(",")]
    except ValueError:
        raise ValueError(f"--ids {args.ids!r}: expected comma-separated integers or all") from None
    bad = [i for i in ids if not 1 <= i <= n]
    if bad:
        raise ValueError(f"--ids {bad}: {args.bits}-bit WhyCode has IDs 1..{n}")
    if not 64 <= args.png_px <= 8192:
        raise ValueError("--png-px must be 64-8192")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for i in ids:
        stem = out / f"whycode-{args.bits}bit-id{i:02d}"
        stem.with_suffix(".svg").write_text(marker_svg(i, args.bits, args.diameter_mm))
        cv2.imwrite(str(stem.with_suffix(".png")), marker_image(i, args.bits, args.png_px))
    print(f"{len(ids)} WhyCode {args.bits}-bit markers (SVG, PNG) in {out.resolve()}")
    return 0


def _terrain_build(args: argparse.Namespace) -> int:
    from touchdownd.terrain.model import BuildParams, build_from_files

    _check_inputs(args, positional=("survey",))
    model = build_from_files(
        args.survey,
        args.ortho,
        args.ortho_world,
        args.water,
        args.units,
        args.crs_wkt,
        BuildParams(resolution_m=args.resolution, grey=args.grey),
    )
    out = Path(args.out)
    model.save(out)
    model.write_previews(out)
    summary = {k: v for k, v in model.meta.items() if k != "crs_wkt"}
    summary["out"] = str(out.resolve())
    _print_json(summary, None)
    return 0


def _terrain_render(args: argparse.Namespace) -> int:
    from touchdownd.terrain.dataset import render_dataset

    cfg = load_config(args.config)
    if args.camera not in cfg.cameras:
        raise ValueError(f"--camera {args.camera!r}: not in cameras.yaml ({', '.join(sorted(cfg.cameras))})")
    if args.images < 1:
        raise ValueError("--images must be at least 1")
    summary = render_dataset(
        args.terrain,
        args.out,
        args.images,
        args.seed,
        cfg.cameras[args.camera],
        args.block_m,
        args.val_fraction,
        jobs=args.jobs,
        colour=args.colour,
    )
    _print_json(summary, None)
    return 0


def _train_classifier(args: argparse.Namespace) -> int:
    from touchdownd.train.classifier import train_classifier

    cmd = "touchdownd train classifier " + " ".join(sys.argv[3:]) if len(sys.argv) > 3 else None
    card = train_classifier(
        args.data,
        args.out,
        seed=args.seed,
        base=args.base,
        depth=args.depth,
        epochs=args.epochs,
        steps_per_epoch=args.steps,
        batch=args.batch,
        budget_s=args.budget_s,
        learning_rate=args.lr,
        limit=args.limit,
        size=args.size,
        command=cmd,
        unsafe_weight=args.unsafe_weight,
        checkpoint=args.checkpoint,
        colour=args.colour,
    )
    _print_json({k: v for k, v in card.items() if k not in ("data",)}, None)
    return 0


def _train_evaluate(args: argparse.Namespace) -> int:
    from touchdownd.train.evaluate import evaluate

    _check_inputs(args)
    _print_json(evaluate(args.data, args.model, args.split, args.limit, args.ceiling), args.json)
    return 0


def _train_ceiling(args: argparse.Namespace) -> int:
    from touchdownd.train.ceiling import train_ceiling

    card = train_ceiling(
        args.data,
        args.out,
        seed=args.seed,
        per_image=args.per_image,
        rounds=args.rounds,
        leaves=args.leaves,
        train_limit=args.limit,
        val_limit=args.val_limit,
        threads=args.threads,
        colour=args.colour,
    )
    _print_json(card, None)
    return 0


def _train_ceiling_nadir(args: argparse.Namespace) -> int:
    from touchdownd.train.ceiling import nadir_ceiling

    _check_inputs(args)
    out = nadir_ceiling(
        args.terrain, args.ortho, args.ortho_world, args.split_of, seed=args.seed, train_cells=args.cells,
        rounds=args.rounds, leaves=args.leaves, threads=args.threads,
    )  # fmt: skip
    _print_json(out, args.json)
    return 0


def _bench_terrain(args: argparse.Namespace) -> int:
    from touchdownd.bench_terrain import bench_terrain

    _check_inputs(args)
    summary = bench_terrain(
        args.survey,
        args.sites,
        args.seed,
        ortho=args.ortho,
        ortho_world=args.ortho_world,
        water=args.water,
        area=args.area,
        model_path=args.model,
        units=args.units,
        val_of=args.val_of,
        rate_hz=args.classifier_rate,
        oracle=args.oracle,
        method=args.method,
        stereo_camera=args.stereo_camera,
        depth_size=args.depth_size,
        grey=args.grey,
        ceiling=args.ceiling,
    )
    _print_json(summary, args.json)
    return 0


def _bench_render(args: argparse.Namespace) -> int:
    from touchdownd.bench_terrain import bench_render

    _check_inputs(args)
    _print_json(
        bench_render(args.survey, args.frames, args.seed, args.ortho, args.ortho_world, args.water, args.units),
        args.json,
    )
    return 0


def _classify(args: argparse.Namespace) -> int:
    from touchdownd.perception.overlay import classify_path

    _check_inputs(args)
    _print_json(classify_path(args.input, args.out, args.model, args.edgetpu), None)
    return 0


def _classify_stereo(args: argparse.Namespace) -> int:
    from touchdownd.perception.overlay import classify_pairs

    _check_inputs(args)
    try:
        gravity = tuple(float(v) for v in args.gravity.split(","))
    except ValueError:
        raise SystemExit(f"--gravity {args.gravity!r}: expected gx,gy,gz") from None
    _print_json(classify_pairs(args.input, args.stereo_camera, args.out, gravity, args.model), None)
    return 0


def _bench(args: argparse.Namespace) -> int:
    from touchdownd.bench import bench_landing

    if args.scenario == "unmarked":
        if args.vehicle != "sim":
            raise ValueError("--vehicle psdk-emulator flies marked pads only (not --scenario unmarked)")
        if args.policy != "angles":
            raise ValueError("--policy pose flies marked pads only (not --scenario unmarked)")
        return _bench_unmarked(args)
    for opt in ("survey", "ortho", "ortho_world", "water", "area", "val_of", "units", "model"):
        if getattr(args, opt) is not None:
            raise ValueError(f"--{opt.replace('_', '-')} is for --scenario unmarked only")
    if args.vehicle == "psdk-emulator":
        if args.pad is not None:
            raise ValueError("--pad is for the simulator's bench (--vehicle sim)")
        if args.policy != "angles":
            raise ValueError("--policy pose is the simulator's baseline (--vehicle sim)")
        from touchdownd.psdk.demo import bench_landing_psdk

        _print_json(bench_landing_psdk(args.scenario, args.runs, args.seed, args.config, args.jobs), args.json)
        return 0
    summary = bench_landing(args.scenario, args.runs, args.seed, args.jobs, args.config, args.pad, args.policy)
    _print_json(summary, args.json)
    return 0


POLICY_HELP = (
    "angles: the landing (angles only); pose: the source's earlier pose-based policy, a baseline that "
    "steers by the marker's ambiguous 6-DoF pose (simulator only)"
)
GREY_HELP = (
    "the terrain's grey: auto (orthophoto, else the points' colour or intensity) or relief (shaded by"
    " slope and height: for a survey without colour, such as lone-star)"
)


def _size(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` (px) for argparse."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT, e.g. 848x480") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise argparse.ArgumentTypeError(f"{text!r}: each side must be 16-8192 px")
    return w, h


def _print_json(summary: dict[str, object], path: str | None) -> None:
    """Print a benchmark's JSON summary, and write it to ``path`` if given."""
    text = json.dumps(summary, indent=2)
    print(text)
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text + "\n")


def _bench_unmarked(args: argparse.Namespace) -> int:
    from touchdownd.bench_unmarked import SurveyArea, bench_unmarked

    _check_inputs(args)
    pictures = Path(args.pictures) if getattr(args, "pictures", None) else None
    summary = bench_unmarked(
        SurveyArea.from_args(args), args.runs, args.seed, args.model, args.jobs, args.config, args.ground_map, pictures
    )
    _print_json(summary, args.json)
    return 0


def _bench_pipeline(args: argparse.Namespace) -> int:
    from touchdownd.bench_pipeline import bench_pipeline, bench_pipeline_classifier

    _check_inputs(args)
    if args.classifier:
        _print_json(bench_pipeline_classifier(args.duration, args.seed, args.config, args.model), args.json)
    else:
        _print_json(bench_pipeline(args.duration, args.seed, args.config), args.json)
    return 0


def _bench_decode(args: argparse.Namespace) -> int:
    from touchdownd.bench_decode import bench_decode_range

    _print_json(bench_decode_range(args.trials, args.seed), args.json)
    return 0


def _bench_h264(args: argparse.Namespace) -> int:
    from touchdownd.psdk.bench import bench_h264

    try:
        out = bench_h264(args.width, args.height, args.fps, args.seconds, args.seed)
    except (ValueError, RuntimeError) as e:
        print(f"touchdownd: error: {e}", file=sys.stderr)
        return 2
    _print_json(out, args.json)
    return 0


def _bench_groundmap(args: argparse.Namespace) -> int:
    """``touchdownd bench groundmap``: one ground-map update's cost on one core (JSON)."""
    from touchdownd.groundmap.bench import bench_groundmap

    if args.frames < 10 or args.grid < 2 or args.points < 1:
        print("touchdownd: error: --frames >= 10, --grid >= 2 and --points >= 1 expected", file=sys.stderr)
        return 2
    _print_json(bench_groundmap(args.frames, args.seed, args.grid, args.points), args.json)
    return 0


def _bench_faults(args: argparse.Namespace) -> int:
    """``touchdownd bench faults``: the fault/fuzz campaign against the scripted peers (one row per line
    on stderr as it goes, the JSON summary on stdout); exit 1 if a target is missed. ``--seeds N``
    runs seeds ``--seed`` .. ``--seed`` + N - 1, one campaign each (a figure on one seed is an anecdote)."""
    from touchdownd.faults.campaign import combine_campaigns, run_campaign

    def progress(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    if args.seeds < 1:
        print(f"touchdownd: error: --seeds {args.seeds}: expected at least 1", file=sys.stderr)
        return 2
    rows = [r for r in args.rows.split(",") if r] if args.rows else None
    try:
        summaries = []
        for seed in range(args.seed, args.seed + args.seeds):
            progress(f"seed {seed}")
            summaries.append(run_campaign(seed, args.short, rows, progress))
    except ValueError as e:  # an unknown row name
        print(f"touchdownd: error: {e}", file=sys.stderr)
        return 2
    out = summaries[0] if len(summaries) == 1 else combine_campaigns(summaries)
    _print_json(out, args.json)
    missed = out["crashes"] or out["engages_disallowed"] or out["setpoints_idle"] or out["aborts_lost"]
    return 1 if missed or out["unsafe_rows"] else 0


def _plot(args: argparse.Namespace) -> int:
    from touchdownd.plot import plot_log, plot_map

    log = Path(args.log)
    out = Path(args.out) if args.out else log.with_suffix(".png")
    print(plot_log(log, out))
    drawn = plot_map(log, out.with_name(out.stem + "-map.png"))  # an unmarked landing's ground map
    if drawn is not None:
        print(drawn)
    return 0


def _reference(args: argparse.Namespace) -> int:
    from touchdownd.sim import reference

    if args.regenerate:
        print(json.dumps(reference.regenerate(), indent=2))
        return 0
    results = reference.check()
    print(json.dumps([{k: r[k] for k in ("log", "identical", "commands", "differing")} for r in results], indent=2))
    return 0 if all(r["identical"] for r in results) else 1


def _check(args: argparse.Namespace) -> int:
    """``touchdownd check``: one line per problem (exit 1), or ``ok`` (exit 0); ``touchdownd.check``."""
    from touchdownd.check import check

    if not 0.0 < args.timeout <= 120.0:
        raise ValueError(f"--timeout {args.timeout:g}: expected 0-120 s")
    return check(args.config, args.timeout, lambda line: print(line, flush=True))


def _replay(args: argparse.Namespace) -> int:
    from touchdownd.replay import replay

    summary = replay(Path(args.log), load_config(args.config))
    print(json.dumps(summary, indent=2))
    return 0 if summary["identical"] else 1


def _run(args: argparse.Namespace) -> int:
    """``touchdownd run``: every input is checked before anything talks to the vehicle."""
    import asyncio
    import logging

    from touchdownd.daemon.app import install_signal_handlers
    from touchdownd.daemon.build import BuildError, build_daemon, build_parts
    from touchdownd.daemon.status import check_socket_path
    from touchdownd.vehicle.mavlink import UnknownMode

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = load_config(args.config)
    dm = cfg.daemon
    if args.connection:
        dm = dataclasses.replace(dm, connection=args.connection)
    if args.socket:
        dm = dataclasses.replace(dm, status_socket=args.socket)
    cfg = dataclasses.replace(cfg, daemon=dm)
    check_socket_path(dm.status_socket, dm.socket_group)  # ValueError: group, path, another daemon on it
    try:
        parts = build_parts(cfg, loop_camera_file=args.loop_camera_file)
    except BuildError as e:
        print(f"touchdownd: error: {e}", file=sys.stderr)
        return 2
    camera, stereo_source, vehicle = parts.camera, parts.stereo_source, parts.vehicle

    async def main() -> int:
        print(f"touchdownd: connecting to {dm.connection} ...", flush=True)
        # mode names are checked against the autopilot's own set at its first
        # heartbeat, before anything but our heartbeat is sent
        sf = dm.safety
        modes = {f"daemon.safety.{k}": getattr(sf, k) for k in ("handover_mode", "land_mode", "fallback_mode")}
        try:
            await vehicle.connect(dm.connect_timeout_s, modes)
        except UnknownMode as e:
            print(f"touchdownd: config error: {e}", file=sys.stderr)
            await vehicle.close()
            return 2
        except (ConnectionError, OSError) as e:
            print(f"touchdownd: error: {e}", file=sys.stderr)
            await vehicle.close()
            return 1
        camera.start()
        if stereo_source is not None:
            stereo_source.start()
        d = build_daemon(cfg, vehicle, camera, stereo_source=stereo_source)
        install_signal_handlers(d)
        args.flying = True  # from here on main() catches nothing: the daemon's own handling decides
        try:
            return await d.run()
        finally:
            camera.close()
            if stereo_source is not None:
                stereo_source.close()
            await vehicle.close()

    return asyncio.run(main())


def build_parser() -> argparse.ArgumentParser:
    from touchdownd.sim.scenarios import SCENARIOS

    p = argparse.ArgumentParser(prog="touchdownd", description="Autonomous multirotor landing on marked pads.")
    p.add_argument(
        "--config",
        default=None,
        help="configuration YAML, merged over the packaged defaults and /etc/touchdownd/touchdownd.yaml "
        "(if it exists); section by section",
    )
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="fly one simulated landing and write a run folder")
    d.add_argument("--out", help="run folder (default runs/<scenario>-<time>)")
    d.add_argument("--scenario", default="demo", choices=[*sorted(SCENARIOS), "unmarked"])
    d.add_argument("--seed", type=int, default=1)
    d.add_argument("--pad", help="a pad of pads.yaml instead of the scenario's (e.g. whycode-single)")
    d.add_argument("--no-video", action="store_true", help="skip camera.mp4 (the frame strip is always written)")
    d.add_argument("--policy", choices=["angles", "pose"], default="angles", help=POLICY_HELP)
    d.add_argument(
        "--vehicle",
        choices=["sim", "psdk-emulator"],
        default="sim",
        help="sim: the simulator flies the policy (fast); psdk-emulator: the daemon flies the emulated DJI "
        "aircraft through the PSDK shim, in real time",
    )
    _survey_args(d, "unmarked: ")
    d.set_defaults(func=_demo)
    b = sub.add_parser("bench", help="benchmarks that print a JSON summary")
    bsub = b.add_subparsers(dest="bench", required=True)
    bl = bsub.add_parser("landing", help="N seeded closed-loop landings of a scenario")
    bl.add_argument("--runs", type=int, default=10)
    bl.add_argument("--seed", type=int, default=0)
    bl.add_argument("--scenario", default="nominal", choices=[*sorted(SCENARIOS), "unmarked"])
    _survey_args(bl, "unmarked: ")
    bl.add_argument("--jobs", type=int, default=None, help="parallel processes (default: all cores)")
    bl.add_argument("--pad", help="a pad of pads.yaml instead of the scenario's (e.g. whycode-single)")
    bl.add_argument("--policy", choices=["angles", "pose"], default="angles", help=POLICY_HELP)
    bl.add_argument(
        "--vehicle",
        choices=["sim", "psdk-emulator"],
        default="sim",
        help="psdk-emulator: each run through the PSDK shim in real time, then the same seeds in the simulator",
    )
    bl.add_argument("--json", help="also write the summary here")
    bl.add_argument("--pictures", help="unmarked: a directory for each failed run's track over the terrain")
    bl.set_defaults(func=_bench)
    bp = bsub.add_parser(
        "pipeline", help="camera -> worker -> policy on a synthetic 1920x1440 (the H20T's) MJPEG 30 FPS stream"
    )
    bp.add_argument("--duration", type=float, default=20.0, help="seconds of sustained streaming")
    bp.add_argument("--seed", type=int, default=0)
    bp.add_argument("--json", help="also write the summary here")
    bp.add_argument(
        "--classifier",
        action="store_true",
        help="the unmarked-ground set instead: classifier and geometric workers, the ground map",
    )
    bp.add_argument("--model", help="with --classifier: TFLite model (default: the shipped one)")
    bp.set_defaults(func=_bench_pipeline)
    bd = bsub.add_parser("decode-range", help="smallest pad extent that decodes per family and path; ranges per lens")
    bd.add_argument("--trials", type=int, default=10, help="renders per extent, family and view")
    bd.add_argument("--seed", type=int, default=0)
    bd.add_argument("--json", help="also write the summary here")
    bd.set_defaults(func=_bench_decode)
    bt = bsub.add_parser("terrain", help="the terrain classifier and the stereo check on sites of a survey (JSON)")
    bt.add_argument("--survey", required=True, help="LAS/LAZ survey (its first use: the terrain extra)")
    bt.add_argument("--ortho", help="its orthophoto")
    bt.add_argument("--ortho-world", help="the orthophoto's world file")
    bt.add_argument("--water", help="GeoJSON water polygons (survey CRS units)")
    bt.add_argument("--area", help="xmin,ymin,xmax,ymax (survey CRS units): sample sites only there")
    bt.add_argument("--val-of", help="a data set directory: sample sites only in its validation blocks")
    bt.add_argument(
        "--oracle",
        action="store_true",
        help="the rendered labels instead of the model: the decision rule's ceiling on these sites",
    )
    bt.add_argument("--units", choices=["m", "ft", "us-ft"], help="the survey's CRS unit, if the file does not say")
    bt.add_argument("--sites", type=int, required=True)
    bt.add_argument("--seed", type=int, default=0)
    bt.add_argument("--model", help="TFLite model (default: the one shipped in the package)")
    bt.add_argument(
        "--ceiling", help="instead of a TFLite model: the ceiling experiment's trees (touchdownd train ceiling)"
    )
    bt.add_argument("--classifier-rate", type=float, default=5.0, help="frames per second the classifier takes")
    bt.add_argument(
        "--method",
        choices=["appearance", "geometric", "combined"],
        default="appearance",
        help="the classifier's approach clips, the stereo check's descents, or both (safe when both say so)",
    )
    bt.add_argument("--stereo-camera", default="d455", help="with geometric/combined: a stereo camera of the config")
    bt.add_argument("--grey", choices=["auto", "relief"], default="auto", help=GREY_HELP)
    bt.add_argument(
        "--depth-size",
        type=_size,
        default=(848, 480),
        help="with geometric/combined: the pair's WIDTHxHEIGHT (px; default 848x480, a D455 depth mode)",
    )
    bt.add_argument("--json", help="also write the summary here")
    bt.set_defaults(func=_bench_terrain)
    br = bsub.add_parser("terrain-render", help="frames/s of the terrain renderer on one core, 512x512 (JSON)")
    br.add_argument("--survey", required=True, help="LAS/LAZ survey (its first use: the terrain extra)")
    br.add_argument("--ortho", help="its orthophoto")
    br.add_argument("--ortho-world", help="the orthophoto's world file")
    br.add_argument("--water", help="GeoJSON water polygons (survey CRS units)")
    br.add_argument("--units", choices=["m", "ft", "us-ft"], help="the survey's CRS unit, if the file does not say")
    br.add_argument("--frames", type=int, default=60)
    br.add_argument("--seed", type=int, default=0)
    br.add_argument("--json", help="also write the summary here")
    br.set_defaults(func=_bench_render)
    bg = bsub.add_parser("groundmap", help="cost of one ground-map update per classifier and depth frame (JSON)")
    bg.add_argument("--frames", type=int, default=300)
    bg.add_argument("--seed", type=int, default=0)
    bg.add_argument("--grid", type=int, default=32, help="classifier grid cells a side (default 32)")
    bg.add_argument("--points", type=int, default=4800, help="depth points per frame (default 4800: 80 x 60)")
    bg.add_argument("--json", help="also write the summary here")
    bg.set_defaults(func=_bench_groundmap)
    bh = bsub.add_parser("h264", help="CPU cost of decoding the DJI live view (H.264, one thread; JSON)")
    bh.add_argument("--width", type=int, default=1920)
    bh.add_argument("--height", type=int, default=1440)
    bh.add_argument("--fps", type=int, default=30)
    bh.add_argument("--seconds", type=float, default=5.0)
    bh.add_argument("--seed", type=int, default=0)
    bh.add_argument("--json", help="also write the summary here")
    bh.set_defaults(func=_bench_h264)
    bf = bsub.add_parser("faults", help="fault and fuzz campaign against scripted MAVLink peers (a few minutes)")
    bf.add_argument("--json", help="also write the summary here")
    bf.add_argument("--seed", type=int, default=0, help="the first seed (default 0)")
    bf.add_argument("--seeds", type=int, default=1, help="how many seeds, from --seed on (default 1)")
    bf.add_argument("--short", action="store_true", help="fewer flood rates and trials (what CI runs)")
    bf.add_argument("--rows", help="comma-separated row names (default: every row)")
    bf.set_defaults(func=_bench_faults)
    mk = sub.add_parser("markers", help="marker systems: the orientation-ambiguity metric, WhyCode markers")
    msub = mk.add_subparsers(dest="markers", required=True)
    ma = msub.add_parser("ambiguity", help="discontinuity rate r of a pose time series (Eq. 10-11; JSON)")
    ma.add_argument("series", help="CSV (t,x,y,z,qw,qx,qy,qz) or JSON lines: camera position in the marker frame")
    ma.add_argument("--theta-l", type=float, default=-0.8, help="position flip ratio (default -0.8)")
    ma.add_argument("--theta-a", type=float, default=1.0, help="angular speed spike, rad/s (default 1)")
    ma.add_argument("--json", help="also write the summary here")
    ma.set_defaults(func=_markers_ambiguity)
    mf = msub.add_parser(
        "flips", help="where the pose baseline's pose put the pad behind it, by off-nadir angle (JSON)"
    )
    mf.add_argument("logs", nargs="+", help="flight.jsonl of simulator runs with --policy pose")
    mf.add_argument("--band-deg", type=float, default=10.0, help="width of the off-nadir bands (deg)")
    mf.add_argument("--json", help="also write the summary here")
    mf.set_defaults(func=_markers_flips)
    ms = msub.add_parser("study", help="the orientation-ambiguity study in simulation, with true poses (JSON)")
    ms.add_argument("--json", required=True, help="write the summary here (it is also printed)")
    ms.add_argument("--seed", type=int, default=0)
    ms.add_argument("--seconds", type=float, default=6.0, help="how much of each 6 s trajectory to film (s)")
    ms.set_defaults(func=_markers_study)
    mg = msub.add_parser("whycode", help="write WhyCode marker images (SVG and PNG) for the given IDs")
    mg.add_argument("--bits", type=int, default=6, choices=[6, 7, 8])
    mg.add_argument("--ids", default="all", help="comma-separated IDs, or all (default)")
    mg.add_argument("--diameter-mm", type=float, default=200.0, help="printed diameter of the black disc")
    mg.add_argument("--png-px", type=int, default=1024, help="PNG size (px)")
    mg.add_argument("--out", required=True, help="directory")
    mg.set_defaults(func=_markers_whycode)
    te = sub.add_parser("terrain", help="terrain surveys for unmarked ground: build a labelled terrain model")
    tsub = te.add_subparsers(dest="terrain", required=True)
    tb = tsub.add_parser("build", help="survey (LAS/LAZ) -> gridded, labelled terrain model + PNG previews")
    tb.add_argument("survey", help="LAS/LAZ point cloud (needs the terrain extra: pip install 'touchdownd[terrain]')")
    tb.add_argument("--ortho", help="orthophoto image (grey from it; else from the points' colour)")
    tb.add_argument("--ortho-world", help="the orthophoto's world file (.wld/.jgw)")
    tb.add_argument("--water", help="GeoJSON FeatureCollection of water polygons, in the survey's CRS units")
    tb.add_argument("--units", choices=["m", "ft", "us-ft"], help="the survey's CRS unit, if the file does not say")
    tb.add_argument("--crs-wkt", help="the survey's CRS as a WKT file, if the file carries none")
    tb.add_argument("--grey", choices=["auto", "relief"], default="auto", help=GREY_HELP)
    tb.add_argument("--resolution", type=float, default=0.25, help="grid cell (m), default 0.25")
    tb.add_argument("--out", required=True, help="output directory (terrain.npz, terrain.json, *.png)")
    tb.set_defaults(func=_terrain_build)
    tr = tsub.add_parser("render", help="terrain model -> training images + safety masks, split by spatial blocks")
    tr.add_argument("terrain", help="a terrain model directory (touchdownd terrain build)")
    tr.add_argument("--out", required=True, help="data set directory")
    tr.add_argument("--images", type=int, required=True)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--camera", default="h20t-wide", help="camera model from cameras.yaml (zoom 1)")
    tr.add_argument("--block-m", type=float, default=100.0, help="spatial split block side (m)")
    tr.add_argument("--val-fraction", type=float, default=0.2)
    tr.add_argument("--jobs", type=int, default=1, help="rendering processes (the set is the same for any number)")
    tr.add_argument("--colour", action="store_true", help="each view's colour too (NAME_colour.png; a colour ortho)")
    tr.set_defaults(func=_terrain_render)
    tn = sub.add_parser("train", help="offline training (needs pip install -e '.[train]')")
    tnsub = tn.add_subparsers(dest="train", required=True)
    tc = tnsub.add_parser(
        "classifier", help="train the terrain U-Net, export int8 TFLite + model card (the train and plot extras)"
    )
    tc.add_argument("data", help="a data set directory (touchdownd terrain render)")
    tc.add_argument("--out", required=True, help="the int8 model (.tflite); the float one and the card go beside it")
    tc.add_argument("--seed", type=int, default=0)
    tc.add_argument("--base", type=int, default=4, help="channels of the first step (doubling per step)")
    tc.add_argument("--depth", type=int, default=4, help="encoder/decoder steps")
    tc.add_argument("--epochs", type=int, default=100)
    tc.add_argument("--steps", type=int, default=50, help="batches per epoch")
    tc.add_argument("--batch", type=int, default=8)
    tc.add_argument("--budget-s", type=float, default=3000.0, help="stop after this much training time (s)")
    tc.add_argument("--lr", type=float, default=5e-4, help="Adam's learning rate")
    tc.add_argument("--limit", type=int, default=None, help="use only this many training images (smoke tests)")
    tc.add_argument("--size", type=int, default=512, help="the exported model's input side (px)")
    tc.add_argument(
        "--unsafe-weight", type=float, default=1.0, help="loss weight of unsafe pixels (a false safe costs more)"
    )
    tc.add_argument(
        "--checkpoint", help="the run's checkpoint directory (default MODEL.ckpt beside it); an existing one goes on"
    )
    tc.add_argument("--colour", action="store_true", help="BGR colour input (a set rendered with --colour)")
    tc.set_defaults(func=_train_classifier)
    tg = tnsub.add_parser(
        "ceiling", help="gradient-boosted trees on multi-scale pixel features: what the renders allow (issue 29)"
    )
    tg.add_argument("data", help="a data set directory (touchdownd terrain render)")
    tg.add_argument("--out", required=True, help="the trees (LightGBM text); the card (.json) goes beside it")
    tg.add_argument("--seed", type=int, default=0)
    tg.add_argument("--per-image", type=int, default=1500, help="random training pixels per render")
    tg.add_argument("--rounds", type=int, default=400, help="boosting rounds")
    tg.add_argument("--leaves", type=int, default=63, help="leaves per tree")
    tg.add_argument("--limit", type=int, default=None, help="use only this many training renders")
    tg.add_argument("--val-limit", type=int, default=None, help="score only this many validation renders")
    tg.add_argument("--threads", type=int, default=2)
    tg.add_argument("--colour", action="store_true", help="add the colour features (a set rendered with --colour)")
    tg.set_defaults(func=_train_ceiling)
    te2 = tnsub.add_parser("evaluate", help="a model's pixel accuracy on a data set's renders (JSON)")
    te2.add_argument("data", help="a data set directory (touchdownd terrain render)")
    te2.add_argument("--model", help="TFLite model (default: the one shipped in the package)")
    te2.add_argument("--ceiling", help="instead: the ceiling experiment's trees (touchdownd train ceiling)")
    te2.add_argument("--split", choices=["train", "val"], default="val")
    te2.add_argument("--limit", type=int, default=None, help="only the first this many renders")
    te2.add_argument("--json", help="also write the figures here")
    te2.set_defaults(func=_train_evaluate)
    tn2 = tnsub.add_parser(
        "ceiling-nadir", help="the same trees from straight above, grey against colour (the orthophoto on the grid)"
    )
    tn2.add_argument("terrain", help="a terrain model directory (touchdownd terrain build)")
    tn2.add_argument("--ortho", required=True, help="the colour orthophoto the model was built from")
    tn2.add_argument("--ortho-world", required=True, help="its world file")
    tn2.add_argument("--split-of", required=True, help="a data set directory: its split.json's validation blocks")
    tn2.add_argument("--seed", type=int, default=0)
    tn2.add_argument("--cells", type=int, default=1_500_000, help="random training cells")
    tn2.add_argument("--rounds", type=int, default=300)
    tn2.add_argument("--leaves", type=int, default=63)
    tn2.add_argument("--threads", type=int, default=2)
    tn2.add_argument("--json", help="also write the figures here")
    tn2.set_defaults(func=_train_ceiling_nadir)
    cl = sub.add_parser("classify", help="terrain classifier overlay on a video or a folder of images")
    cl.add_argument("input", help="a video file or a directory of images")
    cl.add_argument("--out", help="output: a video (for a video) or a directory of PNGs (default beside the input)")
    cl.add_argument("--model", help="TFLite model (default: the one shipped in the package)")
    cl.add_argument("--edgetpu", action="store_true", help="try the Coral Edge TPU delegate (falls back to the CPU)")
    cl.set_defaults(func=_classify)
    cs = sub.add_parser(
        "classify-stereo", help="stereo pairs through the geometric check, drawn beside the classifier's overlay"
    )
    cs.add_argument("input", help="a folder of NAME_first.png / NAME_second.png rectified pairs (name order)")
    cs.add_argument("--stereo-camera", default="d455", help="the pairs' stereo camera (config)")
    cs.add_argument(
        "--gravity", default="0,0,1", help="gravity's direction in the first imager's frame (x right, y down, z fwd)"
    )
    cs.add_argument("--out", help="output folder (default: INPUT-geometric)")
    cs.add_argument("--model", help="TFLite model for the appearance panel (default: the shipped one)")
    cs.set_defaults(func=_classify_stereo)
    ck = sub.add_parser(
        "check",
        help="validate the configuration and open every device it names (cameras, the MAVLink link, the "
        "status socket, ...): one line per problem, or ok",
    )
    ck.add_argument(
        "--timeout", type=float, default=10.0, help="seconds each camera may take to deliver a frame (default 10)"
    )
    ck.set_defaults(func=_check)
    r = sub.add_parser("run", help="the daemon: land a real (or SITL) vehicle when a ground station engages it")
    r.add_argument("--connection", help="override daemon.connection (a MAVSDK URL)")
    r.add_argument("--socket", help="override daemon.status_socket")
    r.add_argument(
        "--loop-camera-file", action="store_true", help="replay a video-file camera source in a loop (SITL, tests)"
    )
    r.set_defaults(func=_run)
    rp = sub.add_parser("replay", help="re-run a flight log's observations through the policy; report differences")
    rp.add_argument("log", help="a flight log: flight.jsonl (demo) or flight-*.jsonl (daemon), or .jsonl.gz")
    rp.set_defaults(func=_replay)
    rf = sub.add_parser("reference", help="replay the reference flight logs (tests/reference); --regenerate them")
    rf.add_argument("--regenerate", action="store_true", help="fly the reference runs again and replace the logs")
    rf.set_defaults(func=_reference)
    pl = sub.add_parser(
        "plot",
        help="PNG of a flight log's control signals by mode (and of an unmarked landing's ground map); "
        "needs the plot extra: pip install 'touchdownd[plot]'",
    )
    pl.add_argument("log", help="a flight log (.jsonl or .jsonl.gz)")
    pl.add_argument("--out", help="the PNG (default: beside the log; the map's gets -map)")
    pl.set_defaults(func=_plot)
    return p


# options (argparse dests) that name a file or directory to read: a missing one is said before any work
INPUT_PATHS = {
    "survey": "--survey",
    "ortho": "--ortho",
    "ortho_world": "--ortho-world",
    "water": "--water",
    "val_of": "--val-of",
    "model": "--model",
    "ceiling": "--ceiling",
    "crs_wkt": "--crs-wkt",
    "split_of": "--split-of",
}
# what a user's input can raise, said in one line (module docstring)
USER_ERRORS = (ValueError, FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError)


def _check_inputs(args: argparse.Namespace, positional: tuple[str, ...] = ()) -> None:
    """Raise ``FileNotFoundError`` for a missing input file (``INPUT_PATHS``), naming its option
    (a dest in ``positional`` is an argument of the subcommand: named by its value alone)."""
    for dest, flag in INPUT_PATHS.items():
        value = getattr(args, dest, None)
        if isinstance(value, str) and value and not os.path.exists(value):
            what = value if dest in positional else f"{flag} {value}"
            raise FileNotFoundError(2, f"{what}: no such file or directory")


def user_error_message(e: BaseException) -> str:
    """One line for a user's mistake: an OSError as ``FILE: why``, anything else as its message."""
    if isinstance(e, OSError) and e.strerror:
        names = [str(n) for n in (e.filename, e.filename2) if n is not None]
        return f"{' -> '.join(names)}: {e.strerror}" if names else e.strerror
    return str(e) or type(e).__name__


def command_name(args: argparse.Namespace) -> str:
    """The subcommand run, as typed: ``touchdownd terrain build``, ``touchdownd plot``."""
    words = ["touchdownd", args.command]
    sub = getattr(args, args.command, None)  # the nested subcommand's dest is its parent's name
    if isinstance(sub, str):
        words.append(sub)
    return " ".join(words)


def main(argv: list[str] | None = None) -> int:
    """``touchdownd``: parse, run the subcommand, and say a user's mistake in one line (exit 2)."""
    args = build_parser().parse_args(argv)
    args.flying = False  # touchdownd run sets it once the daemon's loop has the vehicle
    if getattr(args, "runs", 1) < 1:
        print("touchdownd: error: --runs must be at least 1", file=sys.stderr)
        return 2
    try:
        return int(args.func(args))
    except ConfigError as e:
        if args.flying:
            raise
        print(f"touchdownd: config error: {e}", file=sys.stderr)
        return 2
    except MissingExtra as e:  # tooling without its optional extra (touchdownd.extras)
        if args.flying:
            raise
        print(f"{command_name(args)}: {e}", file=sys.stderr)
        return 2
    except USER_ERRORS as e:  # SurveyError is a ValueError
        if args.flying:
            raise
        print(f"touchdownd: error: {user_error_message(e)}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the output's reader went away (| head): nothing more to say, to no one
        if args.flying:
            raise
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except KeyboardInterrupt:
        if args.flying:
            raise
        print("touchdownd: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
