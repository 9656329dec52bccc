"""frozen_array: the read-only float64 arrays every shared type holds (coorgrasp_rt/types.py)."""

from __future__ import annotations

import numpy as np
import pytest

from coorgrasp_rt.types import frozen_array


def test_a_writable_input_is_copied_and_frozen() -> None:
    source = np.arange(3.0)
    out = frozen_array(source, (3,), "x")
    source[0] = 99.0
    assert out[0] == 0.0 and not out.flags.writeable and out.dtype == np.float64
    with pytest.raises(ValueError):
        out[1] = 1.0


def test_a_frozen_array_that_owns_its_memory_passes_without_a_copy() -> None:
    frozen = frozen_array([1.0, 2.0], (2,), "x")
    assert frozen_array(frozen, (None,), "x") is frozen
    view = frozen[:1]  # read-only, but a view: whoever holds the base could write it, so it is copied
    assert frozen_array(view, (1,), "x") is not view
    ints = frozen_array(np.array([1, 2]), (2,), "x")
    assert ints.dtype == np.float64 and ints.tolist() == [1.0, 2.0]


@pytest.mark.parametrize(
    ("value", "shape"),
    [([1.0, 2.0], (3,)), ([[1.0, 2.0]], (2,)), (np.zeros((3, 3)), (3, 4)), (1.0, (1,)), (np.zeros((2, 3)), (None,))],
)
def test_wrong_shapes_are_refused_with_the_name(value: object, shape: tuple[int | None, ...]) -> None:
    with pytest.raises(ValueError, match="position: expected shape"):
        frozen_array(value, shape, "position")


def test_none_accepts_any_length_on_that_axis() -> None:
    assert frozen_array(np.zeros((5, 3)), (None, 3), "x").shape == (5, 3)
    assert frozen_array([], (None,), "x").shape == (0,)
