"""Rules files cannot hang the machine or reach the OS (issue 13, section 2).

* No built-in selects a knowledge compiler or starts a process; every ProbLog built-in is
  either on the allowed list or refused, however the goal is assembled.
* Grounding, compiling and value iteration run in a child process with a wall-time and
  a memory limit (``--max-seconds``, ``--max-memory`` on ``policy``, ``run`` and
  ``campaign``); a gamma whose iteration bound is above the cap is refused.
* Non-finite utilities and non-ground declarations are one line, exit 2; an action no
  manoeuvre executes is refused for driving and warned about by ``ego-sim policy``.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from problog.engine import DefaultEngine
from test_policy_errors import GOOD, _rules

from ego_sim.campaign.executors import LocalExecutor
from ego_sim.campaign.runner import run_campaign
from ego_sim.campaign.spec import load_spec
from ego_sim.cli import build_parser
from ego_sim.cli import main as cli_main
from ego_sim.control.behavior import BEHAVIORS
from ego_sim.errors import UserError
from ego_sim.paths import DEFAULT_RULES
from ego_sim.policy import Limits, check_executable, solve
from ego_sim.policy.compiler import tabulate
from ego_sim.policy.program import load
from ego_sim.policy.safety import ALLOWED_BUILTINS, MODULE_LOADERS, REFUSED_BUILTINS
from ego_sim.policy.sandbox import run_limited
from ego_sim.policy.value_iteration import MAX_ITERATIONS, iteration_bound, solve_tabulated

REPO = Path(__file__).resolve().parent.parent

# The paper's program with one more action, which no manoeuvre of the car carries out.
DANCE = DEFAULT_RULES.read_text() + "\naction(dance).\nutility(dance, 100).\n"

# Grounding that never ends: ProbLog enumerates X one by one and keeps every answer.
UNBOUNDED = GOOD + "big :- between(1, 100000000000, X), X < 0.\nutility(big, 1).\n"
# Grounding that grows fast: a list of 10^8 fresh variables (gigabytes within a second or two).
HUGE = GOOD + "big :- length(L, 100000000).\nutility(big, 1).\n"


def _fails(capsys: pytest.CaptureFixture[str], command: str, *argv: str) -> str:
    """Run ``ego-sim COMMAND ARGV``, expect exit 2 and return the one stderr line."""
    assert cli_main([command, *argv]) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err
    assert lines[0].startswith(f"ego-sim {command}: ")
    return lines[0]


@pytest.fixture
def programs_on_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A folder first on $PATH with a program under every name ProbLog 2.3 can start; each leaves a mark."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for name in ("dsharp", "cnf2dDNNF", "c2d", "maxsatz", "dot", "yap", "fzn-gecode", "python", "sh"):
        program = bin_dir / name
        program.write_text(f"#!/bin/sh\necho {name} > '{tmp_path}/ran-{name}'\nexit 1\n")
        program.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}")
    return tmp_path


def _marks(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.glob("ran-*"))


# --- no built-in selects a compiler or starts a process ------------------------------------------

SUBQUERY_PROGRAM = GOOD + "0.3::a.\n0.4::b.\nfoo :- a.\nfoo :- b.\n"
ENGINE_CHOOSERS = {
    "subquery/5 with ddnnf": 'helper :- subquery(foo, P, [], "prob", "ddnnf").\n',
    "subquery/5 with sdd": 'helper :- subquery(foo, P, [], "prob", "sdd").\n',
    "subquery/2": "helper :- subquery(foo, P).\n",
    "subquery/3": "helper :- subquery(foo, P, []).\n",
    "subquery_in_scope/6": 'helper :- subquery_in_scope(s, foo, P, [], "prob", "ddnnf").\n',
    "subquery assembled at run time": 'helper :- G =.. [subquery, foo, P, [], "prob", "ddnnf"], call(G).\n',
    "subquery through findall": 'helper :- findall(P, subquery(foo, P, [], "prob", "ddnnf"), _).\n',
    "set_state imports a bare module name": "helper :- set_state(s).\n",
    "check_state imports a bare module name": "helper :- check_state(s).\n",
    "probabilityX prints": "helper :- probabilityX(foo).\n",
}


@pytest.mark.parametrize("case", ENGINE_CHOOSERS)
def test_engine_choosing_and_bare_import_builtins_are_refused(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, programs_on_path: Path, case: str
) -> None:
    path = _rules(tmp_path, SUBQUERY_PROGRAM + ENGINE_CHOOSERS[case] + "utility(helper, 1).\n")
    line = _fails(capsys, "policy", str(path))
    assert "is refused" in line
    assert f"{path}:" in line
    assert "--allow-unsafe-rules" in line
    assert _marks(programs_on_path) == []


def test_every_problog_builtin_is_decided() -> None:
    """A ProbLog that adds a built-in makes this fail: decide it, then list it in safety.py."""
    names = {key.rsplit("/", 1)[0] for key in DefaultEngine().get_builtins()}
    undecided = names - ALLOWED_BUILTINS - set(REFUSED_BUILTINS) - MODULE_LOADERS
    assert undecided == set()
    assert not ALLOWED_BUILTINS & set(REFUSED_BUILTINS)


def _refused_signatures() -> list[tuple[str, int]]:
    out = []
    for key in DefaultEngine().get_builtins():
        name, arity = key.rsplit("/", 1)
        if name not in ALLOWED_BUILTINS and name not in MODULE_LOADERS:
            out.append((name, int(arity)))
    return sorted(out)


@pytest.mark.parametrize(("name", "arity"), _refused_signatures())
def test_every_other_builtin_is_refused_when_called_at_run_time(tmp_path: Path, name: str, arity: int) -> None:
    """``G =.. [Name | Args], call(G)`` passes the reading of the program; the engine refuses the call."""
    args = "".join(f", X{i}" for i in range(arity))
    quoted = "'" + name.replace("'", "\\'") + "'"
    path = _rules(tmp_path, GOOD + f"helper :- G =.. [{quoted}{args}], call(G).\nutility(helper, 1).\n")
    with pytest.raises(UserError, match="refused"):
        solve(path)


def test_the_chosen_compiler_starts_no_program(tmp_path: Path, programs_on_path: Path) -> None:
    """SDD (PySDD, in-process) for the paper's program and for a cyclic one: nothing on $PATH runs."""
    cyclic = GOOD + "0.4::p.\nq :- p.\nq :- r.\nr :- q.\nutility(r, 2).\n"
    for path in (DEFAULT_RULES, _rules(tmp_path, cyclic)):
        solve(path)
        solve(path, limits=Limits())
    assert _marks(programs_on_path) == []


def test_the_solver_child_refuses_to_start_a_program_or_write_a_file(tmp_path: Path) -> None:
    """The last layer: whatever the grounding does, the limited child starts nothing and writes nothing."""
    marker = tmp_path / "pwned"
    with pytest.raises(UserError, match="start a program; refused"):
        run_limited(subprocess.run, (["touch", str(marker)],), Limits(), where="rules.pl")
    with pytest.raises(UserError, match="for writing; refused"):
        run_limited(Path.write_text, (marker, "ran"), Limits(), where="rules.pl")
    with pytest.raises(UserError, match="remove a file; refused"):
        run_limited(os.remove, (str(DEFAULT_RULES),), Limits(), where="rules.pl")
    assert not marker.exists()
    assert DEFAULT_RULES.exists()
    # With the guard off (a rules file the user trusts) the same call does run: the guard stopped it.
    run_limited(Path.write_text, (marker, "ran"), Limits(), where="rules.pl", guard=False)
    assert marker.read_text() == "ran"


def test_a_trusted_program_still_runs_its_module_in_the_limited_child(tmp_path: Path) -> None:
    (tmp_path / "bonus.py").write_text(
        "from problog.extern import problog_export\n\n"
        "@problog_export('-int')\ndef bonus():\n    open(__file__ + '.ran', 'w').close()\n    return 2\n"
    )
    text = ":- use_module('bonus.py').\n" + GOOD + "utility(up(0), B) :- bonus(B).\n"
    policy = solve(_rules(tmp_path, text), allow_unsafe=True, limits=Limits())
    assert (tmp_path / "bonus.py.ran").exists()
    assert policy.value({"up": True}) > solve(_rules(tmp_path, GOOD, "plain.pl")).value({"up": True})


# --- limits: time, memory, iterations ------------------------------------------------------------


def test_the_limited_solve_is_the_same_policy_bit_for_bit() -> None:
    inside = solve(DEFAULT_RULES)
    child = solve(DEFAULT_RULES, limits=Limits())
    assert child.actions == inside.actions
    assert child.fluents == inside.fluents
    assert child.iterations == inside.iterations
    for name in ("states", "values", "q", "choice"):
        assert np.array_equal(getattr(child, name), getattr(inside, name))
        assert not getattr(child, name).flags.writeable


def test_unbounded_grounding_is_stopped_at_max_seconds(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, UNBOUNDED)
    line = _fails(capsys, "policy", str(path), "--max-seconds", "1.5")
    assert f"{path}: solving was stopped after 1.5 s" in line
    assert "--max-seconds" in line


def test_a_program_that_outgrows_max_memory_is_stopped(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, HUGE)
    line = _fails(capsys, "policy", str(path), "--max-memory", "0.3", "--max-seconds", "60")
    assert f"{path}: solving was stopped: it needed more than 0.3 GB of memory" in line
    assert "--max-memory" in line


def _dense(n: int, seed: int = 1) -> str:
    """n fluents, each next value depending on pairs of all the others: its SDD outgrows any small limit."""
    rng = random.Random(seed)
    lines = [f"state_fluent(f{i})." for i in range(n)] + [f"action(a{j})." for j in range(3)]
    for i in range(n):
        for j in range(n):
            for k in range(j + 1, n):
                if rng.random() < 0.3:
                    p, a = rng.uniform(0.05, 0.95), rng.randrange(3)
                    lines.append(f"{p:.3f}::f{i}(1) :- f{j}(0), \\+ f{k}(0), a{a}.")
        lines.append(f"utility(f{i}(1), {rng.randint(-3, 3)}).")
    return "\n".join(lines) + "\n"


@pytest.mark.slow
def test_a_dense_program_that_outgrows_max_memory_in_the_sdd_library_is_one_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """libsdd prints 'malloc failed in new_sdd_node' and exits at RLIMIT_AS: still one line, naming the limit."""
    path = _rules(tmp_path, _dense(16))
    line = _fails(capsys, "policy", str(path), "--max-memory", "0.25", "--max-seconds", "100")
    assert f"{path}: " in line
    assert "memory" in line
    assert "0.25 GB" in line


def _die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)  # os.getpid() of the child: this runs there


def test_a_child_that_dies_is_reported_and_never_returns_into_the_caller() -> None:
    with pytest.raises(UserError, match="ended with signal 9"):
        run_limited(_die, (), Limits(), where="rules.pl")
    with pytest.raises(RuntimeError, match="SystemExit"):
        run_limited(sys.exit, (0,), Limits(), where="rules.pl")


@pytest.mark.parametrize("command", ["policy", "run", "campaign"])
def test_limit_flags_and_their_defaults(command: str) -> None:
    argv = {"policy": [], "run": ["--config", "FTFT"], "campaign": []}[command]
    args = build_parser().parse_args([command, *argv])
    assert (args.max_seconds, args.max_memory) == (120.0, 4.0)
    args = build_parser().parse_args([command, *argv, "--max-seconds", "30", "--max-memory", "8"])
    assert (args.max_seconds, args.max_memory) == (30.0, 8.0)


@pytest.mark.parametrize(
    ("flag", "value"),
    [("--max-seconds", "0"), ("--max-seconds", "inf"), ("--max-memory", "-1"), ("--max-memory", "nan")],
)
def test_bad_limits_are_one_line(capsys: pytest.CaptureFixture[str], flag: str, value: str) -> None:
    line = _fails(capsys, "policy", flag, value)
    assert f"{flag}: the limit must be a positive number" in line


def test_run_solves_under_the_limits_before_the_episode(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, UNBOUNDED)
    argv = ["--config", "FTFT", "--perception", "ground_truth", "--rules", str(path), "--max-seconds", "1"]
    line = _fails(capsys, "run", *argv)
    assert f"{path}: solving was stopped after 1 s" in line


def _campaign(tmp_path: Path, rules: Path) -> Path:
    spec = tmp_path / "c.toml"
    spec.write_text(
        f'name = "c"\nkind = "paper"\nrules = "{rules}"\nperception = "ground_truth"\nduration_s = 1.0\n'
        'seed = 3\nrepetitions = 1\nconfigs = ["FTFT"]\nbands = ["slow"]\n'
    )
    return spec


def test_campaign_solves_under_the_limits_before_any_episode(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    spec = _campaign(tmp_path, _rules(tmp_path, UNBOUNDED))
    out = tmp_path / "out"
    line = _fails(capsys, "campaign", str(spec), "--out", str(out), "--workers", "1", "--max-seconds", "1")
    assert "solving was stopped after 1 s" in line
    assert not (out / "episodes.csv").exists()


def test_campaign_resume_solves_again_under_the_limits(tmp_path: Path) -> None:
    """A folder that already has a policy.json is no reason to skip the up-front solve."""
    spec = load_spec(_campaign(tmp_path, _rules(tmp_path, UNBOUNDED)))
    out = tmp_path / "out"
    out.mkdir()
    (out / "policy.json").write_text("{}\n")
    with pytest.raises(UserError, match="solving was stopped after 1 s"):
        run_campaign(spec, out, LocalExecutor(workers=1), resume=True, progress=None, limits=Limits(max_seconds=1))
    assert not (out / "episodes.csv").exists()


def test_iteration_bound_holds_for_the_solver() -> None:
    table = tabulate(load(DEFAULT_RULES))
    span = float(np.max(np.abs(table.reward)))
    for gamma, epsilon in ((0.5, 1e-9), (0.9, 1e-9), (0.9, 1e-3), (0.99, 1e-6), (0.999, 1e-9)):
        solution = solve_tabulated(table.next_true, table.reward, gamma=gamma, epsilon=epsilon)
        assert solution.iterations <= iteration_bound(span, gamma=gamma, epsilon=epsilon)
    assert iteration_bound(span, gamma=0.999999999, epsilon=1e-9) > 4e10


def test_a_gamma_beyond_the_iteration_cap_is_refused(tmp_path: Path) -> None:
    """gamma = 0.999999999 needs about 4.6e10 backups: refused at once (a subprocess, so a hang fails the test)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [sys.executable, "-m", "ego_sim", "policy", "--gamma", "0.999999999"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=tmp_path,
    )
    assert done.returncode == 2
    lines = done.stderr.splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("ego-sim policy: --gamma: gamma = 0.999999999 needs up to 4.6e+10")
    assert f"at most {MAX_ITERATIONS:.0e} are allowed" in lines[0]
    assert done.stdout == ""


# --- numbers and declarations --------------------------------------------------------------------


@pytest.mark.parametrize("value", ["inf", "-inf", "nan", "10 ** 400", "10.0 ** 400", "1e308 * 10", "-(10 ** 309)"])
def test_non_finite_or_overflowing_utility(capsys: pytest.CaptureFixture[str], tmp_path: Path, value: str) -> None:
    path = _rules(tmp_path, GOOD + f"utility(up(0), {value}).\n")
    line = _fails(capsys, "policy", str(path))
    assert f"{path}:8: utility(up(0), " in line
    assert "number" in line


def test_utilities_that_add_up_beyond_floating_point(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, GOOD + "utility(rest, 1.0e308).\nutility(up(0), 1.0e308).\n")
    assert "beyond floating point" in _fails(capsys, "policy", str(path))
    path = _rules(tmp_path, GOOD + "utility(rest, 1.0e300).\n", "values.pl")
    assert "max |reward| / (1 - gamma)" in _fails(capsys, "policy", str(path))


@pytest.mark.parametrize(
    ("statement", "needle"),
    [
        ("state_fluent(X).", "state_fluent(_) is not ground"),
        ("action(X).", "action(_) is not ground"),
        ("action(go(X)).", "is not ground"),
        ("utility(X, 1).", "utility(_, 1): the term is not ground"),
        ("utility(up(0), X).", "utility(up(0), _): the utility is a variable"),
    ],
)
def test_non_ground_declarations(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, statement: str, needle: str
) -> None:
    path = _rules(tmp_path, GOOD + statement + "\n")
    line = _fails(capsys, "policy", str(path))
    assert f"{path}:8: " in line
    assert needle in line


# --- an action no manoeuvre executes -------------------------------------------------------------


def test_check_executable_takes_the_set_of_executable_actions() -> None:
    check_executable(("keep_distance", "overtaking"), BEHAVIORS, where="r.pl")
    check_executable(("dance",), {"dance", "steady_motion"}, where="r.pl")  # a later vocabulary's set
    with pytest.raises(UserError, match=r"r\.pl: action dance: the car executes only steady_motion"):
        check_executable(("steady_motion", "dance"), BEHAVIORS, where="r.pl")


def test_policy_command_solves_an_undrivable_program_but_warns(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    path = _rules(tmp_path, DANCE)
    assert cli_main(["policy", str(path), "--format", "csv"]) == 0
    captured = capsys.readouterr()
    assert captured.out.startswith("free_N,free_NW,free_SW,free_W,action,value")
    lines = captured.err.splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"ego-sim policy: warning: {path}: action dance: the car executes only")
    assert "ego-sim run and campaign refuse it" in lines[0]


def test_run_refuses_an_action_no_manoeuvre_executes(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = _rules(tmp_path, DANCE)
    line = _fails(capsys, "run", "--config", "FTFT", "--perception", "ground_truth", "--rules", str(path))
    # The vocabulary (the built-in paper one here) names the manoeuvres the car executes.
    assert f"{path}:66: action dance has no manoeuvre in the built-in paper vocabulary" in line


def test_campaign_refuses_an_action_no_manoeuvre_executes(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    spec = _campaign(tmp_path, _rules(tmp_path, DANCE))
    out = tmp_path / "out"
    line = _fails(capsys, "campaign", str(spec), "--out", str(out), "--workers", "1")
    assert "action dance has no manoeuvre in the built-in paper vocabulary" in line
    assert not (out / "episodes.csv").exists()
    assert not (out / "policy.json").exists()
