"""`coorgrasp calibrate kp | model-check --sim`: the procedures on the simulated calibration bench.

The bench is `calibration.fixture.FingerFixture` (LEAP hand alone, palm fixed, a fixed sphere against
the chosen fingertip's pad); the procedures are the robot's own (`calibration.kp`,
`calibration.model_check`), so the simulated truth (`sim_true_kp`) checks what they identify.
`tools.apps.calibrate_hw` runs the same procedures on the configured robot's drivers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from calibration.fixture import FingerFixture
from calibration.kp import (
    CalibrationFileError,
    KpFit,
    PressConfig,
    PressRun,
    collect_kp_samples,
    fit_kp,
    kp_calibration_document,
    load_kp_calibration,
    write_kp_calibration,
)
from calibration.model_check import ModelCheck, SineConfig, collect_model_check, compare_steps, scatter_plot
from coorgrasp_rt.contact import OBJECT_STIFFNESS_SIM
from robot_description.errors import ModelLoadError
from robot_description.models import HAND_PREFIX, LEAP, hand_joint_names

FINGERS = ("index", "middle", "ring", "thumb")


class BenchInputError(ValueError):
    """A finger, simulated k_p or k_p file the bench cannot use (exit 2)."""


@dataclass(frozen=True)
class KpBenchResult:
    """What the simulated press identified, with the simulated truth per joint."""

    fit: KpFit
    run: PressRun
    truth: dict[str, float]


@dataclass(frozen=True)
class ModelCheckBenchResult:
    """Predicted against sensed force changes, with the k_p and K_o [N/m] they were predicted with."""

    check: ModelCheck
    kp: np.ndarray
    object_stiffness: float


def _fixture(finger: str, sim_kp: float | None) -> FingerFixture:
    if finger not in FINGERS:
        raise BenchInputError(f"--finger {finger!r}: unknown (known: {', '.join(FINGERS)})")
    if sim_kp is not None and not (math.isfinite(sim_kp) and 0 < sim_kp <= 100):
        raise BenchInputError(f"--sim-kp {sim_kp}: must be in (0, 100] N·m/rad")
    try:
        fixture = FingerFixture(finger, kp=sim_kp)
    except ModelLoadError as exc:
        raise BenchInputError(str(exc)) from exc
    fixture.start()
    return fixture


def run_kp_bench(
    finger: str,
    sim_kp: float | None = None,
    max_force: float = 3.0,
    per_joint: bool = False,
    offset: bool = True,
    output: Path | None = None,
) -> KpBenchResult:
    """Press `finger`'s pad into the bench's sphere up to `max_force` [N], fit k_p (Eq. 22), optionally write
    the calibration file; raises `BenchInputError` on bad input, `CalibrationError` when the press fails."""
    if not (math.isfinite(max_force) and 0.2 <= max_force <= 20):
        raise BenchInputError(f"--max-force {max_force}: must be within [0.2, 20] N")
    fx = _fixture(finger, sim_kp)
    pad = LEAP.pads[finger]
    try:
        run = collect_kp_samples(
            fx.hand, fx.contacts, fx.clock, fx.kinematics, fx.finger_joints,
            pad.link, pad.centre, pad.normal, PressConfig(max_force=max_force),
        )  # fmt: skip
        fit = fit_kp(run.samples, fx.finger_joints, per_joint=per_joint, offset=offset)
    finally:
        fx.stop()
    truth = {j: fx.true_kp_of(j) for j in fx.finger_joints}
    if output is not None:
        document = kp_calibration_document(
            fit,
            hand="leap",
            finger=finger,
            joint_names=[HAND_PREFIX + j for j in fx.finger_joints],
            applies_to=list(hand_joint_names("leap")),
            source="sim",
            extra={"sim_true_kp": truth, "stop_reason": run.stop_reason, "max_force_n": max_force},
        )
        write_kp_calibration(output, document)
    return KpBenchResult(fit, run, truth)


def run_model_check_bench(
    finger: str,
    sine: SineConfig,
    sim_kp: float | None = None,
    kp_file: Path | None = None,
    object_stiffness: float | None = None,
    output: Path | None = None,
) -> ModelCheckBenchResult:
    """Drive `finger` with a sine in q_d against the bench's sphere and compare Eq. 8's predicted force changes
    with the sensed ones, predicting with `kp_file`'s k_p (default: the simulated truth); optional scatter plot."""
    kp_map: dict[str, Any] | None = None
    if kp_file is not None:
        try:
            kp_map = load_kp_calibration(kp_file)
        except CalibrationFileError as exc:
            raise BenchInputError(str(exc)) from exc
    stiffness = OBJECT_STIFFNESS_SIM if object_stiffness is None else object_stiffness
    if not (math.isfinite(stiffness) and stiffness > 0):
        raise BenchInputError(f"--object-stiffness {stiffness}: must be positive")
    fx = _fixture(finger, sim_kp)
    try:
        if kp_map is not None:
            missing = [j for j in fx.finger_joints if HAND_PREFIX + j not in kp_map and j not in kp_map]
            if missing:
                raise BenchInputError(f"{kp_file}: no k_p for {', '.join(missing)}")
            kp = np.array([kp_map.get(HAND_PREFIX + j, kp_map.get(j)) for j in fx.finger_joints])
        else:
            kp = np.array([fx.true_kp_of(j) for j in fx.finger_joints])
        pad = LEAP.pads[finger]
        steps = collect_model_check(
            fx.hand, fx.contacts, fx.clock, fx.kinematics, fx.finger_joints, pad.link, pad.centre, pad.normal, sine
        )
        check = compare_steps(steps, fx.kinematics, fx.finger_joints, kp, {pad.link: pad.normal}, stiffness)
    finally:
        fx.stop()
    if output is not None:
        scatter_plot(check, str(output), f"Motion-contact model check, {finger} finger, k_p = {kp.tolist()}")
    return ModelCheckBenchResult(check, kp, stiffness)


__all__ = [
    "FINGERS",
    "BenchInputError",
    "KpBenchResult",
    "ModelCheckBenchResult",
    "run_kp_bench",
    "run_model_check_bench",
]
