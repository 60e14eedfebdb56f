"""Where episodes run: local worker processes, or a Dask distributed cluster.

An executor takes the episodes to run and yields ``(index, row)`` pairs as episodes
finish, in completion order. Whatever happens to an episode (it raises, it runs past its
timeout, its worker process dies) it comes back as a row, with ``status = failed`` and
the reason in ``error``; the campaign goes on.

libsumo allows one simulation per process, so every worker process runs its episodes
one after another. Local workers import ego_sim and nothing of the caller's: forking the
caller is unsafe (it may run threads, or hold a SUMO simulation or a GL context, besides
ProbLog and pandas that a worker does not need), and multiprocessing's ``spawn`` and
``forkserver`` import the caller's main script again in each worker, where a script that
calls ``run_campaign`` without an ``if __name__ == "__main__":`` guard starts its campaign
anew and the worker dies.

So the executor starts a fork server (:func:`fork_server`), a fresh interpreter (``python -c``,
the caller's ``sys.path``, :func:`worker_env`) that imports once what every episode needs
(ego_sim.episode, ego_sim.traffic.sim, ego_sim.world.world: libsumo, MuJoCo without its GL
backend, numpy) and then forks one worker per request. Forking it is safe: it has
started no thread (it checks ``/proc/self/task`` before each fork and refuses otherwise), no
SUMO simulation and no GL context; each worker opens its own after the fork. A worker is the
server's child: the server reaps it and reports its exit status to the parent, which signals
it through a pidfd. Without the server (not Linux, the server could not start, refused or
died) each worker is a fresh interpreter of its own, importing everything itself, as the
episode child of a Dask worker always is.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import multiprocessing.connection
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from ego_sim.campaign import worker
from ego_sim.campaign.worker import Row, failed_row, run_one
from ego_sim.errors import UserError
from ego_sim.spec import EpisodeSpec

_log = logging.getLogger(__name__)


class Executor(Protocol):
    """Runs episodes and yields ``(index into episodes, row)`` as each one finishes.

    ``workers``: how many episodes it runs at once (for a Dask cluster: its worker count once connected).
    """

    @property
    def name(self) -> str: ...

    @property
    def workers(self) -> int: ...

    def run(self, episodes: Sequence[EpisodeSpec]) -> Iterator[tuple[int, Row]]: ...


# ----------------------------------------------------------------------------- local processes


# A campaign gets its parallelism from processes, one per core. Left alone, each worker's
# native libraries would start a thread per core as well (OpenMP in scikit-learn's K-means,
# OpenBLAS, OpenCV's parallel_for, which reads OPENCV_FOR_THREADS_NUM, and Mesa's llvmpipe
# rasteriser behind MuJoCo's EGL rendering, which reads LP_NUM_THREADS), and the workers would
# fight over the cores. A variable the user has set wins.
SINGLE_THREADED_ENV: dict[str, str] = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "LP_NUM_THREADS": "1",
    "OPENCV_FOR_THREADS_NUM": "1",
}


def worker_env() -> dict[str, str]:
    """The thread-count variables a worker process starts with (the user's own values kept)."""
    return {k: os.environ.get(k, v) for k, v in SINGLE_THREADED_ENV.items()}


# A worker's whole main program: the parent's import path, then serve episodes on the socket
# whose descriptor is argv[1]. POSIX only (the socket is inherited through pass_fds).
_WORKER_CODE = (
    "import sys; sys.path[:] = sys.argv[2:]; from ego_sim.campaign.executors import serve; serve(int(sys.argv[1]))"
)

# The fork server's whole main program: the parent's import path, then fork workers on the
# requests of the control socket whose descriptor is argv[1]. Its cyclic garbage collector is off
# from the start: it ran 136 times while the server imported (11 of them on older generations, one
# full), 66 M of the imports' 2,222 M instructions by valgrind's count. fork_server freezes what it
# imported and each worker turns the collector back on: the recipe of the gc module's documentation
# for a fork without exec (the workers' collections never walk the server's objects, nor write to
# the pages they share with it).
_SERVER_CODE = (
    "import gc, sys; gc.disable(); sys.path[:] = sys.argv[2:]; "
    "from ego_sim.campaign.executors import fork_server; fork_server(int(sys.argv[1]))"
)

_SCRATCH_PREFIX = "ego_sim_worker_"

# Linux >= 5.3 (Python's os.pidfd_open): a pidfd names one process for good, so the parent's
# SIGKILL through it cannot reach a process that was given the same pid after the worker was reaped.
_FORKING = hasattr(os, "pidfd_open")

_FORK_WAIT_S = 60.0
"""How long the parent waits for the fork server to fork a worker it asked for (the server's
imports come first) before it gives up on the server and starts workers as fresh interpreters [s]."""


class _Process(Protocol):
    """What the executor uses of a worker process: these names of :class:`subprocess.Popen`'s."""

    @property
    def pid(self) -> int | None: ...

    @property
    def returncode(self) -> int | None: ...

    def poll(self) -> int | None: ...

    def kill(self) -> None: ...

    def wait(self, timeout: float | None = None) -> int | None: ...


def _scratch_and_sockets() -> tuple[Path, socket.socket, socket.socket]:
    """A worker's scratch directory (see :func:`_start_worker`), the parent's and the worker's end of its socket."""
    scratch = Path(tempfile.mkdtemp(prefix=_SCRATCH_PREFIX))
    ours, theirs = socket.socketpair()
    return scratch, ours, theirs


def _start_worker(env: dict[str, str]) -> _Slot:
    """A worker process started as a fresh interpreter, the parent's end of its connection and its scratch directory.

    The worker's temporary files (SUMO's SSM output of each episode) go to a directory of the
    parent's (``TMPDIR``), removed when the worker is stopped: a worker killed mid-episode (its
    timeout, a crash, Ctrl-C) cannot clean up after itself.
    """
    scratch, ours, theirs = _scratch_and_sockets()
    try:
        process = subprocess.Popen(
            [sys.executable, "-c", _WORKER_CODE, str(theirs.fileno()), *sys.path],
            pass_fds=(theirs.fileno(),),
            stdin=subprocess.DEVNULL,
            env={**env, "TMPDIR": str(scratch)},
        )
    except BaseException:
        ours.close()
        shutil.rmtree(scratch, ignore_errors=True)
        raise
    finally:
        theirs.close()
    return _Slot(process=process, conn=multiprocessing.connection.Connection(ours.detach()), scratch=scratch)


def _fork_worker(server: _ForkServer) -> _Slot | None:
    """A worker the fork server is asked for, as :func:`_start_worker`'s; None if the server has ended."""
    scratch, ours, theirs = _scratch_and_sockets()
    try:
        process = server.fork(theirs, scratch)
    finally:
        theirs.close()  # the server holds it now: once the worker is gone, the parent's end reads EOF
    if process is None:
        ours.close()
        shutil.rmtree(scratch, ignore_errors=True)
        return None
    return _Slot(process=process, conn=multiprocessing.connection.Connection(ours.detach()), scratch=scratch)


class _ForkServer:
    """The parent's end of the fork server (:func:`fork_server`), a fresh interpreter started as a worker is.

    The server's reports come over the control socket, read when a :class:`_Forked` needs one.
    Once the server has ended (it could not start, refused to fork, died or was closed), :meth:`fork`
    returns None and the workers it had not forked yet never start.
    """

    def __init__(self, env: dict[str, str]) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)  # one message, one report
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-c", _SERVER_CODE, str(theirs.fileno()), *sys.path],
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL,
                env=env,
            )
        except BaseException:
            ours.close()
            raise
        finally:
            theirs.close()
        self.env = env
        self.alive = True
        self._control = ours
        self._unforked: deque[_Forked] = deque()  # asked for, in the order asked: the server forks in that order
        self._forked: dict[int, _Forked] = {}  # by pid, until the server reports its exit

    def fork(self, theirs: socket.socket, scratch: Path) -> _Forked | None:
        """Ask for a worker serving ``theirs``, ``scratch`` its ``TMPDIR``; forked once the server has imported."""
        if not self.alive:
            return None
        try:
            socket.send_fds(self._control, [os.fsencode(scratch)], [theirs.fileno()])
        except OSError:
            self._end("ended")
            return None
        process = _Forked(self)
        self._unforked.append(process)
        return process

    def take_report(self, timeout_s: float) -> None:
        """Take the server's next report, waiting up to ``timeout_s`` for it [s]."""
        if not self.alive or not select.select([self._control], [], [], max(timeout_s, 0.0))[0]:
            return
        try:
            data, fds, _, _ = socket.recv_fds(self._control, 256, 1)
        except OSError:
            data, fds = b"", []
        kind, _, rest = data.decode().partition(" ")
        if kind == "started":
            process = self._unforked.popleft()
            process.started(int(rest), fds[0])
            self._forked[int(rest)] = process
        elif kind == "exited":
            pid, status = (int(x) for x in rest.split())
            self._forked.pop(pid).exited(os.waitstatus_to_exitcode(status))
        else:  # the end of the connection: the server has exited
            self._end(f"refused to fork: {rest}" if kind == "refused" else "ended")

    def close(self) -> None:
        """End the server (at the end of its control connection it exits); its workers are stopped first."""
        if self.alive:
            self._end("")

    def _end(self, reason: str) -> None:
        self.alive = False
        self._control.close()
        _join(self.process, timeout_s=5)
        if self.process.poll() is None:
            self.process.kill()
            _join(self.process, timeout_s=5)
        if reason:
            what = _exit_text(self.process.returncode)
            _log.info("the fork server %s (%s); local workers start as fresh interpreters", reason, what)
        while self._unforked:
            self._unforked.popleft().never_started()


class _Forked:
    """A worker the fork server forked (or is to fork), with the names of :class:`subprocess.Popen`'s that
    the executor uses.

    The worker is the server's child: the server reaps it and reports its exit status. A worker
    whose server died before it is an orphan, whose end is seen through its pidfd and whose exit
    status is lost (``returncode`` stays None).
    """

    def __init__(self, server: _ForkServer) -> None:
        self._server = server
        self._asked_s = time.monotonic()
        self._pid: int | None = None
        self._pidfd: int | None = None
        self._ended = False
        self.returncode: int | None = None

    @property
    def pid(self) -> int | None:
        """The worker's pid, once the server has forked it (waits for that); None if it never will."""
        while self._pid is None and not self._ended:
            left_s = self._asked_s + _FORK_WAIT_S - time.monotonic()
            if left_s <= 0:
                self._server._end(f"forked no worker in {_FORK_WAIT_S:g} s")
            self._server.take_report(left_s)
        return self._pid

    def started(self, pid: int, pidfd: int) -> None:
        self._pid, self._pidfd = pid, pidfd

    def never_started(self) -> None:
        self._ended = True

    def exited(self, returncode: int | None) -> None:
        self.returncode = returncode
        self._ended = True
        if self._pidfd is not None:
            os.close(self._pidfd)
            self._pidfd = None

    def poll(self) -> int | None:
        self.wait_s(0.0)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int | None:
        if not self.wait_s(timeout):
            raise subprocess.TimeoutExpired(_SERVER_CODE, timeout or 0.0)
        return self.returncode

    def wait_s(self, timeout_s: float | None) -> bool:
        """Whether the worker has ended, waiting up to ``timeout_s`` for it (None: as long as it takes) [s]."""
        deadline_s = None if timeout_s is None else time.monotonic() + timeout_s
        if self.pid is None:
            return True
        while not self._ended:
            left_s = 5.0 if deadline_s is None else deadline_s - time.monotonic()
            if self._server.alive:
                self._server.take_report(left_s)
            elif self._pidfd is None or select.select([self._pidfd], [], [], max(left_s, 0.0))[0]:
                self.exited(None)  # an orphan: its exit status went to whoever reaped it
            if deadline_s is not None and time.monotonic() >= deadline_s:
                break
        return self._ended

    def kill(self) -> None:
        if self.pid is not None and self._pidfd is not None:
            with contextlib.suppress(ProcessLookupError):  # it has ended and been reaped
                signal.pidfd_send_signal(self._pidfd, signal.SIGKILL)


def fork_server(fd: int) -> None:
    """The fork server's main: import what an episode needs, then fork a worker per request on ``fd``.

    A request is a worker's scratch directory with the worker's socket attached. Reports:
    ``started PID`` with a pidfd of the new worker attached, ``exited PID STATUS`` (``os.waitpid``'s)
    once the server has reaped it, and ``refused WHY`` before the server exits. The server exits at the
    end of its control connection, as a worker does at the end of its own.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole process group; the parent decides
    os.set_inheritable(fd, False)
    control = socket.socket(fileno=fd)
    _preimport()
    gc.freeze()  # everything imported: never collected, in the server nor in a worker
    with contextlib.suppress(OSError):  # the parent went away
        _fork_on_request(control)
    # Skip the interpreter's teardown of libsumo, MuJoCo and numpy, as a worker does.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _fork_on_request(control: socket.socket) -> None:
    children: dict[int, int] = {}  # pidfd -> pid of each worker not yet reaped
    while True:
        ready = select.select([control.fileno(), *children], [], [])[0]
        for pidfd in ready:
            if pidfd != control.fileno():
                pid = children.pop(pidfd)
                os.close(pidfd)
                _, status = os.waitpid(pid, 0)
                control.send(f"exited {pid} {status}".encode())
        if control.fileno() not in ready:
            continue
        data, fds, _, _ = socket.recv_fds(control, 4096, 1)
        if not data:
            return
        # fork() copies only the calling thread: a thread of a library that would hold a lock at that
        # moment leaves the lock taken in the child for good. The server starts none; a native library
        # left to start its own (a user's OPENBLAS_NUM_THREADS=4 wins over worker_env) is refused.
        threads = len(os.listdir("/proc/self/task"))
        if threads > 1 or threading.active_count() > 1:
            control.send(f"refused {threads} threads in the fork server".encode())
            return
        pid = os.fork()
        if pid == 0:
            _forked_worker(control, children, fds[0], os.fsdecode(data))
        os.close(fds[0])
        pidfd = os.pidfd_open(pid)  # before the server can reap it: the pidfd is the worker's
        children[pidfd] = pid
        socket.send_fds(control, [f"started {pid}".encode()], [pidfd])


def _forked_worker(control: socket.socket, children: dict[int, int], fd: int, scratch: str) -> None:
    """A forked worker's main: what a fresh worker's environment holds, then :func:`serve` on ``fd``; never returns."""
    try:
        gc.enable()  # the server runs without it (_SERVER_CODE)
        control.close()
        for pidfd in children:
            os.close(pidfd)
        os.environ["TMPDIR"] = scratch
        tempfile.tempdir = None  # tempfile keeps the directory it found first: look again, in TMPDIR
        serve(fd)
    except BaseException:
        traceback.print_exc()
    finally:
        os._exit(1)  # serve() ends in os._exit(0); the server's own loop must not run on in a worker


def _preimport() -> None:
    """Import what every episode needs, and let SUMO's warnings follow the campaign's ``-v``."""
    from ego_sim.cli import sumo_warnings_follow

    sumo_warnings_follow()
    # ``import mujoco`` loads the GL backend MUJOCO_GL names (PyOpenGL, EGL: 60 modules, 10-30 ms) for mujoco.Renderer,
    # which a worker never uses: its camera makes a context of its own, of the backend MUJOCO_GL names then.
    gl = os.environ.get("MUJOCO_GL")
    os.environ["MUJOCO_GL"] = "disable"
    try:
        import mujoco  # noqa: F401
    except Exception:  # ego_sim.world says why, in each episode's row
        pass
    finally:
        if gl is None:
            del os.environ["MUJOCO_GL"]
        else:
            os.environ["MUJOCO_GL"] = gl
    try:
        import ego_sim.episode
        import ego_sim.traffic.sim
        import ego_sim.world.world  # noqa: F401
    except Exception:  # a broken install: each episode's row says why (run_one), not a worker's death
        pass


def serve(fd: int) -> None:
    """A worker process's main: serve episodes on the connected socket ``fd`` (see :func:`_worker_main`)."""
    os.set_inheritable(fd, False)  # a process the episode starts (netconvert) must not hold the socket open
    # What every episode needs, imported while the parent is still solving or handing out the first episode
    # (in a forked worker: imported by the fork server already).
    _preimport()
    try:
        _worker_main(multiprocessing.connection.Connection(fd))
    finally:
        # The parent removes the worker's scratch directory when it stops it; a parent killed outright cannot.
        scratch = Path(os.environ.get("TMPDIR", ""))
        if scratch.name.startswith(_SCRATCH_PREFIX):
            shutil.rmtree(scratch, ignore_errors=True)
    # Its episodes are closed and its files gone: skip the interpreter's teardown of libsumo, MuJoCo and
    # numpy (about 0.1 s, which the parent waits for before it writes the report).
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


_SOLVED = "solved"
"""Tags the message that hands a worker the campaign's solved rulebooks (before its first episode)."""


def _worker_main(conn: multiprocessing.connection.Connection) -> None:
    """A worker process: receive ``(index, spec)``, send back ``(index, row)``, until told to stop."""
    # Ctrl-C reaches the whole process group; the parent decides what stops, not each worker.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        while True:
            try:
                message = conn.recv()
            except (EOFError, OSError):  # the parent went away
                return
            if message is None:
                return
            if message[0] == _SOLVED:
                worker.adopt_rulebooks(message[1])
                continue
            index, spec = message
            row = run_one(spec)
            try:
                conn.send((index, row))
            except (BrokenPipeError, OSError):
                return
    finally:
        worker.close()


@dataclass(slots=True)
class _Slot:
    process: _Process
    conn: multiprocessing.connection.Connection
    scratch: Path
    task: tuple[int, EpisodeSpec] | None = None
    started_s: float = 0.0
    done: int = 0
    told_to_stop: bool = False


@dataclass(slots=True)
class LocalExecutor:
    """A pool of ``workers`` processes, each running one episode at a time.

    Args:
        workers: number of worker processes.
        episode_timeout_s: an episode still running after this wall time is killed and
            recorded as failed [s].
        max_episodes_per_worker: replace a worker after this many episodes (0 = never); bounds
            whatever a long-lived process accumulates.
    """

    workers: int
    episode_timeout_s: float = 900.0
    max_episodes_per_worker: int = 0
    name: str = "local"
    _early: list[_Slot] = field(default_factory=list, repr=False)
    _started: list[_Process] = field(default_factory=list, repr=False)
    _server: _ForkServer | None = field(default=None, repr=False)

    @property
    def worker_pids(self) -> list[int]:
        """The pids of the worker processes started so far (waits for the fork server to fork those asked for)."""
        return [pid for pid in (process.pid for process in self._started) if pid is not None]

    def start_workers(self, episodes: int) -> None:
        """Start the workers for ``episodes`` episodes now, before :meth:`run`: their start-up (the fork
        server's imports, about 0.4 s) overlaps with what the caller does meanwhile (a campaign's up-front
        solve). :meth:`run` takes them; :meth:`stop_workers` stops those it did not take."""
        env = {**os.environ, **worker_env()}
        while len(self._early) < min(self.workers, episodes):
            self._early.append(self._start(env))

    def stop_workers(self) -> None:
        """Stop the workers :meth:`start_workers` started that no :meth:`run` took, then the fork server."""
        _stop_all(self._early)
        self._early.clear()
        if self._server is not None:
            self._server.close()
            self._server = None

    def _start(self, env: dict[str, str]) -> _Slot:
        """A new worker: forked by the fork server (started with the first worker), else a fresh interpreter."""
        if _FORKING and self._server is None:
            self._server = _ForkServer(env)
        slot = None
        if self._server is not None and self._server.env == env:  # the environment the server imported in
            slot = _fork_worker(self._server)
        if slot is None:
            slot = _start_worker(env)
        self._started.append(slot.process)
        return slot

    def run(self, episodes: Sequence[EpisodeSpec]) -> Iterator[tuple[int, Row]]:
        if not episodes:
            return
        # Before the episode imports numpy, scikit-learn or MuJoCo, which read these once.
        env = {**os.environ, **worker_env()}
        pending: deque[tuple[int, EpisodeSpec]] = deque(enumerate(episodes))
        slots: list[_Slot] = []

        solved = worker.solved_rulebooks()  # what the campaign solved up front: the workers need not again

        def start() -> _Slot:
            slot = self._early.pop(0) if self._early else self._start(env)
            if slot.process.pid is None:  # the fork server ended before it forked this one
                _stop(slot)
                slot = self._start(env)
            if solved:
                with contextlib.suppress(BrokenPipeError, OSError):  # a dead worker is seen when it gets a task
                    slot.conn.send((_SOLVED, solved))
            return slot

        def assign(slot: _Slot) -> None:
            if pending:
                slot.task = pending.popleft()
                slot.started_s = time.monotonic()
                # A worker that died since its last result keeps the task; its connection reports it.
                with contextlib.suppress(BrokenPipeError, OSError):
                    slot.conn.send(slot.task)
            else:  # nothing left for it: it exits while the others finish their episodes
                _tell_to_stop(slot)

        def retire(slot: _Slot, *, kill: bool) -> None:
            slots.remove(slot)
            if kill and slot.process.poll() is None:
                slot.process.kill()
            _stop(slot)

        try:
            for _ in range(min(self.workers, len(episodes))):
                slot = start()
                slots.append(slot)
                assign(slot)
            while any(s.task is not None for s in slots):
                busy = [s for s in slots if s.task is not None]
                # A worker that exits closes its end of the socket: its connection turns ready, at EOF.
                waitables: list[Any] = [s.conn for s in busy]
                ready = set(multiprocessing.connection.wait(waitables, timeout=_poll_s(busy, self.episode_timeout_s)))
                now = time.monotonic()
                for slot in busy:
                    if slot.task is None:
                        continue
                    index, spec = slot.task
                    row: Row | None = None
                    replace = kill = False
                    if slot.conn in ready:
                        try:
                            if slot.conn.poll():
                                _, row = slot.conn.recv()
                        except (EOFError, OSError):
                            row = None
                        if row is None:
                            _join(slot.process, timeout_s=5)
                            row = _died_row(spec, slot.process, now - slot.started_s)
                            replace = kill = True
                    elif now - slot.started_s > self.episode_timeout_s:
                        row = _timed_out_row(spec, self.episode_timeout_s, now - slot.started_s)
                        replace = kill = True
                    if row is None:
                        continue
                    slot.task = None
                    slot.done += 1
                    if self.max_episodes_per_worker and slot.done >= self.max_episodes_per_worker:
                        replace = True
                    if replace:
                        retire(slot, kill=kill)
                        if pending:
                            slot = start()
                            slots.append(slot)
                    # The next episode is handed out before the row is yielded (and written), so
                    # a worker that dies after the row is on disk dies holding its next episode.
                    assign(slot)
                    yield index, row
        finally:
            _stop_all(slots)
            self.stop_workers()  # those it started early for more episodes than it got


def _died_row(spec: EpisodeSpec, process: _Process, wall_time_s: float) -> Row:
    return failed_row(spec, f"worker process died ({_exit_text(process.returncode)})", wall_time_s)


TIMED_OUT = "timed out"
"""How the ``error`` of an episode that ran past its timeout begins."""


def _timed_out_row(spec: EpisodeSpec, timeout_s: float, wall_time_s: float) -> Row:
    return failed_row(spec, f"{TIMED_OUT} after {timeout_s:g} s wall time", wall_time_s)


def _poll_s(busy: list[_Slot], timeout_s: float) -> float:
    oldest = min(s.started_s for s in busy)
    return max(0.05, min(5.0, oldest + timeout_s - time.monotonic() + 0.01))


def _join(process: _Process, timeout_s: float) -> None:
    """Wait up to ``timeout_s`` for ``process`` to exit (and reap it) [s]."""
    if _FORKING and isinstance(process, subprocess.Popen) and process.returncode is None:
        # Popen.wait(timeout) polls, sleeping 0.5 ms, 1, 2, ... up to 50 ms in between: an exit 1 ms in is
        # seen 15.5 ms in (the fork server's, at the end of every campaign). A pidfd turns readable at the exit.
        # Not yet reaped (returncode None), the pid is still the process's, a zombie at worst.
        with contextlib.suppress(OSError):
            pidfd = os.pidfd_open(process.pid)
            try:
                select.select([pidfd], [], [], timeout_s)
            finally:
                os.close(pidfd)
        process.poll()
        return
    with contextlib.suppress(subprocess.TimeoutExpired):
        process.wait(timeout=timeout_s)


def _tell_to_stop(slot: _Slot) -> None:
    """Ask an idle worker to exit once (it finishes nothing: it has no episode)."""
    if slot.task is None and not slot.told_to_stop and slot.process.poll() is None:
        with contextlib.suppress(BrokenPipeError, OSError):
            slot.conn.send(None)
        slot.told_to_stop = True


def _stop_all(slots: Sequence[_Slot]) -> None:
    """Stop every worker of ``slots``: all told first, so that they exit at once, then each waited for."""
    for slot in slots:
        _tell_to_stop(slot)
    for slot in list(slots):
        _stop(slot)


def _stop(slot: _Slot) -> None:
    process = slot.process
    if process.poll() is None:
        if slot.task is None:
            _tell_to_stop(slot)
            _join(process, timeout_s=2)
        if process.poll() is None:
            process.kill()
        _join(process, timeout_s=5)
    slot.conn.close()
    shutil.rmtree(slot.scratch, ignore_errors=True)


def _exit_text(code: int | None) -> str:
    if code is None:
        return "exit status unknown"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


# ----------------------------------------------------------------------------- dask


# A Dask worker runs each episode in a child process of its own, the same fresh interpreter a
# local worker is (started with worker_env(), whatever environment `dask worker` was started
# in), and kills it when the episode runs past the campaign's timeout: the same results, the
# same timeouts and the same failure records as the local executor. The child is kept for the
# next episode the Dask worker gets, so the policy is solved once per child, as locally.
_CHILD: list[_Slot] = []
_CHILD_LOCK = threading.Lock()


def run_in_child(spec: EpisodeSpec, timeout_s: float) -> Row:
    """Run one episode in this process's episode child (started when needed); kill it after ``timeout_s`` [s]."""
    with _CHILD_LOCK:
        if _CHILD and _CHILD[0].process.poll() is not None:
            _stop(_CHILD.pop())
        if not _CHILD:
            _CHILD.append(_start_worker({**os.environ, **worker_env()}))
        slot = _CHILD[0]
        started_s = time.monotonic()
        with contextlib.suppress(BrokenPipeError, OSError):  # a dead child is seen by poll below
            slot.conn.send((0, spec))
        row: Row | None = None
        if slot.conn.poll(timeout_s):  # a row, or the end of the connection: the child died
            with contextlib.suppress(EOFError, OSError):
                _, row = slot.conn.recv()
            if row is None:
                _join(slot.process, timeout_s=5)
                row = _died_row(spec, slot.process, time.monotonic() - started_s)
                _stop(_CHILD.pop())
        else:
            row = _timed_out_row(spec, timeout_s, time.monotonic() - started_s)
            slot.process.kill()
            _stop(_CHILD.pop())
        return row


@dataclass(slots=True)
class DaskExecutor:
    """Runs episodes on a Dask distributed cluster.

    Args:
        scheduler: the scheduler's address (``tcp://host:8786``); None starts a
            ``distributed.LocalCluster`` with ``workers`` single-threaded process workers.
        workers: process workers of the local cluster; with a scheduler, the cluster's worker
            count once connected.
        episode_timeout_s: an episode still running after this wall time is killed and
            recorded as failed [s], as by :class:`LocalExecutor`.
        connect_timeout_s: how long to wait for the scheduler and its first worker [s].

    Start remote workers with ``--nthreads 1`` (one simulation per process); a worker
    with more threads still runs one episode at a time, so its other threads idle.
    """

    scheduler: str | None
    workers: int
    episode_timeout_s: float = 900.0
    connect_timeout_s: float = 15.0
    name: str = "dask"

    def run(self, episodes: Sequence[EpisodeSpec]) -> Iterator[tuple[int, Row]]:
        if not episodes:
            return
        distributed = _import_distributed()
        cluster = None
        try:
            if self.scheduler is None:
                cluster = distributed.LocalCluster(
                    n_workers=self.workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=40,  # logging.ERROR
                    env=worker_env(),
                )
                client = distributed.Client(cluster, timeout=self.connect_timeout_s)
            else:
                hint = "start one with 'dask scheduler' and workers with 'dask worker ADDRESS --nthreads 1'"
                where = f"--scheduler {self.scheduler}"
                try:
                    client = distributed.Client(self.scheduler, timeout=self.connect_timeout_s)
                except (OSError, TimeoutError) as exc:
                    raise UserError(f"cannot reach the Dask scheduler: {exc}", where=where, hint=hint) from None
                try:
                    client.wait_for_workers(1, timeout=self.connect_timeout_s)
                except TimeoutError:
                    raise UserError("the Dask scheduler has no workers", where=where, hint=hint) from None
            self.workers = len(client.scheduler_info().get("workers", {})) or self.workers
            yield from _run_on(client, distributed, episodes, self.episode_timeout_s)
        finally:
            if cluster is not None:
                try:
                    client.close()
                finally:
                    cluster.close()
            elif self.scheduler is not None and "client" in locals():
                client.close()


def _run_on(
    client: Any, distributed: Any, episodes: Sequence[EpisodeSpec], timeout_s: float
) -> Iterator[tuple[int, Row]]:
    futures = {}
    for index, spec in enumerate(episodes):
        episode = dict(spec.labels).get("episode_id", str(index))
        future = client.submit(
            run_in_child, spec, timeout_s, key=f"ego-sim-{index}-{episode}-{os.getpid()}-{time.time_ns()}", pure=False
        )
        futures[future] = index
    try:
        for future in distributed.as_completed(list(futures)):
            index = futures[future]
            try:
                row = future.result()
            except Exception as exc:  # KilledWorker when its worker died, too often
                row = failed_row(episodes[index], f"{type(exc).__name__}: {exc}")
            future.release()
            yield index, row
    finally:
        client.cancel(list(futures))


def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise UserError(
            "--executor dask needs the 'dask' and 'distributed' packages",
            hint="pip install 'ego-sim[dask]' (or: pip install dask distributed)",
        ) from None
    return distributed


# ----------------------------------------------------------------------------- registry

ExecutorFactory = Callable[[int, str | None, float], Executor]

EXECUTORS: dict[str, ExecutorFactory] = {}


def register_executor(name: str, factory: ExecutorFactory) -> None:
    """Add an executor under ``name``; a name can be registered once."""
    if name in EXECUTORS:
        raise ValueError(f"executor {name!r} is already registered")
    EXECUTORS[name] = factory


def _local(workers: int, scheduler: str | None, timeout_s: float) -> Executor:
    if scheduler is not None:
        raise UserError("--scheduler only applies to --executor dask", where="--scheduler")
    return LocalExecutor(workers=workers, episode_timeout_s=timeout_s)


def _dask(workers: int, scheduler: str | None, timeout_s: float) -> Executor:
    _import_distributed()
    return DaskExecutor(scheduler=scheduler, workers=workers, episode_timeout_s=timeout_s)


register_executor("local", _local)
register_executor("dask", _dask)


def make_executor(
    name: str, *, workers: int, scheduler: str | None = None, episode_timeout_s: float = 900.0
) -> Executor:
    """The executor called ``name`` (``local`` or ``dask``)."""
    if name not in EXECUTORS:
        raise UserError(f"unknown executor {name!r}", where="--executor", hint=f"use one of: {', '.join(EXECUTORS)}")
    if workers < 1:
        raise UserError(f"must be >= 1, got {workers}", where="--workers")
    return EXECUTORS[name](workers, scheduler, episode_timeout_s)
