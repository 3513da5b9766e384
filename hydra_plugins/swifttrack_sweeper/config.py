"""Structured config of the ``swifttrack_optuna`` sweeper, stored in Hydra's ConfigStore."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore

DEFAULT_STORAGE = "sqlite:///${oc.env:SWIFTTRACK_OUTPUTS,outputs}/optuna.db"
DEFAULT_MLFLOW_URI = "sqlite:///${oc.env:SWIFTTRACK_OUTPUTS,outputs}/mlflow.db"


@dataclass
class SwiftTrackOptunaSweeperConf:
    """Settings of the ``swifttrack_optuna`` sweeper (``hydra.sweeper.*``).

    Attributes:
        sampler: ``_target_`` config of an ``optuna.samplers`` class (TPE, Random, Grid,
            NSGAII, CmaEs...). ``GridSampler`` gets its ``search_space`` from ``params``.
        direction: ``minimize``/``maximize``, or a list of them for a multi-objective study.
        storage: Storage URL (relative SQLite paths are made absolute so jobs that change
            directory still find it), a ``_target_`` config of a storage object
            (e.g. ``optuna.storages.JournalStorage``), or null for in-memory (no pruning).
        study_name: Name of the study; the sweep dir gets a sub-folder of this name.
        n_trials: TOTAL number of finished trials (COMPLETE + PRUNED + FAIL) of the study,
            counted across all cooperating sweep processes and across restarts.
        n_jobs: Workers, i.e. trials in flight at once; each launches one trial at a time
            and asks the next as soon as it is free (1 with Hydra's in-process launcher).
        max_failure_rate: 0..1; the sweep stops with an error once FAIL / finished exceeds it.
        pruner: ``_target_`` config of an ``optuna.pruners`` class, or null for no pruning.
        params: Name -> grammar string (stock hydra-optuna-sweeper grammar).
        custom_search_space: Dotted path of ``fn(cfg, trial) -> None`` that suggests more
            (e.g. conditional) parameters on the asked trial; optional.
        heartbeat_interval: Seconds between heartbeats of in-flight trials.
        grace_period: Seconds without heartbeat after which a RUNNING trial is stale: it is
            failed, marked ``stale_requeued`` and its params re-enqueued.
        poll_interval: Seconds between checks while other processes hold the remaining trials.
        sweep_dir: Folder of the study's trials; default ``<hydra.sweep.dir>/<study_name>``.
        mlflow_parent: Create (once per study) a parent MLflow run and pass its id to jobs.
        mlflow_experiment: MLflow experiment of the parent run; default the study name.
        mlflow_tracking_uri: Used when ``MLFLOW_TRACKING_URI`` is unset.
    """

    _target_: str = "hydra_plugins.swifttrack_sweeper.sweeper.SwiftTrackOptunaSweeper"
    # Nested `_target_` configs (sampler, pruner, storage) are built by the sweeper itself.
    _recursive_: bool = False
    sampler: Any = field(
        default_factory=lambda: {"_target_": "optuna.samplers.TPESampler", "seed": None}
    )
    direction: Any = "minimize"
    storage: Any = DEFAULT_STORAGE
    study_name: str = "swifttrack"
    n_trials: int = 20
    n_jobs: int = 1
    max_failure_rate: float = 0.5
    pruner: Any = field(default_factory=lambda: {"_target_": "optuna.pruners.NopPruner"})
    params: dict[str, Any] | None = None
    custom_search_space: str | None = None
    heartbeat_interval: int = 60
    grace_period: int = 180
    poll_interval: float = 5.0
    sweep_dir: str | None = None
    mlflow_parent: bool = True
    mlflow_experiment: str | None = None
    mlflow_tracking_uri: str = DEFAULT_MLFLOW_URI


ConfigStore.instance().store(
    group="hydra/sweeper",
    name="swifttrack_optuna",
    node=SwiftTrackOptunaSweeperConf,
    provider="swifttrack_sweeper",
)
