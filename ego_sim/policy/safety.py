r"""A rules file is a program: keep it from reaching the operating system.

ProbLog can do more than logic. ``:- use_module('x.py')`` imports and runs a
Python file, ``consult/1`` (and the list form ``:- ['x.pl']``) reads other
files, ``library(db)`` opens CSV and SQLite files, ``subquery/5`` picks a
knowledge compiler by name (``"ddnnf"`` starts the ``dsharp`` program found
first on ``$PATH``), and ``write/N``, ``cmd_args/1`` and friends talk to the
process's terminal and argv. A rules file loaded by ego-sim gets none of that
unless the user passes ``allow_unsafe=True`` (``--allow-unsafe-rules``). Three
layers do the refusing:

* :func:`vet_clauses` reads the parsed program before anything runs and names
  the file and line of the first offending term;
* :class:`GuardedEngine` keeps only the built-ins of ProbLog's grounding
  engine that compute on terms (:data:`ALLOWED_BUILTINS`) and replaces every
  other one, so a call assembled at run time (``G =.. [consult, F],
  call(G)``) is refused too, and so is any built-in a later ProbLog adds;
* the solver's child process (:mod:`ego_sim.policy.sandbox`) refuses to start
  a program or write a file whatever the grounding does.

The program is compiled with the one knowledge compiler this project chose
(SDD, :mod:`ego_sim.policy.compiler`); nothing in a rules file selects another.

ProbLog 2.3's built-ins, as this module decides them:

====================================================  =========================================
allowed                                               refused (why)
====================================================  =========================================
true fail false call/1-9 call_nc try_call once        consult/1 _consult/2 ``[F]`` (read files)
findall all all_or_none possible clause/2-3           use_module of anything but SAFE_LIBRARIES
= \= == \== @< @> @=< @>= compare is < > =< >=        subquery/2,3,5 subquery_in_scope/3,4,6
=:= =\= between succ plus length sort                 (nested inference, chosen compiler)
var nonvar atom atomic compound float rational        set_state reset_state check_state
integer number simple callable dbreference primitive  condition (import ``engine_stack`` by a
ground is_list =.. arg functor atom_number            bare name from Python's search path)
numbervars varnumbers subsumes_term subsumes_chk      write writenl writeln nl debugprint
sample_uniform1 error nocache unknown seq             dbg_printdb print_state probabilityX
create_scope find_scope call_in_scope module          (terminal) trace notrace (debugger)
use_module(library(L)) for L in SAFE_LIBRARIES        cmd_args (the process's argv)
====================================================  =========================================

The ProbLog libraries that only compute (lists, apply, string, ...) stay
available through ``:- use_module(library(NAME))``; ``db`` (files), ``aproblog``
(a semiring of the program's own) and ``nlp4plp`` are refused.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import problog
from problog.engine import DefaultEngine
from problog.logic import AnnotatedDisjunction, Clause, Term

from ego_sim.errors import UserError

UNSAFE_HINT = "for a rules file you trust: --allow-unsafe-rules, or allow_unsafe=True"

# ProbLog's own libraries (problog/library/) that compute only: no files, no OS.
# ``lists`` and ``string`` load their ``.py`` halves (lists.py, string.py) themselves.
SAFE_LIBRARIES = frozenset(
    {"lists", "apply", "aggregate", "string", "cut", "assert", "record", "scope", "collect", "control", "builtin"}
)

ALLOWED_BUILTINS: frozenset[str] = frozenset(
    {
        # control and meta-calls: the goal they call is looked up among this engine's
        # built-ins, so a refused built-in stays refused however the goal was assembled
        "true", "fail", "false", "call", "call_nc", "try_call", "once",
        # all solutions, possible groundings, the program's own clauses
        "findall", "all", "all_or_none", "possible", "clause",
        # unification, comparison, arithmetic, type checks, term construction
        "=", "\\=", "==", "\\==", "@<", "@>", "@=<", "@>=", "compare", "is",
        "<", ">", "=<", ">=", "=:=", "=\\=", "between", "succ", "plus", "length", "sort",
        "var", "nonvar", "atom", "atomic", "compound", "float", "rational", "integer", "number",
        "simple", "callable", "dbreference", "primitive", "ground", "is_list",
        "=..", "arg", "functor", "atom_number", "numbervars", "varnumbers",
        "subsumes_term", "subsumes_chk",
        # a uniform probabilistic choice, raising an error, tabling and unknown-clause settings, a counter
        "sample_uniform1", "error", "nocache", "unknown", "seq",
        # scopes inside the program (ProbLog's scope library), module declarations
        "create_scope", "find_scope", "call_in_scope", "module",
    }
)  # fmt: skip
"""ProbLog 2.3 built-ins a rules file may call, in any arity: they compute on terms and the
program only. ``use_module`` is allowed for :data:`SAFE_LIBRARIES`; every other built-in of
the engine is refused, with its reason in ``REFUSED_BUILTINS`` or as one not on this list."""

# name -> why a rules file may not use it, in any arity. ProbLog 2.3's engine has the
# first groups as built-ins; the last group are Prolog built-ins ProbLog lacks, named
# here so a rules file that tries them gets this message rather than "unknown clause".
_READS_A_FILE = "it reads another file"
_NESTED_INFERENCE = (
    "it runs a nested inference with a knowledge compiler the program may choose"
    " (and it would see the placeholder prior of the given state, not the state)"
)
# ProbLog 2.3 implements these with `from engine_stack import ...`: a module looked up by
# that bare name on Python's search path (the current folder under `python -m`).
_BARE_IMPORT = "ProbLog runs it by importing a Python module by a bare name from the search path"
_TERMINAL = "it writes to the terminal"
REFUSED_BUILTINS: dict[str, str] = {
    "consult": _READS_A_FILE,
    ".": _READS_A_FILE,  # the directive :- [F].
    "_consult": _READS_A_FILE,
    "load_external": "it runs Python code",
    "call_external": "it runs Python code",
    "subquery": _NESTED_INFERENCE,
    "subquery_in_scope": _NESTED_INFERENCE,
    "set_state": _BARE_IMPORT,
    "reset_state": _BARE_IMPORT,
    "check_state": _BARE_IMPORT,
    "condition": _BARE_IMPORT,
    "write": _TERMINAL,
    "writenl": _TERMINAL,
    "writeln": _TERMINAL,
    "nl": _TERMINAL,
    "debugprint": _TERMINAL,
    "dbg_printdb": _TERMINAL,
    "print_state": _TERMINAL,
    "probabilityX": _TERMINAL,
    "trace": "it switches on ProbLog's interactive debugger, which reads the terminal",
    "notrace": "it switches ProbLog's interactive debugger",
    "cmd_args": "it reads the process's command line",
    # Prolog built-ins that ProbLog 2.3 does not have
    "ensure_loaded": _READS_A_FILE,
    "include": _READS_A_FILE,
    "load_files": _READS_A_FILE,
    "open": "it opens a file",
    "see": "it opens a file",
    "tell": "it opens a file",
    "delete_file": "it removes a file",
    "getenv": "it reads the environment",
    "setenv": "it changes the environment",
    "shell": "it runs a shell command",
    "system": "it runs a shell command",
    "unix": "it runs a shell command",
    "exec": "it runs a shell command",
    "process_create": "it runs a program",
    "halt": "it ends the process",
}
MODULE_LOADERS = frozenset({"use_module", "_use_module"})
# Refused even as plain data: these names exist only to load files or code.
_CODE_LOADERS = frozenset({"consult", "_consult", "load_external", "call_external"})


def refusal_reason(name: str) -> str:
    """Why the built-in ``name`` is refused (for one the engine has but ALLOWED_BUILTINS lacks)."""
    return REFUSED_BUILTINS.get(name, "it is not one of the ProbLog built-ins a rules file may use")


def _unquote(name: str) -> str:
    return name[1:-1] if len(name) >= 2 and name[0] == name[-1] == "'" else name


def _library_name(spec: Term) -> str | None:
    """``lists`` for ``library(lists)`` or ``library('lists.py')``; None for anything else."""
    if not (isinstance(spec, Term) and spec.functor == "library" and spec.arity == 1):
        return None
    arg = spec.args[0]
    if not isinstance(arg, Term) or arg.arity != 0:
        return None
    name = _unquote(str(arg.functor))
    stem, ext = os.path.splitext(name)
    return stem if ext in ("", ".pl", ".py") and "/" not in name and "\\" not in name else None


def is_safe_library(spec: Term) -> bool:
    """True for ``library(NAME)`` naming one of ProbLog's compute-only libraries."""
    name = _library_name(spec)
    return name is not None and name in SAFE_LIBRARIES


def _subterms(terms: Iterable[Any]) -> Iterator[Term]:
    stack = list(terms)
    while stack:
        t = stack.pop()
        if isinstance(t, Term):
            yield t
            stack.extend(t.args)
            probability = getattr(t, "probability", None)
            if probability is not None:
                stack.append(probability)


# Built-ins that call a goal given as an argument: (name, arity) -> which arguments are goals.
_GOAL_ARGUMENTS: dict[tuple[str, int], tuple[int, ...]] = {
    ("findall", 3): (1,),
    ("all", 3): (1,),
    ("all_or_none", 3): (1,),
    ("possible", 1): (0,),
    ("forall", 2): (0, 1),
    ("call_in_scope", 2): (1,),
}


def body_goals(body: Any) -> Iterator[Term]:
    """The goals of a clause body, looking through ``,``, ``;``, ``->``, negation and ``call``,
    and into the goals that ``findall/3`` and its kin call (yielding those built-ins too)."""
    stack = [body]
    while stack:
        t = stack.pop()
        if not isinstance(t, Term):
            continue
        if t.functor in (",", ";", "->", "*->") and t.arity == 2:
            stack.extend(t.args)
        elif t.functor in ("\\+", "not", "call", "once", "try_call", "call_nc") and t.arity >= 1:
            stack.append(t.args[0])
        else:
            stack.extend(t.args[i] for i in _GOAL_ARGUMENTS.get((str(t.functor), t.arity), ()))
            yield t


def clause_parts(clause: Term) -> tuple[list[Term], Term | None]:
    """(heads, body) of a parsed statement; a directive has no heads, a fact no body."""
    if isinstance(clause, AnnotatedDisjunction):
        return list(clause.heads), clause.body
    if isinstance(clause, Clause):
        if isinstance(clause.head, Term) and clause.head.functor == "_directive":
            return [], clause.body
        return [clause.head], clause.body
    if clause.functor == ";" and clause.arity == 2:  # an annotated disjunction without a body
        heads: list[Term] = []
        stack = [clause]
        while stack:
            t = stack.pop()
            if isinstance(t, Term) and t.functor == ";" and t.arity == 2:
                stack.extend(reversed(t.args))
            else:
                heads.append(t)
        return heads, None
    return [clause], None


def is_directive(clause: Term) -> bool:
    return isinstance(clause, Clause) and isinstance(clause.head, Term) and clause.head.functor == "_directive"


def vet_clauses(clauses: Iterable[Term], where: Callable[[Term | None, Term], str]) -> None:
    """Refuse, with file and line, the first term of the program that reaches the OS.

    Goals (directives and the goals of clause bodies) are checked against every
    refused built-in; any other term only against the names that load code or
    files (``consult``, ``use_module``, ...), which a program could pass to
    ``=..`` and ``call/N`` to build a refused goal.

    Args:
        clauses: the parsed statements of the rules file.
        where: maps (term, its statement) to ``"file:line"`` for messages.

    Raises:
        UserError: naming the refused built-in and why.
    """
    for clause in clauses:
        heads, body = clause_parts(clause)
        goals: list[Term] = []
        if body is not None:
            goals = [body] if is_directive(clause) else list(body_goals(body))
        for goal in goals:
            if goal.functor == "." and goal.arity == 2:
                raise UserError(
                    f"the directive ':- [{goal.args[0]}]' is refused: it reads another file",
                    where=where(goal, clause),
                    hint=UNSAFE_HINT,
                )
            _check_term(goal, clause, where, as_goal=True)
        for term in _subterms([*heads, body]):
            _check_term(term, clause, where, as_goal=False)


def _check_term(term: Term, clause: Term, where: Callable[[Term | None, Term], str], *, as_goal: bool) -> None:
    name = _unquote(str(term.functor))
    if name in MODULE_LOADERS:
        spec = term.args[-1] if name == "_use_module" and term.args else (term.args[0] if term.args else None)
        if name == "use_module" and term.arity in (1, 2) and isinstance(spec, Term) and is_safe_library(spec):
            return
        if spec is not None and ".py" in str(spec):
            why = "it would import and run a Python file"
        else:
            allowed = ", ".join(f"library({n})" for n in sorted(SAFE_LIBRARIES))
            why = f"a rules file may load only ProbLog's own compute-only libraries ({allowed})"
        raise UserError(f"{term} is refused: {why}", where=where(term, clause), hint=UNSAFE_HINT)
    reason = REFUSED_BUILTINS.get(name)
    if reason is not None and as_goal:
        raise UserError(f"{name}/{term.arity} is refused: {reason}", where=where(term, clause), hint=UNSAFE_HINT)
    if reason is not None and name in _CODE_LOADERS:
        raise UserError(
            f"the name {name} is refused even as data: {reason}, and =.. with call/N would call it",
            where=where(term, clause),
            hint=UNSAFE_HINT,
        )


class RefusedBuiltin(UserError):
    """A refused built-in called while grounding; ``location`` is ProbLog's (file, character) of the call."""

    def __init__(self, message: str, location: Any):
        super().__init__(message, hint=UNSAFE_HINT)
        self.location = location


def _refusing(name: str, arity: int) -> Callable[..., bool]:
    def refuse(*args: Any, **kwargs: Any) -> bool:
        raise RefusedBuiltin(f"{name}/{arity} is refused: {refusal_reason(name)}", kwargs.get("location"))

    return refuse


def _resolved_safe(spec: Term, database: Any) -> bool:
    """True when ``spec`` is a safe library that resolves inside ProbLog's own library folder."""
    if not is_safe_library(spec):
        return False
    resolved = Path(str(database.resolve_filename(spec))).resolve()
    return resolved.parent == (Path(problog.__file__).resolve().parent / "library")


def _signature(key: str) -> tuple[str, int]:
    """``"write/2"`` -> ``("write", 2)``, as ProbLog's engine keys its built-ins."""
    name, arity = key.rsplit("/", 1)
    return name, int(arity)


class GuardedEngine(DefaultEngine):
    """ProbLog's grounding engine with only the built-ins in :data:`ALLOWED_BUILTINS`.

    ``use_module`` stays, for ProbLog's compute-only libraries; every other
    built-in (module loads, ``consult``, ``subquery``, terminal I/O, and any
    a later ProbLog adds) raises :class:`UserError` when called.
    """

    def load_builtins(self) -> None:
        super().load_builtins()
        from problog.engine_stack import BooleanBuiltIn

        for key in list(self.get_builtins()):
            name, arity = _signature(key)
            if name not in ALLOWED_BUILTINS and name not in MODULE_LOADERS:
                self.add_builtin(name, arity, BooleanBuiltIn(_refusing(name, arity)))

        def use_module_in_scope(scope: Term, spec: Term, *rest: Term, database: Any = None, **kwargs: Any) -> bool:
            if not _resolved_safe(spec, database):
                raise RefusedBuiltin(
                    f"use_module({spec}) is refused: a rules file may load only ProbLog's own libraries",
                    kwargs.get("location"),
                )
            predicates = rest[0] if rest else None
            my_scope = None if str(scope) == "None" else str(scope)
            database.use_module(spec, predicates, my_scope=my_scope, location=kwargs.get("location"))
            return True

        def use_module(spec: Term, *rest: Term, database: Any = None, **kwargs: Any) -> bool:
            return use_module_in_scope(Term("None"), spec, *rest, database=database, **kwargs)

        self.add_builtin("_use_module", 2, BooleanBuiltIn(use_module_in_scope))
        self.add_builtin("_use_module", 3, BooleanBuiltIn(use_module_in_scope))
        self.add_builtin("use_module", 1, BooleanBuiltIn(use_module))
        self.add_builtin("use_module", 2, BooleanBuiltIn(use_module))
