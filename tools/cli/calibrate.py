"""`coorgrasp calibrate kp | model-check | camera`: joint stiffness, motion-contact model, camera.

Every handler returns an exit code: 0 done, 1 the procedure ran but failed (no contact, …), 2 bad input.

`--sim` runs the procedures on the simulated calibration bench (`tools.apps.calibrate_sim`);
`--config robot.toml` on the configured robot's drivers (`tools.apps.calibrate_hw`). This module only
parses, reports and maps errors to exit codes.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_FAILED, EXIT_INPUT = 0, 1, 2


def _err(cmd: str, message: str) -> None:
    print(f"coorgrasp calibrate {cmd}: error: {message}", file=sys.stderr)


def _print_json(data: Any) -> None:
    print(json.dumps(data, indent=2, allow_nan=False))


def _board(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected COLSxROWS inner corners, e.g. 9x6, got {text!r}") from None
    if cols < 2 or rows < 2:
        raise argparse.ArgumentTypeError("a board needs at least 2x2 inner corners")
    return cols, rows


def register(sub: Any) -> None:
    """Add `calibrate kp | model-check | camera` to the top-level sub-parsers."""
    cal = sub.add_parser("calibrate", help="identify joint stiffness, check the contact model, calibrate a camera")
    sub = cal.add_subparsers(dest="calibrate_command", required=True)

    kp = sub.add_parser("kp", help="identify the finger joint stiffness k_p (paper Appendix I.A, Eq. 22)")
    src = kp.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", action="store_true", help="run on the simulated calibration bench")
    src.add_argument("--config", type=Path, help="robot configuration (hardware run)")
    kp.add_argument("--finger", default="index", help="index, middle, ring or thumb (default: %(default)s)")
    kp.add_argument("--sim-kp", type=float, default=None, metavar="K", help="simulated finger actuator kp (truth)")
    kp.add_argument("--per-joint", action="store_true", help="one k_p per joint instead of one shared value")
    kp.add_argument("--no-offset", action="store_true", help="fit without the per-joint torque offset b_j")
    kp.add_argument("--max-force", type=float, default=3.0, help="press until this normal force [N]")
    kp.add_argument("-o", "--output", type=Path, default=None, help="write the calibration file (JSON)")
    kp.add_argument("--yes", action="store_true", help="hardware: do not ask before pressing")
    kp.add_argument("--json", action="store_true", help='print {"kp", "ci95", "residual", "samples"}')
    kp.set_defaults(func=cmd_kp)

    mc = sub.add_parser("model-check", help="predicted vs sensed force changes (paper Appendix II, Fig. 10)")
    src = mc.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", action="store_true", help="run on the simulated calibration bench")
    src.add_argument("--config", type=Path, help="robot configuration (hardware run)")
    mc.add_argument("--finger", default="index")
    mc.add_argument("--sim-kp", type=float, default=None, metavar="K", help="simulated finger actuator kp")
    mc.add_argument("--kp-file", type=Path, default=None, help="k_p calibration to predict with (default: the truth)")
    mc.add_argument("--object-stiffness", type=float, default=None, help="K_o [N/m] (default: 1e5 sim, 1e4 real)")
    mc.add_argument("--amplitude", type=float, default=0.03, help="q_d sine amplitude along the press [rad]")
    mc.add_argument("--period", type=float, default=4.0, help="sine period [s]")
    mc.add_argument("--cycles", type=float, default=2.0)
    mc.add_argument("-o", "--output", type=Path, default=None, help="Fig. 10-style scatter plot (PNG)")
    mc.add_argument("--yes", action="store_true", help="hardware: do not ask before pressing")
    mc.add_argument("--json", action="store_true")
    mc.set_defaults(func=cmd_model_check)

    cam = sub.add_parser("camera", help="camera intrinsics from checkerboard images")
    cam.add_argument("images", nargs="+", help="image files or one folder of images")
    cam.add_argument("--board", type=_board, required=True, metavar="COLSxROWS", help="inner corners, e.g. 9x6")
    cam.add_argument("--square", type=float, required=True, metavar="METRES", help="square edge length [m]")
    cam.add_argument("-o", "--output", type=Path, required=True, help="intrinsics JSON to write")
    cam.add_argument("--json", action="store_true")
    cam.set_defaults(func=cmd_camera)


def _on_robot(cmd: str, procedure: Callable[[], dict[str, Any]]) -> dict[str, Any] | int:
    """Run a hardware procedure; its result, or the exit code after printing why it failed."""
    from calibration.kp import CalibrationError
    from drivers.base import DeviceFault
    from tools.apps.config import ConfigError

    try:
        return procedure()
    except ConfigError as exc:
        _err(cmd, str(exc))
        return EXIT_INPUT
    except (CalibrationError, DeviceFault, RuntimeError, OSError) as exc:
        _err(cmd, str(exc))
        return EXIT_FAILED


def _kp_hardware(args: argparse.Namespace) -> int:
    from tools.apps.calibrate_hw import run_kp_hardware

    result = _on_robot(
        "kp",
        lambda: run_kp_hardware(args.config, args.finger, args.max_force, args.per_joint, args.yes, args.output),
    )
    if isinstance(result, int):
        return result
    if args.json:
        _print_json(result)
    else:
        print(f"k_p identification, {args.finger} finger (robot {args.config}), {result['samples']} samples")
        print(f"  k_p = {result['kp']}   95 % CI {result['ci95']}   residual {result['residual']}")
        print(f"  press stopped: {result['stop_reason']}")
    return EXIT_OK


def _model_check_hardware(args: argparse.Namespace) -> int:
    from calibration.model_check import SineConfig
    from tools.apps.calibrate_hw import run_model_check_hardware

    if args.sim_kp is not None:
        _err("model-check", "--sim-kp applies to --sim only (on the robot the k_p comes from the config or --kp-file)")
        return EXIT_INPUT
    sine = SineConfig(amplitude=args.amplitude, period=args.period, cycles=args.cycles)
    result = _on_robot(
        "model-check",
        lambda: run_model_check_hardware(
            args.config, args.finger, args.kp_file, args.object_stiffness, sine, args.yes, args.output
        ),
    )
    if isinstance(result, int):
        return result
    if args.json:
        _print_json(result)
        return EXIT_OK
    print(
        f"Motion-contact model (Eq. 8) vs sensed force changes, {args.finger} finger (robot {args.config}),"
        f" {result['steps']} steps; k_p {result['kp']} ({result['kp_source']}), K_o {result['object_stiffness']:g} N/m"
    )
    for axis in ("n", "d", "e"):
        r2, rel, spread = result["r2"][axis], result["rel_error"][axis], result["sensed_spread_n"][axis]
        note = "  (barely excited: R² not meaningful)" if spread < 5e-3 else ""
        r2_text = f"{r2:7.3f}" if r2 is not None else "    n/a"
        rel_text = f"{rel:6.3f}" if rel is not None else "   n/a"
        print(f"  {axis}: R² = {r2_text}   relative error {rel_text}   sensed Δf spread {spread:.3f} N{note}")
    if args.output is not None:
        print(f"  figure: {args.output}")
    return EXIT_OK


def cmd_kp(args: argparse.Namespace) -> int:
    if args.config is not None:
        return _kp_hardware(args)
    from calibration.kp import CalibrationError
    from tools.apps.calibrate_sim import BenchInputError, run_kp_bench

    try:
        bench = run_kp_bench(
            args.finger, args.sim_kp, args.max_force, args.per_joint, offset=not args.no_offset, output=args.output
        )
    except BenchInputError as exc:
        _err("kp", str(exc))
        return EXIT_INPUT
    except CalibrationError as exc:
        _err("kp", str(exc))
        return EXIT_FAILED
    fit, run, truth = bench.fit, bench.run, bench.truth
    if args.json:
        _print_json(fit.as_json())
        return EXIT_OK
    print(f"k_p identification, {args.finger} finger (simulated bench), {fit.samples} settled loaded samples")
    print(f"  press stopped: {run.stop_reason}; unloaded steps {run.unloaded}, unsettled {run.unsettled}")
    if fit.per_joint:
        for j, k, (lo, hi), ok in zip(fit.joints, fit.kp, fit.ci95, fit.excited, strict=True):
            if ok and math.isfinite(k):
                print(f"  {j:8s} k_p = {k:.4f} N·m/rad   95 % CI [{lo:.4f}, {hi:.4f}]   (sim truth {truth[j]:.4f})")
            else:
                print(f"  {j:8s} not identifiable: q_d − q barely changed on this joint during the press")
    else:
        lo, hi = fit.ci95[0]
        true_vals = sorted(set(truth.values()))
        print(f"  shared k_p = {fit.kp[0]:.4f} N·m/rad   95 % CI [{lo:.4f}, {hi:.4f}]   (sim truth {true_vals})")
    print(f"  fit residual {fit.residual_rms:.2e} N·m RMS ({100 * fit.residual_rel:.2f} % of the torques)")
    if args.output is not None:
        print(f"  wrote {args.output}")
    return EXIT_OK


def cmd_model_check(args: argparse.Namespace) -> int:
    if not (0 < args.amplitude <= 0.2 and 0.5 <= args.period <= 60 and 0.25 <= args.cycles <= 20):
        _err("model-check", "--amplitude must be in (0, 0.2] rad, --period in [0.5, 60] s, --cycles in [0.25, 20]")
        return EXIT_INPUT
    if args.config is not None:
        return _model_check_hardware(args)
    from calibration.kp import CalibrationError
    from calibration.model_check import SineConfig
    from tools.apps.calibrate_sim import BenchInputError, run_model_check_bench

    sine = SineConfig(amplitude=args.amplitude, period=args.period, cycles=args.cycles)
    try:
        bench = run_model_check_bench(
            args.finger, sine, args.sim_kp, args.kp_file, args.object_stiffness, output=args.output
        )
    except BenchInputError as exc:
        _err("model-check", str(exc))
        return EXIT_INPUT
    except CalibrationError as exc:
        _err("model-check", str(exc))
        return EXIT_FAILED
    check = bench.check
    result = check.as_json() | {"kp": bench.kp.tolist(), "object_stiffness": bench.object_stiffness}
    if args.output is not None:
        result["figure"] = str(args.output)
    if args.json:
        _print_json(result)
        return EXIT_OK
    print(f"Motion-contact model (Eq. 8) vs sensed force changes, {args.finger} finger, {len(check.measured)} steps")
    spread = check.measured.std(axis=0)
    for i, axis in enumerate(("n", "d", "e")):
        note = "  (barely excited: R² not meaningful)" if spread[i] < 5e-3 else ""
        print(
            f"  {axis}: R² = {check.r2[axis]:7.3f}   relative error {check.rel_error[axis]:6.3f}   "
            f"sensed Δf spread {spread[i]:.3f} N{note}"
        )
    if args.output is not None:
        print(f"  figure: {args.output}")
    return EXIT_OK


def cmd_camera(args: argparse.Namespace) -> int:
    from calibration.camera import calibrate_checkerboard, list_images, save_intrinsics

    images = list_images(args.images[0]) if len(args.images) == 1 else list_images(args.images)
    missing = [str(p) for p in images if not p.is_file()]
    if not images or missing:
        _err("camera", f"no such image(s): {', '.join(missing) or args.images[0]}")
        return EXIT_INPUT
    if not (math.isfinite(args.square) and 0 < args.square < 1):
        _err("camera", f"--square {args.square}: must be in (0, 1) m")
        return EXIT_INPUT
    cols, rows = args.board
    try:
        cal = calibrate_checkerboard(images, cols, rows, args.square)
    except ValueError as exc:
        _err("camera", str(exc))
        return EXIT_INPUT
    save_intrinsics(args.output, cal.intrinsics, {"rms_px": cal.rms_px, "views": len(cal.used)})
    result = cal.intrinsics.as_json() | {"rms_px": cal.rms_px, "used": list(cal.used), "rejected": list(cal.rejected)}
    if args.json:
        _print_json(result)
        return EXIT_OK
    i = cal.intrinsics
    print(f"camera calibration from {len(cal.used)} views ({len(cal.rejected)} without the board)")
    print(f"  fx {i.fx:.2f}  fy {i.fy:.2f}  cx {i.cx:.2f}  cy {i.cy:.2f}  px; reprojection RMS {cal.rms_px:.3f} px")
    print(f"  wrote {args.output}")
    return EXIT_OK
