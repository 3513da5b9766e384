"""Worker processes that depend on nothing their caller installed.

:func:`run_jobs` is the project's one way to run jobs in several processes (the synthetic
generator's scenes). ``multiprocessing.Pool`` forked from a training run hung forever:
the forked workers inherited the run's SIGTERM handler, so ``Pool.terminate()`` (which
sends SIGTERM) made a worker raise inside its queue lock, and the next worker and the
pool's ``join`` waited on that lock for ever; a worker that dies mid-job makes a Pool
wait for its result for ever too. Here:

- workers are fresh interpreters (``spawn``), never forks of the caller, so they inherit
  none of its signal handlers, threads, locks or open files (an ``fcntl`` lock on the
  dataset cache included). Not ``forkserver``: its workers are the server's children and
  keep it alive, so they could not die with the caller;
- each worker restores SIGTERM's default action, ignores SIGINT (the caller handles
  Ctrl-C and stops the workers) and, on Linux, is killed when the caller dies (a killed
  run's workers would otherwise finish their job, writing into a folder that is no longer
  anyone's);
- every worker runs one job at a time through its own pipe, so a worker that dies is
  seen at once (its process sentinel) and reported with the job it was running;
- workers stop by end-of-file on success, and are terminated, then killed, when the
  caller fails or is interrupted: nothing waits on a lock a dead process holds.

``concurrent.futures.ProcessPoolExecutor`` gets the first two right (a spawn context and
an initializer) and notices a dead worker, but its ``BrokenProcessPool`` does not say
which job died, and on Python 3.11 it cannot stop busy workers (``shutdown`` waits for
the running jobs: a test video's scene takes minutes) without its private ``_processes``.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing as mp
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any, TypeVar

__all__ = ["START_METHOD", "WorkerDied", "run_jobs"]

log = logging.getLogger(__name__)

J = TypeVar("J")
R = TypeVar("R")

#: How workers are started: a fresh interpreter, never a fork of the caller.
START_METHOD = "spawn"
_JOIN_S = 5.0  # seconds a stopping worker gets before it is killed
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


class WorkerDied(RuntimeError):
    """A worker process ended without returning the job it was given."""


class RemoteTraceback(Exception):
    """The traceback of a job that raised in a worker (the ``__cause__`` of its error)."""

    def __str__(self) -> str:
        return "\n" + str(self.args[0])


def _init_worker(parent_pid: int) -> None:
    """Default signal dispositions in a worker; on Linux, SIGKILL when the parent dies."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform == "linux":  # fires when the starting thread ends (run_jobs' caller waits)
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent_pid:  # it died before prctl took effect
            os._exit(1)


def _serve(fn: Callable[[Any], Any], conn: Connection, parent_pid: int) -> None:
    """Worker loop: receive ``(index, job)``, send ``(index, ok, result or error, tb)``.

    Returns on end-of-file (the parent closed its end or died).
    """
    _init_worker(parent_pid)
    while True:
        try:
            index, job = conn.recv()
        except EOFError:
            return
        try:
            msg = (index, True, fn(job), "")
        except Exception as err:  # noqa: BLE001 - sent to the parent, raised there
            msg = (index, False, err, traceback.format_exc())
        try:
            conn.send(msg)
        except Exception as err:  # noqa: BLE001 - an unpicklable result or error
            why = f"could not send the outcome of job {index} to the parent: {err!r}"
            conn.send((index, False, RuntimeError(why), traceback.format_exc()))


@dataclass
class _Worker:
    proc: Any  # multiprocessing Process of START_METHOD's context
    conn: Connection
    job: int | None = None  # index of the job it is running


def _death(w: _Worker) -> str:
    """How a worker ended: its exit code or the signal that killed it."""
    w.proc.join(1.0)
    code = w.proc.exitcode
    if code is None:
        return "closed its pipe"
    if code < 0:
        name = signal.Signals(-code).name
        hint = " (by hand, or by the kernel's out-of-memory killer)" if name == "SIGKILL" else ""
        return f"killed by {name}{hint}"
    return f"exit code {code}"


def _stop(workers: list[_Worker], graceful: bool) -> None:
    """Ends every worker: end-of-file (graceful) or SIGTERM, then SIGKILL after _JOIN_S."""
    for w in workers:
        w.conn.close()
        if not graceful and w.proc.is_alive():
            w.proc.terminate()
    deadline = time.monotonic() + _JOIN_S
    for w in workers:
        w.proc.join(max(0.0, deadline - time.monotonic()))
        if w.proc.is_alive():
            log.warning("worker %d did not stop in %.0f s: killed", w.proc.pid, _JOIN_S)
            w.proc.kill()
            w.proc.join()
        w.proc.close()


def run_jobs(
    fn: Callable[[J], R],
    jobs: Sequence[J],
    workers: int,
    on_result: Callable[[R], None] | None = None,
    describe: Callable[[J], str] = repr,
) -> list[R]:
    """Runs ``fn(job)`` for every job in ``workers`` worker processes.

    Jobs are handed out in order, one at a time per worker (put the longest first).

    Args:
        fn: A module-level function (workers import it by name). As with any
            ``spawn`` pool, the main script must guard its entry with
            ``if __name__ == "__main__":`` (workers import it).
        jobs: Picklable job arguments.
        workers: Number of processes (>= 1; at most ``len(jobs)`` are started).
        on_result: Called in the caller's process with each result as it arrives.
        describe: Names a job in error messages.

    Returns:
        The results in job order.

    Raises:
        WorkerDied: a worker process ended (killed, ``os._exit``, out of memory) before
            returning its job; names the job, the exit code or signal and the progress.
        Exception: the first job that raised, re-raised with the worker's traceback as
            its ``__cause__``. The other workers are stopped in every case.
    """
    if workers < 1:
        raise ValueError(f"run_jobs needs workers >= 1, but got {workers=}.")
    results: dict[int, R] = {}
    todo = iter(range(len(jobs)))
    ctx = mp.get_context(START_METHOD)
    pool: list[_Worker] = []
    graceful = False
    try:
        for _ in range(min(workers, len(jobs))):
            parent_end, child_end = ctx.Pipe()
            proc = ctx.Process(target=_serve, args=(fn, child_end, os.getpid()), daemon=True)
            proc.start()
            child_end.close()
            pool.append(_Worker(proc, parent_end))
        for w in pool:
            _give(w, todo, jobs)
        while len(results) < len(jobs):
            _collect(fn, jobs, pool, todo, results, on_result, describe)
        graceful = True
        return [results[i] for i in range(len(jobs))]
    finally:
        _stop(pool, graceful)


def _give(w: _Worker, todo: Iterator[int], jobs: Sequence[Any]) -> None:
    """Sends the next job to an idle worker, if any is left."""
    w.job = next(todo, None)
    if w.job is not None:
        with contextlib.suppress(OSError):  # it died: its sentinel reports it, with this job
            w.conn.send((w.job, jobs[w.job]))


def _collect(
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    pool: list[_Worker],
    todo: Iterator[int],
    results: dict[int, Any],
    on_result: Callable[[Any], None] | None,
    describe: Callable[[Any], str],
) -> None:
    """Waits for one or more results (or a death) and hands out the next jobs."""
    by_conn = {w.conn: w for w in pool}
    by_sentinel = {w.proc.sentinel: w for w in pool}
    ready = wait([*by_conn, *by_sentinel])
    # Results first: a worker that sent its result and then died still delivered it.
    for w in [by_conn[r] for r in ready if r in by_conn]:
        try:
            index, ok, value, tb = w.conn.recv()
        except (EOFError, OSError):
            _died(fn, jobs, w, results, describe)
        if not ok:
            where = f"{_name(fn)} on job {describe(jobs[index])} in a worker"
            raise value from RemoteTraceback(f"{where}:\n{tb}")
        results[index] = value
        if on_result is not None:
            on_result(value)
        _give(w, todo, jobs)
    for w in [by_sentinel[r] for r in ready if r in by_sentinel]:
        if not w.conn.poll():
            _died(fn, jobs, w, results, describe)


def _name(fn: Callable[..., Any]) -> str:
    return f"{fn.__module__}.{fn.__qualname__}"


def _died(
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    w: _Worker,
    results: dict[int, Any],
    describe: Callable[[Any], str],
) -> None:
    """Raises WorkerDied for ``w``, naming the job it was running."""
    running = "no job (idle)" if w.job is None else f"job {describe(jobs[w.job])}"
    raise WorkerDied(
        f"{_name(fn)}: worker process {w.proc.pid} {_death(w)} while "
        f"running {running}; {len(results)} of {len(jobs)} jobs had finished. The other "
        "workers were stopped."
    )
