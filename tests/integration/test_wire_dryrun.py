"""`dryrun --wire`: the real drivers against `sim serve` in a child process, with faults."""

from __future__ import annotations

from pathlib import Path

import pytest

from tools.apps.dryrun import DryRunConfig, run_dryrun
from tools.apps.wire_dryrun import parse_fault, run_wire_dryrun

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "floating_hands" / "plans"


@pytest.fixture(scope="module")
def wire_run(tmp_path_factory):
    return run_wire_dryrun(log=tmp_path_factory.mktemp("wire") / "wire.mcap")


def test_wire_run_matches_the_in_process_run(wire_run, tmp_path):
    local = run_dryrun(DryRunConfig(log=tmp_path / "local.mcap"))
    faults = []
    for attempt in range(2):  # a genuine stall of the two-process set-up (see below): up to two more attempts
        if wire_run.deploy.fault is None:
            break
        faults.append(wire_run.deploy.fault)  # e.g. an 85 ms RTDE gap while the VM's host pauses it
        wire_run = run_wire_dryrun(log=tmp_path / f"again-fault-{attempt}.mcap")
    assert wire_run.deploy.fault is None and wire_run.success and local.success, (wire_run.deploy.fault, faults)
    assert abs(wire_run.metrics.pos_err_mm - local.metrics.pos_err_mm) < 3.0
    assert abs(wire_run.metrics.rot_err_deg - local.metrics.rot_err_deg) < 3.0
    # Missed deadlines are real overruns (the loop re-anchors after one instead of counting every period until
    # it has caught up). How many a run meets depends on how much CPU the two processes get, so this is a
    # sanity bound with one more attempt; the < 1 % target at 100 Hz is a benchmark figure
    # (`coorgrasp bench wire`, docs/results.md), not a timed test.
    rates = [wire_run.deploy.deadline_miss_rate]
    if rates[0] >= 0.25:
        rates.append(run_wire_dryrun(log=tmp_path / "again.mcap").deploy.deadline_miss_rate)
    assert rates[-1] < 0.25, rates


@pytest.mark.parametrize("fault", ["rtde-stall", "dxl-overload", "tac3d-nan"])
def test_fault_stops_the_run_and_names_the_device(fault, tmp_path):
    device = {"rtde": "ur5e", "dxl": "leap_hand", "tac3d": "tac3d"}[fault.split("-")[0]]
    cause = {"rtde-stall": "stalled", "dxl-overload": "overload", "tac3d-nan": "non_finite"}[fault]
    # The injected fault itself must end the run, not another one. Short of CPU, a run now and
    # then ends earlier in a genuine stall (e.g. "tac3d: no frame for 100 ms" when the emulator's sender
    # thread is starved): that run says nothing about this fault, so it gets one more attempt, and the
    # spurious fault is shown if the second attempt fails too.
    spurious = []
    for attempt in range(2):
        result = run_wire_dryrun(fault=parse_fault(f"{fault}@1.0"), log=tmp_path / f"f{attempt}.mcap")
        if result.deploy.fault is not None and cause in result.deploy.fault:
            break
        spurious.append(result.deploy.fault)
    fault_text = result.deploy.fault
    assert fault_text is not None and device in fault_text and cause in fault_text, spurious
    assert not result.success
    # The log is readable up to the fault and records it.
    from tools.logs.mcap_log import load_topics

    topics = load_topics(result.deploy.log)
    counts = {topic: len(records) for topic, records in topics.items()}
    assert topics.get("/loop/fault") and topics.get("/controller/step"), (fault_text, counts)


def test_garbage_datagrams_are_ridden_out(tmp_path):
    # Garbage on the Tac3D socket must not end the run. A run that another device ends (a genuine stall of
    # the two-process set-up short of CPU, e.g. "ur5e: stream stalled … 85 ms") says nothing about the
    # garbage: it gets one more attempt, as above. A Tac3D fault is never retried.
    spurious = []
    for attempt in range(2):
        result = run_wire_dryrun(fault=parse_fault("tac3d-garbage@1.0"), log=tmp_path / f"g{attempt}.mcap")
        if result.deploy.fault is None or "tac3d" in result.deploy.fault:
            break
        spurious.append(result.deploy.fault)
    else:  # both runs ended by another device: nothing learnt about the garbage, and the test says so
        pytest.skip(f"both wire runs were ended by another device's stall (short of CPU): {spurious}")
    assert result.deploy.fault is None and result.success, (result.deploy.fault, spurious)


def test_fault_spec_validation():
    with pytest.raises(ValueError, match="unknown fault"):
        parse_fault("meteor@1")
    with pytest.raises(ValueError, match="NAME@SECONDS"):
        parse_fault("rtde-drop@soon")


def test_the_wire_run_takes_the_plans_object(tmp_path):
    """A plan for the cylinder, no --object: `sim serve` puts the plan's cylinder on the table, as the dry run
    in process does (it once served the box whatever the plan held)."""
    from importlib import resources

    plan = resources.files("tools") / "data" / "plan_leap_cylinder.json"
    result = run_wire_dryrun(plan=plan, log=tmp_path / "wire.mcap")
    assert result.object == "cylinder"


@pytest.mark.parametrize(
    ("option", "named"),
    [
        (["--hand", "allegro"], "--hand"),
        (["--arm", "floating"], "--arm"),
        (["--tactile", "ideal"], "--tactile"),
        (["--tactile-noise", "0.1"], "--tactile-noise"),
        (["--solver", "osqp"], "--solver"),
        (["--plan", str(EXAMPLES / "allegro-cylinder.json")], "plan field 'hand'"),
        (["--plan", str(EXAMPLES / "missing-plan.json")], "No such file"),
    ],
)
def test_options_the_wire_cannot_honour_are_refused(option, named, capsys):
    """Options of the simulation alone, and plans for another robot, are input errors (exit 2) before any
    server starts, rather than silently ignored."""
    from tools.cli import main
    from tools.cli.common import EXIT_INPUT

    assert main(["dryrun", "--wire", *option]) == EXIT_INPUT
    assert named in capsys.readouterr().err


def test_a_pull_due_after_a_fault_is_dropped_quietly(tmp_path, monkeypatch):
    """The run ends on the fault, `sim serve` stops, and the pull's request, still to come, is cancelled: no
    traceback from a timer thread that found the server gone, and the result says the pull never acted."""
    import threading
    import time

    from sim_backends.pull import ObjectPull

    errors = []
    monkeypatch.setattr(threading, "excepthook", lambda args: errors.append(args.exc_value))
    pull = ObjectPull(force=(0.0, 0.0, -1.0), start=3.0)
    result = run_wire_dryrun(pull=pull, fault=("protective-stop", 0.5), log=tmp_path / "wire.mcap")
    assert result.deploy.fault is not None and "PROTECTIVE_STOP" in result.deploy.fault
    time.sleep(3.5)  # the run ended about 0.5 s after the loop's start: now past the pull's 3 s
    assert errors == []
    assert result.scenario["pull"]["applied"] is None
