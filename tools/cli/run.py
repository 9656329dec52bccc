"""`coorgrasp dryrun`, `plan` and `deploy`: one grasp in simulation, a new plan, one grasp on the robot."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tools.cli.common import EXIT_FAULT, EXIT_INPUT, EXIT_OK, error, fmt, planar_offset, positive_int, print_json

if TYPE_CHECKING:
    from tools.apps.dryrun import DryRunResult
    from tools.apps.wire_dryrun import WireDryRunResult
    from tools.logs.slip_truth import SlipTruth


def register(sub: Any) -> None:
    """Add `dryrun`, `plan` and `deploy` to the top-level sub-parsers."""
    dry = sub.add_parser("dryrun", help="run one grasp in simulation and report the paper's metrics")
    dry.add_argument(
        "--method",
        default="coorgrasp",
        help="controller: coorgrasp, open-loop, feedback, no-arm, independent-forces (default: %(default)s)",
    )
    dry.add_argument("--hand", default=None, help="hand model: leap, allegro, shadow (default: the plan's, else leap)")
    dry.add_argument("--arm", default=None, help="ur5e or floating (6-DoF base; default: the plan's)")
    dry.add_argument("--object", default=None, help="object: box, cylinder, sphere (default: the plan's, else box)")
    dry.add_argument(
        "--plan", type=Path, default=None, help="grasp plan JSON (default: the built-in plan for the object)"
    )
    dry.add_argument(
        "--offset",
        type=planar_offset,
        default=(0.0, 0.0),
        metavar="DX,DY",
        help="move the real object from where the plan expects it [m], e.g. -0.02,0",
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
    add_scenario_arguments(dry)
    add_hand_gains_argument(dry)
    dry.add_argument(
        "--no-slip-control",
        dest="slip_control",
        action="store_false",
        help="coorgrasp: lift and hold with the hand command frozen, as the paper does (default: slip control on)",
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
    add_live_options(dry, wait_s=10.0)
    dry.set_defaults(func=cmd_dryrun)

    plan = sub.add_parser("plan", help="plan a grasp on a primitive object and check it in simulation")
    plan.add_argument("--object", default="cylinder", help="cylinder, box or sphere (default: %(default)s)")
    plan.add_argument("--hand", default="leap", help="hand model (default: %(default)s)")
    plan.add_argument("-o", "--output", type=Path, required=True, help="where to write the plan JSON")
    plan.add_argument("--no-verify", action="store_true", help="skip the open-loop lift check in simulation")
    plan.add_argument(
        "--max-checks", type=positive_int, default=4, help="candidates to try in simulation (default: %(default)s)"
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
    add_live_options(deploy, wait_s=0.0)
    deploy.set_defaults(func=cmd_deploy)


def add_live_options(parser: Any, wait_s: float) -> None:
    """`--live [HOST:]PORT` and `--live-wait SECONDS` (docs/foxglove.md)."""
    parser.add_argument(
        "--live",
        default=None,
        metavar="[HOST:]PORT",
        help="stream the log's channels to Foxglove over WebSocket (loopback unless HOST is given; in-process "
        "dry runs then run at real time)",
    )
    parser.add_argument(
        "--live-wait",
        type=float,
        default=wait_s,
        metavar="SECONDS",
        help="with --live: wait this long at most for a viewer to subscribe before starting (default: %(default)s)",
    )


def add_scenario_arguments(parser: Any) -> None:
    """`--object-mass`, `--object-friction`, `--pull`: scenarios that make an object slip (dryrun, bench grasps)."""
    parser.add_argument(
        "--object-mass", type=float, default=None, metavar="KG", help="the object's mass, 0.05–1.0 kg (default: plan's)"
    )
    parser.add_argument(
        "--object-friction",
        type=float,
        default=None,
        metavar="MU",
        help="the object's friction coefficient with the hand, 0.2–1.0 (default: the plan's)",
    )
    parser.add_argument(
        "--pull",
        default=None,
        metavar="FX,FY,FZ@T",
        help="an external force [N] on the object for 0.5 s from T [s] after the start, e.g. 0,0,-2@7.4",
    )


HAND_GAINS_HELP = (
    "finger actuators of the floating hands (the LEAP on the UR5e always keeps its model's): 'reference' = the "
    "reference implementation's kp 5 N·m/rad on every finger actuator and the paper's F_ub (Allegro 10 N, Shadow "
    "15 N, LEAP 8 N), the set-up the paper's §V-A results come from; 'menagerie' = the Menagerie models as shipped "
    "(Allegro kp 1.0, Shadow 0.4–1.5, LEAP 3.0) with F_ub capped at 5 N on the Allegro and Shadow, which those "
    "soft fingers need (docs/results.md) (default: reference)"
)


def add_hand_gains_argument(parser: Any) -> None:
    """`--hand-gains reference|menagerie` (dryrun, bench grasps, dataset build); see `HAND_GAINS_HELP`."""
    parser.add_argument("--hand-gains", choices=("reference", "menagerie"), default="reference", help=HAND_GAINS_HELP)


def check_scenario(args: argparse.Namespace, command: str) -> tuple[Any, int | None]:
    """Validate the scenario options before anything runs: (the pull or None, None) or (None, exit code 2)."""
    from sim_backends.pull import PullError, parse_pull
    from sim_backends.scene import OBJECT_FRICTION_RANGE, OBJECT_MASS_RANGE

    for name, value, (low, high), unit in (
        ("--object-mass", args.object_mass, OBJECT_MASS_RANGE, " kg"),
        ("--object-friction", args.object_friction, OBJECT_FRICTION_RANGE, ""),
    ):
        if value is not None and not low <= value <= high:  # NaN fails too
            return None, error(command, f"{name} {value}: must be within [{low:g}, {high:g}]{unit}")
    try:
        return (parse_pull(args.pull) if args.pull else None), None
    except PullError as exc:
        return None, error(command, str(exc))


def print_grasp_outcome(outcome: str | None, slip_mm: float | None, reason: str | None) -> None:
    """The controller's own verdict (touch and joints only), one line."""
    if outcome is None:
        print("  outcome (from touch)   none: the object was never lifted")
        return
    slip = f", slip {slip_mm:.1f} mm" if slip_mm is not None else ""
    print(f"  outcome (from touch)   {outcome.upper()}{slip}  ({reason})")


def print_dryrun_summary(result: DryRunResult) -> None:
    m = result.metrics
    verdict = "SUCCESS" if m.success else "FAILED"
    print(f"{result.method} grasp of a {result.object} with the {result.hand} hand: {verdict}")
    print(f"  object position error  {m.pos_err_mm:8.1f} mm   (final vs. initial + lift)")
    print(f"  object rotation error  {m.rot_err_deg:8.1f} °")
    print(f"  normalized wrench      {fmt(m.wrench, '8.3f')}     (last 0.5 s before lifting)")
    print(f"  lifted                 {m.lift_m * 100:8.1f} cm")
    grasp = result.grasp
    print_grasp_outcome(grasp and grasp.outcome, grasp and grasp.slip_mm, grasp and grasp.reason)
    print_ground_truth(result.slip_truth)
    phases = ", ".join(f"{k} {v:.1f} s" for k, v in result.phase_start_s.items())
    print(f"  phases start at        {phases}")
    if result.phase_switch_s is not None:
        print(f"  approach → grasp at    {result.phase_switch_s:.2f} s")
    s = result.solve_ms
    print(
        f"  MPC step               median {s.median:.2f} ms, p99 {s.p99:.2f} ms, "
        f"max {s.max:.2f} ms; fallbacks {result.fallbacks}"
        + ("" if result.kernels == "c" else "  (numpy arithmetic: the C kernels are not built)")
    )
    if result.pregrasp_collides:
        print("  warning: the pre-grasp pose already touched the object (offset too large for this plan)")
    print_pull_note((result.scenario or {}).get("pull"), result.phase_start_s.get("done"))
    if result.fault:
        print(f"  FAULT: {result.fault}")
    rt = result.realtime_factor
    print(f"  simulated {result.sim_time_s:.1f} s in {result.wall_time_s:.1f} s ({fmt(rt, '.1f')}× real time)")
    print(f"  log: {result.log}   (coorgrasp log info {result.log})")


def print_pull_note(pull: dict[str, Any] | None, run_s: float | None) -> None:
    """Say so when `--pull` did not act in full: due after the run ended, or cut short by its end."""
    if not pull:
        return
    start, duration = pull["start_s"], pull["duration_s"]
    applied = pull.get("applied_s")
    if applied is None and "applied" in pull:  # over the wire: `sim serve` answered the request, or never got it
        applied = duration if pull["applied"] else 0.0
    if applied is None or applied >= duration - 1e-9:
        return
    ended = f" (the run ended at {run_s:.1f} s)" if run_s is not None else ""
    if applied <= 0:
        print(f"  warning: --pull at {start:g} s came after the run's end{ended}: nothing was pulled")
    else:
        acted = f"acted {applied:.2f} s of its {duration:g} s"
        print(f"  warning: --pull at {start:g} s {acted} before the run's end{ended}")


def print_ground_truth(truth: SlipTruth | None) -> None:
    """The simulator's outcome and slip; for a drop, the least grip that would have carried the object."""
    if truth is None or truth.outcome is None:
        return
    line = f"  ground truth           {truth.outcome}, slip {fmt(truth.slip_mm, '.1f')} mm"
    if truth.required_grip_n is not None:
        needed = "∞" if math.isinf(truth.required_grip_n) else f"{truth.required_grip_n:.1f}"
        line += f"  (carrying it needed {needed} N of grip"
        side = "beyond" if truth.beyond_bound else "within"
        if truth.required_torque_nm is not None and truth.torque_limit_nm is not None:
            torque = "∞" if math.isinf(truth.required_torque_nm) else f"{truth.required_torque_nm:.2f}"
            limit = f"{truth.torque_limit_nm:.2f}"
            line += f" and {torque} N·m on its most loaded finger joint, {side} the {limit} N·m its motors allow"
        elif truth.grip_bound_n is not None:
            line += f", {side} the {truth.grip_bound_n:.1f} N allowed"
        line += ")"
    print(line)


def print_wire_summary(result: WireDryRunResult) -> None:
    run = result.deploy
    verdict = "SUCCESS" if result.success else "FAILED"
    print(f"{run.method} grasp over the wire (RTDE, Dynamixel on a pty, Tac3D UDP): {verdict}")
    if result.metrics is not None:
        print(f"  object position error  {result.metrics.pos_err_mm:8.1f} mm")
        print(f"  object rotation error  {result.metrics.rot_err_deg:8.1f} °")
        print(f"  normalized wrench      {fmt(result.metrics.wrench, '8.3f')}")
    print_grasp_outcome(run.outcome, run.slip_mm, run.outcome_reason)
    print_ground_truth(result.slip_truth)
    rate = 100 * run.deadline_miss_rate
    print(f"  control steps {run.steps}, missed deadlines {run.deadline_misses} ({rate:.1f} %)")
    print_pull_note((result.scenario or {}).get("pull"), None)
    if run.fault:
        print(f"  FAULT: {run.fault}")
        print("  the robot was put in a safe hold (arm stopped, hand holding)")
    print(f"  log: {run.log}")


def cmd_dryrun(args: argparse.Namespace) -> int:
    pull, bad = check_scenario(args, "dryrun --wire" if args.wire else "dryrun")
    if bad is not None:
        return bad
    if args.wire:
        unsupported = wire_unsupported(args)
        if unsupported is not None:
            return error("dryrun --wire", unsupported)
        return cmd_wire_dryrun(args, pull)
    if args.fault:
        return error("dryrun", "--fault needs --wire")
    from tools.apps.dryrun import DryRunConfig, InputError, run_dryrun

    cfg = DryRunConfig(
        hand=args.hand or plan_hand(args.plan) or "leap",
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
        live=args.live,
        live_wait_s=args.live_wait,
        object_mass=args.object_mass,
        object_friction=args.object_friction,
        pull=pull,
        slip_control=args.slip_control,
        hand_gains=args.hand_gains,
    )
    try:
        result = run_dryrun(cfg)
    except InputError as exc:
        return error("dryrun", str(exc))
    if args.json:
        print_json(result.to_json())
    else:
        print_dryrun_summary(result)
    return EXIT_FAULT if result.fault else EXIT_OK


def plan_hand(path: Path | None) -> str | None:
    """The hand a plan file names (None: no plan, or none named; a plan that cannot be read is reported by the
    run that loads it)."""
    if path is None:
        return None
    import json

    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    hand = data.get("hand") if isinstance(data, dict) else None
    return hand if isinstance(hand, str) else None


def wire_unsupported(args: argparse.Namespace) -> str | None:
    """Why the dry run's options cannot run over the wire (None: they can). The wire-level robot is the UR5e and
    the LEAP with its Tac3D sensors, exactly as `deploy` drives them, so options of the simulation alone are
    refused rather than silently dropped."""
    if args.hand not in (None, "leap"):
        return f"--hand {args.hand}: over the wire the robot is the UR5e with the LEAP hand (run it in process)"
    if args.arm not in (None, "ur5e"):
        return f"--arm {args.arm}: over the wire the arm is the UR5e over RTDE (run it in process)"
    sensing = "over the wire the contacts come from the Tac3D UDP stream, as deployed"
    for flag, value, default, why in (
        ("--tactile", args.tactile, "tac3d", sensing),
        ("--tactile-noise", args.tactile_noise, 0.0, sensing),
        ("--solver", args.solver, "daqp", "over the wire the controller is `deploy`'s, set by its config"),
        ("--video", args.video, None, "the simulator runs in `sim serve`, which does not render"),
    ):
        if value != default:
            return f"{flag} {value}: in process only ({why})"
    return None


def cmd_wire_dryrun(args: argparse.Namespace, pull: Any = None) -> int:
    from tools.apps.config import ConfigError
    from tools.apps.wire_dryrun import WireError, parse_fault, run_wire_dryrun

    try:
        fault = parse_fault(args.fault) if args.fault else None
    except ValueError as exc:
        return error("dryrun", str(exc))
    try:
        result = run_wire_dryrun(
            method=args.method,
            object_name=args.object,
            plan=args.plan,
            offset=args.offset,
            rate_hz=args.rate,
            lift_height=args.lift_height,
            fault=fault,
            log=args.log,
            seed=args.seed,
            realtime_priority=args.realtime_priority,
            live=args.live,
            live_wait_s=args.live_wait,
            object_mass=args.object_mass,
            object_friction=args.object_friction,
            pull=pull,
            slip_control=args.slip_control,
        )
    except (ConfigError, ValueError) as exc:
        return error("dryrun --wire", str(exc))
    except WireError as exc:
        print(f"coorgrasp dryrun --wire: {exc}", file=sys.stderr)
        return EXIT_FAULT
    if args.json:
        print_json(result.to_json())
    else:
        print_wire_summary(result)
    return EXIT_FAULT if result.deploy.fault else EXIT_OK


def cmd_plan(args: argparse.Namespace) -> int:
    from tools.apps.plan import PlanInputError, PlanNotFound, plan_grasp

    try:
        outcome = plan_grasp(args.object, args.hand, args.output, verify=not args.no_verify, max_checks=args.max_checks)
    except PlanInputError as exc:
        return error("plan", str(exc))
    except PlanNotFound as exc:
        print(f"coorgrasp plan: {exc}", file=sys.stderr)
        return EXIT_FAULT
    check = outcome.check
    if args.json:
        print_json({"plan": str(outcome.path), "check": None if check is None else check.to_json()})
        return EXIT_OK
    print(f"wrote {outcome.path}  ({args.object}, {args.hand} hand; {outcome.fingers})")
    if check is not None:
        print(
            f"open-loop check: lifted {check.lift_m * 100:.1f} cm, "
            f"moved {check.pos_err_mm:.1f} mm, rotated {check.rot_err_deg:.1f}°"
        )
    return EXIT_OK


def cmd_deploy(args: argparse.Namespace) -> int:
    from tools.apps.config import ConfigError
    from tools.apps.deploy import run_deploy

    try:
        result = run_deploy(
            args.config, args.plan, yes=args.yes, log=args.log, live=args.live, live_wait_s=args.live_wait
        )
    except ConfigError as exc:
        return error("deploy", str(exc))
    if args.json:
        print_json(result.to_json())
    else:
        print(f"{result.method}: final phase {result.final_phase}; log {result.log}")
        print_grasp_outcome(result.outcome, result.slip_mm, result.outcome_reason)
        if result.fault:
            print(f"FAULT: {result.fault} (arm stopped, hand holding)")
    return EXIT_FAULT if result.fault else EXIT_OK


__all__ = ["EXIT_INPUT", "register"]
