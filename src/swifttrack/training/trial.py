"""Job side of the Optuna sweep channel: report per-epoch values, get pruned.

A sweep run by the ``swifttrack_optuna`` Hydra sweeper appends these overrides to every job::

    ++optuna_trial.storage=<storage URL, empty for a non-shareable storage>
    ++optuna_trial.study_name=<study>
    ++optuna_trial.trial_id=<storage-wide trial id>
    ++optuna_trial.number=<trial number within the study>
    ++optuna_trial.mlflow_parent_run_id=<MLflow run id, empty when disabled>

The job opens the study storage itself (it may run in another process or on another
machine), reports intermediate values there, and tells the sweeper its outcome through
its return value (the objective) or its exception (``optuna.TrialPruned``).

Example:
    >>> reporter = TrialReporter.from_config(cfg)  # None outside a sweep
    >>> for epoch in range(n_epochs):
    ...     val = validate()
    ...     if reporter is not None:
    ...         reporter.report(val, step=epoch)  # raises optuna.TrialPruned
"""

from __future__ import annotations

import logging
import math
import os
import time
from pathlib import Path
from typing import Any
from urllib.parse import quote

import optuna

from swifttrack.config import MASK, mask_secrets

log = logging.getLogger(__name__)

#: URL prefix for a JournalStorage on a local file (``journal:///abs/path/optuna.log``).
JOURNAL_URL_PREFIX = "journal://"
#: Study user attr holding the pruner's ``_target_`` config, set by the sweeper.
PRUNER_ATTR = "swifttrack_pruner"
#: Seconds an SQLite writer waits for the database lock before raising 'database is locked'.
SQLITE_BUSY_TIMEOUT_S = 60
#: Environment variable with the full storage URL, password included. The sweeper hands its
#: jobs the URL with the password masked (``user:***@``, so that it never reaches Hydra's
#: saved configs, the launcher's log or MLflow) and exports this variable for the processes
#: it starts; :func:`unmask_url` puts the password back from here (or from ``PGPASSWORD``).
STORAGE_ENV = "SWIFTTRACK_OPTUNA_STORAGE"
_OPEN_ATTEMPTS = 5


def unmask_url(url: str, env_var: str = STORAGE_ENV) -> str:
    """Put the password back into a URL whose password is masked (``user:***@host``).

    Args:
        url: A URL, masked by :func:`swifttrack.config.mask_secrets` or not.
        env_var: Environment variable holding the full URL; it is used when its masked form
            equals ``url``. Otherwise ``PGPASSWORD`` fills the password in.

    Returns:
        ``url`` itself when nothing is masked, else the URL with the password.

    Raises:
        ValueError: If the password is masked and neither ``env_var`` (matching) nor
            ``PGPASSWORD`` is set.
    """
    if f":{MASK}@" not in url:
        return url
    full = os.environ.get(env_var, "")
    if full and mask_secrets(full) == url:
        return full
    password = os.environ.get("PGPASSWORD")
    if password:
        return url.replace(f":{MASK}@", f":{quote(password, safe='')}@", 1)
    raise ValueError(
        f"Storage URL {url!r} has a masked password: set {env_var} to the full URL or "
        "PGPASSWORD to the password in this job's environment."
    )


# PostgreSQL SQLSTATEs of a concurrent CREATE of the same schema object.
_DUPLICATE_SQLSTATES = frozenset({"42710", "42P07"})  # duplicate_object, duplicate_table


def schema_race(err: Exception) -> bool:
    """True if ``err`` (an SQLAlchemy ``DBAPIError``) is what a process gets when another
    creates the same storage schema at the same moment: a unique-key clash
    (``IntegrityError``), a locked SQLite database (``OperationalError``), or PostgreSQL's
    duplicate type or table (``ProgrammingError``, SQLSTATE 42710 / 42P07: ``CREATE TYPE
    studydirection`` run twice)."""
    from sqlalchemy.exc import IntegrityError, OperationalError, ProgrammingError

    if isinstance(err, IntegrityError | OperationalError):
        return True
    code = getattr(getattr(err, "orig", None), "sqlstate", None)
    return isinstance(err, ProgrammingError) and code in _DUPLICATE_SQLSTATES


def open_storage(
    url: str,
    *,
    heartbeat_interval: int | None = None,
    grace_period: int | None = None,
) -> optuna.storages.BaseStorage:
    """Open an Optuna storage from a URL shared between the sweeper and its jobs.

    Args:
        url: An SQLAlchemy URL (``sqlite:///...``, ``postgresql+psycopg://...``) or
            ``journal:///abs/path`` for a JournalStorage on a local file. A masked password
            (``user:***@``) is filled in by :func:`unmask_url`; a URL without one lets libpq
            read ``PGPASSWORD`` / ``~/.pgpass``.
        heartbeat_interval: Seconds between heartbeats (RDB only); None disables them.
            Only the sweeper process passes it; a job never records heartbeats.
        grace_period: Seconds without heartbeat after which a RUNNING trial is stale (RDB only).

    Returns:
        The storage. SQLite gets a busy timeout of ``SQLITE_BUSY_TIMEOUT_S`` seconds so that
        parallel processes wait for the lock instead of failing with 'database is locked'.

    Raises:
        ValueError: If ``url`` is empty.
    """
    if not url:
        raise ValueError(f"An Optuna storage URL is needed to share a study, but got {url=}.")
    url = unmask_url(url)
    if url.startswith(JOURNAL_URL_PREFIX):
        from optuna.storages.journal import JournalFileBackend, JournalStorage

        path = url[len(JOURNAL_URL_PREFIX) :]
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(path))
    engine_kwargs: dict[str, Any] = {}
    if url.startswith("sqlite"):
        engine_kwargs["connect_args"] = {"timeout": SQLITE_BUSY_TIMEOUT_S}
    from sqlalchemy.exc import DBAPIError

    for attempt in range(_OPEN_ATTEMPTS):
        try:
            return optuna.storages.RDBStorage(
                url,
                engine_kwargs=engine_kwargs,
                heartbeat_interval=heartbeat_interval,
                grace_period=grace_period,
            )
        except DBAPIError as err:
            # Two processes creating the tables of a fresh database at once: one wins the
            # schema, the other retries and finds the tables.
            if not schema_race(err) or attempt == _OPEN_ATTEMPTS - 1:
                raise
            log.info("Storage %s busy being created elsewhere; retrying.", mask_secrets(url))
            time.sleep(0.5 * (attempt + 1))
    raise AssertionError("unreachable")


def instantiate_pruner(pruner_cfg: Any) -> optuna.pruners.BasePruner:
    """Build a pruner from a ``_target_`` config (a dict or DictConfig).

    Args:
        pruner_cfg: ``{"_target_": "optuna.pruners.MedianPruner", ...}``, or None for no pruning.

    Returns:
        The pruner; ``NopPruner`` when ``pruner_cfg`` is None.
    """
    if pruner_cfg is None:
        return optuna.pruners.NopPruner()
    from hydra.utils import instantiate

    return instantiate(pruner_cfg)


class TrialReporter:
    """Handle on the running Optuna trial of this job, opened through the study storage.

    Args:
        study: The study, loaded from the shared storage with the sweep's pruner.
        trial_id: Storage-wide id of the trial (not its number).
        mlflow_parent_run_id: MLflow run id of the study's parent run, or None.
    """

    def __init__(
        self,
        study: optuna.Study,
        trial_id: int,
        mlflow_parent_run_id: str | None = None,
    ) -> None:
        self._study = study
        self._trial = optuna.trial.Trial(study, trial_id)
        self._mlflow_parent_run_id = mlflow_parent_run_id or None
        #: Set when the pruner stopped the trial: MLflow tags ``pruned_at_step``,
        #: ``pruned_value`` and ``prune_reason`` (the run records them as it ends).
        self.pruned: dict[str, str] = {}

    @classmethod
    def from_config(cls, cfg: Any) -> TrialReporter | None:
        """Open the reporter for the trial named by ``cfg.optuna_trial``.

        Args:
            cfg: The job's composed config (DictConfig or mapping).

        Returns:
            The reporter, or None when the job does not run inside a ``swifttrack_optuna`` sweep
            (no ``optuna_trial`` node) or the sweep's storage cannot be shared (empty URL).

        Raises:
            ValueError: If ``optuna_trial`` is present but lacks ``study_name`` or ``trial_id``.
        """
        node = cfg.get("optuna_trial") if cfg is not None else None
        if node is None:
            return None
        storage_url = node.get("storage") or ""
        if not storage_url:
            log.warning("optuna_trial.storage is empty (in-memory study): no pruning channel.")
            return None
        study_name = node.get("study_name")
        trial_id = node.get("trial_id")
        if not study_name or trial_id is None or trial_id == "":
            raise ValueError(
                f"optuna_trial needs study_name and trial_id, but got {study_name=}, {trial_id=}."
            )
        storage = open_storage(str(storage_url))
        pruner_cfg = storage.get_study_user_attrs(
            storage.get_study_id_from_name(str(study_name))
        ).get(PRUNER_ATTR)
        study = optuna.load_study(
            study_name=str(study_name),
            storage=storage,
            sampler=optuna.samplers.RandomSampler(),
            pruner=instantiate_pruner(pruner_cfg),
        )
        parent = node.get("mlflow_parent_run_id") or None
        return cls(study, int(trial_id), mlflow_parent_run_id=str(parent) if parent else None)

    @property
    def number(self) -> int:
        """Trial number within the study (0-based, unique across cooperating sweeps)."""
        return self._trial.number

    @property
    def trial_id(self) -> int:
        """Storage-wide trial id."""
        return self._trial._trial_id

    @property
    def study_name(self) -> str:
        """Name of the study this trial belongs to."""
        return self._study.study_name

    @property
    def params(self) -> dict[str, Any]:
        """The parameters the sweeper sampled for this trial."""
        return dict(self._trial.params)

    @property
    def mlflow_parent_run_id(self) -> str | None:
        """MLflow run id of the sweep's parent run (tag children with ``mlflow.parentRunId``)."""
        return self._mlflow_parent_run_id

    def report(self, value: float, step: int) -> None:
        """Report an intermediate objective value and stop the job if the pruner says so.

        Args:
            value: The validation objective at ``step`` (same direction as the study).
            step: The epoch (or any monotonically increasing step), >= 0.

        Raises:
            optuna.TrialPruned: If the study's pruner decides to prune this trial; let it
                propagate out of the task function so the sweeper marks the trial PRUNED.
            ValueError: If ``step`` is negative.
        """
        if step < 0:
            raise ValueError(f"Intermediate values need a step >= 0, but got {step=}.")
        if len(self._study.directions) > 1:
            # Optuna neither stores intermediate values nor prunes multi-objective trials.
            log.debug("Multi-objective trial %d: report(%s, %d) ignored.", self.number, value, step)
            return
        value = float(value)
        if not math.isfinite(value):
            log.warning(
                "Trial %d: non-finite intermediate value %s at step %d.", self.number, value, step
            )
        self._trial.report(value, step)
        if self._trial.should_prune():
            reason = prune_reason(self._study, self.number, step, value)
            self.pruned = {"pruned_at_step": str(step), "pruned_value": repr(value)}
            self.pruned["prune_reason"] = reason
            self._trial.set_user_attr("pruned_at_step", step)
            self._trial.set_user_attr("prune_reason", reason)
            log.info("Trial %d pruned: %s", self.number, reason)
            raise optuna.TrialPruned(reason)

    def set_user_attr(self, key: str, value: Any) -> None:
        """Store a JSON-serializable user attribute on the trial (e.g. ``mlflow_run_id``).

        Args:
            key: Attribute name.
            value: JSON-serializable value.
        """
        self._trial.set_user_attr(key, value)


def prune_reason(study: optuna.Study, number: int, step: int, value: float) -> str:
    """Why the study's pruner stopped trial ``number`` at ``step``, in one sentence.

    Names the pruner and its resource settings, the trial's value, how many other trials
    reported a better value at the same step (and their median), and for successive halving
    or Hyperband the rung the trial reached (Optuna's ``completed_rung_<k>`` system attrs).

    Args:
        study: The study, loaded with the sweep's pruner.
        number: The pruned trial's number.
        step: The optimizer step of the report that was pruned.
        value: The objective at that step.
    """
    pruner = study.pruner
    name = type(pruner).__name__
    settings = {
        k.lstrip("_"): v
        for k, v in vars(pruner).items()
        if k.lstrip("_") in _PRUNER_SETTINGS and isinstance(v, int | float | str)
    }
    minimize = study.direction == optuna.study.StudyDirection.MINIMIZE
    others = [
        t.intermediate_values[step]
        for t in study.get_trials(deepcopy=False)
        if t.number != number and step in t.intermediate_values
    ]
    better = sum(1 for v in others if (v < value if minimize else v > value))
    said = ", ".join(f"{k}={v}" for k, v in sorted(settings.items()))
    reason = f"{name}({said}) pruned trial {number} at step {step}: value {value:.4g}"
    if others:
        median = sorted(others)[len(others) // 2]
        reason += (
            f", {better} of {len(others)} other trials better at that step (median {median:.4g})"
        )
    rungs = [
        k
        for k in study._storage.get_trial_system_attrs(_trial_id(study, number))
        if k.startswith("completed_rung_")
    ]
    if rungs:
        reason += f"; reached rung {max(int(k.rsplit('_', 1)[1]) for k in rungs)}"
    return reason


#: Pruner fields :func:`prune_reason` names (the resource and the rule's settings).
_PRUNER_SETTINGS = frozenset(
    {"min_resource", "max_resource", "reduction_factor", "n_startup_trials", "n_warmup_steps",
     "min_early_stopping_rate", "percentile", "lower", "upper"}
)  # fmt: skip


def _trial_id(study: optuna.Study, number: int) -> int:
    return study._storage.get_trial_id_from_study_id_trial_number(study._study_id, number)
