"""How well the motion-contact model predicts the grasp phase's force changes, per finger kind (`python -m`).

    python -m tools.bench.prediction_error --dataset DIR --hand shadow [--n 16] [--method coorgrasp]

Runs CoorGrasp unperturbed on the first `n` grasps of `hand` in a dataset (ideal sensing, in memory) and,
for every grasp-phase step and contact, compares the normal-force change the MPC predicted for the next
step (Eq. 8, `predicted_forces`) with the one measured there: achieved / predicted, 1 when the model is
right. Contacts are grouped as thumb, tendon-coupled fingers (the Shadow's J1/J2) and the other fingers.
Made to find why CoorGrasp moves objects on the Shadow (docs/results.md, the full study).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

MIN_PREDICTED_N = 0.05  # smaller predicted changes make the ratio noise


def finger_kind(link: str, coupled_links: set[str]) -> str:
    name = link.split("/")[-1]
    if "thumb" in name or any(token.startswith("th") for token in name.split("_")):
        return "thumb"
    return "coupled" if link in coupled_links else "other"


def coupled_links(world: Any) -> set[str]:
    """In a `SimWorld`: bodies moved by a joint that shares a tendon actuator, and their children."""
    model = world.model
    out: set[str] = set()
    for index in np.flatnonzero(world.coupled):
        body = int(model.jnt_bodyid[model.joint(world.joint_names[index]).id])
        out.add(model.body(body).name)
        out.update(model.body(b).name for b in range(model.nbody) if model.body_parentid[b] == body)
    return out


def ratios(hand: str, plans: list[Path], method: str) -> dict[str, list[float]]:
    from tools.apps.dryrun import DryRunConfig, prepare_scene, run_grasp
    from tools.logs.mcap_log import MemoryRecorder

    out: dict[str, list[float]] = defaultdict(list)
    for plan in plans:
        cfg = DryRunConfig(hand=hand, plan=plan, method=method, tactile="ideal", log_mode="memory")
        scene = prepare_scene(cfg)
        recorder = MemoryRecorder()
        run_grasp(cfg, scene, recorder)
        coupled = coupled_links(scene.world)
        steps = [r.message for r in recorder.topics["/controller/step"] if r.message["phase"] == "grasp"]
        for now, after in itertools.pairwise(steps):
            if not (now.get("predicted_forces") and now.get("measured_forces") and after.get("measured_forces")):
                continue
            measured_now = dict(zip(now["links"], np.asarray(now["measured_forces"])[:, 0], strict=True))
            measured_after = dict(zip(after["links"], np.asarray(after["measured_forces"])[:, 0], strict=True))
            for link, predicted in zip(now["links"], np.asarray(now["predicted_forces"])[:, 0], strict=True):
                if link not in measured_after:
                    continue
                change = predicted - measured_now[link]
                if abs(change) > MIN_PREDICTED_N:
                    out[finger_kind(link, coupled)].append((measured_after[link] - measured_now[link]) / change)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.bench.prediction_error", description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, required=True)
    parser.add_argument("--hand", required=True)
    parser.add_argument("--n", type=int, default=16)
    parser.add_argument("--method", default="coorgrasp")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    from tools.study.dataset import load_dataset

    entries = [e for e in load_dataset(args.dataset) if e.hand == args.hand]
    if not entries:
        print(f"--dataset {args.dataset}: no {args.hand} grasps", file=sys.stderr)
        return 2
    step = max(1, len(entries) // args.n)  # spread over the families (the index lists objects in order)
    plans = [Path(e.plan) for e in entries[::step][: args.n]]
    groups = ratios(args.hand, plans, args.method)
    summary = {
        kind: {"n": len(v), "median": float(np.median(v)), "q25": float(np.percentile(v, 25)),
               "q75": float(np.percentile(v, 75))}
        for kind, v in sorted(groups.items())
    }  # fmt: skip
    if args.json:
        print(json.dumps({"hand": args.hand, "grasps": len(plans), "groups": summary}, indent=2))
    else:
        print(f"{args.hand}, {len(plans)} grasps: achieved / predicted normal-force change per grasp-phase step")
        for kind, s in summary.items():
            print(f"  {kind:8s} n {s['n']:5d}  median {s['median']:.2f}  IQR {s['q25']:.2f}–{s['q75']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
