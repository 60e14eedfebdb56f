"""Solve a rules file in a child process with a wall-time and a memory limit.

Grounding a ProbLog program is running a Prolog program: it need not end, and
what it builds need not fit in memory. Measured on ProbLog 2.3:
``between(1, 100000000000, X)`` held 3.8 GB after 45 s and kept growing, and a
dense 16-fluent program was killed by the kernel at 23.9 GB. So a rules file
from a user is grounded, compiled and solved in a child process:

* the parent waits at most ``max_seconds`` of wall time, then kills the child
  (SIGKILL) and reports one line;
* the child's address space may grow by at most ``max_memory_gb`` beyond what
  it had when it started (``RLIMIT_AS``); an allocation past that fails with
  ``MemoryError`` in Python, or ends the child, and either is reported as one line;
* the child dies with its parent (Linux ``PR_SET_PDEATHSIG``), and its CPU
  time is capped too (``RLIMIT_CPU``), so a parent killed by SIGKILL leaves
  nothing running;
* unless the user trusts the file (``allow_unsafe``), an audit hook
  (:func:`sys.addaudithook`) in the child refuses to start a program, open a
  file for writing, remove or rename a file or open a socket, whatever the
  grounding does: a last layer behind :mod:`ego_sim.policy.safety`.

The child is forked, not spawned: it starts with problog and numpy already
imported, so the limits cost a few milliseconds (``bench/policy_sandbox.py``)
where a spawned interpreter would pay the imports again. The result comes back
pickled through a pipe. On a platform without ``fork`` (Windows) the solve runs
in-process, without limits.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import pickle
import resource
import select
import signal
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, BinaryIO, TypeVar

from ego_sim.errors import UserError

T = TypeVar("T")

DEFAULT_MAX_SECONDS = 120.0
"""Wall time a solve may take [s]: the paper's program needs 0.02 s; a program still grounding after two minutes
is not one a driving policy should come from."""

DEFAULT_MAX_MEMORY_GB = 4.0
"""Memory a solve may take on top of what the process holds [GB, 10^9 bytes]: a sixth of a 24 GB machine, so
two workers and the solve of a third fit beside each other; a 16-fluent program with sparse dependencies needs
well under 1 GB."""

_GB = 10**9
_CHILD_FAILED = 70  # the child's exit status when it could not even send an answer


@dataclass(frozen=True, slots=True)
class Limits:
    """How long and how large one solve may grow.

    Attributes:
        max_seconds: wall time from the start of the child to its answer [s].
        max_memory_gb: growth of the child's address space [GB, 10^9 bytes].
    """

    max_seconds: float = DEFAULT_MAX_SECONDS
    max_memory_gb: float = DEFAULT_MAX_MEMORY_GB

    def __post_init__(self) -> None:
        for name, flag, unit in (("max_seconds", "--max-seconds", "s"), ("max_memory_gb", "--max-memory", "GB")):
            value = getattr(self, name)
            ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) and value > 0
            if not ok:
                raise UserError(f"the limit must be a positive number [{unit}], got {value!r}", where=flag)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--max-seconds`` and ``--max-memory``, for every command that solves a rules file."""
    parser.add_argument(
        "--max-seconds",
        type=float,
        default=DEFAULT_MAX_SECONDS,
        metavar="S",
        help="stop solving the rules file after this wall time [s]",
    )
    parser.add_argument(
        "--max-memory",
        type=float,
        default=DEFAULT_MAX_MEMORY_GB,
        metavar="GB",
        help="stop solving the rules file when it needs more memory [GB]",
    )


def from_args(args: argparse.Namespace) -> Limits:
    """The limits the user gave on the command line (see :func:`add_arguments`)."""
    return Limits(max_seconds=args.max_seconds, max_memory_gb=args.max_memory)


# ----------------------------------------------------------------------------- the child


class SandboxViolation(PermissionError):
    """The solver's child tried to reach the operating system."""


_violation: list[str] = []  # in the child: what was refused, even if the caller swallowed the exception

_WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_TRUNC
_REFUSED_EVENTS = {
    "subprocess.Popen": "start a program",
    "os.system": "run a shell command",
    "os.exec": "start a program",
    "os.posix_spawn": "start a program",
    "os.spawn": "start a program",
    "os.fork": "start a process",
    "os.forkpty": "start a process",
    "os.remove": "remove a file",
    "os.rmdir": "remove a folder",
    "os.rename": "rename a file",
    "os.truncate": "truncate a file",
    "shutil.rmtree": "remove a folder",
    "socket.connect": "open a network connection",
    "socket.bind": "open a network socket",
}


def _audit(event: str, args: tuple[Any, ...]) -> None:
    what = _REFUSED_EVENTS.get(event)
    if what is None and event == "open" and len(args) >= 3:
        path, mode, flags = args[0], args[1], args[2]
        writes = any(c in mode for c in "wax+") if isinstance(mode, str) else bool((flags or 0) & _WRITE_FLAGS)
        if writes and not isinstance(path, int):
            what = f"open {path} for writing"
    if what is not None:
        _violation.append(what)
        raise SandboxViolation(f"the solver refuses to {what}")


def _apply_limits(limits: Limits) -> None:
    try:
        with open("/proc/self/statm", encoding="ascii") as statm:  # Linux: sizes in pages
            held = int(statm.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        held = 0
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    allowed = held + int(limits.max_memory_gb * _GB)
    if hard != resource.RLIM_INFINITY:
        allowed = min(allowed, hard)
    resource.setrlimit(resource.RLIMIT_AS, (allowed, hard))
    _, hard_cpu = resource.getrlimit(resource.RLIMIT_CPU)
    cpu = 2 * math.ceil(limits.max_seconds) + 10  # numpy may use two cores; the parent's wall clock comes first
    if hard_cpu != resource.RLIM_INFINITY:
        cpu = min(cpu, hard_cpu)
    resource.setrlimit(resource.RLIMIT_CPU, (cpu, hard_cpu))


def _end_with_parent(parent: int) -> None:
    """Linux: have the kernel kill this child when its parent dies (``PR_SET_PDEATHSIG``)."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    pr_set_pdeathsig = 1
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGKILL))
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(_CHILD_FAILED)


def _child(
    write_fd: int, function: Callable[..., Any], args: tuple[Any, ...], limits: Limits, guard: bool, parent: int
) -> None:
    # Ctrl-C reaches the whole process group; the parent decides, and kills this child.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _end_with_parent(parent)
    message: tuple[Any, ...]
    try:
        _apply_limits(limits)
        if guard:
            sys.dont_write_bytecode = True  # a lazy import's .pyc write is not the program's doing
            sys.addaudithook(_audit)
        message = ("ok", function(*args))
    except MemoryError:
        message = ("memory",)
    except UserError as exc:
        message = ("user", exc.message, exc.where, exc.hint)
    except BaseException:
        message = ("crash", traceback.format_exc())
    if _violation:
        message = ("violation", _violation[0])
    try:
        data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    except MemoryError:
        data = pickle.dumps(("memory",))
    view = memoryview(data)
    while view:
        view = view[os.write(write_fd, view) :]
    for stream in (sys.stdout, sys.stderr):  # what a trusted program printed
        stream.flush()


# ----------------------------------------------------------------------------- the parent


def run_limited(
    function: Callable[..., T], args: tuple[Any, ...], limits: Limits, *, where: str, guard: bool = True
) -> T:
    """``function(*args)`` in a forked child under ``limits``; its UserError is re-raised here.

    Args:
        function, args: what to compute; the result must pickle.
        limits: wall time and memory.
        where: names the input in messages (the rules file).
        guard: refuse, in the child, to start programs, write files or open sockets.

    Raises:
        UserError: the child's own, or the limit it ran into, naming ``--max-seconds``
            or ``--max-memory``.
    """
    if not hasattr(os, "fork"):
        return function(*args)
    with tempfile.TemporaryFile() as output:
        return _run_in_child(function, args, limits, where, guard, output)


def _run_in_child(
    function: Callable[..., T], args: tuple[Any, ...], limits: Limits, where: str, guard: bool, output: BinaryIO
) -> T:
    read_fd, write_fd = os.pipe()
    started = time.monotonic()
    parent = os.getpid()
    pid = os.fork()
    if pid == 0:  # the child: never return into the caller's stack
        code = 0
        try:
            os.close(read_fd)
            # What the child prints goes to `output`: a native library's last words ("malloc failed
            # in new_sdd_node", libsdd at RLIMIT_AS) become part of one message, not stray lines.
            # A trusted program keeps its standard output.
            for fd in (2,) if not guard else (1, 2):
                os.dup2(output.fileno(), fd)
            _child(write_fd, function, args, limits, guard, parent)
        except BaseException:
            code = _CHILD_FAILED
        finally:
            os._exit(code)
    os.close(write_fd)
    chunks: list[bytes] = []
    finished = False
    try:
        deadline = started + limits.max_seconds
        while (remaining := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select([read_fd], [], [], remaining)
            if not ready:
                continue
            chunk = os.read(read_fd, 1 << 20)
            if not chunk:  # end of file: the child has answered, or died
                finished = True
                break
            chunks.append(chunk)
    finally:
        os.close(read_fd)
        if not finished:  # out of time, or the parent was interrupted
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
    if not finished:
        raise UserError(
            f"solving was stopped after {limits.max_seconds:g} s: grounding, compiling and value iteration"
            " had not finished (an unbounded program, or one too large for this solver?)",
            where=where,
            hint="raise --max-seconds for a program you expect to finish",
        )
    message = pickle.loads(b"".join(chunks)) if chunks else None
    output.seek(0)
    printed = output.read().decode("utf-8", "replace")
    if message is not None and printed:
        sys.stderr.write(printed)  # e.g. ProbLog's own warnings, as a solve in-process would show them
    return _outcome(message, status, limits, where, printed)


def _outcome(message: Any, status: int, limits: Limits, where: str, printed: str) -> Any:
    memory_hint = "raise --max-memory for a program you expect to fit"
    if message is None:  # the child died without answering
        last = next((line.strip() for line in reversed(printed.splitlines()) if line.strip()), "")
        said = f" ({last!r})" if last else ""
        if os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGXCPU:
            raise UserError(
                "solving was stopped by its CPU-time limit",
                where=where,
                hint="raise --max-seconds for a program you expect to finish",
            )
        if os.WIFEXITED(status) and os.WEXITSTATUS(status) == _CHILD_FAILED:
            raise RuntimeError("the solver's child process failed before it could answer")
        how = f"signal {os.WTERMSIG(status)}" if os.WIFSIGNALED(status) else f"status {os.WEXITSTATUS(status)}"
        raise UserError(
            f"the solver's process ended with {how}{said}, most likely at the memory limit of"
            f" {limits.max_memory_gb:g} GB",
            where=where,
            hint=memory_hint,
        )
    kind = message[0]
    if kind == "ok":
        return message[1]
    if kind == "memory":
        raise UserError(
            f"solving was stopped: it needed more than {limits.max_memory_gb:g} GB of memory",
            where=where,
            hint=memory_hint,
        )
    if kind == "user":
        raise UserError(message[1], where=message[2], hint=message[3])
    if kind == "violation":
        raise UserError(
            f"the rules file made the solver try to {message[1]}; refused",
            where=where,
            hint="for a rules file you trust: --allow-unsafe-rules, or allow_unsafe=True",
        )
    raise RuntimeError(f"the solver's child process failed:\n{message[1]}")
