"""`coorgrasp sim serve`: the simulated robot over RTDE, Dynamixel (pty), Tac3D UDP and Allegro CAN."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from tools.cli.common import error, planar_offset


def register(sub: Any) -> None:
    """Add `sim serve` to the top-level sub-parsers."""
    sim = sub.add_parser("sim", help="simulated hardware")
    sim_sub = sim.add_subparsers(dest="sim_command", required=True)
    serve = sim_sub.add_parser("serve", help="serve the simulated robot over RTDE, Dynamixel (pty) and Tac3D UDP")
    serve.add_argument(
        "--hand",
        default="leap",
        help="leap: UR5e + LEAP (RTDE, Dynamixel pty, Tac3D); allegro: floating base (CAN over udp_multicast, Tac3D)",
    )
    serve.add_argument("--object", default=None, help="box, cylinder or sphere (default: the plan's object, else box)")
    serve.add_argument("--plan", type=Path, default=None, help="start at this plan's pre-grasp (default: built-in)")
    serve.add_argument("--offset", type=planar_offset, default=(0.0, 0.0), metavar="DX,DY")
    serve.add_argument("--host", default="127.0.0.1", help="address to bind (default: loopback only)")
    serve.add_argument("--rtde-port", type=int, default=30004)
    serve.add_argument("--secondary-port", type=int, default=30002)
    serve.add_argument("--dxl-link", type=Path, default=None, help="symlink to the bus's pseudo-terminal")
    serve.add_argument("--tac3d-port", type=int, default=9988, help="receiver port the sensors send to")
    serve.add_argument("--control-port", type=int, default=0, help="JSON-lines control socket (0: any free port)")
    serve.add_argument("--truth-log", type=Path, default=None, help="write ground truth (object, contacts) here")
    serve.add_argument("--seed", type=int, default=0)
    serve.add_argument("--fixed-object", action="store_true", help="hold the object in place (calibration fixture)")
    serve.add_argument("--object-mass", type=float, default=None, metavar="KG", help="the object's mass (0.05–1.0)")
    serve.add_argument("--object-friction", type=float, default=None, metavar="MU", help="its friction (0.2–1.0)")
    serve.add_argument(
        "--realtime-priority", type=int, default=0, metavar="N", help="SCHED_FIFO priority where permitted (0: normal)"
    )
    serve.set_defaults(func=cmd_sim_serve)


def cmd_sim_serve(args: argparse.Namespace) -> int:
    from tools.apps.sim_serve import ServeError, ServeOptions, serve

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
        object_mass=args.object_mass,
        object_friction=args.object_friction,
    )
    try:
        return serve(options)
    except ServeError as exc:
        return error("sim serve", str(exc))
