"""The sweep's link to MLflow: the study's parent run and the trials' runs a job left RUNNING.

One parent run per study: the process that created the study in the storage creates it and
records its id in the study user attr ``mlflow_parent_run_id``; cooperating processes adopt
it. What the parent run shows (settings, progress, its end) is :mod:`.parent_run`. A trial's
own run is the job's; the sweeper only ends it when the job could not (killed, stale, lost
its tracking server). Every call is best effort: a tracking outage never stops a sweep.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import optuna
from hydra_plugins.swifttrack_sweeper import parent_run
from hydra_plugins.swifttrack_sweeper.lifecycle import (
    DISCARDED_ATTR,
    FAIL_REASON_ATTR,
    STALE_ATTR,
)
from hydra_plugins.swifttrack_sweeper.study import absolute_sqlite_url
from optuna.trial import FrozenTrial, TrialState

from swifttrack.sweeps_api import MLFLOW_RUN_ATTR, init_store, unique_run_name

log = logging.getLogger(__name__)

#: Study user attr: MLflow run id of the study's parent run.
MLFLOW_PARENT_ATTR = "mlflow_parent_run_id"
#: Seconds a process that loaded a fresh study waits for its creator's parent run id.
PARENT_WAIT_S = 60.0


class MlflowLink:
    """The study's MLflow parent run and the closing of its trials' runs.

    Args:
        enabled: ``hydra.sweeper.mlflow_parent``; when False every method does nothing.
        study_name: The study's name (tags ``optuna_study`` / ``swifttrack.optuna_study``).
        experiment: MLflow experiment of the parent run; None for the study name.
        tracking_uri: ``hydra.sweeper.mlflow_tracking_uri``; ``MLFLOW_TRACKING_URI`` wins.
    """

    def __init__(
        self, enabled: bool, study_name: str, experiment: str | None, tracking_uri: str
    ) -> None:
        self.enabled = enabled
        self.study_name = study_name
        self.experiment = experiment
        self._tracking_uri_cfg = tracking_uri
        #: ``(parent run id, tracking URI)`` once :meth:`open_parent` ran, else ``("", "")``.
        self.parent: tuple[str, str] = ("", "")

    def tracking_uri(self) -> str:
        return os.environ.get("MLFLOW_TRACKING_URI") or absolute_sqlite_url(self._tracking_uri_cfg)

    # ------------------------------------------------------------------ trial runs

    def end_trial_run(self, frozen: FrozenTrial, status: str, reason: str) -> None:
        """End the trial's MLflow run as ``status`` if it is still RUNNING (best effort).

        The run is the one named by the trial's ``mlflow_run_id`` user attr, else a RUNNING run
        tagged with the study and the trial number (a job killed before it set the attr).
        """
        if not self.enabled:
            return
        try:
            from mlflow.tracking import MlflowClient

            client = MlflowClient(tracking_uri=self.tracking_uri())
            for run in self._trial_runs(client, frozen):
                if run.info.status != "RUNNING":
                    continue
                client.set_tag(run.info.run_id, "end_reason", reason[:4000])
                client.set_terminated(run.info.run_id, status)
                log.warning(
                    "MLflow run %s of trial %d ended %s: %s",
                    run.info.run_id,
                    frozen.number,
                    status,
                    reason,
                )
        except Exception as exc:  # noqa: BLE001 - a tracking outage must not stop the sweep
            log.warning("Could not close the MLflow run of trial %d: %s", frozen.number, exc)

    def _trial_runs(self, client: Any, frozen: FrozenTrial) -> list:
        run_id = frozen.user_attrs.get(MLFLOW_RUN_ATTR)
        if run_id:
            return [client.get_run(str(run_id))]
        exp_ids = [e.experiment_id for e in client.search_experiments(max_results=1000)]
        return client.search_runs(
            exp_ids,
            filter_string=(
                f"tags.optuna_study = '{self.study_name}' and tags.optuna_trial = '{frozen.number}'"
            ),
            max_results=10,
        )

    def close_orphan_runs(self, study: optuna.Study) -> None:
        """End the MLflow runs of FAILed trials still RUNNING (closing failed during an outage)."""
        for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)):
            if t.user_attrs.get(DISCARDED_ATTR):
                continue
            stale = bool(t.user_attrs.get(STALE_ATTR))
            self.end_trial_run(
                t,
                "KILLED" if stale else "FAILED",
                f"optuna trial {t.number}: {t.user_attrs.get(FAIL_REASON_ATTR, 'FAILED')}",
            )

    # ------------------------------------------------------------------ the parent run

    def open_parent(
        self,
        study: optuna.Study,
        created: bool,
        settings: Mapping[str, Any],
        output_dir: Path | None,
    ) -> tuple[str, str]:
        """Get or create the study's parent run, RUNNING; returns (run id, tracking URI).

        The process that created the study in the storage creates the parent run and
        records its id as a study user attr; cooperating processes that loaded the study
        wait for that attr (up to ``PARENT_WAIT_S``) while the study has no trials yet.
        The storage's unique study name is the arbiter: one parent run a study, none
        deleted, and a new study always gets a new run. A study that has trials but no
        attr (made with ``mlflow_parent=false``, or its creator died first) takes the
        oldest parent run tagged with its name, or a new one.

        Args:
            study: The study.
            created: Whether this process created the study in the storage.
            settings: The study's fixed settings, logged on a new parent run.
            output_dir: The task's ``paths.output_dir`` (artifact location), or None.
        """
        if not self.enabled:
            return self.parent
        uri = self.tracking_uri()
        run_id = None if created else self._wait_for_parent_attr(study)
        if run_id is None:
            run_id = self._adopt_or_create(created, settings, output_dir, uri)
            study.set_user_attr(MLFLOW_PARENT_ATTR, run_id)
        self.parent = (run_id, uri)
        if run_id:
            parent_run.reopen(uri, run_id)
        return self.parent

    def _wait_for_parent_attr(self, study: optuna.Study) -> str | None:
        deadline = time.monotonic() + PARENT_WAIT_S
        while True:
            existing = study.user_attrs.get(MLFLOW_PARENT_ATTR)
            if existing:
                return str(existing)
            if time.monotonic() > deadline or study.get_trials(deepcopy=False):
                log.warning(
                    "Study %r has no %s attr; adopting or creating its parent run.",
                    self.study_name,
                    MLFLOW_PARENT_ATTR,
                )
                return None
            time.sleep(0.2)

    def _adopt_or_create(
        self, created: bool, settings: Mapping[str, Any], output_dir: Path | None, uri: str
    ) -> str:
        name = self.experiment or self.study_name
        client, experiment_id = init_store(uri, name, output_dir)
        runs = (
            []
            if created
            else client.search_runs(
                [experiment_id],
                filter_string=(
                    f"tags.`swifttrack.optuna_study` = '{self.study_name}' "
                    "and tags.`swifttrack.role` = 'optuna_parent'"
                ),
                max_results=100,
            )
        )
        if runs:
            return min(runs, key=lambda r: (r.info.start_time, r.info.run_id)).info.run_id
        run_id = client.create_run(
            experiment_id,
            run_name=unique_run_name(client, experiment_id, self.study_name),
            tags={
                "swifttrack.optuna_study": self.study_name,
                "swifttrack.role": "optuna_parent",
            },
        ).info.run_id
        log.info("Created MLflow parent run %s in experiment %r.", run_id, name)
        parent_run.log_settings(uri, run_id, settings)
        return run_id

    def log_progress(self, study: optuna.Study, sweep_dir: Path) -> None:
        """Log the study's counts and best trial(s) so far on the parent run."""
        if self.parent[0]:
            parent_run.log_progress(self.parent[1], self.parent[0], study, sweep_dir)

    def log_utilisation(self, fraction: float) -> None:
        """Log this sweep process's worker utilisation on the parent run."""
        if self.parent[0]:
            parent_run.log_utilisation(self.parent[1], self.parent[0], fraction)

    def end_parent(self, status: str, reason: str | None = None) -> None:
        """End the parent run (a resume reopens it; MLflow accepts children of a finished one)."""
        if self.parent[0]:
            parent_run.end(self.parent[1], self.parent[0], status, reason)
