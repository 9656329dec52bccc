"""The `coorgrasp` command line: argument parsing and dispatch only; the work is in `tools.apps` and beside it.

Each command group registers itself with one `register(subparsers)` function. Exit codes: 0 the command
completed (a grasp that failed still completed), 1 a run ended in a fault, 2 bad input (nothing was simulated
or moved), 130 interrupted.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Sequence

from tools.cli import bench, calibrate, dataset, evaluate, logs, run, sim
from tools.cli.common import EXIT_INPUT, EXIT_INTERRUPTED, EXIT_OK, Parser

GROUPS = (run, sim, bench, logs, dataset, calibrate, evaluate)


def build_parser() -> Parser:
    parser = Parser(prog="coorgrasp", description="Tactile-driven coordinated grasping: dry runs, planning, logs.")
    sub = parser.add_subparsers(dest="command", required=True)
    for group in GROUPS:
        group.register(sub)
    return parser


def _terminated(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # `kill` ends a command as Ctrl-C does: a study keeps its records, a robot holds


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from robot_description.errors import ModelLoadError

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminated)
    try:
        return int(args.func(args))
    except BrokenPipeError:  # `coorgrasp … | head`: the reader left; say nothing more, as other tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except KeyboardInterrupt:
        print("coorgrasp: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except ModelLoadError as exc:  # no network and no MENAGERIE_ROOT: say what to do, not a traceback
        print(f"coorgrasp: error: {exc}", file=sys.stderr)
        return EXIT_INPUT


if __name__ == "__main__":
    sys.exit(main())
