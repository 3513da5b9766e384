"""What a study's parent MLflow run shows: its settings, its best trial(s) as it goes, its end.

The parent run's params are the study's fixed settings (MLflow params cannot change); the
best value(s) are metrics stepped by the number of finished trials, the best params are
metrics (numbers) or tags (others) under ``best/``, and a multi-objective study logs its
Pareto front as the artifact ``pareto_front.csv`` and its size as ``pareto_front/size``.
Every call here is best effort: a tracking outage never stops a sweep.
"""

from __future__ import annotations

import csv
import logging
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import optuna
from optuna.study import StudyDirection
from optuna.trial import FrozenTrial, TrialState

log = logging.getLogger(__name__)

#: Metric / tag prefix of the best trial's value(s) and params on the parent run.
BEST_PREFIX = "best/"
#: Artifact of a multi-objective study's Pareto front (number, values, params per trial).
PARETO_FILE = "pareto_front.csv"


def _client(tracking_uri: str):
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=tracking_uri)


def objective_names(study: optuna.Study) -> list[str]:
    """The study's metric names (``d10f/add``), else ``value`` / ``value_<i>``."""
    names = study.metric_names
    if names:
        return list(names)
    n = len(study.directions)
    return ["value"] if n == 1 else [f"value_{i}" for i in range(n)]


def log_settings(tracking_uri: str, run_id: str, settings: Mapping[str, Any]) -> None:
    """Log the study's fixed settings as params of its freshly created parent run."""
    from mlflow.entities import Param

    try:
        params = [Param(k[:250], str(v)[:6000]) for k, v in settings.items()]
        _client(tracking_uri).log_batch(run_id, params=params)
    except Exception as exc:  # noqa: BLE001 - a tracking outage must not stop the sweep
        log.warning("Could not log the study settings on parent run %s: %s", run_id, exc)


def _best_entries(trial: FrozenTrial, names: list[str]) -> tuple[dict[str, float], dict[str, str]]:
    """(metrics, tags) of one best trial: its value(s), number and params."""
    metrics = {f"{BEST_PREFIX}{n}": float(v) for n, v in zip(names, trial.values, strict=True)}
    metrics[f"{BEST_PREFIX}trial"] = float(trial.number)
    tags = {}
    for name, value in trial.params.items():
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            metrics[f"{BEST_PREFIX}{name}"] = float(value)
        else:
            tags[f"{BEST_PREFIX}{name}"] = str(value)
    return metrics, tags


def write_pareto_csv(front: list[FrozenTrial], names: list[str], path: Path) -> Path:
    """One row per Pareto-optimal trial: ``number``, the objectives, ``params.<name>``."""
    params = sorted({p for t in front for p in t.params})
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["number", *names, *(f"params.{p}" for p in params)])
        for t in sorted(front, key=lambda t: t.number):
            writer.writerow([t.number, *t.values, *(t.params.get(p, "") for p in params)])
    return path


def log_progress(tracking_uri: str, run_id: str, study: optuna.Study, sweep_dir: Path) -> None:
    """Log the study's counts and best trial(s) so far on its parent run.

    Args:
        tracking_uri: MLflow tracking URI of the parent run.
        run_id: the parent run's id.
        study: the study (its COMPLETE trials decide the best).
        sweep_dir: folder where ``pareto_front.csv`` is written before it is logged.
    """
    from mlflow.entities import Metric, RunTag

    try:
        trials = study.get_trials(deepcopy=False)
        step = sum(1 for t in trials if t.state.is_finished())
        complete = [t for t in trials if t.state == TrialState.COMPLETE]
        counts = {
            f"trials/{s.name.lower()}": float(sum(1 for t in trials if t.state == s))
            for s in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)
        }
        metrics, tags = dict(counts), {}
        names = objective_names(study)
        client = _client(tracking_uri)
        if complete and len(study.directions) == 1:
            metrics_best, tags = _best_entries(study.best_trial, names)
            metrics.update(metrics_best)
        elif complete:
            front = study.best_trials
            metrics["pareto_front/size"] = float(len(front))
            for i, (name, direction) in enumerate(zip(names, study.directions)):
                pick = max if direction == StudyDirection.MAXIMIZE else min
                metrics[f"{BEST_PREFIX}{name}"] = pick(t.values[i] for t in complete)
            path = write_pareto_csv(front, names, Path(sweep_dir) / PARETO_FILE)
            client.log_artifact(run_id, str(path))
        now = int(time.time() * 1000)
        client.log_batch(
            run_id,
            metrics=[Metric(k, v, now, step) for k, v in metrics.items()],
            tags=[RunTag(k, v[:5000]) for k, v in tags.items()],
        )
    except Exception as exc:  # noqa: BLE001 - a tracking outage must not stop the sweep
        log.warning("Could not log the study's progress on parent run %s: %s", run_id, exc)


def reopen(tracking_uri: str, run_id: str) -> None:
    """Set a resumed study's parent run RUNNING again (it ended FAILED or KILLED before)."""
    try:
        client = _client(tracking_uri)
        run = client.get_run(run_id)
        if run.info.status != "RUNNING":
            client.update_run(run_id, status="RUNNING")
            log.info("Parent run %s was %s: RUNNING again.", run_id, run.info.status)
    except Exception as exc:  # noqa: BLE001 - a tracking outage must not stop the sweep
        log.warning("Could not reopen parent run %s: %s", run_id, exc)


def end(tracking_uri: str, run_id: str, status: str, reason: str | None = None) -> None:
    """End the parent run as ``status``; FAILED / KILLED record why in ``failure_reason``.

    A FINISHED end drops the ``failure_reason`` of an earlier, resumed stop.
    """
    try:
        client = _client(tracking_uri)
        if reason is not None:
            client.set_tag(run_id, "failure_reason", reason[:4000])
        elif "failure_reason" in client.get_run(run_id).data.tags:
            client.delete_tag(run_id, "failure_reason")
        client.set_terminated(run_id, status)
    except Exception as exc:  # noqa: BLE001 - the sweep's own error must not be masked
        log.warning("Could not end parent run %s %s: %s", run_id, status, exc)


def log_utilisation(tracking_uri: str, run_id: str, fraction: float) -> None:
    """Log ``sweep/worker_utilisation`` (busy / (workers x wall) of this sweep process)."""
    try:
        _client(tracking_uri).log_metric(run_id, "sweep/worker_utilisation", float(fraction))
    except Exception as exc:  # noqa: BLE001 - a tracking outage must not stop the sweep
        log.warning("Could not log the worker utilisation on parent run %s: %s", run_id, exc)
