"""The paper's claims tested on a study report: verdicts follow the numbers, the standard errors and the rules."""

from __future__ import annotations

from tools.study.claims import Z, better, evaluate, render, similar

METHODS = ("open-loop", "feedback", "no-arm", "independent-forces", "coorgrasp")


def row(episodes: int, sr: float, pos: float, rot: float, wrench: float, spread: float = 1.0, **keys):
    return {
        **keys, "episodes": episodes, "sr": sr, "pos_mm_mean": pos, "pos_mm_std": spread, "rot_deg_mean": rot,
        "rot_deg_std": spread, "wrench_mean": wrench, "wrench_std": 0.1 * spread,
    }  # fmt: skip


def paper_like(episodes: int, hand: str = "leap") -> dict:
    """Cells shaped like the paper's Table II and Fig. 6 (ours best, open-loop worst at 2 cm)."""
    zero = {
        "open-loop": (80, 6.0, 5.0, 0.45), "feedback": (87, 18.0, 12.0, 0.44), "no-arm": (93, 2.6, 2.5, 0.17),
        "independent-forces": (88, 12.0, 7.5, 0.43), "coorgrasp": (93, 2.5, 2.4, 0.17),
    }  # fmt: skip
    moved = {
        "open-loop": (60, 14.0, 9.0, 0.60), "feedback": (80, 22.0, 14.0, 0.50), "no-arm": (80, 8.0, 6.0, 0.30),
        "independent-forces": (78, 15.0, 9.0, 0.48), "coorgrasp": (92, 3.0, 2.8, 0.18),
    }  # fmt: skip
    table2 = [row(episodes, *zero[m], hand=hand, method=m) for m in METHODS]
    fig6 = [
        row(episodes, *cells[m], method=m, offset_m=d) for m in METHODS for d, cells in ((0.0, zero), (0.02, moved))
    ]
    by_hand = [dict(r, hand=hand) for r in fig6]
    return {"hands": [hand], "table2": table2, "fig6": fig6, "fig6_by_hand": by_hand, "table4": []}


def verdicts(report: dict) -> dict[tuple[str, str], str]:
    return {(v.claim.split()[0], v.scope): v.verdict for v in evaluate(report)}


def test_a_large_paper_like_study_confirms_every_claim():
    result = verdicts(paper_like(episodes=2000))
    claims = {"T2.1", "T2.2", "T2.3", "T2.4", "F6.1", "F6.2", "F6.3"}
    assert {c for c, _ in result} == claims
    assert all(v == "confirmed" for v in result.values()), result


def test_the_same_numbers_on_few_episodes_are_not_shown():
    result = verdicts(paper_like(episodes=10))
    assert any(v.startswith("not shown") for v in result.values())
    assert not any(v.startswith("refuted") for v in result.values())


def test_a_baseline_that_moves_the_object_less_refutes_the_claim():
    report = paper_like(episodes=2000)
    for cell in report["table2"]:
        if cell["method"] == "open-loop":
            cell["pos_mm_mean"] = 1.0  # open-loop now beats ours (2.5 mm) by far more than 2 SE
    result = verdicts(report)
    assert result[("T2.2", "leap")].startswith("refuted (1 of 12")
    assert result[("T2.4", "leap")] == "confirmed"


def test_comparison_uses_two_standard_errors_over_successes():
    a = row(100, 100.0, 2.0, 2.0, 0.2, spread=5.0)  # 100 successes: SE 0.5 mm
    b = row(100, 100.0, 3.0, 2.0, 0.2, spread=5.0)
    assert Z == 2.0
    assert better(a, b, "pos_mm", "a", "b").outcome == "within noise"  # 1.0 mm < 2 × 0.71 mm
    b["pos_mm_mean"] = 4.0
    assert better(a, b, "pos_mm", "a", "b").outcome == "holds"  # 2.0 mm > 1.41 mm
    assert better(b, a, "pos_mm", "b", "a").outcome == "fails"
    assert better(a, b, "sr", "a", "b").outcome == "within noise"  # equal success rates
    assert similar(a, b, "pos_mm", "a", "b", tolerance=1.0).outcome == "fails"
    assert similar(a, b, "pos_mm", "a", "b", tolerance=2.5).outcome == "holds"
    few = row(4, 100.0, 2.0, 2.0, 0.2, spread=5.0)  # 4 successes: 2 SE ≈ 7 mm, so 2 mm apart is not shown either way
    assert similar(few, dict(few, pos_mm_mean=4.0), "pos_mm", "a", "b", tolerance=1.0).outcome == "within noise"


def test_table4_noise_claims():
    report = paper_like(episodes=2000)
    report["table4"] = [
        row(3000, sr, pos, 2.5, 0.2, noise=noise, offset_m=0.0)
        for noise, sr, pos in ((0.0, 93.1, 2.5), (0.1, 92.9, 2.6), (0.2, 92.7, 2.9), (0.5, 92.2, 4.8))
    ]
    result = verdicts(report)
    assert result[("T4.1", "pooled")] == "confirmed" and result[("T4.2", "pooled")] == "confirmed"


def test_render_lists_what_did_not_hold():
    claims = [v.to_json() for v in evaluate(paper_like(episodes=10))]
    text = "\n".join(render(claims))
    assert "## Against the paper's claims" in text and "within noise: " in text
    assert render([]) == []
