"""`coorgrasp bench grasps`: the paper's large-scale simulation study (§V-A, Table II, Fig. 6, Table IV).

Episodes are hand × method × grasp × offset × noise. Grasps come from a dataset folder
(`--dataset DIR`, format in `tools.study.dataset`) or by default from the built-in plans of the hands
that have them (LEAP: box, cylinder, sphere). `--n N` takes N grasps per hand: the hand's grasps
in a seeded random order (`--seed`), without repetition while N ≤ the number of grasps, then
cycling through further seeded permutations; the k-th repetition of a grasp runs with episode seed
`seed + k` (its sensor-noise stream). Offsets are distances: 0 is the unperturbed object, d > 0
is d metres in `--directions` (8) evenly spread planar directions (paper §V-A.2). Episodes whose
pre-grasp pose already collides with the displaced object (`pregrasp_collides` of the dry run)
are filtered out of every table, as in the paper, and counted.

Results: every finished episode is appended to `OUT/episodes.jsonl` (one JSON object a line,
flushed and fsync'ed) under a stable id, the first 16 hex digits of the SHA-256 of
(hand, method, the plan's canonical-JSON SHA-256, offset dx/dy, noise, seed, tactile mode). A
re-run with the same `--out` skips every id recorded with status "ok" and runs the rest; the
reports are always rendered from the whole jsonl, so `--report OUT` re-renders them without
running anything. An episode that raised, or whose worker process died, is recorded with status
"error" (and the message); errors are not in the tables and are run again by the next pass (an
id can then appear twice in the jsonl: the error, then the result; the last "ok" record wins). If
a local worker process dies, every episode running in that pool at the time is recorded as an error
and a new pool carries on (at most 3 times per pass); on Ray only the dead worker's episode is.
Ctrl-C stops the workers, keeps what finished, and prints the command that resumes the run.
`OUT/run.json` keeps the configuration and, per pass, the episodes run and episodes/s.

Parallelism has one code path (`tools.study.executor`) with two back-ends: local processes
(`--workers K`, default) or a Ray cluster (`--ray ADDRESS`, e.g. `auto`, `ray://head:10001` or
`local`; needs `pip install "ray[default]"` and coorgrasp installed on the cluster's nodes; K is
then the number of episodes in flight). Progress goes to stderr: a tqdm bar with ETA on a terminal,
else one line per 10 %.

Reports (`OUT/report.md`, `OUT/report.json`, `OUT/fig6.png`; means ± std over successful
episodes, std the population std as in `tools.study.report.summarize`):
- Table II: SR, Pos. (mm), Rot. (°), Wrench per hand × method, unperturbed (offset 0), noise 0;
- Fig. 6: per method, each offset distance (0 vs 2 cm), noise 0, episodes pooled over hands;
- Table IV (only if the jsonl has a noise scale > 0): CoorGrasp per noise scale (and offset),
  pooled over hands. As in the paper, noise scales > 0 run CoorGrasp only (when it is among the
  methods) and on the unperturbed placement only (when offset 0 is among the offsets); scale 0 runs
  everything.

The study's modules, one job each: `spec` (episodes, ids, planning a configuration), `engine` (one
episode → its record: the only dry-run call), `executor` (local processes or Ray, dead workers,
progress), `store` (the jsonl and run.json), `report` (tables, Fig. 6, markdown); this one runs a pass.

Exit codes: 0 done, 1 some episodes ended in an error (they are retried on the next run), 2 bad
input (nothing run), 130 interrupted.
"""

from __future__ import annotations

import shlex
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from tools.study.engine import error_record, run_spec
from tools.study.executor import RAY_INSTALL, Executor, Failed, Progress, RayNotInstalled
from tools.study.spec import BenchError, EpisodeSpec, GraspsConfig, Plan, offset_set, plan_episodes
from tools.study.store import EPISODES_FILE, EpisodeLog, pending, read_records, record_pass

EXIT_OK, EXIT_ERRORS, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130

EPISODE_RUNNER: Callable[..., dict[str, Any]] = run_spec
"""The job each episode runs, `(spec dict, log dir) → record`; tests swap in a fast stand-in."""


@dataclass
class PassStats:
    """What one pass did: planned, already done, run, failed; how long; whether it was interrupted."""

    planned: int
    skipped: int  # already in the jsonl
    ran: int = 0
    errors: int = 0
    elapsed_s: float = 0.0
    interrupted: bool = False
    backend: str = ""

    @property
    def episodes_per_s(self) -> float | None:
        return self.ran / self.elapsed_s if self.elapsed_s > 0 and self.ran else None


def execute(
    specs: Sequence[EpisodeSpec],
    executor: Executor,
    log: EpisodeLog,
    progress: Progress,
    log_dir: str | None = None,
    stop_after: int | None = None,
) -> PassStats:
    """Run `specs` on `executor`, appending each record to `log` as it arrives; closes the executor.

    A job that failed (its worker died) is recorded as an error. Ctrl-C stops the workers at once;
    `stop_after` (tests) raises KeyboardInterrupt after that many records, i.e. acts like Ctrl-C.
    """
    stats = PassStats(planned=len(specs), skipped=0, backend=executor.description)
    started = time.perf_counter()
    abort = True
    try:
        for (spec, _), outcome in executor.run([(asdict(s), log_dir) for s in specs], progress):
            record = error_record(spec, outcome.message) if isinstance(outcome, Failed) else outcome
            log.append(record)
            stats.ran += 1
            stats.errors += record.get("status") != "ok"
            if stop_after is not None and stats.ran >= stop_after:
                raise KeyboardInterrupt
        abort = False
    except KeyboardInterrupt:
        stats.interrupted = True
    finally:
        stats.elapsed_s = time.perf_counter() - started
        progress.close()
        executor.close(abort=abort)
    return stats


def resume_command(cfg: GraspsConfig) -> str:
    """The `coorgrasp bench grasps` command line that runs `cfg` again (printed after Ctrl-C)."""
    args = ["coorgrasp", "bench", "grasps", "--hands", ",".join(cfg.hands), "--methods", ",".join(cfg.methods)]
    if cfg.n is not None:
        args += ["--n", str(cfg.n)]
    args += ["--offsets", ",".join(f"{d:g}" for d in cfg.offsets), "--directions", str(cfg.directions)]
    args += ["--noise", ",".join(f"{s:g}" for s in cfg.noise), "--seed", str(cfg.seed)]
    args += ["--workers", str(cfg.workers), "--out", str(cfg.out)]
    if cfg.ray:
        args += ["--ray", cfg.ray]
    if cfg.dataset is not None:
        args += ["--dataset", str(cfg.dataset)]
    if cfg.tactile != "tac3d":
        args += ["--tactile", cfg.tactile]
    if cfg.keep_logs:
        args.append("--keep-logs")
    for flag, value in (("--object-mass", cfg.object_mass), ("--object-friction", cfg.object_friction)):
        if value is not None:
            args += [flag, f"{value:g}"]
    if cfg.pull is not None:
        args += ["--pull", cfg.pull]
    if cfg.directions_per_grasp is not None:
        args += ["--directions-per-grasp", str(cfg.directions_per_grasp)]
    if cfg.hand_gains != "reference":
        args += ["--hand-gains", cfg.hand_gains]
    if not cfg.slip_control:
        args.append("--no-slip-control")
    return shlex.join(args)


def _record_pass(out: Path, cfg: GraspsConfig, stats: PassStats) -> None:
    """Add this pass (and the configuration) to `OUT/run.json`."""
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()}
    entry = {
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "backend": stats.backend,
        "planned": stats.planned,
        "already_done": stats.skipped,
        "ran": stats.ran,
        "errors": stats.errors,
        "elapsed_s": round(stats.elapsed_s, 3),
        "episodes_per_s": stats.episodes_per_s,
        "interrupted": stats.interrupted,
    }
    record_pass(out, config, entry)


def run_grasps(
    cfg: GraspsConfig,
    *,
    stop_after: int | None = None,
    progress_stream: Any = None,
    echo: Callable[[str], None] | None = None,
) -> tuple[PassStats, Plan]:
    """Plan, skip what `cfg.out` already has, run the rest. Raises BenchError on bad input."""
    say = echo or (lambda text: print(text, file=sys.stderr))
    plan = plan_episodes(cfg)
    for warning in plan.warnings:
        say(f"coorgrasp bench grasps: warning: {warning}")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    done, bad = read_records(out / EPISODES_FILE)
    if bad:
        say(f"coorgrasp bench grasps: warning: {bad} unreadable line(s) in {out / EPISODES_FILE} ignored")
    left = set(pending((e.id for e in plan.episodes), done))
    todo = [e for e in plan.episodes if e.id in left]
    skipped = len(plan.episodes) - len(todo)
    log_dir = None
    if cfg.keep_logs:
        log_dir = str((out / "logs").resolve())
        Path(log_dir).mkdir(parents=True, exist_ok=True)
    try:
        executor = Executor(EPISODE_RUNNER, cfg.workers, cfg.ray, preload=("tools.apps.dryrun",)) if todo else None
    except RayNotInstalled:
        raise BenchError(f"--ray needs the 'ray' package, which is not installed: {RAY_INSTALL}") from None
    grasps = ", ".join(f"{h} {plan.grasps_per_hand[h]}" for h in plan.hands)
    say(
        f"bench grasps: {len(plan.episodes)} episodes (grasps per hand: {grasps}; {len(cfg.methods)} methods; "
        f"{len(offset_set(cfg.offsets, cfg.directions))} offsets; {len(cfg.noise)} noise scales); "
        f"{skipped} already in {out / EPISODES_FILE}, running {len(todo)}"
        + (f" on {executor.description}" if executor else "")
    )
    if executor is None:
        stats = PassStats(planned=len(plan.episodes), skipped=skipped, backend="none")
    else:
        log = EpisodeLog(out / EPISODES_FILE)
        try:
            progress = Progress(len(todo), progress_stream, label="bench grasps", unit="episode")
            stats = execute(todo, executor, log, progress, log_dir, stop_after=stop_after)
        finally:
            log.close()
        stats.planned, stats.skipped = len(plan.episodes), skipped
    _record_pass(out, cfg, stats)
    return stats, plan
