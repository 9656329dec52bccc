"""Fig. 11 plots from run logs: a small synthetic log with every topic the panels read."""

from __future__ import annotations

import numpy as np
import pytest

from robot_description.models import ARM_JOINTS
from tools.cli import main
from tools.logs.mcap_log import McapRecorder
from tools.logs.plots import load_series

HOME = [-1.64, -1.33, 2.0, -2.24, -1.57, -0.07]


def _contact(link: str, y: float, fn: float) -> dict:
    n = [0.0, 1.0 if y < 0 else -1.0, 0.0]
    frame = [n, [1.0, 0.0, 0.0], list(np.cross(n, [1.0, 0.0, 0.0]))]
    return {"link": link, "position": [0.0, y, 0.05], "frame": frame, "force": [fn, 0.0, 0.0]}


def _slip(t: float) -> dict:
    """Slip telemetry of a lift step: F_des rising 2 N/s from 5 N, slip seen once at 5.0 s."""
    return {
        "f_des": 5.0 + 2.0 * (t - 4.0), "limit": 12.0, "demand": 4.0 + 3.0 * (t - 4.0), "predicted_ratio": 0.2,
        "threshold": 0.24, "slipping": "load fell to 1.00 N from 2.00 N while lifting" if abs(t - 5.0) < 1e-9 else None,
    }  # fmt: skip


def _write_log(path, method: str, tilt: float, slip_control: bool = False) -> None:
    with McapRecorder(path) as rec:
        rec.record("/run/config", 0.0, {"method": method})
        for k in range(60):
            t = round(0.1 * k, 9)
            phase = "approach" if t < 2.0 else "grasp" if t < 4.0 else "lift"
            f = max(0.0, t - 1.0)
            contacts = [_contact("leap/th_ds", -0.03, f), _contact("leap/if_ds", 0.03, 0.8 * f)] if f else []
            step = {"phase": phase, "balance": 0.5 if phase == "approach" else None}
            if slip_control and phase == "lift":
                step["slip"] = _slip(t)
            rec.record("/controller/step", t, step)
            rec.record("/contacts", t, {"contacts": contacts})
            rec.record("/sim/contacts", t, {"contacts": contacts})
            lift = max(0.0, t - 4.0) * 0.05
            arm = list(HOME)
            arm[1] -= lift
            rec.record("/arm/state", t, {"names": list(ARM_JOINTS), "position": arm, "velocity": [0.0] * 6})
            angle = np.radians(tilt) * min(1.0, t / 3.0)
            rec.record(
                "/sim/object",
                t,
                {"position": [0.0, 0.0, 0.05 + lift], "quaternion": [np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0]},
            )
        if slip_control:
            rec.record("/controller/outcome", 6.0, {"outcome": "slipped", "slip_mm": 6.5, "reason": "", "evidence": {}})


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("logs")
    a, b, c = folder / "a.mcap", folder / "b.mcap", folder / "c.mcap"
    _write_log(a, "coorgrasp", 0.5)
    _write_log(b, "open-loop", 12.0)
    _write_log(c, "coorgrasp", 0.5, slip_control=True)
    return a, b, c


def test_series(logs):
    s = load_series(logs[1])
    assert s.label == "open-loop"
    assert s.lift == pytest.approx(4.0, abs=0.11)
    assert set(s.forces) == {"thumb", "index"}
    assert s.object_rot is not None and s.object_rot[1][-1] == pytest.approx(12.0, abs=0.1)
    assert s.palm is not None and s.palm[1].shape[1] == 3
    assert np.nanmin(s.wrench[1]) >= 0
    assert s.balance_logged is not None


def test_slip_series_only_with_slip_control(logs):
    assert load_series(logs[0]).slip is None  # the frozen lift logs no slip telemetry: five panels
    s = load_series(logs[2])
    assert s.slip is not None and s.slip["t"][0] == pytest.approx(4.0 - s.t0, abs=1e-9)
    assert s.slip["f_des"][-1] == pytest.approx(5.0 + 2.0 * 1.9)
    assert s.slip["threshold"] == pytest.approx(np.full(20, 0.24))
    assert s.slip_events is not None and s.slip_events[0] == pytest.approx([5.0]) and "load fell" in s.slip_events[1][0]
    assert s.verdict == "from touch: slipped, 6.5 mm"  # no /sim/grip: no simulator verdict


def _cli(argv, capsys):
    return main(argv), capsys.readouterr()


def test_plot_and_compare(logs, tmp_path, capsys):
    one, many = tmp_path / "one.png", tmp_path / "many.png"
    assert _cli(["log", "plot", str(logs[0]), "-o", str(one)], capsys)[0] == 0
    assert _cli(["log", "compare", str(logs[0]), str(logs[1]), "-o", str(many)], capsys)[0] == 0
    slip = tmp_path / "slip.png"
    assert _cli(["log", "plot", str(logs[2]), "-o", str(slip)], capsys)[0] == 0
    assert slip.stat().st_size > one.stat().st_size  # the sixth panel
    for png in (one, many, slip):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_bad_inputs(logs, tmp_path, capsys):
    assert _cli(["log", "plot", str(tmp_path / "none.mcap"), "-o", str(tmp_path / "x.png")], capsys)[0] == 2
    assert _cli(["log", "plot", str(logs[0]), "-o", str(tmp_path / "x.txt")], capsys)[0] == 2
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    code, out = _cli(["log", "compare", str(logs[0]), str(junk), "-o", str(tmp_path / "x.png")], capsys)
    assert code == 2 and "error:" in out.err
