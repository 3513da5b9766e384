"""Workers of a sweep: ``n_jobs`` loops of ask -> launch one job -> tell, none left idle.

Hydra's launcher API is synchronous: ``launch(batch)`` returns when the batch's slowest job
has. Launching ``n_jobs`` trials per call leaves a worker idle from the moment its trial ends
(or is pruned) until the batch's last one does. Here each worker is a thread that launches
batches of one trial, so a new trial starts as soon as any worker is free, through the same
launcher (joblib's processes, submitit's jobs). A launcher that runs its job in this process
(Hydra's basic launcher: the job changes the working directory and installs signal
handlers, which only the main thread may) gets one worker, in the main thread.

Busy time is what the launches of this process took; :class:`Utilisation` turns it into
busy / (workers x wall), the figure the study benchmark prints.

Hydra's joblib launcher runs every ``launch`` through joblib's one process-wide loky
executor, which is not safe to use from several threads at once (joblib/joblib#1743,
joblib/loky#458): two workers launching together hung a resumed sweep for good, now and
then (CI, 2026-12-21). :class:`ProcessSlots` gives each worker its own one-process loky
executor instead and runs the joblib launcher's own ``execute_job`` there, so a job sees
exactly what it sees under ``launcher.launch``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from swifttrack.sweeps_api import CONCURRENT_JOBS_ENV

log = logging.getLogger(__name__)

#: Launchers that run the job inside the sweeper process (not thread-safe, main thread only).
IN_PROCESS_LAUNCHERS = frozenset({"BasicLauncher"})


def worker_count(launcher: Any, n_jobs: int) -> int:
    """How many workers a sweep runs: ``n_jobs``, or 1 for an in-process launcher.

    Args:
        launcher: The instantiated Hydra launcher.
        n_jobs: ``hydra.sweeper.n_jobs``, >= 1.
    """
    name = type(launcher).__name__
    if name in IN_PROCESS_LAUNCHERS and n_jobs > 1:
        log.warning(
            "hydra.sweeper.n_jobs=%d but the %s runs jobs in this process one at a time; "
            "use hydra/launcher=joblib (or submitit_*) for trials in parallel.",
            n_jobs,
            name,
        )
        return 1
    return n_jobs


def threads_each(workers: int) -> int:
    """Threads each of ``workers`` jobs on this machine takes: its cores shared evenly."""
    return max(1, (os.cpu_count() or 1) // workers)


#: Launchers whose jobs run as processes on this machine, sharing its cores.
LOCAL_LAUNCHERS = frozenset({"JoblibLauncher", "LocalLauncher"})


def share_cores(launcher: Any, workers: int, environ: dict | None = None) -> None:
    """Tell the jobs of a local launcher (:data:`LOCAL_LAUNCHERS`) that ``workers`` of them
    run at once, through :data:`~swifttrack.sweeps_api.CONCURRENT_JOBS_ENV` (inherited by
    the job processes), so that each takes cores / workers threads; a cluster launcher's
    jobs have machines of their own and are told nothing."""
    environ = os.environ if environ is None else environ
    if type(launcher).__name__ in LOCAL_LAUNCHERS and workers > 1:
        environ[CONCURRENT_JOBS_ENV] = str(workers)
        log.info(
            "%d trials at once on this machine: each takes %d of its %d cores' threads "
            "(unless trainer.num_threads is set).",
            workers, threads_each(workers), os.cpu_count() or 1,
        )  # fmt: skip


class Utilisation:
    """Busy seconds of each worker of this process, and the wall time since it started.

    Args:
        workers: Number of workers, >= 1.
    """

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.busy_s = [0.0] * workers
        self._start = time.monotonic()
        self._end: float | None = None
        self._lock = threading.Lock()

    def add(self, worker: int, seconds: float) -> None:
        """Count ``seconds`` of launched work for ``worker``."""
        with self._lock:
            self.busy_s[worker] += seconds

    def stop(self) -> None:
        """Freeze the wall time (the last worker ended)."""
        self._end = time.monotonic()

    @property
    def wall_s(self) -> float:
        """Seconds from the first worker's start to the last one's end (or now)."""
        return (self._end or time.monotonic()) - self._start

    @property
    def fraction(self) -> float:
        """busy / (workers x wall), in [0, 1]; 0 before any time has passed."""
        wall = self.wall_s
        return sum(self.busy_s) / (self.workers * wall) if wall > 0 else 0.0

    def summary(self) -> str:
        """One line: the fraction and what it is made of."""
        return (
            f"worker utilisation {self.fraction:.1%} (busy {sum(self.busy_s):.0f} s over "
            f"{self.workers} worker(s) x {self.wall_s:.0f} s wall)"
        )


def run_workers(work: Callable[[int], None], workers: int, stop: threading.Event) -> None:
    """Run ``work(index)`` in ``workers`` threads (in the calling thread when one) until all
    return; the first exception sets ``stop`` (the others finish their trial in flight and
    return) and is raised here once all have ended.

    Args:
        work: The worker loop; it must return soon after ``stop`` is set.
        workers: Number of workers, >= 1.
        stop: Event the loops watch.

    Raises:
        BaseException: The first exception a worker raised (KeyboardInterrupt in the calling
            thread sets ``stop`` too and is re-raised without waiting for jobs in flight).
    """
    if workers == 1:
        work(0)
        return
    errors: list[BaseException] = []

    def guarded(index: int) -> None:
        try:
            work(index)
        except BaseException as err:  # noqa: BLE001 - handed to the calling thread
            errors.append(err)
            stop.set()

    threads = [
        threading.Thread(target=guarded, args=(i,), name=f"sweep-worker-{i}", daemon=True)
        for i in range(workers)
    ]
    for thread in threads:
        thread.start()
    try:
        for thread in threads:
            while thread.is_alive():
                thread.join(timeout=0.5)  # wakes for Ctrl-C
    except BaseException:
        stop.set()
        raise
    if errors:
        raise errors[0]


#: Seconds a stop request waits for the jobs in flight to end their runs (KILLED).
STOP_GRACE_S = 20.0
#: Thread-count variables a job process gets (cores / workers), as joblib's loky backend sets.
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS")


class ProcessSlots:
    """One single-process loky executor per worker, for Hydra's joblib launcher.

    ``launch(worker, overrides, job_idx)`` does what ``JoblibLauncher.launch`` does for one
    job (the sweep folder, the "Launching" log lines, Hydra's singletons handed over, the
    plugin's ``execute_job`` in a separate process), but in ``worker``'s own executor. A
    process that dies (killed, out of memory) breaks only its slot; the next launch there
    starts a fresh one.

    Args:
        launcher: The set-up ``JoblibLauncher``.
        workers: Number of workers, >= 1.
    """

    def __init__(self, launcher: Any, workers: int) -> None:
        self.launcher = launcher
        self._env = {name: str(threads_each(workers)) for name in THREAD_VARS}
        self._executors: list[Any] = [None] * workers
        self._lock = threading.Lock()
        self._previous: Any = None
        self._inflight: dict[int, Any] = {}
        main = threading.current_thread() is threading.main_thread()
        if main and signal.getsignal(signal.SIGTERM) is not signal.SIG_IGN:  # ignored: stays so
            self._previous = signal.signal(signal.SIGTERM, self._on_sigterm)

    def job_pids(self) -> list[int]:
        """The process ids of the workers' job processes (started ones)."""
        with self._lock:
            executors = [e for e in self._executors if e is not None]
        return [pid for e in executors for pid in list(getattr(e, "_processes", {}) or {})]

    def _on_sigterm(self, signum: int, frame: Any) -> None:
        """A stop request: pass it on to the jobs in flight (each marks its run KILLED and
        ends, where the app handles it), wait up to :data:`STOP_GRACE_S` for them, end the
        job processes, then call this process's own handler (the default: exit 143); the
        trials in flight are re-enqueued (here, or by the next run of the command)."""
        from concurrent.futures import wait

        pids = self.job_pids()
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):  # its job ended meanwhile
                os.kill(pid, signum)
        log.warning("Stop request (signal %d) passed on to the jobs in flight.", signum)
        wait(list(self._inflight.values()), timeout=STOP_GRACE_S)
        for pid in pids:  # idle now; an orphaned loky process would wait for work forever
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        previous, self._previous = self._previous, None
        signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)
        if callable(previous):
            previous(signum, frame)
        else:
            os.kill(os.getpid(), signum)

    @staticmethod
    def wanted(launcher: Any, workers: int) -> bool:
        """Whether a sweep of ``workers`` workers on ``launcher`` needs slots."""
        return workers > 1 and type(launcher).__name__ == "JoblibLauncher"

    def _executor(self, worker: int) -> Any:
        from joblib.externals.loky import ProcessPoolExecutor

        with self._lock:
            if self._executors[worker] is None:
                self._executors[worker] = ProcessPoolExecutor(max_workers=1, env=self._env)
            return self._executors[worker]

    def launch(self, worker: int, overrides: Sequence[str], job_idx: int) -> list[Any]:
        """Run one job in ``worker``'s process and return its ``[JobReturn]``.

        Raises:
            Exception: What the executor raised (a dead process: ``TerminatedWorkerError``).
        """
        from hydra.core.singleton import Singleton
        from hydra.core.utils import filter_overrides
        from hydra_plugins.hydra_joblib_launcher._core import execute_job

        launcher = self.launcher
        sweep_dir = Path(str(launcher.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        log.info("Launching job #%d in worker %d's process, sweep output dir : %s",
                 job_idx, worker, sweep_dir)  # fmt: skip
        log.info("\t#%d : %s", job_idx, " ".join(filter_overrides(overrides)))
        future = self._inflight[worker] = self._executor(worker).submit(
            execute_job,
            job_idx,
            list(overrides),
            launcher.hydra_context,
            launcher.config,
            launcher.task_function,
            Singleton.get_state(),
        )
        try:
            return [future.result()]
        except BaseException:
            self._drop(worker)
            raise
        finally:
            self._inflight.pop(worker, None)

    def _drop(self, worker: int, kill: bool = True) -> None:
        """Forget ``worker``'s executor and shut it down: at once, killing its process
        (``kill``), or waiting for it (idle)."""
        with self._lock:
            executor, self._executors[worker] = self._executors[worker], None
        if executor is not None:
            executor.shutdown(wait=not kill, kill_workers=kill)

    def close(self) -> None:
        """Shut every worker's process down (they are idle once the sweep ends) and give
        SIGTERM back to the handler it had."""
        if self._previous is not None and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self._previous)
            self._previous = None
        for worker in range(len(self._executors)):
            self._drop(worker, kill=False)
