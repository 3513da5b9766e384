"""What the ``swifttrack_optuna`` sweeper plugin uses of the app: its one door into ``swifttrack``.

The plugin (``hydra_plugins/swifttrack_sweeper/``) imports this module and no other module of
``swifttrack``; the app never imports the plugin. Dependencies run one way::

    hydra_plugins.swifttrack_sweeper  -->  swifttrack.sweeps_api  -->  swifttrack.{config,training}

What crosses the door:

- **Secrets**: :func:`mask_secrets` masks URL passwords (``user:***@``) before a URL reaches
  a saved config, a log line or MLflow.
- **The Optuna storage shared with the jobs**: :func:`open_storage` opens a URL the way every
  job opens it (``journal://`` prefix :data:`JOURNAL_URL_PREFIX`, SQLite busy timeout, the
  masked password put back from :data:`STORAGE_ENV`, which the sweeper exports).
- **Cores**: with N trials at once on this machine the sweeper exports N as
  :data:`CONCURRENT_JOBS_ENV`, and each job takes cores / N torch threads.
- **The pruner**: :func:`instantiate_pruner` builds it from its ``_target_`` config; the
  sweeper stores that config in the study user attr :data:`PRUNER_ATTR` so that every job
  builds the same pruner.
- **The MLflow store**: :func:`init_store` creates the store and the experiment once (file
  lock, artifact location) and returns ``(client, experiment_id)``; :func:`unique_run_name`
  names the study's parent run.

The job side of the channel (``swifttrack.training.trial.TrialReporter``) reads the
``optuna_trial.*`` overrides the sweeper appends (see ``sweeps/README.md``) and sets the trial
user attr :data:`MLFLOW_RUN_ATTR` to its MLflow run id, tagging that run ``optuna_study`` /
``optuna_trial``; the sweeper ends such a run if a job dies with it RUNNING.
"""

from __future__ import annotations

from swifttrack.config import mask_secrets
from swifttrack.training.mlflow_store import (
    absolute_sqlite,
    init_store,
    mlflow_ui_command,
    unique_run_name,
)
from swifttrack.training.speed import CONCURRENT_JOBS_ENV
from swifttrack.training.trial import (
    JOURNAL_URL_PREFIX,
    PRUNER_ATTR,
    STORAGE_ENV,
    instantiate_pruner,
    open_storage,
)

#: Trial user attr set by jobs: the trial's MLflow run id (closed by the sweeper if left RUNNING).
MLFLOW_RUN_ATTR = "mlflow_run_id"

__all__ = [
    "CONCURRENT_JOBS_ENV",
    "JOURNAL_URL_PREFIX",
    "MLFLOW_RUN_ATTR",
    "PRUNER_ATTR",
    "STORAGE_ENV",
    "absolute_sqlite",
    "init_store",
    "instantiate_pruner",
    "mask_secrets",
    "mlflow_ui_command",
    "open_storage",
    "unique_run_name",
]
