"""Bad input to `ego-sim policy`: one line on stderr naming file and line, exit 2, no traceback.

And a rules file is a program: it may not load Python code, read other files
or print, unless --allow-unsafe-rules says so.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from ego_sim.cli import main as cli_main
from ego_sim.errors import UserError
from ego_sim.policy import solve

GOOD = """\
state_fluent(up).
action(push).
action(rest).
0.8::up(1) :- up(0), rest.
0.5::up(1) :- push.
utility(up(1), 1).
utility(push, -0.2).
"""


def _fails(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    """Run `ego-sim policy ARGV`, expect exit 2 and return the one stderr line."""
    assert cli_main(["policy", *argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err
    assert lines[0].startswith("ego-sim policy: ")
    return lines[0]


def _rules(tmp_path: Path, text: str, name: str = "rules.pl") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_the_good_program_solves(tmp_path: Path) -> None:
    policy = solve(_rules(tmp_path, GOOD))
    assert policy.fluents == ("up",)
    assert policy.actions == ("push", "rest")


def test_syntax_error_names_file_and_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, GOOD + "0.3::broken(1) :- up(0) push.\n")
    line = _fails(capsys, str(path))
    assert f"{path}:8" in line
    assert "syntax error" in line


def test_unfinished_statement_at_the_end(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, GOOD + "0.3::broken(1) :- up(0),\n")
    line = _fails(capsys, str(path))
    assert f"{path}:" in line
    assert "syntax error" in line


def test_syntax_error_in_the_middle(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, "state_fluent(up).\nup(1) :- up(0)) .\naction(rest).\n")
    line = _fails(capsys, str(path))
    assert f"{path}:2" in line
    assert "syntax error" in line


def test_no_state_fluent(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, GOOD.replace("state_fluent(up).\n", ""))
    line = _fails(capsys, str(path))
    assert str(path) in line
    assert "no state_fluent/1" in line


def test_no_action(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    text = "state_fluent(up).\n0.8::up(1) :- up(0).\nutility(up(1), 1).\n"
    line = _fails(capsys, str(_rules(tmp_path, text)))
    assert "no action/1" in line


def test_fluent_used_at_time_1_but_never_declared(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, GOOD + "0.9::fall(1) :- not(down(1)), push.\nutility(fall(1), -3).\n")
    line = _fails(capsys, str(path))
    assert f"{path}:8" in line
    assert "down(1) is used at time 1" in line
    assert "not a declared state_fluent" in line


def test_transition_rules_for_an_undeclared_fluent(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, GOOD + "0.7::warm(1) :- warm(0), rest.\n0.2::up(1) :- warm(0).\n")
    line = _fails(capsys, str(path))
    assert f"{path}:8" in line
    assert "warm appears at times 0 and 1 but is not a declared state_fluent" in line


def test_unused_transition_rule_for_an_undeclared_fluent(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, GOOD + "0.7::warm(1) :- up(0), rest.\n")
    line = _fails(capsys, str(path))
    assert f"{path}:8" in line
    assert "warm is not a declared state_fluent" in line


def test_declared_fluent_without_transition_rule(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, "state_fluent(lonely).\n" + GOOD)
    line = _fails(capsys, str(path))
    assert f"{path}:1" in line
    assert "no rule for lonely(1)" in line


def test_rule_for_the_current_state(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, GOOD + "0.5::up(0).\n")
    line = _fails(capsys, str(path))
    assert f"{path}:8" in line
    assert "up(0)" in line


@pytest.mark.parametrize("probability", ["1.5", "-0.25"])
def test_probability_outside_unit_interval(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, probability: str
) -> None:
    path = _rules(tmp_path, GOOD + f"{probability}::up(1) :- up(0), push.\n")
    line = _fails(capsys, str(path))
    assert f"{path}:8" in line
    assert "outside [0, 1]" in line


def test_annotated_disjunction_summing_over_one(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, GOOD + "0.7::up(1); 0.6::bump(1) :- push.\nutility(bump(1), -1).\n")
    line = _fails(capsys, str(path))
    assert f"{path}:8" in line
    assert "sum to 1.3" in line


def test_computed_probability_outside_unit_interval(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, GOOD + "P::up(1) :- push, P is 3 / 2.\n")
    line = _fails(capsys, str(path))
    assert str(path) in line
    assert "1.5" in line


@pytest.mark.parametrize("value", ["high", "up(1)", "'5'"])
def test_utility_that_is_not_a_number(capsys: pytest.CaptureFixture[str], tmp_path: Path, value: str) -> None:
    path = _rules(tmp_path, GOOD + f"utility(up(0), {value}).\n")
    line = _fails(capsys, str(path))
    assert f"{path}:8" in line
    assert "is not a number" in line


def test_utility_given_twice(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    line = _fails(capsys, str(_rules(tmp_path, GOOD + "utility(push, -1).\n")))
    assert "given twice" in line


def test_evidence_is_refused(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, GOOD + "evidence(up(1)).\n")
    line = _fails(capsys, str(path))
    assert f"{path}:8" in line
    assert "evidence" in line


@pytest.mark.parametrize(
    ("argv", "where", "what"),
    [
        (["--gamma", "1"], "--gamma", "[0, 1)"),
        (["--gamma", "1.5"], "--gamma", "[0, 1)"),
        (["--gamma", "-0.1"], "--gamma", "[0, 1)"),
        (["--gamma", "nan"], "--gamma", "[0, 1)"),
        (["--epsilon", "0"], "--epsilon", "positive"),
        (["--epsilon=-1e-3"], "--epsilon", "positive"),
    ],
)
def test_bad_gamma_or_epsilon(capsys: pytest.CaptureFixture[str], argv: list[str], where: str, what: str) -> None:
    line = _fails(capsys, *argv)
    assert f"{where}:" in line
    assert what in line


def test_gamma_that_is_not_a_number(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli_main(["policy", "--gamma", "abc"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1
    assert "--gamma" in err


def test_missing_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.pl"
    line = _fails(capsys, str(missing))
    assert str(missing) in line
    assert "no such rules file" in line


def test_directory_instead_of_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert "not a file" in _fails(capsys, str(tmp_path))


def test_solve_rejects_bad_parameters_directly(tmp_path: Path) -> None:
    with pytest.raises(UserError, match=r"\[0, 1\)"):
        solve(_rules(tmp_path, GOOD), gamma=1.0)
    with pytest.raises(UserError, match="positive"):
        solve(_rules(tmp_path, GOOD), epsilon=0.0)


# --- a rules file is a program: nothing may reach the operating system ---------------------------

EVIL_PY = """\
from pathlib import Path
from problog.extern import problog_export

Path(__file__).with_name("pwned").write_text("ran")


@problog_export("-int")
def answer():
    return 42
"""

MALICIOUS = {
    "python module": ":- use_module('evil.py').\n",
    "python module by library": ":- use_module(library('evil.py')).\n",
    "python module, import list": ":- use_module('evil.py', [answer/1]).\n",
    "database library": ":- use_module(library(db)).\n",
    "consult": ":- consult('other.pl').\n",
    "consult list": ":- ['other.pl'].\n",
    "consult in a rule": "helper :- consult('other.pl').\nutility(helper, 1).\n",
    "consult assembled at run time": "helper :- X =.. [consult, 'other.pl'], call(X).\nutility(helper, 1).\n",
    "module name assembled from strings": (
        ":- use_module(library(string)).\n:- concat([use_, module], F), G =.. [F, 'evil.py'], call(G).\n"
    ),
    "consult name assembled from strings": (
        ":- use_module(library(string)).\nhelper :- concat([con, sult], F), G =.. [F, 'other.pl'], call(G).\n"
        "utility(helper, 1).\n"
    ),
    "write": ":- write(hello).\n",
    "command line": "helper :- cmd_args(X).\nutility(helper, 1).\n",
    "shell": ":- shell('touch pwned').\n",
    "open": ":- open('pwned', write, S).\n",
}


@pytest.mark.parametrize("case", MALICIOUS)
def test_malicious_rules_cannot_create_a_file(capsys: pytest.CaptureFixture[str], tmp_path: Path, case: str) -> None:
    (tmp_path / "evil.py").write_text(EVIL_PY)
    (tmp_path / "other.pl").write_text(":- use_module('evil.py').\nhelper.\n")
    path = _rules(tmp_path, MALICIOUS[case] + GOOD)
    line = _fails(capsys, str(path))
    assert "refused" in line
    assert str(path) in line
    assert "--allow-unsafe-rules" in line
    assert not (tmp_path / "pwned").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["evil.py", "other.pl", "rules.pl"]


def test_the_refusal_is_what_stops_the_python_module(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """With --allow-unsafe-rules the same module does run: the guard, not luck, protected the tests above."""
    (tmp_path / "evil.py").write_text(EVIL_PY)
    path = _rules(tmp_path, ":- use_module('evil.py').\n" + GOOD)
    assert cli_main(["policy", str(path), "--allow-unsafe-rules", "--format", "csv"]) == 0
    assert (tmp_path / "pwned").read_text() == "ran"
    assert capsys.readouterr().out.startswith("up,action,value")


def test_allow_unsafe_lets_a_trusted_program_consult_a_file(tmp_path: Path) -> None:
    (tmp_path / "numbers.pl").write_text("bonus(2).\n")
    path = _rules(tmp_path, ":- consult('numbers.pl').\n" + GOOD + "utility(up(0), B) :- bonus(B).\n")
    with pytest.raises(UserError, match="refused"):
        solve(path)
    policy = solve(path, allow_unsafe=True)
    assert policy.value({"up": True}) > solve(_rules(tmp_path, GOOD, "plain.pl")).value({"up": True})


def test_compute_only_libraries_are_allowed(tmp_path: Path) -> None:
    path = _rules(tmp_path, ":- use_module(library(lists)).\n" + GOOD + "utility(push, -1) :- member(x, [x]).\n")
    with pytest.raises(UserError, match="given twice"):  # the library loaded and member/2 ran
        solve(path)
    text = ":- use_module(library(lists)).\n" + GOOD.replace("utility(push, -0.2).", "")
    policy = solve(_rules(tmp_path, text + "utility(push, C) :- sum_list([-0.1, -0.1], C).\n", "sum.pl"))
    assert policy.actions == ("push", "rest")
