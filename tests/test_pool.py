"""data._pool.run_jobs: workers independent of their caller, deaths reported, none left."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
import time

import pytest

from swifttrack.data._pool import RemoteTraceback, WorkerDied, run_jobs


def _raise_on_first(_result) -> None:
    raise RuntimeError("the caller failed")


@pytest.mark.timeout(60)
def test_results_in_job_order_and_no_worker_left():
    seen: list[float] = []
    assert run_jobs(math.sqrt, [9.0, 4.0, 1.0, 16.0], 2, on_result=seen.append) == [3, 2, 1, 4]
    assert sorted(seen) == [1, 2, 3, 4]
    assert mp.active_children() == []


@pytest.mark.timeout(60)
def test_workers_take_default_signal_actions_whatever_the_caller_installed():
    from swifttrack.training.run import _on_sigterm

    previous = signal.signal(signal.SIGTERM, _on_sigterm)  # what a training run installs
    try:
        got = run_jobs(signal.getsignal, [signal.SIGTERM, signal.SIGINT], 2)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert got == [signal.SIG_DFL, signal.SIG_IGN]


@pytest.mark.timeout(60)
def test_a_job_error_is_raised_with_the_workers_traceback():
    with pytest.raises(ValueError, match="math domain error") as info:
        run_jobs(math.sqrt, [4.0, -1.0], 2)
    assert isinstance(info.value.__cause__, RemoteTraceback)
    assert "-1.0" in str(info.value.__cause__) and "sqrt" in str(info.value.__cause__)
    assert mp.active_children() == []


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("fn", "job", "how"),
    [(os._exit, 3, "exit code 3"), (signal.raise_signal, signal.SIGKILL, "killed by SIGKILL")],
)
def test_a_worker_that_dies_raises_naming_its_job(fn, job, how):
    with pytest.raises(WorkerDied, match=how) as info:
        run_jobs(fn, [job], 1)
    assert f"job {job!r}" in str(info.value) and "0 of 1 jobs" in str(info.value)
    assert mp.active_children() == []


@pytest.mark.timeout(90)
def test_a_dead_worker_stops_the_busy_ones():
    t0 = time.monotonic()
    with pytest.raises(WorkerDied, match="exit code 3.*job 3.0"):
        run_jobs(_exit_or_sleep, [120.0, 3.0], 2)
    assert mp.active_children() == []
    assert time.monotonic() - t0 < 60  # the 120 s job was terminated, not awaited


def _exit_or_sleep(x: float) -> None:
    """Module-level (workers import it): sleeps ``x`` s, but 3.0 exits with code 3 at once."""
    if x == 3.0:
        os._exit(3)
    time.sleep(x)


@pytest.mark.timeout(90)
def test_a_failing_caller_stops_busy_workers_at_once():
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="the caller failed"):
        run_jobs(time.sleep, [0.0, 120.0], 2, on_result=_raise_on_first)
    assert mp.active_children() == []
    assert time.monotonic() - t0 < 60  # the 120 s job was terminated, not awaited
