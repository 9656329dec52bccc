"""`coorgrasp bench …`: solver, tactile and wire micro-benchmarks, and the study's presets (grasps, offsets, noise)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from tools.cli.common import (
    EXIT_FAULT,
    EXIT_INTERRUPTED,
    EXIT_OK,
    bounded_floats,
    csv_floats,
    csv_words,
    error,
    positive_int,
)
from tools.cli.run import add_hand_gains_argument, add_scenario_arguments, check_scenario


def register(sub: Any) -> None:
    """Add `bench mpc | tactile | offsets | wire | tactile-noise | grasps` to the top-level sub-parsers."""
    bench = sub.add_parser("bench", help="benchmarks and evaluation studies")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    mpc = bench_sub.add_parser("mpc", help="MPC solve time: DAQP and OSQP vs. the SLSQP reference on the same problems")
    mpc.add_argument("--json", action="store_true")
    mpc.add_argument("--dump", default=None, metavar="DIR", help="write every QP instance as .npz")
    mpc.add_argument(
        "--instances", type=positive_int, default=20, help="closed-loop episodes to sample (default: %(default)s)"
    )
    mpc.add_argument("--recorded", action="store_true", help="use QPs recorded from closed-loop dry runs instead")
    mpc.set_defaults(func=cmd_mpc)

    tac = bench_sub.add_parser("tactile", help="tactile pipeline time per 400-marker frame")
    tac.add_argument("--json", action="store_true")
    tac.add_argument("--frames", type=positive_int, default=3000)
    tac.set_defaults(func=cmd_tactile)

    off = bench_sub.add_parser("offsets", help="every method with the object displaced in N planar directions")
    off.add_argument("--methods", type=csv_words, default=("all",), help="comma-separated, or all (default)")
    off.add_argument("--object", default="box")
    off.add_argument("--distance", type=float, default=0.02, help="offset [m] (default: %(default)s)")
    off.add_argument("--directions", type=positive_int, default=8)
    off.add_argument("--tactile", default="tac3d", help="tac3d or ideal (default: %(default)s)")
    off.add_argument("--workers", type=positive_int, default=2)
    off.add_argument("--logs", default=None, metavar="DIR", help="keep every episode's MCAP log here")
    off.add_argument("--json", action="store_true")
    off.set_defaults(func=cmd_offsets)

    wire = bench_sub.add_parser("wire", help="RTDE period error, Dynamixel cycle rate, Tac3D latency, missed deadlines")
    wire.add_argument("--duration", type=float, default=3.0, help="seconds per measurement (default: %(default)s)")
    wire.add_argument(
        "--rate", type=float, default=100.0, help="MPC rate of the dryrun --wire part (default: %(default)s)"
    )
    wire.add_argument("--runs", type=positive_int, default=1, help="dryrun --wire runs to count deadlines over (1)")
    wire.add_argument(
        "--realtime-priority", type=int, default=None, metavar="N", help="SCHED_FIFO where permitted, 0 = normal"
    )
    wire.add_argument("--json", action="store_true")
    wire.set_defaults(func=cmd_wire)

    noise = bench_sub.add_parser("tactile-noise", help="paper Table IV: success and object motion vs. force noise")
    noise.add_argument("--scales", type=csv_floats, default=(0.0, 0.1, 0.2, 0.5))
    noise.add_argument("--n", type=positive_int, default=9, help="grasps per noise scale (default: %(default)s)")
    noise.add_argument("--workers", type=positive_int, default=2)
    noise.add_argument("--json", action="store_true")
    noise.set_defaults(func=cmd_noise)

    tag = bench_sub.add_parser("apriltag", help="AprilTag evaluation: relative-motion error on rendered frames")
    tag.add_argument("--quick", action="store_true", help="a small grid of ≥ 60 px conditions (the tests')")
    tag.add_argument("--sequences", type=positive_int, default=None, help="sequences per condition (6, quick 3)")
    tag.add_argument("--seed", type=int, default=0, help="frame generator seed (default: %(default)s)")
    tag.add_argument("--markdown", action="store_true", help="print one markdown table (docs/results.md)")
    tag.add_argument("--json", action="store_true")
    tag.set_defaults(func=cmd_apriltag)

    slip = bench_sub.add_parser(
        "slip", help="slip-aware lift and hold over mass × friction × pull: SR, slip, latency, outcome accuracy"
    )
    slip.add_argument("--workers", type=positive_int, default=2, help="local processes (default: %(default)s)")
    slip.add_argument("--quick", action="store_true", help="a 6-run grid (box; 0.1 and 0.4 kg at μ 0.4), for tests")
    slip.add_argument("--objects", type=csv_words, default=None, help="built-in objects (default: box,cylinder,sphere)")
    slip.add_argument(
        "--masses", type=csv_floats, default=None, metavar="KG", help="0.05–1.0 kg (default: 0.1,0.25,0.4,0.7)"
    )
    slip.add_argument("--frictions", type=csv_floats, default=None, metavar="MU", help="0.2–1.0 (default: 0.3,0.4,0.6)")
    slip.add_argument(
        "--pulls", default=None, metavar="PULLS",
        help="';'-separated FX,FY,FZ@T pulls, 'none' for no pull (default: none;0,0,-2@7.4)",
    )  # fmt: skip
    slip.add_argument("--json", action="store_true", help="print the results (and every case) as JSON")
    slip.add_argument("--plot", type=Path, default=None, metavar="PNG", help="draw the grid's outcomes into PNG")
    slip.set_defaults(func=cmd_slip)

    p = bench_sub.add_parser(
        "grasps", help="paper §V-A: hands × methods × grasps × offsets × noise; Table II, Fig. 6, Table IV"
    )
    p.add_argument("--hands", type=_hands, default=("leap",), help="comma-separated (default: leap)")
    p.add_argument("--methods", type=_methods, default=None, help="comma-separated, or all (default: all)")
    p.add_argument("--n", type=positive_int, default=None, help="grasps per hand (default: all in the dataset)")
    p.add_argument("--offsets", type=_offsets, default=(0.0, 0.02), help="distances [m] (default: 0,0.02)")
    p.add_argument("--directions", type=positive_int, default=8, help="planar directions per distance > 0 (8)")
    p.add_argument(
        "--directions-per-grasp",
        type=positive_int,
        default=None,
        metavar="K",
        help="run only K of the --directions per grasp, method and distance > 0, drawn from --seed (default: all)",
    )
    p.add_argument("--noise", type=_noise, default=(0.0,), help="force-noise scales, Table IV (default: 0)")
    p.add_argument("--seed", type=int, default=0, help="grasp sampling and episode seeds (default: 0)")
    p.add_argument("--workers", type=positive_int, default=2, help="local processes / Ray tasks in flight (2)")
    p.add_argument("--ray", default=None, metavar="ADDRESS", help="run on a Ray cluster (auto, ray://host:port, local)")
    p.add_argument("--dataset", type=Path, default=None, metavar="DIR", help="dataset folder with index.json")
    p.add_argument("--tactile", choices=("tac3d", "ideal"), default="tac3d", help="contact sensing (default: tac3d)")
    p.add_argument("--keep-logs", action="store_true", help="keep every episode's MCAP log in OUT/logs")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="results folder (resumable)")
    p.add_argument("--report", type=Path, default=None, metavar="DIR", help="only re-render the reports of DIR")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    add_scenario_arguments(p)
    add_hand_gains_argument(p)
    p.add_argument(
        "--no-slip-control",
        dest="slip_control",
        action="store_false",
        help="coorgrasp, no-arm, independent-forces: lift and hold with the hand frozen, as the paper does",
    )
    p.set_defaults(func=cmd_grasps)


def cmd_mpc(args: argparse.Namespace) -> int:
    if args.recorded:
        from tools.bench import mpc_recorded

        mpc_recorded.run(json_output=args.json)
    else:
        from tools.bench import mpc

        mpc.run(json_output=args.json, dump_dir=args.dump, instances=args.instances)
    return EXIT_OK


def cmd_tactile(args: argparse.Namespace) -> int:
    from tools.bench import tactile

    tactile.run(n_frames=args.frames, json=args.json)
    return EXIT_OK


def cmd_offsets(args: argparse.Namespace) -> int:
    from tools.bench import offsets

    methods = offsets.ALL_METHODS if args.methods == ("all",) else args.methods
    unknown = sorted(set(methods) - set(offsets.ALL_METHODS))
    if unknown:
        return error("bench offsets", f"unknown method(s) {', '.join(unknown)}")
    offsets.run(
        methods=methods,
        object_name=args.object,
        distance=args.distance,
        directions=args.directions,
        tactile=args.tactile,
        workers=args.workers,
        json_output=args.json,
        log_dir=args.logs,
    )
    return EXIT_OK


def cmd_wire(args: argparse.Namespace) -> int:
    from tools.bench import wire

    wire.run(
        json_output=args.json,
        duration_s=args.duration,
        rate_hz=args.rate,
        runs=args.runs,
        realtime_priority=args.realtime_priority,
    )
    return EXIT_OK


def cmd_noise(args: argparse.Namespace) -> int:
    from tools.bench import noise

    if any(s < 0 or s > 2 for s in args.scales):
        return error("bench tactile-noise", "--scales must lie within [0, 2]")
    noise.run(scales=args.scales, n=args.n, workers=args.workers, json_output=args.json)
    return EXIT_OK


def cmd_apriltag(args: argparse.Namespace) -> int:
    """`bench apriltag`: exit 0 when the default corner method meets the targets, else EXIT_FAULT."""
    from tools.bench import apriltag

    doc = apriltag.run(
        quick=args.quick, json_output=args.json, markdown_output=args.markdown, sequences=args.sequences, seed=args.seed
    )
    if not doc["targets_met"].get(doc["default"], False):
        print(f"bench apriltag: the default corner method {doc['default']!r} misses the targets", file=sys.stderr)
        return EXIT_FAULT
    return EXIT_OK


def cmd_slip(args: argparse.Namespace) -> int:
    from robot_description.workspace import DEFAULT_OBJECTS
    from sim_backends.pull import PullError, parse_pull
    from sim_backends.scene import OBJECT_FRICTION_RANGE, OBJECT_MASS_RANGE
    from tools.bench import slip

    axes: dict[str, Any] = {}
    if args.objects is not None:
        unknown = [o for o in args.objects if o not in DEFAULT_OBJECTS]
        if unknown or not args.objects:
            named = ", ".join(unknown) if unknown else "none given"
            return error("bench slip", f"--objects: unknown {named} (built in: {', '.join(DEFAULT_OBJECTS)})")
        axes["objects"] = args.objects
    for name, values, (low, high), unit in (
        ("masses", args.masses, OBJECT_MASS_RANGE, " kg"),
        ("frictions", args.frictions, OBJECT_FRICTION_RANGE, ""),
    ):
        if values is None:
            continue
        if not values or not all(low <= v <= high for v in values):  # NaN fails too
            given = ",".join(f"{v:g}" for v in values) or "(none)"
            return error("bench slip", f"--{name} {given}: each must be within [{low:g}, {high:g}]{unit}")
        axes[name] = values
    if args.pulls is not None:
        pulls = [p.strip() for p in args.pulls.split(";") if p.strip()]
        try:
            for p in pulls:
                if p.lower() != "none":
                    parse_pull(p)
        except PullError as exc:
            return error("bench slip", str(exc).replace("--pull ", "--pulls: ", 1))
        if not pulls:
            return error("bench slip", "--pulls: give at least one pull or 'none'")
        axes["pulls"] = [None if p.lower() == "none" else p for p in pulls]
    if args.quick and axes:
        return error(
            "bench slip", "--quick is its own grid: do not combine it with --objects/--masses/--frictions/--pulls"
        )
    if args.plot is not None and (args.plot.suffix.lower() != ".png" or not args.plot.resolve().parent.is_dir()):
        return error("bench slip", f"--plot {args.plot}: expected a .png file in an existing folder")
    slip.run(workers=args.workers, quick=args.quick, json_output=args.json, axes=axes, plot_path=args.plot)
    return EXIT_OK


def _offsets(text: str) -> tuple[float, ...]:
    return bounded_floats(text, "distances in metres (e.g. 0,0.02)", 0.0, 0.1)


def _noise(text: str) -> tuple[float, ...]:
    return bounded_floats(text, "noise scales (e.g. 0,0.1,0.2,0.5)", 0.0, 2.0)


def _hands(text: str) -> tuple[str, ...]:
    from tools.study.spec import known_hands

    hands = tuple(dict.fromkeys(csv_words(text)))
    known = known_hands()
    unknown = [h for h in hands if h not in known]
    if unknown or not hands:
        raise argparse.ArgumentTypeError(
            f"unknown hand(s) {', '.join(unknown) or repr(text)} (known: {', '.join(known)})"
        )
    return hands


def _methods(text: str) -> tuple[str, ...]:
    from tools.apps.controllers import METHODS
    from tools.study.spec import METHOD_ORDER

    if text.strip() == "all":
        return tuple(m for m in METHOD_ORDER if m in METHODS) + tuple(m for m in METHODS if m not in METHOD_ORDER)
    methods = tuple(dict.fromkeys(csv_words(text)))
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise argparse.ArgumentTypeError(
            f"unknown method(s) {', '.join(unknown) or repr(text)} (known: all, {', '.join(METHODS)})"
        )
    return methods


def _grasps_error(message: str) -> int:
    return error("bench grasps", message)


def _print_report(report: dict[str, Any], json_output: bool) -> None:
    if json_output:
        keys = ("results", "episodes_per_s", "counts")
        print(json.dumps({k: report[k] for k in keys}, indent=2, allow_nan=False, default=str))
    else:
        print(report["markdown"], end="")


def cmd_grasps(args: argparse.Namespace, stop_after: int | None = None) -> int:
    """Run (or with --report re-render) the study; `stop_after` ends a pass early (a resumable stop)."""
    from tools.study.grasps import resume_command, run_grasps
    from tools.study.report import FIG6_PNG, REPORT_JSON, REPORT_MD, write_report
    from tools.study.spec import BenchError, GraspsConfig
    from tools.study.store import EPISODES_FILE, EPISODES_GZ, episodes_file

    if args.report is not None:
        if args.out is not None:
            return _grasps_error("--report DIR re-renders a finished folder; do not combine it with --out")
        if episodes_file(args.report) is None:
            return _grasps_error(f"--report {args.report}: no {EPISODES_FILE} or {EPISODES_GZ} there")
        _print_report(write_report(args.report), args.json)
        return EXIT_OK
    if args.out is None:
        return _grasps_error("--out DIR is required (results are appended to DIR/episodes.jsonl)")
    if args.dataset is not None and not args.dataset.is_dir():
        return _grasps_error(f"--dataset {args.dataset}: not a folder")
    _, bad = check_scenario(args, "bench grasps")
    if bad is not None:
        return bad
    if args.directions_per_grasp is not None and args.directions_per_grasp > args.directions:
        k, n = args.directions_per_grasp, args.directions
        return _grasps_error(f"--directions-per-grasp {k}: more than --directions {n}")
    cfg = GraspsConfig(
        hands=args.hands,
        methods=args.methods or _methods("all"),
        n=args.n,
        offsets=args.offsets,
        directions=args.directions,
        noise=args.noise,
        seed=args.seed,
        workers=args.workers,
        ray=args.ray,
        out=args.out,
        dataset=args.dataset,
        tactile=args.tactile,
        keep_logs=args.keep_logs,
        object_mass=args.object_mass,
        object_friction=args.object_friction,
        pull=args.pull,
        hand_gains=args.hand_gains,
        directions_per_grasp=args.directions_per_grasp,
        slip_control=args.slip_control,
    )
    try:
        stats, _ = run_grasps(cfg, stop_after=stop_after)
    except BenchError as exc:
        return _grasps_error(str(exc))
    rate = stats.episodes_per_s
    report = write_report(cfg.out, rate)
    if stats.interrupted:
        print(
            f"coorgrasp bench grasps: interrupted after {stats.ran} of {stats.planned - stats.skipped} episodes "
            f"(kept in {cfg.out / EPISODES_FILE}); resume with:\n  {resume_command(cfg)}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    _print_report(report, args.json)
    if stats.ran:
        print(
            f"bench grasps: {stats.ran} episodes in {stats.elapsed_s:.1f} s on {stats.backend}: "
            f"{rate:.2f} episodes/s; reports in {cfg.out}/{REPORT_MD}, {REPORT_JSON}, {FIG6_PNG}",
            file=sys.stderr,
        )
    if stats.errors:
        print(
            f"coorgrasp bench grasps: {stats.errors} episode(s) ended in an error (see {cfg.out / EPISODES_FILE}); "
            "run the same command again to retry them",
            file=sys.stderr,
        )
        return EXIT_FAULT
    return EXIT_OK
