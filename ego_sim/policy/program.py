"""Read an MDP-ProbLog program and check it before anything is grounded.

An MDP-ProbLog program (Bueno et al. 2016, the ``mdpproblog`` package) is a
ProbLog program with three kinds of declarations:

* ``state_fluent(F)``: a Boolean state variable. ``F(0)`` is its value now
  (the time argument is appended to F's arguments), ``F(1)`` after one step.
  Rules define ``F(1)``; the current state ``F(0)`` is given.
* ``action(A)``: one action; exactly one is taken per step, and ``A`` holds
  in the program while it is.
* ``utility(T, U)``: reward ``U`` (a number) whenever ``T`` holds, for any
  atom ``T``: a fluent at time 1, an action, or an auxiliary atom such as
  ``rear_crash(1)``. The expected reward of a step is the sum of
  ``U * P(T | state, action)``.

Auxiliary probabilistic facts and annotated disjunctions are ordinary ProbLog.
Fluents and actions keep the order in which the program declares them.

This module reports every mistake as a :class:`~ego_sim.errors.UserError`
naming ``file:line``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import problog
from problog.engine import DefaultEngine
from problog.errors import ParseError, ProbLogError
from problog.logic import Constant, Term, is_variable
from problog.program import PrologFile

from ego_sim.errors import UserError
from ego_sim.policy.safety import GuardedEngine, RefusedBuiltin, body_goals, clause_parts, is_directive, vet_clauses

_GIVEN_PRIOR = 0.5
_PROBLOG_DIR = Path(problog.__file__).resolve().parent

MAX_FLUENTS = 16
"""The tabulated solver enumerates all 2^n states; beyond 2^16 it stops being the right tool."""


@dataclass(frozen=True)
class Program:
    """A checked MDP-ProbLog program, prepared for grounding.

    Attributes:
        path: the rules file.
        engine, database: ProbLog's grounding engine and clause database. The
            database also holds one probabilistic fact per current-state
            fluent ``F(0)`` and per action, as in ``mdpproblog``; their prior
            (0.5) is a placeholder that tabulation replaces by 0/1 per (state, action).
        fluents: the state fluents' terms, in declaration order (without time argument).
        actions: the action terms, in declaration order.
        utilities: (term, reward) pairs, in the order the program gives them.
    """

    path: Path
    engine: Any
    database: Any
    fluents: tuple[Term, ...]
    actions: tuple[Term, ...]
    utilities: tuple[tuple[Term, float], ...]


def at_time(term: Term, time: int) -> Term:
    """``free_N`` -> ``free_N(time)``: MDP-ProbLog appends the time step as a last argument."""
    return term.with_args(*term.args, Constant(time))


def _time_of(term: Term) -> int | None:
    if term.arity == 0:
        return None
    last = term.args[-1]
    if isinstance(last, Constant) and last.value in (0, 1) and isinstance(last.value, int):
        return int(last.value)
    return None


def _signature(term: Term) -> tuple[str, int]:
    return str(term.functor), term.arity


class _Locator:
    """Turns ProbLog's (file, character) locations into ``path:line``."""

    def __init__(self, path: Path, source: Any):
        self.path = path
        self.source = source

    def line(self, location: Any) -> int | None:
        if location is None:
            return None
        if isinstance(location, tuple) and len(location) == 3:
            return int(location[1]) if location[1] is not None else None
        try:
            found = self.source.lineno(location)
        except (IndexError, TypeError, ValueError):
            return None
        return None if found is None else int(found[1])

    def __call__(self, term: Any = None, clause: Any = None) -> str:
        for candidate in (term, clause):
            line = self.line(getattr(candidate, "location", None))
            if line is not None:
                return f"{self.path}:{line}"
        return str(self.path)


@contextmanager
def problog_errors(locate: _Locator) -> Iterator[None]:
    """Re-raise ProbLog's errors about the user's program as one-line UserErrors."""
    try:
        yield
    except RefusedBuiltin as exc:
        line = locate.line(exc.location)
        where = f"{locate.path}:{line}" if line is not None else str(locate.path)
        raise UserError(exc.message, where=where, hint=exc.hint) from None
    except UserError:
        raise
    except ProbLogError as exc:
        message = str(getattr(exc, "base_message", None) or exc).rstrip(".")
        line = locate.line(getattr(exc, "location", None))
        where = f"{locate.path}:{line}" if line is not None else str(locate.path)
        kind = "syntax error" if isinstance(exc, ParseError) else "ProbLog error"
        raise UserError(f"{kind}: {message}", where=where) from None
    except RecursionError:
        raise UserError("ProbLog ran out of stack (unbounded recursion in the rules?)", where=locate.path) from None
    except (AttributeError, TypeError, ValueError, IndexError, KeyError) as exc:
        if not _raised_in_problog(exc):
            raise
        # ProbLog 2.3 itself fails on some programs, e.g. a findall/3 whose goal holds a string
        # (AttributeError in clausedb._compile): the program is what it cannot handle.
        raise UserError(
            f"ProbLog cannot process this program ({type(exc).__name__} inside ProbLog: {exc})", where=locate.path
        ) from None


def _raised_in_problog(exc: BaseException) -> bool:
    """True when the innermost frame of ``exc``'s traceback is ProbLog's own code."""
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    return tb is not None and Path(tb.tb_frame.f_code.co_filename).resolve().is_relative_to(_PROBLOG_DIR)


def load(path: Path, *, allow_unsafe: bool = False) -> Program:
    """Parse, vet and check the MDP-ProbLog program in ``path``.

    Raises:
        UserError: a missing or unreadable file, a syntax error, a refused
            built-in, a missing declaration, an undeclared fluent, a probability
            outside [0, 1] or a utility that is not a number.
    """
    path = Path(path)
    if not path.exists():
        raise UserError("no such rules file", where=path, hint="give the path of an MDP-ProbLog program")
    if not path.is_file():
        raise UserError("not a file", where=path)
    try:
        path.read_text(encoding="utf-8")  # ProbLog's own read reports an unreadable file less clearly
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"cannot read the rules file: {exc}", where=path) from None

    source = PrologFile(str(path))
    locate = _Locator(path, source)
    with problog_errors(locate):
        clauses = list(source)
    if not allow_unsafe:
        vet_clauses(clauses, locate)
    _check_probabilities(clauses, locate)
    for clause in clauses:
        heads, _ = clause_parts(clause)
        for head in heads:
            if head.functor == "evidence":
                raise UserError(
                    "evidence has no meaning in an MDP-ProbLog program (the current state is given)",
                    where=locate(head, clause),
                )

    engine = DefaultEngine() if allow_unsafe else GuardedEngine()
    with problog_errors(locate):
        database = engine.prepare(source)
        fluents = _declared(engine, database, "state_fluent", clauses, locate)
        actions = _declared(engine, database, "action", clauses, locate)
        utilities = _utilities(engine, database, clauses, locate)
    _check_time_structure(clauses, fluents, actions, utilities, locate)
    for term in (*(at_time(f, 0) for f in fluents), *actions):
        database.add_fact(term.with_probability(Constant(_GIVEN_PRIOR)))
    return Program(path, engine, database, fluents, actions, utilities)


def _check_probabilities(clauses: list[Term], locate: _Locator) -> None:
    for clause in clauses:
        heads, _ = clause_parts(clause)
        total = 0.0
        for head in heads:
            p = getattr(head, "probability", None)
            if isinstance(p, Constant) and isinstance(p.value, int | float):
                value = float(p.value)
                if not 0.0 <= value <= 1.0:
                    raise UserError(
                        f"probability {p} of {head.with_probability()} is outside [0, 1]", where=locate(p, clause)
                    )
                total += value
        if len(heads) > 1 and total > 1.0 + 1e-9:
            raise UserError(
                f"the probabilities of an annotated disjunction sum to {total:g}, more than 1", where=locate(clause)
            )


def _line_of(clauses: list[Term], locate: _Locator, functor: str, first_arg: Any) -> str:
    """Where the program states ``functor(first_arg, ...)``, for messages about a declaration.

    An unbound ``first_arg`` (ProbLog answers a variable with an int) finds the first
    declaration whose first argument is not ground.
    """
    for clause in clauses:
        heads, _ = clause_parts(clause)
        for head in heads:
            if head.functor != functor or not head.args:
                continue
            arg = head.args[0]
            matches = arg == first_arg if _is_term(first_arg) and first_arg.is_ground() else not arg.is_ground()
            if matches:
                return locate(head, clause)
    return str(locate.path)


def _is_term(value: Any) -> bool:
    """False for what ProbLog's query answers in place of an unbound variable (an int)."""
    return isinstance(value, Term)


def _shown(value: Any) -> str:
    return str(value) if _is_term(value) else "_"


def _answers(engine: Any, database: Any, clauses: list[Term], functor: str, arity: int) -> list[tuple[Term, ...]]:
    """The argument tuples for which ``functor/arity`` holds, in program order.

    Declarations are almost always plain facts; those are read off the parsed
    program, which is quicker than a ProbLog query and gives the same answers.
    """
    facts: list[tuple[Term, ...]] = []
    for clause in clauses:
        heads, body = clause_parts(clause)
        for head in heads:
            if head.functor != functor or head.arity != arity:
                continue
            if body is not None or head.probability is not None or not head.is_ground() or len(heads) > 1:
                return [tuple(answer) for answer in engine.query(database, Term(functor, *([None] * arity)))]
            facts.append(tuple(head.args))
    return facts


def _declared(engine: Any, database: Any, functor: str, clauses: list[Term], locate: _Locator) -> tuple[Term, ...]:
    if database.find(Term(functor, None)) is None:
        raise UserError(
            f"the program declares no {functor}/1",
            where=locate.path,
            hint=f"an MDP-ProbLog program needs at least one {functor}(...) fact",
        )
    found: list[Term] = []
    for (term,) in _answers(engine, database, clauses, functor, 1):
        problem = None
        if not _is_term(term) or not term.is_ground():
            problem = "is not ground: a declaration names one atom or compound term, without variables"
        elif not isinstance(term, Term) or isinstance(term, Constant) or is_variable(term):
            problem = "names no atom or compound term"
        elif term in found:
            problem = "is declared twice"
        if problem is not None:
            raise UserError(f"{functor}({_shown(term)}) {problem}", where=_line_of(clauses, locate, functor, term))
        found.append(term)
    if not found:
        raise UserError(f"the program declares no {functor}/1", where=locate.path)
    if functor == "state_fluent" and len(found) > MAX_FLUENTS:
        raise UserError(
            f"{len(found)} state fluents give 2^{len(found)} states; at most {MAX_FLUENTS} are supported",
            where=locate.path,
        )
    return tuple(found)


def _number(value: Any) -> float | None:
    """The utility ``value`` as a float (``inf`` when it is beyond floating point); None if not a number."""
    if isinstance(value, Constant) and isinstance(value.value, int | float) and not isinstance(value.value, bool):
        number = value.value
    elif isinstance(value, Term) and value.is_ground() and value.arity > 0:
        try:
            number = value.compute_value()
        except OverflowError:  # 10.0 ** 400
            return math.inf
        except Exception:  # ProbLog raises several kinds for a non-arithmetic term
            return None
        if not isinstance(number, int | float) or isinstance(number, bool):
            return None
    else:
        return None
    try:
        return float(number)
    except OverflowError:  # an int such as 10 ** 400
        return math.inf


def _utilities(engine: Any, database: Any, clauses: list[Term], locate: _Locator) -> tuple[tuple[Term, float], ...]:
    if database.find(Term("utility", None, None)) is None:
        return ()
    out: dict[Term, float] = {}
    for term, value in _answers(engine, database, clauses, "utility", 2):
        number = _number(value) if _is_term(value) else None
        shown = f"utility({_shown(term)}, {_shown(value)})"
        if not _is_term(term) or not term.is_ground():
            problem = f"{shown}: the term is not ground"
        elif not _is_term(value):
            problem = f"{shown}: the utility is a variable, not a number"
        elif number is None:
            problem = f"{shown}: the utility {value} is not a number"
        elif not math.isfinite(number):
            problem = f"{shown}: the utility {value} is not a finite floating-point number (at most about 1.8e308)"
        elif term in out:
            problem = f"utility({term}, ...) is given twice: give one utility per term"
        else:
            out[term] = number
            continue
        raise UserError(problem, where=_line_of(clauses, locate, "utility", term))
    return tuple(out.items())


_DECLARATIONS = frozenset({("state_fluent", 1), ("action", 1), ("utility", 2)})


def _check_time_structure(
    clauses: list[Term],
    fluents: tuple[Term, ...],
    actions: tuple[Term, ...],
    utilities: tuple[tuple[Term, float], ...],
    locate: _Locator,
) -> None:
    """Catch the mistakes that would otherwise silently drop rules or fluents.

    * a rule that defines a current-state fluent ``F(0)`` or an action;
    * a declared fluent with no rule for ``F(1)``;
    * an atom used at time 1 that is neither a declared fluent nor defined;
    * transition rules (a head at time 1 whose body reads the state or the
      action) for a fluent that was never declared.
    """
    fluent_signatures = {(str(f.functor), f.arity + 1) for f in fluents}
    given = {str(at_time(f, 0)) for f in fluents} | {str(a) for a in actions}
    given_signatures = {_signature(at_time(f, 0)) for f in fluents} | {_signature(a) for a in actions}
    heads: dict[tuple[str, int], list[tuple[Term, Term, Term | None]]] = {}
    used: list[tuple[Term, Term]] = []
    for clause in clauses:
        clause_heads, body = clause_parts(clause)
        for head in clause_heads:
            signature = _signature(head)
            if signature in _DECLARATIONS:
                continue
            heads.setdefault(signature, []).append((head, clause, body))
            if signature in given_signatures and str(head.with_probability()) in given:
                plain = head.with_probability()
                what = "an action" if plain in actions else "the current state, which is given"
                raise UserError(f"a rule defines {plain}, {what}", where=locate(head, clause))
        if body is not None and not is_directive(clause):
            used.extend((goal, clause) for goal in body_goals(body))
    used.extend((term, term) for term, _ in utilities)

    for fluent in fluents:
        signature = (str(fluent.functor), fluent.arity + 1)
        if not any(_time_of(h) in (1, None) for h, _, _ in heads.get(signature, [])):
            raise UserError(
                f"state fluent {fluent} has no rule for {at_time(fluent, 1)}",
                where=_line_of(clauses, locate, "state_fluent", fluent),
                hint="its transition model is missing",
            )

    for term, clause in used:
        signature = _signature(term)
        if _time_of(term) == 1 and signature not in fluent_signatures and signature not in heads:
            raise UserError(
                f"{term} is used at time 1 but {term.with_args(*term.args[:-1])} is not a declared state_fluent"
                " and no rule defines it",
                where=locate(term, clause),
            )

    used_at_0 = {_signature(g) for g, _ in used if _time_of(g) == 0}
    used_anyhow = {_signature(g) for g, _ in used}
    for signature, defining in heads.items():
        if signature in fluent_signatures:
            continue
        for head, clause, body in defining:
            if _time_of(head) != 1:
                continue
            name = head.with_probability().with_args(*head.args[:-1])
            if signature in used_at_0:
                raise UserError(
                    f"{name} appears at times 0 and 1 but is not a declared state_fluent",
                    where=locate(head, clause),
                    hint=f"add state_fluent({name}).",
                )
            reads_state = body is not None and any(_signature(g) in given_signatures for g in body_goals(body))
            if signature not in used_anyhow and reads_state:
                raise UserError(
                    f"a transition rule defines {head.with_probability()}, but {name} is not a declared"
                    " state_fluent and nothing uses it",
                    where=locate(head, clause),
                    hint=f"add state_fluent({name}).",
                )
