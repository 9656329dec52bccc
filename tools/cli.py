"""The `coorgrasp` command line: dry runs, planning, logs (the composition root's front door).

Exit codes: 0 the command completed (a grasp that failed still completed), 1 a run ended in a
fault, 2 bad input (nothing was simulated or moved).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_FAULT, EXIT_INPUT = 0, 1, 2


def _offset(text: str) -> tuple[float, float]:
    try:
        parts = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected DX,DY in metres, got {text!r}") from None
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected two numbers DX,DY, got {text!r}")
    return parts[0], parts[1]


def _print_json(data: Any) -> None:
    print(json.dumps(data, indent=2, allow_nan=False, default=str))


def _fmt(value: Any, spec: str) -> str:
    return "—" if value is None else format(value, spec)


def print_dryrun_summary(result: dict[str, Any]) -> None:
    verdict = "SUCCESS" if result["success"] else "FAILED"
    print(f"{result['method']} grasp of a {result['object']} with the {result['hand']} hand: {verdict}")
    print(f"  object position error  {result['pos_err_mm']:8.1f} mm   (final vs. initial + lift)")
    print(f"  object rotation error  {result['rot_err_deg']:8.1f} °")
    print(f"  normalized wrench      {_fmt(result['wrench'], '8.3f')}     (last 0.5 s before lifting)")
    print(f"  lifted                 {result['lift_m'] * 100:8.1f} cm")
    phases = ", ".join(f"{k} {v:.1f} s" for k, v in result["phase_start_s"].items())
    print(f"  phases start at        {phases}")
    if result.get("phase_switch_s") is not None:
        print(f"  approach → grasp at    {result['phase_switch_s']:.2f} s")
    if result.get("solve_ms"):
        s = result["solve_ms"]
        print(
            f"  MPC solve              median {s['median']:.2f} ms, p99 {s['p99']:.2f} ms, "
            f"max {s['max']:.2f} ms; fallbacks {result.get('fallbacks', 0)}"
            + ("" if result.get("kernels", "c") == "c" else "  (numpy arithmetic: the C kernels are not built)")
        )
    if result["pregrasp_collides"]:
        print("  warning: the pre-grasp pose already touched the object (offset too large for this plan)")
    if result["fault"]:
        print(f"  FAULT: {result['fault']}")
    rt = result.get("realtime_factor")
    print(f"  simulated {result['sim_time_s']:.1f} s in {result['wall_time_s']:.1f} s ({_fmt(rt, '.1f')}× real time)")
    print(f"  log: {result['log']}   (coorgrasp log info {result['log']})")


def cmd_dryrun(args: argparse.Namespace) -> int:
    from tools.dryrun import DryRunConfig, InputError, run_dryrun

    if args.wire:
        return cmd_wire_dryrun(args)
    if args.fault:
        print("coorgrasp dryrun: error: --fault needs --wire", file=sys.stderr)
        return EXIT_INPUT

    cfg = DryRunConfig(
        hand=args.hand,
        object=args.object,
        plan=args.plan,
        offset=args.offset,
        seed=args.seed,
        log=args.log,
        method=args.method,
        control_rate_hz=args.rate,
        lift_height=args.lift_height,
        tactile=args.tactile,
        tactile_noise=args.tactile_noise,
        video=args.video,
        arm=args.arm,
        solver=args.solver,
    )
    try:
        result = run_dryrun(cfg)
    except InputError as exc:
        print(f"coorgrasp dryrun: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    if args.json:
        _print_json(result)
    else:
        print_dryrun_summary(result)
    return EXIT_FAULT if result["fault"] else EXIT_OK


def cmd_wire_dryrun(args: argparse.Namespace) -> int:
    from tools.config import ConfigError
    from tools.wire_dryrun import WireError, parse_fault, run_wire_dryrun

    try:
        fault = parse_fault(args.fault) if args.fault else None
    except ValueError as exc:
        print(f"coorgrasp dryrun: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    try:
        result = run_wire_dryrun(
            method=args.method,
            object_name=args.object or "box",
            plan=args.plan,
            offset=args.offset,
            rate_hz=args.rate,
            lift_height=args.lift_height,
            fault=fault,
            log=args.log,
            seed=args.seed,
            realtime_priority=args.realtime_priority,
        )
    except (ConfigError, ValueError) as exc:
        print(f"coorgrasp dryrun --wire: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except WireError as exc:
        print(f"coorgrasp dryrun --wire: {exc}", file=sys.stderr)
        return EXIT_FAULT
    if args.json:
        _print_json(result)
    else:
        print_wire_summary(result)
    return EXIT_FAULT if result["fault"] else EXIT_OK


def print_wire_summary(result: dict[str, Any]) -> None:
    verdict = "SUCCESS" if result.get("success") else "FAILED"
    print(f"{result['method']} grasp over the wire (RTDE, Dynamixel on a pty, Tac3D UDP): {verdict}")
    if "pos_err_mm" in result:
        print(f"  object position error  {result['pos_err_mm']:8.1f} mm")
        print(f"  object rotation error  {result['rot_err_deg']:8.1f} °")
        print(f"  normalized wrench      {_fmt(result.get('wrench'), '8.3f')}")
    misses = result.get("deadline_misses", 0)
    rate = 100 * result.get("deadline_miss_rate", 0)
    print(f"  control steps {result.get('steps', 0)}, missed deadlines {misses} ({rate:.1f} %)")
    if result.get("fault"):
        print(f"  FAULT: {result['fault']}")
        print("  the robot was put in a safe hold (arm stopped, hand holding)")
    print(f"  log: {result['log']}")


def cmd_deploy(args: argparse.Namespace) -> int:
    from tools.config import ConfigError
    from tools.deploy import run_deploy

    try:
        result = run_deploy(args.config, args.plan, yes=args.yes, log=args.log)
    except ConfigError as exc:
        print(f"coorgrasp deploy: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    if args.json:
        _print_json(result)
    else:
        print(f"{result['method']}: final phase {result['final_phase']}; log {result['log']}")
        if result["fault"]:
            print(f"FAULT: {result['fault']} (arm stopped, hand holding)")
    return EXIT_FAULT if result["fault"] else EXIT_OK


def cmd_sim_serve(args: argparse.Namespace) -> int:
    from tools.sim_serve import ServeError, ServeOptions, serve

    options = ServeOptions(
        hand=args.hand,
        object=args.object,
        plan=args.plan,
        offset=args.offset,
        host=args.host,
        rtde_port=args.rtde_port,
        secondary_port=args.secondary_port,
        dxl_link=args.dxl_link,
        tac3d_port=args.tac3d_port,
        control_port=args.control_port,
        truth_log=args.truth_log,
        seed=args.seed,
        fixed_object=args.fixed_object,
        realtime_priority=args.realtime_priority,
    )
    try:
        return serve(options)
    except ServeError as exc:
        print(f"coorgrasp sim serve: error: {exc}", file=sys.stderr)
        return EXIT_INPUT


def cmd_plan(args: argparse.Namespace) -> int:
    from tools.plan_cli import run_plan

    return run_plan(args)


def cmd_log_info(args: argparse.Namespace) -> int:
    from tools.mcap_log import log_info

    path = Path(args.file)
    if not path.is_file():
        print(f"coorgrasp log info: error: {path}: no such file", file=sys.stderr)
        return EXIT_INPUT
    try:
        info = log_info(path)
    except Exception as exc:  # any reader error means "not an MCAP log we can read"
        print(f"coorgrasp log info: error: {path}: not a readable MCAP file ({exc})", file=sys.stderr)
        return EXIT_INPUT
    if args.json:
        _print_json(info)
        return EXIT_OK
    print(f"{info['file']}  ({info['library']})")
    print(f"  {info['messages']} messages over {info['duration_s']:.2f} s")
    width = max((len(t) for t in info["channels"]), default=0)
    for topic, count in info["channels"].items():
        print(f"  {topic:<{width}}  {count:7d}")
    return EXIT_OK


def _csv_floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _csv_words(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


def cmd_bench(args: argparse.Namespace) -> int:
    which = args.bench
    if which == "mpc":
        if args.recorded:
            from tools import bench_mpc_recorded

            bench_mpc_recorded.run(json_output=args.json)
        else:
            from tools import bench_mpc

            bench_mpc.run(json_output=args.json, dump_dir=args.dump, instances=args.instances)
    elif which == "tactile":
        from tools import bench_tactile

        bench_tactile.run(n_frames=args.frames, json=args.json)
    elif which == "offsets":
        from tools import bench_offsets

        methods = bench_offsets.ALL_METHODS if args.methods == ("all",) else args.methods
        unknown = sorted(set(methods) - set(bench_offsets.ALL_METHODS))
        if unknown:
            print(f"coorgrasp bench offsets: error: unknown method(s) {', '.join(unknown)}", file=sys.stderr)
            return EXIT_INPUT
        bench_offsets.run(
            methods=methods,
            object_name=args.object,
            distance=args.distance,
            directions=args.directions,
            tactile=args.tactile,
            workers=args.workers,
            json_output=args.json,
            log_dir=args.logs,
        )
    elif which == "wire":
        from tools import bench_wire

        bench_wire.run(
            json_output=args.json,
            duration_s=args.duration,
            rate_hz=args.rate,
            runs=args.runs,
            realtime_priority=args.realtime_priority,
        )
    elif which == "tactile-noise":
        from tools import bench_noise

        if any(s < 0 or s > 2 for s in args.scales):
            print("coorgrasp bench tactile-noise: error: --scales must lie within [0, 2]", file=sys.stderr)
            return EXIT_INPUT
        bench_noise.run(scales=args.scales, n=args.n, workers=args.workers, json_output=args.json)
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="coorgrasp", description="Tactile-driven coordinated grasping: dry runs, planning, logs."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    dry = sub.add_parser("dryrun", help="run one grasp in simulation and report the paper's metrics")
    dry.add_argument(
        "--method",
        default="coorgrasp",
        help="controller: coorgrasp, open-loop, feedback, no-arm, independent-forces (default: %(default)s)",
    )
    dry.add_argument("--hand", default="leap", help="hand model: leap, allegro, shadow (default: %(default)s)")
    dry.add_argument("--arm", default=None, help="ur5e or floating (6-DoF base; default: the plan's)")
    dry.add_argument("--object", default=None, help="object: box, cylinder, sphere (default: the plan's, else box)")
    dry.add_argument(
        "--plan", type=Path, default=None, help="grasp plan JSON (default: the built-in plan for the object)"
    )
    dry.add_argument(
        "--offset",
        type=_offset,
        default=(0.0, 0.0),
        metavar="DX,DY",
        help="move the real object from where the plan expects it [m]",
    )
    dry.add_argument("--seed", type=int, default=0, help="seed of the run's random streams (sensor noise, faults)")
    dry.add_argument("--log", type=Path, default=None, help="MCAP log path (default: runs/dryrun-METHOD-TIME.mcap)")
    dry.add_argument("--rate", type=float, default=10.0, help="control (MPC) rate [Hz] (default: %(default)s)")
    dry.add_argument(
        "--solver", default="daqp", choices=("daqp", "osqp"), help="the MPC's QP backend (default: %(default)s)"
    )
    dry.add_argument("--lift-height", type=float, default=0.10, help="lift height [m] (default: %(default)s)")
    dry.add_argument(
        "--tactile",
        default="tac3d",
        help="contact sensing: tac3d (simulated fingertip sensors + pipeline) or ideal (every contact, any link)",
    )
    dry.add_argument("--tactile-noise", type=float, default=0.0, metavar="SCALE", help="Table IV force noise scale")
    dry.add_argument(
        "--video", type=Path, default=None, help="record an MP4 of the run (needs MUJOCO_GL=egl or osmesa)"
    )
    dry.add_argument("--wire", action="store_true", help="run over the real wire protocols against `sim serve`")
    dry.add_argument(
        "--fault", default=None, metavar="NAME@SECONDS", help="with --wire: inject a fault, e.g. rtde-drop@2"
    )
    dry.add_argument(
        "--realtime-priority",
        type=int,
        default=10,
        metavar="N",
        help="with --wire: SCHED_FIFO priority of both processes where permitted, 0 = normal (default: %(default)s)",
    )
    dry.add_argument("--json", action="store_true", help="print one JSON object instead of the summary")
    dry.set_defaults(func=cmd_dryrun)

    plan = sub.add_parser("plan", help="plan a grasp on a primitive object and check it in simulation")
    plan.add_argument("--object", default="cylinder", help="cylinder, box or sphere (default: %(default)s)")
    plan.add_argument("--hand", default="leap", help="hand model (default: %(default)s)")
    plan.add_argument("-o", "--output", type=Path, required=True, help="where to write the plan JSON")
    plan.add_argument("--no-verify", action="store_true", help="skip the open-loop lift check in simulation")
    plan.add_argument(
        "--max-checks", type=int, default=4, help="candidates to try in simulation (default: %(default)s)"
    )
    plan.add_argument("--json", action="store_true", help="print the check's result as JSON")
    plan.set_defaults(func=cmd_plan)

    deploy = sub.add_parser("deploy", help="run a grasp on the robot described by a TOML config")
    deploy.add_argument(
        "--config", type=Path, required=True, help="robot.toml (addresses, sensors, calibration, limits)"
    )
    deploy.add_argument("--plan", type=Path, required=True, help="grasp plan JSON")
    deploy.add_argument("--yes", action="store_true", help="do not ask for confirmation before moving")
    deploy.add_argument("--log", type=Path, default=None, help="MCAP log path (default: [robot].log_dir)")
    deploy.add_argument("--json", action="store_true")
    deploy.set_defaults(func=cmd_deploy)

    sim = sub.add_parser("sim", help="simulated hardware")
    sim_sub = sim.add_subparsers(dest="sim_command", required=True)
    serve = sim_sub.add_parser("serve", help="serve the simulated robot over RTDE, Dynamixel (pty) and Tac3D UDP")
    serve.add_argument(
        "--hand",
        default="leap",
        help="leap: UR5e + LEAP (RTDE, Dynamixel pty, Tac3D); allegro: floating base (CAN over udp_multicast, Tac3D)",
    )
    serve.add_argument("--object", default="box")
    serve.add_argument("--plan", type=Path, default=None, help="start at this plan's pre-grasp (default: built-in)")
    serve.add_argument("--offset", type=_offset, default=(0.0, 0.0), metavar="DX,DY")
    serve.add_argument("--host", default="127.0.0.1", help="address to bind (default: loopback only)")
    serve.add_argument("--rtde-port", type=int, default=30004)
    serve.add_argument("--secondary-port", type=int, default=30002)
    serve.add_argument("--dxl-link", type=Path, default=None, help="symlink to the bus's pseudo-terminal")
    serve.add_argument("--tac3d-port", type=int, default=9988, help="receiver port the sensors send to")
    serve.add_argument("--control-port", type=int, default=0, help="JSON-lines control socket (0: any free port)")
    serve.add_argument("--truth-log", type=Path, default=None, help="write ground truth (object, contacts) here")
    serve.add_argument("--seed", type=int, default=0)
    serve.add_argument("--fixed-object", action="store_true", help="hold the object in place (calibration fixture)")
    serve.add_argument(
        "--realtime-priority", type=int, default=0, metavar="N", help="SCHED_FIFO priority where permitted (0: normal)"
    )
    serve.set_defaults(func=cmd_sim_serve)

    bench = sub.add_parser("bench", help="benchmarks and evaluation studies")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    mpc = bench_sub.add_parser("mpc", help="MPC solve time: OSQP vs. the SLSQP reference on the same problems")
    mpc.add_argument("--json", action="store_true")
    mpc.add_argument("--dump", default=None, metavar="DIR", help="write every QP instance as .npz")
    mpc.add_argument("--instances", type=int, default=20, help="closed-loop episodes to sample (default: %(default)s)")
    mpc.add_argument("--recorded", action="store_true", help="use QPs recorded from closed-loop dry runs instead")
    mpc.set_defaults(func=cmd_bench)
    tac = bench_sub.add_parser("tactile", help="tactile pipeline time per 400-marker frame")
    tac.add_argument("--json", action="store_true")
    tac.add_argument("--frames", type=int, default=3000)
    tac.set_defaults(func=cmd_bench)
    off = bench_sub.add_parser("offsets", help="every method with the object displaced in N planar directions")
    off.add_argument("--methods", type=_csv_words, default=("all",), help="comma-separated, or all (default)")
    off.add_argument("--object", default="box")
    off.add_argument("--distance", type=float, default=0.02, help="offset [m] (default: %(default)s)")
    off.add_argument("--directions", type=int, default=8)
    off.add_argument("--tactile", default="tac3d", help="tac3d or ideal (default: %(default)s)")
    off.add_argument("--workers", type=int, default=2)
    off.add_argument("--logs", default=None, metavar="DIR", help="keep every episode's MCAP log here")
    off.add_argument("--json", action="store_true")
    off.set_defaults(func=cmd_bench)
    wire = bench_sub.add_parser("wire", help="RTDE period error, Dynamixel cycle rate, Tac3D latency, missed deadlines")
    wire.add_argument("--duration", type=float, default=3.0, help="seconds per measurement (default: %(default)s)")
    wire.add_argument(
        "--rate", type=float, default=100.0, help="MPC rate of the dryrun --wire part (default: %(default)s)"
    )
    wire.add_argument("--runs", type=int, default=1, help="dryrun --wire runs to count deadlines over (default: 1)")
    wire.add_argument(
        "--realtime-priority", type=int, default=None, metavar="N", help="SCHED_FIFO where permitted, 0 = normal"
    )
    wire.add_argument("--json", action="store_true")
    wire.set_defaults(func=cmd_bench)
    noise = bench_sub.add_parser("tactile-noise", help="paper Table IV: success and object motion vs. force noise")
    noise.add_argument("--scales", type=_csv_floats, default=(0.0, 0.1, 0.2, 0.5))
    noise.add_argument("--n", type=int, default=9, help="grasps per noise scale (default: %(default)s)")
    noise.add_argument("--workers", type=int, default=2)
    noise.add_argument("--json", action="store_true")
    noise.set_defaults(func=cmd_bench)

    log = sub.add_parser("log", help="inspect run logs")
    log_sub = log.add_subparsers(dest="log_command", required=True)
    info = log_sub.add_parser("info", help="channels, message counts and duration of an MCAP log")
    info.add_argument("file")
    info.add_argument("--json", action="store_true")
    info.set_defaults(func=cmd_log_info)

    from tools import apriltag_eval, bench_grasps, build_dataset, calibrate_cli, plots

    dataset = sub.add_parser("dataset", help="grasp datasets for the simulation study")
    dataset_sub = dataset.add_subparsers(dest="dataset_command", required=True)
    build_dataset.add_parser(dataset_sub)  # dataset build

    bench_grasps.add_parser(bench_sub)  # bench grasps
    calibrate_cli.add_parser(sub)  # calibrate kp | model-check | camera
    apriltag_eval.add_parser(sub)  # eval apriltag
    plots.add_parser(log_sub)  # log plot, log compare
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from sim_backends.models import ModelLoadError

    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print("coorgrasp: interrupted", file=sys.stderr)
        return 130
    except ModelLoadError as exc:  # no network and no MENAGERIE_ROOT: say what to do, not a traceback
        print(f"coorgrasp: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
