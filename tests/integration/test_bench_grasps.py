"""`coorgrasp bench grasps`: a tiny study runs, resumes after an interruption, re-renders its reports;
the dataset format round-trips; bad input exits with code 2; worker crashes; Ray not installed.

The real Ray back-end (a local cluster and a `ray start` head) is tested in test_bench_grasps_ray.py."""

from __future__ import annotations

import argparse
import contextlib
import gzip
import io
import json
import os
import shutil
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

from tools.cli import build_parser
from tools.cli.bench import cmd_grasps
from tools.logs.mcap_log import load_topics
from tools.study import engine, spec, store
from tools.study import grasps as bench_grasps
from tools.study.dataset import DatasetError, builtin_grasps, load_dataset, write_dataset
from tools.study.executor import Progress
from tools.study.report import RESULT_KEYS

TINY = ["--hands", "leap", "--methods", "coorgrasp,open-loop", "--n", "1", "--offsets", "0,0.02"]
TINY += ["--directions", "1", "--workers", "2"]


def parse(argv: list[str]) -> argparse.Namespace:
    return build_parser().parse_args(["bench", "grasps", *[str(a) for a in argv]])


def run_cli(argv: list, **kwargs) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cmd_grasps(parse(argv), **kwargs)
    return rc, out.getvalue(), err.getvalue()


def jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in (path / "episodes.jsonl").read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny study run twice: interrupted after 2 of 4 episodes, then resumed."""
    out = tmp_path_factory.mktemp("grasps") / "study"
    first = run_cli([*TINY, "--out", out], stop_after=2)
    lines_after_first = len(jsonl(out))
    second = run_cli([*TINY, "--out", out])
    return {"out": out, "first": first, "second": second, "lines_after_first": lines_after_first}


def test_interrupted_run_resumes_without_repeating(tiny):
    rc, _, err = tiny["first"]
    assert rc == bench_grasps.EXIT_INTERRUPTED
    assert "interrupted after 2 of 4 episodes" in err and "resume with:" in err
    assert "coorgrasp bench grasps --hands leap --methods coorgrasp,open-loop --n 1" in err
    assert tiny["lines_after_first"] == 2
    rc, _, err = tiny["second"]
    assert rc == bench_grasps.EXIT_OK, err
    assert "2 already in" in err and "running 2" in err and "episodes/s" in err
    records = jsonl(tiny["out"])
    ids = [r["id"] for r in records]
    assert len(ids) == 4 and len(set(ids)) == 4
    assert all(r["status"] == "ok" for r in records)
    assert {(r["method"], r["offset_m"]) for r in records} == {
        (m, d) for m in ("coorgrasp", "open-loop") for d in (0.0, 0.02)
    }
    passes = json.loads((tiny["out"] / "run.json").read_text())["passes"]
    assert [p["ran"] for p in passes] == [2, 2]
    assert passes[1]["already_done"] == 2 and passes[1]["episodes_per_s"] > 0
    # A third pass has nothing left to do.
    rc, _, err = run_cli([*TINY, "--out", tiny["out"]])
    assert rc == 0 and "running 0" in err and len(jsonl(tiny["out"])) == 4


def test_report_files(tiny):
    out = tiny["out"]
    md = (out / "report.md").read_text()
    assert "Table II" in md and "Fig. 6" in md and "Table IV" not in md
    assert "| Ours (CoorGrasp) | 100.0 (1) |" in md  # the built-in LEAP grasps succeed unperturbed
    report = json.loads((out / "report.json").read_text())
    assert report["counts"] == {
        "episodes": 4,
        "completed": 4,
        "errors": 0,
        "filtered_pregrasp_collides": 0,
        "evaluated": 4,
    }
    assert len(report["results"]) == 4
    assert set(report["results"][0]) == set(RESULT_KEYS)
    assert (out / "fig6.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    _, stdout, _ = tiny["second"]
    assert stdout.startswith("# coorgrasp bench grasps")


def test_report_rerenders_from_jsonl(tiny, tmp_path):
    out = tmp_path / "copy"
    out.mkdir()
    shutil.copy(tiny["out"] / "episodes.jsonl", out / "episodes.jsonl")
    rc, stdout, _ = run_cli(["--report", out, "--json"])
    assert rc == 0
    data = json.loads(stdout)
    assert set(data) >= {"results", "episodes_per_s"} and len(data["results"]) == 4
    row = next(r for r in data["results"] if r["method"] == "coorgrasp" and r["offset_m"] == 0)
    assert row["hand"] == "leap" and row["noise"] == 0 and row["episodes"] == 1 and row["sr"] == 100.0
    for name in ("report.md", "report.json", "fig6.png"):
        assert (out / name).is_file()


def test_report_rerenders_from_compressed_episodes_identically(tiny, tmp_path):
    """A folder committed with its episodes gzip-compressed re-renders the same report, byte for byte."""
    out = tmp_path / "compressed"
    out.mkdir()
    (out / "episodes.jsonl.gz").write_bytes(gzip.compress((tiny["out"] / "episodes.jsonl").read_bytes()))
    rc, _, _ = run_cli(["--report", out])
    assert rc == 0
    plain = tmp_path / "plain"
    plain.mkdir()
    shutil.copy(tiny["out"] / "episodes.jsonl", plain / "episodes.jsonl")
    assert run_cli(["--report", plain])[0] == 0
    assert (out / "report.md").read_text() == (plain / "report.md").read_text()
    assert (out / "report.json").read_text() == (plain / "report.json").read_text()


def test_report_names_both_episode_files_when_neither_is_there(tmp_path):
    rc, _, err = run_cli(["--report", tmp_path])
    assert rc == 2 and "episodes.jsonl or episodes.jsonl.gz" in err


def test_report_fig6_per_hand(tiny, tmp_path):
    records = jsonl(tiny["out"])
    other = [dict(r, id=r["id"] + "-allegro", hand="allegro", pos_err_mm=(r["pos_err_mm"] or 0) + 1) for r in records]
    out = tmp_path / "two_hands"
    out.mkdir()
    (out / "episodes.jsonl").write_text("\n".join(json.dumps(r) for r in [*records, *other]) + "\n")
    rc, stdout, _ = run_cli(["--report", out])
    assert rc == 0
    assert "## Fig. 6 per hand" in stdout
    by_hand = json.loads((out / "report.json").read_text())["fig6_by_hand"]
    assert {(r["hand"], r["method"], r["offset_m"]) for r in by_hand} == {
        (h, m, d) for h in ("leap", "allegro") for m in ("coorgrasp", "open-loop") for d in (0.0, 0.02)
    }


def test_report_filters_collisions_errors_and_adds_table4(tiny, tmp_path):
    records = jsonl(tiny["out"])
    records[0]["pregrasp_collides"] = True
    noisy = dict(records[1], id="noisy0001", method="coorgrasp", noise=0.5, offset=[0.0, 0.0], offset_m=0.0)
    broken = dict(records[2], id="broken001", status="error", error="worker process died")
    out = tmp_path / "synthetic"
    out.mkdir()
    text = "\n".join(json.dumps(r) for r in [*records, noisy, broken]) + "\n" + '{"id": "trunc'  # cut-off last line
    (out / "episodes.jsonl").write_text(text)
    rc, stdout, _ = run_cli(["--report", out])
    assert rc == 0
    assert "Table IV" in stdout
    counts = json.loads((out / "report.json").read_text())["counts"]
    assert counts == {"episodes": 6, "completed": 5, "errors": 1, "filtered_pregrasp_collides": 1, "evaluated": 4}
    table4 = json.loads((out / "report.json").read_text())["table4"]
    assert {r["noise"] for r in table4} == {0.0, 0.5}


def test_dataset_round_trip(tmp_path):
    builtin = builtin_grasps(["leap"])
    assert [e.object for e in builtin] == ["box", "cylinder", "sphere"]
    custom = json.loads(builtin[0].plan.read_text())
    index = write_dataset(
        tmp_path / "ds", [e.plan for e in builtin] + [{"plan": custom, "id": "my box", "object": "mug"}]
    )
    assert index == tmp_path / "ds" / "index.json"
    entries = load_dataset(tmp_path / "ds")
    assert [e.hand for e in entries] == ["leap"] * 4
    assert [e.object for e in entries] == ["box", "cylinder", "sphere", "mug"]
    assert entries[3].id == "my box" and entries[3].plan.is_file()
    assert [e.plan_sha256 for e in entries[:3]] == [e.plan_sha256 for e in builtin]
    # Same plans, same episode ids, whether they come from the dataset or the built-in files.
    base = dict(hands=("leap",), methods=("coorgrasp",), offsets=(0.0,), out=tmp_path / "o")
    from_builtin = spec.plan_episodes(spec.GraspsConfig(**base))
    from_dataset = spec.plan_episodes(spec.GraspsConfig(**base, dataset=tmp_path / "ds"))
    assert {e.id for e in from_builtin.episodes} == {e.id for e in from_dataset.episodes}
    assert len(from_dataset.episodes) == 3  # "my box" is the box plan again: one episode


def test_dataset_errors(tmp_path):
    write_dataset(tmp_path / "ds", [e.plan for e in builtin_grasps(["leap"])])
    index = json.loads((tmp_path / "ds" / "index.json").read_text())
    index["grasps"][1]["hand"] = "allegro"
    (tmp_path / "ds" / "index.json").write_text(json.dumps(index))
    with pytest.raises(DatasetError, match=r"grasps\[1\]: field 'hand'"):
        load_dataset(tmp_path / "ds")
    index["grasps"][1]["hand"] = "leap"
    index["grasps"][1]["plan"] = "plans/missing.json"
    (tmp_path / "ds" / "index.json").write_text(json.dumps(index))
    rc, _, err = run_cli([*TINY, "--dataset", tmp_path / "ds", "--out", tmp_path / "o"])
    assert rc == 2 and "grasps[1]" in err and "missing.json" in err
    rc, _, err = run_cli([*TINY, "--dataset", tmp_path / "nowhere", "--out", tmp_path / "o"])
    assert rc == 2 and "not a folder" in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--hands", "leap,robotiq"], "unknown hand(s) robotiq"),
        (["--methods", "coorgrasp,magic"], "unknown method(s) magic"),
        (["--offsets", "0,abc"], "expected comma-separated distances"),
        (["--offsets", "-0.02"], "-0.02 is outside [0, 0.1]"),
        (["--offsets", "0.5"], "0.5 is outside [0, 0.1]"),
        (["--offsets", "0.02,0.02"], "repeated value"),
        (["--noise", "0,3"], "3 is outside [0, 2]"),
        (["--n", "0"], "expected a positive integer"),
    ],
)
def test_bad_arguments_exit_2(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        parse([*argv, "--out", tmp_path])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "episodes.jsonl").exists()


def test_missing_out_and_report_without_jsonl(tmp_path):
    rc, _, err = run_cli(["--hands", "leap"])
    assert rc == 2 and "--out DIR is required" in err
    rc, _, err = run_cli(["--report", tmp_path])
    assert rc == 2 and "no episodes.jsonl" in err


def test_hands_without_model_or_plans_are_skipped(monkeypatch, tmp_path):
    monkeypatch.setattr(spec, "_simulated_hands", lambda: ("leap", "allegro"))
    cfg = spec.GraspsConfig(hands=("leap", "allegro", "shadow"), methods=("coorgrasp",), offsets=(0.0,))
    plan = spec.plan_episodes(cfg)
    assert plan.hands == ["leap"] and len(plan.episodes) == 3
    assert any("'allegro': no plans in the built-in plans; skipped" in w for w in plan.warnings)
    assert any("'shadow' has no simulation model yet" in w for w in plan.warnings)
    rc, _, err = run_cli(["--hands", "allegro,shadow", "--out", tmp_path])
    assert rc == 2 and "no hand left to run" in err


def test_sampling_is_seeded_and_cycles():
    entries = builtin_grasps(["leap"])
    five = spec.sample_grasps(entries, 5, seed=3, hand="leap")
    assert [rep for _, rep in five] == [0, 0, 0, 1, 1]
    assert {e.id for e, _ in five[:3]} == {e.id for e in entries}
    assert five == spec.sample_grasps(list(reversed(entries)), 5, seed=3, hand="leap")
    cfg = spec.GraspsConfig(methods=("coorgrasp",), n=5, offsets=(0.0, 0.02), seed=3)
    episodes = spec.plan_episodes(cfg).episodes
    assert len(episodes) == 5 * 9 and len({e.id for e in episodes}) == 45
    assert {e.seed for e in episodes} == {3, 4}


def test_noise_scales_run_coorgrasp_unperturbed_only():
    """Table IV's protocol: noise > 0 adds CoorGrasp episodes at offset 0, not every method × placement."""
    cfg = spec.GraspsConfig(methods=("coorgrasp", "open-loop"), n=3, offsets=(0.0, 0.02), noise=(0.0, 0.1, 0.5), seed=3)
    episodes = spec.plan_episodes(cfg).episodes
    clean = [e for e in episodes if e.noise == 0.0]
    noisy = [e for e in episodes if e.noise > 0.0]
    assert len(clean) == 3 * 9 * 2
    assert len(noisy) == 3 * 2 and {e.method for e in noisy} == {"coorgrasp"}
    assert all(e.offset_m == 0.0 for e in noisy)


def test_progress_without_a_tty_prints_lines_not_carriage_returns():
    stream = io.StringIO()
    progress = Progress(20, stream, label="bench grasps", unit="episode")
    for _ in range(20):
        progress.update()
    progress.close()
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue()
    assert len(lines) == 10 and lines[-1].startswith("bench grasps: 20/20 episodes (100 %)") and "ETA" in lines[-1]


def fake_runner(episode: dict, log_dir: str | None) -> dict:
    """A fast stand-in for a dry run; dies like a crashed worker while OUT/crash-open-loop exists.

    The switch is a file beside the logs, not an environment variable: workers fork from a server
    process started once per test session, which does not see later changes to the environment.
    """
    if log_dir and (Path(log_dir).parent / "crash-open-loop").exists() and episode["method"] == "open-loop":
        os._exit(3)
    record = engine.base_record(episode)
    record.update(status="ok", success=True, pos_err_mm=1.0, rot_err_deg=0.5, wrench=0.1, pregrasp_collides=False)
    record.update(fault=None, worker=os.getpid())
    return record


def test_worker_crash_is_recorded_then_retried(monkeypatch, tmp_path):
    monkeypatch.setattr(bench_grasps, "EPISODE_RUNNER", fake_runner)
    crash = tmp_path / "o" / "crash-open-loop"
    crash.parent.mkdir()
    crash.write_text("")
    argv = [*TINY, "--keep-logs", "--out", tmp_path / "o"]
    rc, _, err = run_cli(argv)
    assert rc == bench_grasps.EXIT_ERRORS and "run the same command again" in err
    final, _ = store.read_records(tmp_path / "o" / "episodes.jsonl")
    errors = [r for r in final.values() if r["status"] == "error"]
    assert errors and all("worker process died" in r["error"] for r in errors)
    assert all(r["method"] == "coorgrasp" for r in final.values() if r["status"] == "ok")
    crash.unlink()
    rc, _, err = run_cli(argv)
    assert rc == 0, err
    final, _ = store.read_records(tmp_path / "o" / "episodes.jsonl")
    assert len(final) == 4 and all(r["status"] == "ok" for r in final.values())
    assert f"{4 - len(errors)} already in" in err and f"running {len(errors)} on 2 local processes" in err


def test_ray_not_installed_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    rc, _, err = run_cli([*TINY, "--ray", "auto", "--out", tmp_path / "o"])
    assert rc == 2
    assert "--ray needs the 'ray' package" in err and 'pip install "ray[default]"' in err


def test_hand_gains_in_ids_records_and_dataset_warning(tmp_path, capsys):
    """Ids differ between settings on floating plans; "menagerie" ids are those of stores that predate the option;
    the UR5e's LEAP has one setting; a dataset verified under the other setting is warned about."""
    examples = Path(__file__).resolve().parents[2] / "examples" / "floating_hands"
    floating = next(e for e in load_dataset(examples) if e.hand == "allegro")
    ids = {g: spec.make_spec(floating, "coorgrasp", hand_gains=g).id for g in ("reference", "menagerie")}
    old = spec.episode_id("allegro", "coorgrasp", floating.plan_sha256, (0.0, 0.0), 0.0, 0, "tac3d")
    assert ids["menagerie"] == old != ids["reference"]
    leap = builtin_grasps(["leap"])[0]  # a UR5e plan
    ur5e = spec.make_spec(leap, "coorgrasp", hand_gains="reference")
    assert ur5e.hand_gains == "menagerie" and ur5e.id == spec.make_spec(leap, "coorgrasp").id
    legacy = {k: v for k, v in vars(ur5e).items() if k != "hand_gains"}  # a spec from an older store
    assert engine.base_record(legacy)["hand_gains"] == "menagerie"
    cfg = spec.GraspsConfig(hands=("allegro",), methods=("coorgrasp",), offsets=(0.0,), dataset=tmp_path / "ds")
    write_dataset(tmp_path / "ds", [floating.plan], hand_gains="menagerie")
    assert any("verified with --hand-gains menagerie" in w for w in spec.plan_episodes(cfg).warnings)
    cfg.hand_gains = "menagerie"
    assert not any("--hand-gains" in w for w in spec.plan_episodes(cfg).warnings)
    with pytest.raises(SystemExit) as exc:
        parse(["--hand-gains", "soft", "--out", tmp_path])
    assert exc.value.code == 2 and "--hand-gains" in capsys.readouterr().err


def test_no_slip_control_runs_the_papers_frozen_lift(tmp_path):
    """`--no-slip-control`: new ids and a recorded flag for the CoorGrasp family only; the default keeps its ids;
    the episode really lifts frozen (no slip record in its controller steps); the resume command repeats it."""
    leap = builtin_grasps(["leap"])[0]
    for method in ("coorgrasp", "no-arm", "independent-forces"):
        off = spec.make_spec(leap, method, slip_control=False)
        assert off.id != spec.make_spec(leap, method).id and off.slip_control is False
    for method in ("open-loop", "feedback"):  # no slip control to turn off: the same episode
        assert spec.make_spec(leap, method, slip_control=False) == spec.make_spec(leap, method)
    old = spec.episode_id("leap", "coorgrasp", leap.plan_sha256, (0.0, 0.0), 0.0, 0, "tac3d")
    assert spec.make_spec(leap, "coorgrasp").id == old
    frozen = asdict(spec.make_spec(leap, "coorgrasp", tactile="ideal", slip_control=False))
    record = engine.run_spec(frozen, log_dir=str(tmp_path))
    assert record["status"] == "ok" and record["slip_control"] is False
    on = engine.run_spec(asdict(spec.make_spec(leap, "coorgrasp", tactile="ideal")), log_dir=str(tmp_path))
    assert "slip_control" not in on

    def slip_steps(log: str) -> int:
        return sum(1 for r in load_topics(log)["/controller/step"] if r.message.get("slip"))

    assert slip_steps(record["log"]) == 0 < slip_steps(on["log"])
    cfg = spec.GraspsConfig(methods=("coorgrasp",), offsets=(0.0,), n=1, out=tmp_path / "o", slip_control=False)
    assert "--no-slip-control" in bench_grasps.resume_command(cfg)
    assert all(not e.slip_control for e in spec.plan_episodes(cfg).episodes)


def test_directions_per_grasp_draws_from_the_seed(tmp_path):
    base = dict(methods=("coorgrasp", "open-loop"), n=3, offsets=(0.0, 0.02), directions=8, seed=5)
    drawn = spec.plan_episodes(spec.GraspsConfig(**base, directions_per_grasp=1)).episodes
    assert len(drawn) == 3 * 2 * (1 + 1)
    again = spec.plan_episodes(spec.GraspsConfig(**base, directions_per_grasp=1)).episodes
    assert [e.id for e in drawn] == [e.id for e in again]
    everything = {e.id for e in spec.plan_episodes(spec.GraspsConfig(**base)).episodes}
    assert {e.id for e in drawn} <= everything
    rc, _, err = run_cli(["--directions", "4", "--directions-per-grasp", "5", "--out", tmp_path])
    assert rc == 2 and "--directions-per-grasp 5" in err


COMMITTED_STUDIES = [
    path
    for path in (Path(__file__).resolve().parents[2] / "docs").glob("study15k*")
    if (path / "episodes.jsonl.gz").exists()
]


@pytest.mark.parametrize("study", COMMITTED_STUDIES, ids=lambda p: p.name)
def test_committed_study_rerenders_exactly_and_matches_its_dataset(study, tmp_path):
    """`bench grasps --report` on a copy of a committed study gives its committed report byte for byte, and every
    episode's plan is in the committed dataset (same content hash)."""
    import tarfile

    copy = tmp_path / study.name
    shutil.copytree(study, copy, ignore=shutil.ignore_patterns("dataset.tar.gz"))
    rc, _, err = run_cli(["--report", copy])
    assert rc == 0, err
    for name in ("report.md", "report.json"):
        assert (copy / name).read_bytes() == (study / name).read_bytes(), name
    archive = study.parent / "study15k" / "dataset.tar.gz"
    with tarfile.open(archive) as tar:
        # `filter` came with Python 3.11.4 (and 3.12); before it, the project's own archive is extracted as is
        safe = {"filter": "data"} if hasattr(tarfile, "data_filter") else {}
        tar.extractall(tmp_path / "dataset", **safe)
    hashes = {e.plan_sha256 for e in load_dataset(tmp_path / "dataset" / "study15k_dataset")}
    with gzip.open(study / "episodes.jsonl.gz", "rt") as f:
        records = [json.loads(line) for line in f]
    assert records and {r["plan_sha256"] for r in records} <= hashes
