"""End-to-end dry runs through the CLI: the default grasp succeeds; an offset moves the object more."""

from __future__ import annotations

import json

import pytest

from tools.cli import main
from tools.logs.mcap_log import log_info


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    log = tmp_path_factory.mktemp("dry") / "default.mcap"
    return log, run_json(["dryrun", "--method", "open-loop", "--json", "--log", str(log)])


def run_json(argv):
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(argv)
    assert code == 0, out.getvalue()
    return json.loads(out.getvalue())


def test_default_dryrun_succeeds(default_run):
    _, result = default_run
    for key in ("success", "pos_err_mm", "rot_err_deg", "wrench", "method", "hand", "object", "log"):
        assert key in result
    assert result["success"] is True
    assert result["method"] == "open-loop" and result["hand"] == "leap" and result["object"] == "box"
    assert result["fault"] is None
    assert 0.08 < result["lift_m"] < 0.11


def test_log_has_every_stream(default_run, capsys):
    log, result = default_run
    info = log_info(log)
    for topic in (
        "/arm/state",
        "/hand/state",
        "/controller/step",
        "/contacts",
        "/sim/object",
        "/sim/contacts",
        "/run/config",
    ):
        assert info["channels"].get(topic, 0) > 0, topic
    assert info["duration_s"] == pytest.approx(result["sim_time_s"] - 0.1, abs=0.2)
    assert main(["log", "info", str(log)]) == 0
    assert "/controller/step" in capsys.readouterr().out


def test_offset_moves_object_more(default_run, tmp_path):
    _, base = default_run
    shifted = run_json(
        ["dryrun", "--method", "open-loop", "--offset", "0.02,0", "--json", "--log", str(tmp_path / "o.mcap")]
    )
    assert shifted["pos_err_mm"] > base["pos_err_mm"] + 5.0


def test_unknown_method_and_object_exit_2(tmp_path, capsys):
    assert main(["dryrun", "--method", "telepathy", "--log", str(tmp_path / "a.mcap")]) == 2
    assert main(["dryrun", "--object", "teapot", "--log", str(tmp_path / "b.mcap")]) == 2
    err = capsys.readouterr().err
    assert "telepathy" in err and "teapot" in err
    assert not list(tmp_path.iterdir())


def test_a_plan_file_brings_its_hand_and_base(tmp_path):
    """`dryrun --plan FILE` without --hand runs the plan's hand (and its floating base), as --arm already did."""
    from pathlib import Path

    plan = Path(__file__).resolve().parents[2] / "examples" / "floating_hands" / "plans" / "shadow-sphere.json"
    out = run_json(["dryrun", "--json", "--plan", str(plan), "--log", str(tmp_path / "run.mcap")])
    assert out["hand"] == "shadow" and out["object"] == "sphere"


def test_an_approach_that_presses_too_hard_goes_on(tmp_path):
    """Without arm motion at 100 Hz, a finger that meets the moved object early (and reads 0.5 N through the
    sensing noise) cannot lower its force to F_appr within one step: the approach QP was infeasible step after
    step until the controller aborted. It now bounds the force at its present value for that step and goes on
    to grasp."""
    argv = ["dryrun", "--json", "--method", "no-arm", "--object", "cylinder", "--offset", "0.003,0.016"]
    argv += ["--object-mass", "0.425", "--object-friction", "0.239"]
    argv += ["--rate", "100", "--tactile-noise", "0.1", "--log", str(tmp_path / "run.mcap")]
    out = run_json(argv)
    assert out["fault"] is None and out["final_phase"] == "done"
    assert "grasp" in out["phase_start_s"]
