"""The paper's program (rules/driving.pl): Table 1, the Policy API and `ego-sim policy` output."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest

from ego_sim.cli import main as cli_main
from ego_sim.paths import DEFAULT_RULES
from ego_sim.policy import Policy, solve

GOLDEN = Path(__file__).parent / "golden"

# The paper's Table 1, columns N, NW, SW, W (T = free, F = occupied).
TABLE_1 = {
    "FFFF": "keep_distance",
    "TFFF": "steady_motion",
    "FTFF": "keep_distance",
    "TTFF": "steady_motion",
    "FFTF": "keep_distance",
    "TFTF": "steady_motion",
    "FTTF": "keep_distance",
    "TTTF": "steady_motion",
    "FFFT": "keep_distance",
    "TFFT": "steady_motion",
    "FTFT": "overtaking",
    "TTFT": "steady_motion",
    "FFTT": "keep_distance",
    "TFTT": "steady_motion",
    "FTTT": "overtaking",
    "TTTT": "steady_motion",
}
COLUMNS = ("free_N", "free_NW", "free_SW", "free_W")


@pytest.fixture(scope="module")
def policy() -> Policy:
    return solve(DEFAULT_RULES)


def _state(code: str) -> dict[str, bool]:
    return {f: c == "T" for f, c in zip(COLUMNS, code, strict=True)}


@pytest.mark.parametrize(("code", "expected"), TABLE_1.items())
def test_policy_equals_table_1(policy: Policy, code: str, expected: str) -> None:
    assert policy.action(_state(code)) == expected


def test_rows_come_in_table_1_order(policy: Policy) -> None:
    codes = ["".join("T" if row["state"][f] else "F" for f in COLUMNS) for row in policy.rows()]
    assert codes == list(TABLE_1)
    assert [row["action"] for row in policy.rows()] == list(TABLE_1.values())


def test_declarations_and_shapes(policy: Policy) -> None:
    assert policy.fluents == COLUMNS
    assert policy.actions == ("keep_distance", "overtaking", "steady_motion")
    assert policy.gamma == 0.9
    assert policy.states.shape == (16, 4)
    assert policy.states.dtype == bool
    assert policy.values.shape == (16,)
    assert policy.q.shape == (16, 3)
    assert np.all(np.isfinite(policy.q))
    assert policy.iterations > 1


def test_value_is_q_of_chosen_action_and_the_best(policy: Policy) -> None:
    for code in TABLE_1:
        state = _state(code)
        q = policy.q_values(state)
        assert list(q) == list(policy.actions)
        assert policy.value(state) == q[policy.action(state)]
        assert policy.value(state) == max(q.values())


def test_decisions_are_not_near_ties(policy: Policy) -> None:
    """Table 1 is reproduced with a margin, not by a tie-break or rounding."""
    ordered = np.sort(policy.q, axis=1)
    assert np.min(ordered[:, -1] - ordered[:, -2]) > 1.0


def test_hand_worked_immediate_rewards(policy: Policy) -> None:
    """With gamma = 0 the Q-values are the expected immediate rewards, worked by hand from the rules."""
    myopic = solve(DEFAULT_RULES, gamma=0.0)
    state = _state("FTFT")  # car ahead; left lane free beside and ahead-left
    q = myopic.q_values(state)
    # keep_distance: -10 + 5 * P(free_N(1)) = -10 + 5 * 0.1
    assert q["keep_distance"] == pytest.approx(-9.5)
    # steady_motion: 5 * 0.1 - 30 * 0.99 * (1 - 0.1)
    assert q["steady_motion"] == pytest.approx(0.5 - 26.73)
    # overtaking: -1 + 5 * 0.9 - 30 * 0.95 * P(not free_NW(1)) - 10 * 0.95 * P(not free_W(1)), both 0.1
    assert q["overtaking"] == pytest.approx(-1 + 4.5 - 2.85 - 0.95)
    assert myopic.iterations == 1


def test_policy_is_immutable(policy: Policy) -> None:
    with pytest.raises(ValueError, match="read-only"):
        policy.values[0] = 0.0
    with pytest.raises(AttributeError):
        policy.gamma = 0.5  # type: ignore[misc]


def test_state_must_name_every_fluent(policy: Policy) -> None:
    with pytest.raises(ValueError, match="missing"):
        policy.action({"free_N": True})
    with pytest.raises(ValueError, match="unknown"):
        policy.action({**_state("TTTT"), "free_E": True})


def test_same_result_every_time(policy: Policy) -> None:
    again = solve(DEFAULT_RULES)
    assert np.array_equal(again.q, policy.q)
    assert again.iterations == policy.iterations


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    assert cli_main(["policy", *argv]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    return captured.out


def test_table_matches_golden(capsys: pytest.CaptureFixture[str]) -> None:
    out = _run(capsys)
    assert out == (GOLDEN / "policy_driving_table.txt").read_text()
    lines = out.splitlines()
    assert lines[3].split()[:5] == ["N", "NW", "SW", "W", "action"]
    assert [line.split()[4] for line in lines[4:]] == list(TABLE_1.values())


def test_markdown_matches_golden(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(capsys, "--format", "markdown") == (GOLDEN / "policy_driving.md").read_text()


def _assert_close(actual: object, expected: object) -> None:
    if isinstance(expected, dict):
        assert isinstance(actual, dict)
        assert list(actual) == list(expected)
        for key in expected:
            _assert_close(actual[key], expected[key])
    elif isinstance(expected, list):
        assert isinstance(actual, list)
        assert len(actual) == len(expected)
        for a, e in zip(actual, expected, strict=True):
            _assert_close(a, e)
    elif isinstance(expected, float):
        assert actual == pytest.approx(expected, abs=1e-7)
    else:
        assert actual == expected


def test_json_has_the_documented_shape_and_matches_golden(capsys: pytest.CaptureFixture[str]) -> None:
    document = json.loads(_run(capsys, str(DEFAULT_RULES), "--format", "json"))
    assert list(document) == ["fluents", "actions", "gamma", "iterations", "policy"]
    assert document["fluents"] == list(COLUMNS)
    assert document["gamma"] == 0.9
    assert isinstance(document["iterations"], int)
    assert len(document["policy"]) == 16
    for entry in document["policy"]:
        assert list(entry) == ["state", "action", "value", "q"]
        assert list(entry["state"]) == list(COLUMNS)
        assert all(isinstance(v, bool) for v in entry["state"].values())
        assert list(entry["q"]) == document["actions"]
        assert entry["value"] == entry["q"][entry["action"]]
    _assert_close(document, json.loads((GOLDEN / "policy_driving.json").read_text()))


def test_csv_matches_golden(capsys: pytest.CaptureFixture[str]) -> None:
    out = _run(capsys, "--format", "csv")
    rows = list(csv.reader(io.StringIO(out)))
    golden = list(csv.reader(io.StringIO((GOLDEN / "policy_driving.csv").read_text())))
    assert rows[0] == [*COLUMNS, "action", "value", "q_keep_distance", "q_overtaking", "q_steady_motion"]
    assert len(rows) == len(golden) == 17
    for row, expected in zip(rows, golden, strict=True):
        assert row[:5] == expected[:5]
        if row is not rows[0]:
            assert {c for c in row[:4]} <= {"true", "false"}
            assert [float(x) for x in row[5:]] == pytest.approx([float(x) for x in expected[5:]], abs=1e-7)


def test_gamma_and_epsilon_options_reach_the_solver(capsys: pytest.CaptureFixture[str]) -> None:
    document = json.loads(_run(capsys, "--format", "json", "--gamma", "0.5", "--epsilon", "0.01"))
    assert document["gamma"] == 0.5
    reference = solve(DEFAULT_RULES, gamma=0.5, epsilon=0.01)
    assert document["iterations"] == reference.iterations
    assert document["iterations"] < solve(DEFAULT_RULES, gamma=0.5).iterations


def test_importing_the_package_and_command_loads_no_problog() -> None:
    """problog is imported when a program is solved, not when ego_sim.policy or the CLI is imported."""
    import subprocess
    import sys

    code = (
        "import sys, ego_sim.policy, ego_sim.policy.command, ego_sim.cli; ego_sim.cli.build_parser(); "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('problog', 'mdpproblog', 'pysdd')))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_the_package_never_imports_mdpproblog() -> None:
    package = Path(__file__).resolve().parent.parent / "ego_sim"
    offenders = [p.name for p in package.rglob("*.py") if "import mdpproblog" in p.read_text()]
    offenders += [p.name for p in package.rglob("*.py") if "from mdpproblog" in p.read_text()]
    assert offenders == []
