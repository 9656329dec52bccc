"""CPU per study episode, this checkout against another one, alternated in one run (`python -m`).

    python -m tools.bench.episode_cost --against ../coorgrasp-old [--rounds 3] [--json]

Each round runs the same episodes once under each tree, in a fresh process whose `PYTHONPATH` puts
that tree first, and takes `time.process_time` per episode (other jobs' load counts little). The
records of the two trees are compared field by field: timing fields aside, they must agree, exactly
or (`--rtol`) to rounding. The episodes: CoorGrasp and open-loop on the example Allegro and Shadow
grasps (`examples/floating_hands`, reference gains) and the built-in LEAP grasps, ideal sensing, as
the study runs them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

IGNORED_FIELDS = {"wall_time_s", "episode_s", "solve_ms", "worker", "finished_at", "log", "plan"}  # timing, paths

_WORKER = r"""
import json, sys, time
from dataclasses import asdict
from pathlib import Path
import tools.apps.dryrun  # noqa: F401  (imports are not an episode's cost)
from tools.study.dataset import builtin_grasps, load_dataset
from tools.study.engine import run_spec
from tools.study.spec import make_spec
examples = Path(sys.argv[1])
entries = [e for e in load_dataset(examples) if e.hand in ("allegro", "shadow")] + builtin_grasps(["leap"])
specs = []
for entry in entries:
    for method in ("coorgrasp", "open-loop"):
        spec = asdict(make_spec(entry, method, (0.0, 0.0), 0.0, 0, "ideal"))
        spec["hand_gains"] = "reference" if entry.hand != "leap" else "menagerie"
        specs.append(spec)
run_spec(specs[0])  # warm: model compiles and first-call costs
out = []
for spec in specs:
    started = time.process_time()
    record = run_spec(spec)
    out.append({"cpu_s": time.process_time() - started, "record": record})
print(json.dumps(out))
"""


def run_tree(tree: Path, examples: Path) -> list[dict[str, Any]]:
    """The episodes' CPU times and records under `tree`'s code."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    done = subprocess.run(
        [sys.executable, "-c", _WORKER, str(examples)], cwd=tree, env=env, capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        raise SystemExit(f"episodes under {tree} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def differences(a: Any, b: Any, rtol: float, path: str = "") -> list[str]:
    """Where two records differ beyond `rtol` (timing and path fields ignored)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            if key in IGNORED_FIELDS:
                continue
            out += differences(a.get(key), b.get(key), rtol, f"{path}.{key}")
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in differences(x, y, rtol, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float) and math.isfinite(a) and math.isfinite(b):
        return [] if abs(a - b) <= rtol * max(abs(a), abs(b)) else [f"{path}: {a!r} vs {b!r}"]
    return [] if a == b else [f"{path}: {a!r} vs {b!r}"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.bench.episode_cost", description=__doc__.splitlines()[0])
    parser.add_argument("--against", type=Path, required=True, help="the other checkout (e.g. a git worktree)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--rtol", type=float, default=0.0, help="relative tolerance for float fields (0: exact)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    here = Path(__file__).resolve().parents[2]
    examples = here / "examples" / "floating_hands"
    trees = {"this": here, "other": args.against.resolve()}
    per_round: dict[str, list[float]] = {name: [] for name in trees}
    records: dict[str, list[dict[str, Any]]] = {}
    started = time.perf_counter()
    for round_index in range(args.rounds):
        order = list(trees) if round_index % 2 == 0 else list(reversed(trees))  # alternate who goes first
        for name in order:
            runs = run_tree(trees[name], examples)
            per_round[name].append(statistics.median(r["cpu_s"] for r in runs))
            records[name] = [r["record"] for r in runs]
            median = per_round[name][-1]
            print(f"round {round_index + 1} {name}: median {median:.3f} CPU-s per episode", file=sys.stderr)
    mismatched = {}
    for a, b in zip(records["this"], records["other"], strict=True):
        diff = differences(a, b, args.rtol)
        if diff:
            mismatched[f"{a['hand']} {a['object']} {a['method']}"] = diff[:5]
    result = {
        "episodes": len(records["this"]),
        "cpu_s_median": {name: statistics.median(v) for name, v in per_round.items()},
        "cpu_s_per_round": per_round,
        "ratio": statistics.median(per_round["this"]) / statistics.median(per_round["other"]),
        "records_identical": len(records["this"]) - len(mismatched),
        "mismatches": mismatched,
        "rtol": args.rtol,
        "elapsed_s": time.perf_counter() - started,
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{result['episodes']} episodes, {args.rounds} rounds, alternated")
        for name, value in result["cpu_s_median"].items():
            rounds = ", ".join(f"{v:.3f}" for v in per_round[name])
            print(f"  {name:5s} median {value:.3f} CPU-s per episode (rounds: {rounds})")
        print(f"  this / other: {result['ratio']:.2f}")
        print(f"  records that agree (rtol {args.rtol:g}): {result['records_identical']} of {result['episodes']}")
        for key, diff in mismatched.items():
            print(f"    {key}: {'; '.join(diff)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
