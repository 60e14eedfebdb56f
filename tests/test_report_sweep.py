"""The report's sweep section on hand-made rows: grouping, order, intervals, and what counts as swept."""

from __future__ import annotations

import pytest

from ego_sim.report import sweep


def _row(gamma: str, band: str, *, correct: bool = True, crash: str = "", agreeing: int = 10) -> dict[str, str]:
    return {
        "status": "ok", "gamma": gamma, "band": band, "chosen_action": "overtaking", "correct": str(correct),
        "crash": crash, "decisions": "10", "decisions_agreeing": str(agreeing), "conflicts": "0",
        "occupancy_accuracy": "0.99", "distance_m": "200",
    }  # fmt: skip


def test_only_swept_episode_fields_without_a_section_of_their_own_are_reported() -> None:
    campaign = {"sweep": {"band": [], "config": [], "gamma": [], "lidar_noise_std_m": [], "../../etc": []}}
    assert sweep.swept_fields(campaign) == ["gamma", "lidar_noise_std_m"]
    assert sweep.swept_fields({}) == []
    assert sweep.swept_fields({"sweep": ["gamma"]}) == []
    assert sweep.section([], {}) == ""


def test_the_table_groups_by_value_and_band_in_numeric_order() -> None:
    rows = [
        _row("10", "slow"), _row("0.9", "slow", crash="rear"), _row("0.9", "slow", correct=False, agreeing=4),
        _row("0.9", "fast"), {**_row("0.9", "fast"), "status": "failed"},
    ]  # fmt: skip
    df = sweep.sweep_table(rows, "gamma")
    assert [(r["gamma"], r["band"], r["episodes"]) for r in df.to_dict("records")] == [
        ("0.9", "fast", 1), ("0.9", "slow", 2), ("10", "slow", 1),
    ]  # fmt: skip
    slow = df.to_dict("records")[1]
    assert (slow["executes_policy"], slow["executes_policy_n"]) == (1, 2)
    assert (slow["agreement"], slow["agreement_n"]) == (14, 20)
    assert (slow["crashes"], slow["crashes_n"]) == (1, 2)
    assert slow["crashes_low"] == pytest.approx(0.0945, abs=1e-4)  # Wilson, 1 of 2
    assert slow["crashes_high"] == pytest.approx(0.9055, abs=1e-4)
    page = sweep.section(rows, {"sweep": {"gamma": [0.9, 10]}})
    assert "<h3>gamma</h3>" in page
    assert "50.0% [9.5–90.5]" in page
