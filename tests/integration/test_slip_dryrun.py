"""Slip-aware lift and hold end to end: a heavy, slippery box the frozen lift drops, held with slip control;
the controller's own verdict against the simulator's; scenario options out of range refused (exit 2)."""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from tools.cli import main
from tools.cli.common import EXIT_INPUT
from tools.logs.mcap_log import load_topics


def run_json(argv: list[str]) -> dict:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(argv)
    assert code == 0, out.getvalue()
    return json.loads(out.getvalue())


@pytest.fixture(scope="module")
def heavy(tmp_path_factory):
    """0.4 kg at μ 0.4 (the LEAP's 8 N grip carries ≈ 2.9 N of its 3.9 N weight), with and without slip control."""
    folder = tmp_path_factory.mktemp("slip")
    scenario = ["dryrun", "--json", "--object-mass", "0.4", "--object-friction", "0.4"]
    with_control = run_json([*scenario, "--log", str(folder / "with.mcap")])
    without = run_json([*scenario, "--no-slip-control", "--log", str(folder / "without.mcap")])
    with_control["log_path"] = folder / "with.mcap"
    return with_control, without


def test_the_frozen_lift_drops_it_and_says_so(heavy) -> None:
    _, without = heavy
    assert without["slip_control"] is False
    assert without["success"] is False
    assert without["slip_truth"]["outcome"] == "dropped"
    assert without["outcome"] == "dropped"
    # the box's pads are vertical: carrying 3.9 N at μ 0.4 needs 9.8 N of grip, more than the 8 N it kept
    assert without["slip_truth"]["required_grip_n"] == pytest.approx(0.4 * 9.81 / 0.4, rel=0.02)
    assert without["slip_truth"]["grip_bound_n"] is None  # the frozen lift has no bound of its own


def test_a_tug_over_the_wire_is_applied_and_scored_with_its_load() -> None:
    """`dryrun --wire --pull`: `sim serve` applies the tug, logs it, and a drop is scored with the tug's load."""
    out = run_json(
        ["dryrun", "--wire", "--json", "--object", "sphere", "--object-mass", "0.4", "--object-friction", "0.4",
         "--pull", "0,0,-2@7.4"]
    )  # fmt: skip
    assert out["scenario"]["pull"]["applied"] is not None
    truth = out["slip_truth"]
    assert truth["outcome"] in ("held", "slipped", "dropped") and out["outcome"] in ("held", "slipped", "dropped")
    if truth["outcome"] == "dropped":  # scored from `sim serve`'s scene (the deploy's log knows no object mass)
        assert truth["required_grip_n"] is not None and truth["grip_bound_n"] is not None
        # and the torque test on the deploy's joints: the wire config's 1750 mA on the XC330s; null torque is
        # a load nothing within F_max carries (the contacts the wire run had then may differ from in process)
        assert truth["torque_limit_nm"] == pytest.approx(0.93 / 1.80 * 1.75)
        needed = truth["required_torque_nm"]
        assert truth["beyond_bound"] is (needed is None or needed > truth["torque_limit_nm"])


def test_a_drop_in_process_is_scored_against_the_motors_torque() -> None:
    """The sphere under the grid's tug: any allocation that carries its weight and the 2 N at μ 0.4 with its
    three contacts loads some finger joint past what the XC330s give at 1750 mA (`least_torque`)."""
    out = run_json(
        ["dryrun", "--json", "--object", "sphere", "--object-mass", "0.4", "--object-friction", "0.4",
         "--pull", "0,0,-2@7.4"]
    )  # fmt: skip
    truth = out["slip_truth"]
    assert truth["outcome"] == "dropped"
    assert truth["torque_limit_nm"] == pytest.approx(0.93 / 1.80 * 1.75)
    assert truth["required_torque_nm"] > truth["torque_limit_nm"] and truth["beyond_bound"] is True
    assert truth["required_grip_n"] == pytest.approx(18.56, abs=0.2)


def test_slip_control_holds_it_and_tells_it_right(heavy) -> None:
    with_control, _ = heavy
    assert with_control["slip_control"] is True and with_control["success"] is True
    truth = with_control["slip_truth"]
    assert truth["outcome"] in ("held", "slipped") and truth["slip_mm"] < 10.0
    assert with_control["outcome"] == truth["outcome"]
    assert with_control["slip_mm"] is not None and with_control["slip_mm"] >= 0.0
    # the grip rose above the lift's as the load came on (the frozen lift's grip drops it) …
    steps = [
        r.message["slip"] for r in load_topics(with_control["log_path"])["/controller/step"] if "slip" in r.message
    ]
    assert steps and max(s["f_des"] for s in steps) > steps[0]["f_des"] + 1.0
    # … and early enough: the box never slid 1 mm (the onset), or the answer came within 5 periods
    assert truth["onset_s"] is None or (truth["latency_periods"] is not None and truth["latency_periods"] <= 5.0)
    assert with_control["scenario"] == {"object_mass_kg": 0.4, "object_friction": 0.4, "pull": None}


@pytest.mark.parametrize(
    ("scenario", "pull"),
    [(["--object", "sphere", "--object-mass", "0.05", "--object-friction", "1.0"], "0,0,3@7.0"),
     (["--object", "cylinder", "--object-mass", "0.2", "--object-friction", "0.8"], "0,1.5,1@7.4")],
)  # fmt: skip
def test_a_tug_that_lightens_the_load_is_not_read_as_a_fall(scenario: list[str], pull: str) -> None:
    """A tug up (3 N on a 0.05 kg sphere: the hand ends up holding it down) or up and sideways takes load off
    the hand while the grip keeps its force; the object stays put in the fingers, and touch says so (the fall
    model once integrated the missing load into metres of fall)."""
    out = run_json(["dryrun", "--json", *scenario, "--pull", pull])
    assert out["slip_truth"]["outcome"] == "held"
    assert out["outcome"] == "held" and out["slip_mm"] < 5.0


def test_a_heavy_object_is_held_with_the_grip_kept_within_the_joint_torque() -> None:
    """The 1 kg box at μ 1.0: μ̂ = 0.3 asks for more grip than the LEAP's motors give, and as the weight comes on
    it moves torque onto the thumb, so the torque bound falls below F_des. The grip must follow the bound down
    at once: squeezed on near F_max past it, a joint was loaded with up to 1.16 N·m (its motor gives
    0.90), the thumb let go after two other fingers and the box dropped."""
    out = run_json(["dryrun", "--json", "--object", "box", "--object-mass", "1.0", "--object-friction", "1.0"])
    assert out["slip_truth"]["outcome"] == "held" and out["success"]
    assert out["outcome"] == "held"


@pytest.mark.parametrize(
    "option",
    [
        ["--object-mass", "1.5"],
        ["--object-mass", "0.01"],
        ["--object-mass", "nan"],
        ["--object-friction", "0.1"],
        ["--object-friction", "1.2"],
        ["--pull", "0,0,-50@7"],
        ["--pull", "0,0,-2"],
        ["--pull", "1,2@3"],
        ["--pull", "0,0,-2@-1"],
    ],
)
@pytest.mark.parametrize("wire", [False, True])
def test_out_of_range_scenarios_are_refused(option: list[str], wire: bool, capsys) -> None:
    argv = ["dryrun", *option, *(["--wire"] if wire else [])]
    assert main(argv) == EXIT_INPUT
    err = capsys.readouterr().err
    assert option[0] in err


@pytest.mark.parametrize(("start", "applied"), [("7.4", 0.5), ("30", 0.0)])
def test_the_run_says_how_long_the_pull_acted(start: str, applied: float, tmp_path, capsys) -> None:
    """A pull due after the run's end is accepted (the run's length is not known beforehand) but reported: the
    JSON says how long it acted, the summary warns when it did not act in full."""
    pull = f"0,0,-1@{start}"
    out = run_json(["dryrun", "--json", "--pull", pull, "--log", str(tmp_path / "run.mcap")])
    assert out["scenario"]["pull"]["applied_s"] == pytest.approx(applied)
    assert main(["dryrun", "--pull", pull, "--log", str(tmp_path / "again.mcap")]) == 0
    warned = "nothing was pulled" in capsys.readouterr().out
    assert warned == (applied == 0.0)
