"""Where episodes run: local worker processes, or a Dask distributed cluster.

An executor takes the episodes to run and yields ``(index, row)`` pairs as episodes
finish, in completion order. Whatever happens to an episode (it raises, it runs past its
timeout, its worker process dies) it comes back as a row, with ``status = failed`` and
the reason in ``error``; the campaign goes on.

libsumo allows one simulation per process, so every worker process runs its episodes
one after another. Local workers are fresh interpreters (``python -c``) that import
ego_sim and nothing of the caller's: forking a process that has already imported
libsumo or MuJoCo's GL context is unsafe, and multiprocessing's ``spawn`` and
``forkserver`` import the caller's main script again in each worker, where a
script that calls ``run_campaign`` without an ``if __name__ == "__main__":``
guard starts its campaign anew and the worker dies.
"""

from __future__ import annotations

import contextlib
import multiprocessing.connection
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from ego_sim.campaign import worker
from ego_sim.campaign.worker import Row, failed_row, run_one
from ego_sim.errors import UserError
from ego_sim.spec import EpisodeSpec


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


_SCRATCH_PREFIX = "ego_sim_worker_"


def _start_worker(env: dict[str, str]) -> _Slot:
    """A worker process, the parent's end of its connection and the worker's scratch directory.

    The worker's temporary files (SUMO's SSM output of each episode) go to a directory of the
    parent's (``TMPDIR``), removed when the worker is stopped: a worker killed mid-episode (its
    timeout, a crash, Ctrl-C) cannot clean up after itself.
    """
    scratch = Path(tempfile.mkdtemp(prefix=_SCRATCH_PREFIX))
    ours, theirs = socket.socketpair()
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


def serve(fd: int) -> None:
    """A worker process's main: serve episodes on the connected socket ``fd`` (see :func:`_worker_main`)."""
    os.set_inheritable(fd, False)  # a process the episode starts (netconvert) must not hold the socket open
    from ego_sim.cli import sumo_warnings_follow

    sumo_warnings_follow()  # the campaign's -v
    # What every episode needs, imported while the parent is still solving or handing out the first episode.
    try:
        import ego_sim.episode
        import ego_sim.traffic.sim
        import ego_sim.world.world  # noqa: F401
    except Exception:  # a broken install: each episode's row says why (run_one), not a worker's death
        pass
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
    process: subprocess.Popen[bytes]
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
    worker_pids: list[int] = field(default_factory=list)
    _early: list[_Slot] = field(default_factory=list, repr=False)

    def start_workers(self, episodes: int) -> None:
        """Start the workers for ``episodes`` episodes now, before :meth:`run`: their start-up (imports,
        about 0.5 s) overlaps with what the caller does meanwhile (a campaign's up-front solve). :meth:`run`
        takes them; :meth:`stop_workers` stops those it did not take."""
        env = {**os.environ, **worker_env()}
        while len(self._early) < min(self.workers, episodes):
            slot = _start_worker(env)
            self.worker_pids.append(slot.process.pid)
            self._early.append(slot)

    def stop_workers(self) -> None:
        """Stop the workers :meth:`start_workers` started that no :meth:`run` took."""
        _stop_all(self._early)
        self._early.clear()

    def run(self, episodes: Sequence[EpisodeSpec]) -> Iterator[tuple[int, Row]]:
        if not episodes:
            return
        # Before the episode imports numpy, scikit-learn or MuJoCo, which read these once.
        env = {**os.environ, **worker_env()}
        pending: deque[tuple[int, EpisodeSpec]] = deque(enumerate(episodes))
        slots: list[_Slot] = []

        solved = worker.solved_rulebooks()  # what the campaign solved up front: the workers need not again

        def start() -> _Slot:
            if self._early:
                slot = self._early.pop(0)
            else:
                slot = _start_worker(env)
                self.worker_pids.append(slot.process.pid)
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


def _died_row(spec: EpisodeSpec, process: subprocess.Popen[bytes], wall_time_s: float) -> Row:
    return failed_row(spec, f"worker process died ({_exit_text(process.returncode)})", wall_time_s)


TIMED_OUT = "timed out"
"""How the ``error`` of an episode that ran past its timeout begins."""


def _timed_out_row(spec: EpisodeSpec, timeout_s: float, wall_time_s: float) -> Row:
    return failed_row(spec, f"{TIMED_OUT} after {timeout_s:g} s wall time", wall_time_s)


def _poll_s(busy: list[_Slot], timeout_s: float) -> float:
    oldest = min(s.started_s for s in busy)
    return max(0.05, min(5.0, oldest + timeout_s - time.monotonic() + 0.01))


def _join(process: subprocess.Popen[bytes], timeout_s: float) -> None:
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
