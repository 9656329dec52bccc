"""`sim serve`'s object: the one `--object` names, else the plan's, else the box; then the scenario's mass and
friction."""

from __future__ import annotations

import pytest

from robot_description.workspace import DEFAULT_OBJECTS
from tools.apps.sim_serve import ServeError, ServeOptions, served_object

CYLINDER_PLAN = {"object": {"kind": "cylinder", "size": [0.03, 0.12], "mass": 0.2, "friction": 0.7}}


def test_the_plans_object_is_served_unless_one_is_named() -> None:
    served = served_object(ServeOptions(), CYLINDER_PLAN)
    assert served.kind == "cylinder" and served.size == pytest.approx((0.03, 0.12)) and served.mass == 0.2
    assert served_object(ServeOptions(object="sphere"), CYLINDER_PLAN) == DEFAULT_OBJECTS["sphere"]
    assert served_object(ServeOptions(), {"hand": "leap"}) == DEFAULT_OBJECTS["box"]
    assert served_object(ServeOptions(), None) == DEFAULT_OBJECTS["box"]


def test_the_scenario_overrides_the_plans_mass_and_friction() -> None:
    served = served_object(ServeOptions(object_mass=0.5, object_friction=0.3), CYLINDER_PLAN)
    assert (served.kind, served.mass, served.friction) == ("cylinder", 0.5, 0.3)


def test_a_plan_object_that_cannot_be_simulated_is_refused() -> None:
    with pytest.raises(ServeError, match="plan"):
        served_object(ServeOptions(), {"object": {"kind": "cylinder", "size": [-0.03, 0.12]}})
