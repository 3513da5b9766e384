"""The trial lifecycle of a sweep: counting, heartbeats, stale trials, requeue, outcomes.

A sweep process asks a trial, beats its heartbeat while the launcher runs it and tells its
outcome. A trial RUNNING without a heartbeat for ``grace_period`` seconds (its sweep process
was killed) is FAILed with ``stale_requeued`` and its params are re-enqueued. Trials asked
beyond the study total by a racing process are ``discarded``. Neither counts toward
``n_trials``. Nothing here knows MLflow: where a trial's run must end, a callback
``end_run(frozen_trial, status, reason)`` is called.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import optuna
from hydra.core.utils import JobReturn, JobStatus
from omegaconf import ListConfig
from optuna.exceptions import UpdateFinishedTrialError
from optuna.storages._heartbeat import is_heartbeat_enabled
from optuna.trial import FrozenTrial, TrialState

from swifttrack.sweeps_api import mask_secrets

log = logging.getLogger(__name__)

#: Trial user attr: the reason a trial FAILed.
FAIL_REASON_ATTR = "fail_reason"
#: Trial user attr: FAILed because its heartbeat went stale; its params were re-enqueued and it
#: does not count toward ``n_trials``.
STALE_ATTR = "stale_requeued"
#: Trial user attr of a re-enqueued trial: the number of the stale trial it replaces.
REQUEUED_FROM_ATTR = "requeued_from"
#: Trial user attr: asked beyond the study total by a racing process, never launched, not counted.
DISCARDED_ATTR = "discarded"
#: Trial system attr holding a UNIX time, for storages without native heartbeats (journal).
HEARTBEAT_SYSTEM_ATTR = "swifttrack:heartbeat"

_FINISHED = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)

#: ``end_run(frozen_trial, status, reason)``: end the trial's tracking run (best effort).
EndRun = Callable[[FrozenTrial, str, str], None]


class SweepFailureRateError(RuntimeError):
    """Too many trials of the study FAILed: the sweep stops."""


class Tally:
    """Counts of the study's trials, as the sweeper counts them toward ``n_trials``.

    Stale-requeued and discarded trials are left out of every count.

    Args:
        trials: All trials of the study.
    """

    def __init__(self, trials: Sequence[FrozenTrial]) -> None:
        self.counted = [
            t
            for t in trials
            if not t.user_attrs.get(STALE_ATTR) and not t.user_attrs.get(DISCARDED_ATTR)
        ]
        self.by_state = {state: 0 for state in TrialState}
        for t in self.counted:
            self.by_state[t.state] += 1
        self.finished = sum(self.by_state[s] for s in _FINISHED)
        self.failed = self.by_state[TrialState.FAIL]
        self.running = self.by_state[TrialState.RUNNING]
        self.waiting = self.by_state[TrialState.WAITING]
        self.n_stale = sum(1 for t in trials if t.user_attrs.get(STALE_ATTR))

    def summary(self) -> str:
        """One line: counts per state."""
        parts = [f"{s.name}={n}" for s, n in self.by_state.items() if n]
        return ", ".join(parts or ["no trials"]) + f" (stale re-queued: {self.n_stale})"


def check_failure_rate(tally: Tally, max_failure_rate: float, study_name: str) -> None:
    """Raise :class:`SweepFailureRateError` once FAIL / finished exceeds ``max_failure_rate``."""
    if tally.finished and tally.failed / tally.finished > max_failure_rate:
        raise SweepFailureRateError(
            f"Study {study_name!r}: {tally.failed} of {tally.finished} finished "
            f"trials FAILed ({tally.failed / tally.finished:.0%}), more than "
            f"max_failure_rate={max_failure_rate}; see the trials' "
            f"'{FAIL_REASON_ATTR}' user attr. {tally.summary()}"
        )


class HeartbeatThread:
    """Records heartbeats for the in-flight trials of this sweep process.

    RDB storages with ``heartbeat_interval`` use Optuna's own heartbeat table; other storages
    (JournalStorage) get a UNIX time in the trial system attr ``HEARTBEAT_SYSTEM_ATTR``.

    Args:
        storage: The study's storage.
        interval_s: Seconds between heartbeats.
    """

    def __init__(self, storage: optuna.storages.BaseStorage, interval_s: float) -> None:
        self._storage = storage
        self._interval_s = interval_s
        self._trial_ids: set[int] = set()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="optuna-heartbeat", daemon=True)
        self._native = is_heartbeat_enabled(storage)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=self._interval_s + 5)

    def add(self, trial_id: int) -> None:
        self._beat(trial_id)
        with self._lock:
            self._trial_ids.add(trial_id)

    def remove(self, trial_id: int) -> None:
        with self._lock:
            self._trial_ids.discard(trial_id)

    def _beat(self, trial_id: int) -> None:
        if self._native:
            self._storage.record_heartbeat(trial_id)  # type: ignore[attr-defined]
        else:
            self._storage.set_trial_system_attr(trial_id, HEARTBEAT_SYSTEM_ATTR, time.time())

    def _run(self) -> None:
        while not self._stop.wait(self._interval_s):
            with self._lock:
                trial_ids = sorted(self._trial_ids)
            for trial_id in trial_ids:
                try:
                    self._beat(trial_id)
                except UpdateFinishedTrialError:
                    self.remove(trial_id)
                except Exception:  # A transient DB error must not kill the heartbeat.
                    log.exception("Heartbeat of trial id %d failed.", trial_id)


def _stale_trial_ids(study: optuna.Study, grace_period_s: float) -> list[int]:
    """Ids of the study's RUNNING trials whose last heartbeat is older than the grace period."""
    storage = study._storage
    if is_heartbeat_enabled(storage):
        stale = storage._get_stale_trial_ids(study._study_id)  # type: ignore[attr-defined]
        return stale + _never_beaten_ids(study, grace_period_s, set(stale))
    if isinstance(storage, optuna.storages.InMemoryStorage):
        return []
    now = time.time()
    stale_ids = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        beat = t.system_attrs.get(HEARTBEAT_SYSTEM_ATTR)
        if beat is None and t.datetime_start is not None:
            beat = t.datetime_start.timestamp()
        if beat is not None and now - float(beat) > grace_period_s:
            stale_ids.append(t._trial_id)
    return stale_ids


def _never_beaten_ids(study: optuna.Study, grace_period_s: float, known: set[int]) -> list[int]:
    """Ids of RUNNING trials with no heartbeat row that started more than the grace period
    ago: a sweep killed between ``study.ask`` and the trial's first heartbeat leaves one,
    and Optuna's own stale check skips trials without a heartbeat, so a resumed sweep would
    wait on it for ever. (A live sweep beats right after ``ask``.)"""
    from optuna.storages._rdb import models
    from optuna.storages._rdb.storage import _create_scoped_session

    now = time.time()
    running = [
        t for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
        if t._trial_id not in known and t.datetime_start is not None
        and now - t.datetime_start.timestamp() > grace_period_s
    ]  # fmt: skip
    if not running:
        return []
    rdb = getattr(study._storage, "_backend", study._storage)  # under optuna's _CachedStorage
    with _create_scoped_session(rdb.scoped_session) as session:
        beaten = {
            tid for (tid,) in session.query(models.TrialHeartbeatModel.trial_id).filter(
                models.TrialHeartbeatModel.trial_id.in_([t._trial_id for t in running])
            )
        }  # fmt: skip
    return [t._trial_id for t in running if t._trial_id not in beaten]


def _fail_stale(
    storage: optuna.storages.BaseStorage, trial_id: int, grace_period_s: float
) -> FrozenTrial | None:
    """FAIL one stale trial as ``stale_requeued``; None if another process got there first."""
    try:
        frozen = storage.get_trial(trial_id)
        if frozen.state != TrialState.RUNNING:
            return None
        storage.set_trial_user_attr(trial_id, STALE_ATTR, True)
        storage.set_trial_user_attr(
            trial_id,
            FAIL_REASON_ATTR,
            f"stale: no heartbeat for more than {grace_period_s} s "
            "(sweep process killed?); params re-enqueued",
        )
        if not storage.set_trial_state_values(trial_id, state=TrialState.FAIL):
            return None
    except UpdateFinishedTrialError:
        return None  # Another process failed it first; that one re-enqueues it.
    return frozen


def fail_and_requeue_stale(study: optuna.Study, grace_period_s: float, end_run: EndRun) -> int:
    """Fail the study's stale RUNNING trials and re-enqueue their params.

    Args:
        study: The study.
        grace_period_s: Seconds without heartbeat after which a RUNNING trial is stale.
        end_run: Ends a stale trial's tracking run KILLED.

    Returns:
        How many trials this process failed and re-enqueued.
    """
    n_requeued = 0
    for trial_id in _stale_trial_ids(study, grace_period_s):
        frozen = _fail_stale(study._storage, trial_id, grace_period_s)
        if frozen is None:
            continue
        study.enqueue_trial(
            frozen.params, user_attrs={REQUEUED_FROM_ATTR: frozen.number}, skip_if_exists=False
        )
        n_requeued += 1
        log.warning(
            "Trial %d was stale (RUNNING without heartbeat): FAILed and re-enqueued %s.",
            frozen.number,
            frozen.params,
        )
        end_run(
            frozen,
            "KILLED",
            f"optuna trial {frozen.number} stale: no heartbeat for {grace_period_s} s "
            "(worker killed?); re-run as a new trial",
        )
    return n_requeued


def is_surplus(study: optuna.Study, trial: optuna.trial.Trial, n_trials: int) -> bool:
    """True if the counted trials numbered below ``trial`` already make the total."""
    ahead = sum(
        1 for t in Tally(study.get_trials(deepcopy=False)).counted if t.number < trial.number
    )
    return ahead >= n_trials


def stopped(study: optuna.Study, trial: optuna.trial.Trial, why: str) -> None:
    """A trial whose job a stop request ended: FAILed as discarded (it does not count, nor
    toward the failure rate) and its params re-enqueued, so the rerun resumes it."""
    discard(study, trial, f"stopped ({why})")
    study.enqueue_trial(
        trial.params, user_attrs={REQUEUED_FROM_ATTR: trial.number}, skip_if_exists=False
    )
    log.warning("Trial %d stopped (%s): re-enqueued %s for the rerun.", trial.number, why,
                trial.params)  # fmt: skip


def discard(study: optuna.Study, trial: optuna.trial.Trial, why: str) -> None:
    """FAIL a trial that is never launched as ``discarded``: it does not count."""
    trial.set_user_attr(DISCARDED_ATTR, True)
    trial.set_user_attr(FAIL_REASON_ATTR, f"discarded: {why}")
    _tell(study, trial, state=TrialState.FAIL)


def check_values(value: Any, n: int) -> tuple[list[float] | None, str | None]:
    """Validate a job's return value against ``n`` objectives.

    Returns:
        ``(values, None)``, or ``(None, fail reason)``.
    """
    if value is None:
        return None, "the job returned None"
    if isinstance(value, (str, bytes)):
        return None, f"the job returned a string {value!r}, not a number"
    items = list(value) if isinstance(value, (Sequence, ListConfig)) else [value]
    if len(items) != n:
        return None, f"the job returned {len(items)} value(s) {value!r} for {n} objective(s)"
    values = []
    for item in items:
        try:
            v = float(item)
        except (TypeError, ValueError):
            return None, f"the job returned a non-numeric value {item!r}"
        if not math.isfinite(v):
            return None, f"the job returned a non-finite value {v}"
        values.append(v)
    return values, None


def fail(study: optuna.Study, trial: optuna.trial.Trial, reason: str, end_run: EndRun) -> None:
    """FAIL a trial with its (masked) reason and end its tracking run FAILED."""
    reason = mask_secrets(reason)
    log.warning("Trial %d FAILED: %s", trial.number, reason)
    trial.set_user_attr(FAIL_REASON_ATTR, reason)
    _tell(study, trial, state=TrialState.FAIL)
    # A job that lost its tracking server could not end its run: end it FAILED here.
    end_run(study._storage.get_trial(trial._trial_id), "FAILED", f"trial FAILED: {reason}")


def tell(
    study: optuna.Study, trial: optuna.trial.Trial, ret: JobReturn, n: int, end_run: EndRun
) -> None:
    """Tell a launched trial's outcome: COMPLETE with its values, PRUNED, or FAIL."""
    if ret.status == JobStatus.COMPLETED:
        values, reason = check_values(ret._return_value, n)
        if reason is not None:
            fail(study, trial, reason, end_run)
            return
        _tell(study, trial, values if len(values) > 1 else values[0])
        log.info("Trial %d COMPLETE: %s %s", trial.number, values, trial.params)
        return
    exc = ret._return_value
    if isinstance(exc, optuna.TrialPruned):
        _tell(study, trial, state=TrialState.PRUNED)
        log.info("Trial %d PRUNED: %s", trial.number, exc)
        return
    fail(study, trial, f"{type(exc).__name__}: {exc}", end_run)


def tell_return(
    study: optuna.Study, trial: optuna.trial.Trial, ret: Any, n: int, end_run: EndRun
) -> None:
    """Tell ``trial`` what its launch returned: a ``JobReturn`` (:func:`tell`) or the
    launcher's own exception (FAIL). An outcome for a trial another process already judged
    stale and re-enqueued is dropped with a warning."""
    try:
        if isinstance(ret, BaseException):
            fail(study, trial, f"launcher error {type(ret).__name__}: {ret}", end_run)
        else:
            tell(study, trial, ret, n, end_run)
    except (UpdateFinishedTrialError, ValueError) as exc:
        log.warning("Trial %d already finished elsewhere: %s", trial.number, exc)


def _tell(study: optuna.Study, trial: optuna.trial.Trial, *args: Any, **kwargs: Any) -> None:
    """``study.tell``, where a sampler's ``study.stop()`` (``GridSampler`` after its last
    point) ends nothing: it raises outside ``study.optimize``, after the trial's state is
    stored, and the sweep stops by itself at ``n_trials``."""
    try:
        study.tell(trial, *args, **kwargs)
    except RuntimeError as err:
        if "Study.stop" not in str(err):
            raise
        log.info("Trial %d: the sampler asked the study to stop (%s)", trial.number, err)
