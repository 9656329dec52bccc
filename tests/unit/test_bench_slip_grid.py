"""`bench slip`'s grid options: each replaces one axis, and out-of-range values are refused before anything runs."""

from __future__ import annotations

import pytest

from tools.bench import slip
from tools.cli import build_parser


def run(argv: list[str]) -> int:
    args = build_parser().parse_args(["bench", "slip", *argv])
    return args.func(args)


@pytest.mark.parametrize(
    "argv",
    [
        ["--masses", "0.01"],
        ["--masses", "nan"],
        ["--frictions", "0.1,0.5"],
        ["--pulls", "1,2@3"],
        ["--pulls", ";"],
        ["--objects", "teapot"],
        ["--quick", "--masses", "0.2"],
    ],
)
def test_bad_grids_exit_2_without_running(argv, monkeypatch, capsys):
    monkeypatch.setattr(slip, "run", lambda **_: pytest.fail("ran despite bad input"))
    assert run(argv) == 2
    assert "coorgrasp bench slip: error:" in capsys.readouterr().err


def test_axes_replace_the_defaults(monkeypatch):
    seen = {}
    monkeypatch.setattr(slip, "run", lambda **kw: seen.update(kw))
    assert run(["--masses", "0.15,0.55", "--pulls", "none;1,0,0@6.8", "--objects", "sphere"]) == 0
    axes = seen["axes"]
    assert axes == {"objects": ("sphere",), "masses": (0.15, 0.55), "pulls": [None, "1,0,0@6.8"]}
    cases = slip.grid(**axes)
    # 1 object × 2 masses × 3 default frictions × 2 pulls, each with and without slip control at 10 Hz and with it
    # at 100 Hz
    assert len(cases) == 1 * 2 * len(slip.FRICTIONS) * 2 * 3
    assert {c.friction for c in cases} == set(slip.FRICTIONS)
    assert {c.pull for c in cases} == {None, "1,0,0@6.8"}
