"""A training run's MLflow record, start to end: the store, the run's logger and its life.

One home for the run's lifecycle on the training side: :func:`init_store` (one-time store
initialisation, explicit experiment ids), :class:`RunLogger` (what a run logs) and
:func:`recorded_run` (the run's block: FINISHED when it ends, KILLED when pruned or
terminated by SIGTERM or Ctrl-C, FAILED with a ``failure_reason`` and ``traceback`` tag
when anything else raises, a NaN loss included; whatever it logged before stays). The
study's own parent run is the sweeper's (``hydra_plugins/swifttrack_sweeper/mlflow_link.py``
and ``parent_run.py``), which reaches this side only through ``sweeps_api``.

Parallel processes that create the same experiment at once can misfile runs into the
Default experiment or race on a fresh SQLite schema, so the store is initialised under a
file lock and every run is started with an explicit experiment id. The run's block runs
under a SIGTERM handler that turns the signal into :class:`RunKilled`; inputs (datasets,
caches, pretrained trunks) are prepared before it, never under it.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import math
import os
import signal
import time
import traceback
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from swifttrack.config import mask_secrets

log = logging.getLogger(__name__)

#: Attempts of one MLflow call before it raises; the waits between them (1, 2, 4, 8, 10 s)
#: ride out a tracking server restart of up to ~25 s on top of MLflow's own HTTP retries
#: (``MLFLOW_HTTP_REQUEST_MAX_RETRIES`` / ``MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR``).
RETRY_ATTEMPTS = 6


def retry_call(fn, *args, **kwargs):
    """Call ``fn`` and retry it on any error (a tracking server restarting), then raise."""
    delay = 1.0
    for attempt in range(RETRY_ATTEMPTS):
        try:
            return fn(*args, **kwargs)
        except Exception as err:  # noqa: BLE001 - any transport error
            if attempt == RETRY_ATTEMPTS - 1:
                raise
            log.warning(
                "MLflow call %s failed (%s); retrying in %.0f s",
                getattr(fn, "__name__", fn),
                mask_secrets(str(err))[:300],
                delay,
            )
            time.sleep(delay)
            delay = min(delay * 2, 10.0)
    return None


def _sqlite_path(uri: str) -> Path | None:
    if uri.startswith("sqlite:///"):
        return Path(uri[len("sqlite:///") :])
    return None


@contextlib.contextmanager
def _store_lock(uri: str) -> Iterator[None]:
    """Exclusive lock beside a SQLite store (no-op for servers, which serialise themselves)."""
    path = _sqlite_path(uri)
    if path is None:
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


#: Experiment tag of the kind of an experiment (GenAI or model training) in MLflow 3; without
#: it the UI guesses one from the experiment's runs and traces and may write it back.
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
#: The tag's value for model training: the experiment opens on its runs table.
EXPERIMENT_KIND = "custom_model_development"
#: Query of the MLflow 3 UI's Model-training view: its GenAI / Model training switch is a
#: setting of the browser (``workflowType``, default GenAI) that the experiment tag does not move.
UI_TRAINING_VIEW = "workflowType=machine_learning"
#: Folder of the experiments' artifacts under the outputs folder: ``<outputs>/mlartifacts/<exp>``.
ARTIFACTS_DIR = "mlartifacts"
#: Tracking URI schemes whose server chooses where artifacts go (no client-side location).
_SERVER_SCHEMES = ("http://", "https://", "databricks")


def artifact_location(tracking_uri: str, experiment: str, output_dir: Path | None) -> str | None:
    """The ``file://`` URI of an experiment's artifacts, or None where the server decides.

    Args:
        tracking_uri: MLflow tracking URI.
        experiment: experiment name (one folder under ``<output_dir>/mlartifacts``).
        output_dir: the outputs folder (``paths.output_dir``); None: beside a SQLite store's
            file, else MLflow's default (``./mlruns`` of the working directory).
    """
    if tracking_uri.startswith(_SERVER_SCHEMES):
        return None
    if output_dir is None:
        db = _sqlite_path(tracking_uri)
        if db is None:
            return None
        output_dir = db.parent
    folder = experiment.replace("/", "_").replace("\\", "_")
    return (Path(output_dir).absolute() / ARTIFACTS_DIR / folder).as_uri()


def _get_or_create_experiment(client, experiment: str, location: str | None) -> str:
    exp = retry_call(client.get_experiment_by_name, experiment)
    if exp is not None:
        return exp.experiment_id
    try:
        return client.create_experiment(
            experiment,
            artifact_location=location,
            tags={EXPERIMENT_KIND_TAG: EXPERIMENT_KIND},
        )
    except Exception:  # created meanwhile by another host on a server store
        exp = retry_call(client.get_experiment_by_name, experiment)
        if exp is None:
            raise
        return exp.experiment_id


def _check_experiment(client, exp_id: str, location: str | None) -> None:
    """Tag an older experiment as model training; warn when its artifacts live elsewhere."""
    exp = retry_call(client.get_experiment, exp_id)
    if EXPERIMENT_KIND_TAG not in exp.tags:
        retry_call(client.set_experiment_tag, exp_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND)
    if location is not None and exp.artifact_location.rstrip("/") != location.rstrip("/"):
        log.warning(
            "MLflow experiment %r (id %s) keeps its artifacts at %s, not %s: it was created "
            "before, or by another outputs folder; runs still log there.",
            exp.name,
            exp_id,
            exp.artifact_location,
            location,
        )


@contextmanager
def _env_kept(name: str) -> Iterator[None]:
    """The environment variable ``name`` as it was before the block (set or unset) after it."""
    previous = os.environ.get(name)
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = previous


@contextmanager
def quiet_downloads() -> Iterator[None]:
    """MLflow's artifact progress bar off for the block (one bar a file floods a report's
    log: local copies need none); the setting as it was afterwards."""
    from mlflow.environment_variables import MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR as BAR

    with _env_kept(BAR.name):
        os.environ[BAR.name] = "false"
        yield


def init_store(tracking_uri: str, experiment: str, output_dir: Path | None = None):
    """Create the store (once) and the experiment; return ``(client, experiment_id)``.

    A new experiment keeps its artifacts under ``<output_dir>/mlartifacts/<experiment>``
    (local stores; a server chooses its own) and is tagged as model training, so the MLflow
    UI opens it on its runs table.

    Args:
        tracking_uri: MLflow tracking URI (``sqlite:///...``, ``http://...``, a folder).
        experiment: experiment name.
        output_dir: the outputs folder (``paths.output_dir``); see :func:`artifact_location`.
    """
    import mlflow
    from mlflow.tracking import MlflowClient

    location = artifact_location(tracking_uri, experiment, output_dir)
    with _store_lock(tracking_uri):
        # set_tracking_uri also exports MLFLOW_TRACKING_URI; a later run in this process
        # (a multirun, a test) would then resolve its logger.tracking_uri to this store.
        with _env_kept("MLFLOW_TRACKING_URI"):
            mlflow.set_tracking_uri(tracking_uri)
        client = MlflowClient(tracking_uri=tracking_uri)
        exp_id = _get_or_create_experiment(client, experiment, location)
        _check_experiment(client, exp_id, location)
    log.info(
        "MLflow store %s, experiment %r (id %s)", mask_secrets(tracking_uri), experiment, exp_id
    )
    return client, exp_id


def ui_base(tracking_uri: str) -> str:
    """Where the MLflow UI of ``tracking_uri`` is: the server itself for an ``http(s)``
    store, else the local address ``mlflow ui`` serves on."""
    return (
        tracking_uri.rstrip("/")
        if tracking_uri.startswith(("http://", "https://"))
        else ("http://127.0.0.1:5000")
    )


def mlflow_ui_command(tracking_uri: str) -> str:
    """The command that serves the MLflow UI of ``tracking_uri`` (an ``http(s)`` store is
    served already: its address, password masked), a SQLite store named by its absolute
    path so that the command works from any folder."""
    if tracking_uri.startswith(("http://", "https://")):
        return f"served at {mask_secrets(tracking_uri)}"
    return f"mlflow ui --backend-store-uri {absolute_sqlite(tracking_uri)} --host 127.0.0.1"


def absolute_sqlite(uri: str) -> str:
    """``uri`` with a relative SQLite path (``sqlite:///outputs/x.db``, relative to this
    process's folder) made absolute, for a printed command that works from any folder;
    any other URI as it is."""
    db = _sqlite_path(uri)
    return f"sqlite:///{db.resolve()}" if db is not None and not db.is_absolute() else uri


def ui_url(tracking_uri: str, experiment: str, base: str = "http://127.0.0.1:5000") -> str:
    """Address of ``experiment``'s runs table in the MLflow UI at ``base`` (Model-training view).

    Falls back to the experiment list when the store has no such experiment (yet).
    """
    from mlflow.tracking import MlflowClient

    base = base.rstrip("/")
    db = _sqlite_path(tracking_uri)
    if db is not None and not db.exists():  # opening it would create an empty store
        return f"{base}/#/experiments?{UI_TRAINING_VIEW}"
    try:
        exp = MlflowClient(tracking_uri=tracking_uri).get_experiment_by_name(experiment)
    except Exception as err:  # noqa: BLE001 - an address to print, never a reason to fail
        log.warning("MLflow store %s: %s", mask_secrets(tracking_uri), err)
        exp = None
    if exp is None:
        return f"{base}/#/experiments?{UI_TRAINING_VIEW}"
    return f"{base}/#/experiments/{exp.experiment_id}/runs?{UI_TRAINING_VIEW}"


def unique_run_name(client, experiment_id: str, name: str) -> str:
    """``name``, or ``name-2``, ``name-3``... when the experiment has a run of that name."""
    runs = retry_call(
        client.search_runs,
        [experiment_id],
        filter_string=f"attributes.run_name LIKE '{name.replace(chr(39), '')}%'",
        max_results=5000,
    )
    taken = {r.info.run_name for r in runs}
    if name not in taken:
        return name
    n = 2
    while f"{name}-{n}" in taken:
        n += 1
    return f"{name}-{n}"


class RunLogger:
    """A started MLflow run; metrics are sent in batches (``log_batch``), never one by one.

    Args:
        client: ``MlflowClient``.
        run_id: the run's id.
    """

    def __init__(self, client, run_id: str):
        self.client = client
        self.run_id = run_id

    @classmethod
    def start(
        cls,
        client,
        experiment_id: str,
        run_name: str | None,
        tags: Mapping[str, str],
        parent_run_id: str | None = None,
    ) -> RunLogger:
        all_tags = {k: mask_secrets(str(v)) for k, v in tags.items()}
        if parent_run_id:
            all_tags["mlflow.parentRunId"] = parent_run_id
        run = retry_call(client.create_run, experiment_id, tags=all_tags, run_name=run_name)
        return cls(client, run.info.run_id)

    def _retry(self, fn, *args, **kwargs):
        """Retry a call a few times (a tracking server restarting), then raise."""
        return retry_call(fn, *args, **kwargs)

    def log_params(self, params: Mapping[str, str]) -> None:
        from mlflow.entities import Param

        items = [Param(k[:250], str(v)[:6000]) for k, v in params.items()]
        for i in range(0, len(items), 100):
            self._retry(self.client.log_batch, self.run_id, params=items[i : i + 100])

    def log_metrics(self, metrics: Mapping[str, float], step: int = 0) -> None:
        """Log finite metrics in one batch; non-finite values are skipped with a warning."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        items = []
        for k, v in metrics.items():
            v = float(v)
            if not math.isfinite(v):
                log.warning("metric %s=%r is not finite: not logged", k, v)
                continue
            items.append(Metric(k, v, now, step))
        for i in range(0, len(items), 500):
            self._retry(self.client.log_batch, self.run_id, metrics=items[i : i + 500])

    def set_tags(self, tags: Mapping[str, str]) -> None:
        from mlflow.entities import RunTag

        items = [RunTag(k, mask_secrets(str(v))[:5000]) for k, v in tags.items()]
        self._retry(self.client.log_batch, self.run_id, tags=items)

    def log_artifact(self, path: Path, artifact_path: str | None = None) -> None:
        self._retry(self.client.log_artifact, self.run_id, str(path), artifact_path)

    def end(self, status: str = "FINISHED") -> None:
        self._retry(self.client.set_terminated, self.run_id, status)


class RunKilled(RuntimeError):
    """The run received SIGTERM."""


class StopRequested(BaseException):
    """A stop request (SIGTERM, or Ctrl-C inside Lightning) that ends the whole command, not
    only its current job. A ``BaseException``, like ``KeyboardInterrupt``: Hydra's job
    runner records an ``Exception`` as that job's failure and launches the next job, so a
    multirun would go on; this one passes through it, and the sweeper's workers."""

    #: The exit status of a command stopped so (128 + SIGTERM, as the shell reports it).
    EXIT_STATUS = 128 + signal.SIGTERM


def _on_sigterm(signum, frame):  # pragma: no cover - exercised by the soak benchmark
    raise RunKilled(f"received signal {signum}")


@contextmanager
def recorded_run(
    cfg: DictConfig, name: str, tags: Mapping[str, str], reporter: Any = None
) -> Iterator[RunLogger]:
    """Start an MLflow run, yield its logger, end it with the status its block earned.

    Args:
        cfg: the composed config (``logger.tracking_uri``, ``logger.experiment``,
            ``paths.output_dir``).
        name: the run's name (made unique in the experiment with a ``-2``, ``-3`` suffix).
        tags: its tags at start.
        reporter: the ``TrialReporter`` inside a study (the run becomes a child of the
            study's MLflow run and the trial records its run id), else None.

    Raises:
        RunKilled: SIGTERM arrived inside the block; anything the block raises, re-raised.
    """
    client, exp_id = init_store(
        cfg.logger.tracking_uri, cfg.logger.experiment, Path(cfg.paths.output_dir)
    )
    run = RunLogger.start(
        client,
        exp_id,
        unique_run_name(client, exp_id, name),
        dict(tags),
        parent_run_id=reporter.mlflow_parent_run_id if reporter else None,
    )
    if reporter is not None:
        reporter.set_user_attr("mlflow_run_id", run.run_id)
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    status = "FAILED"
    try:
        yield run
        status = "FINISHED"
    except BaseException as err:
        status, end_tags = _ending(err)
        run.set_tags({**end_tags, **(getattr(reporter, "pruned", None) or {})})
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
        try:
            run.end(status)
        except Exception as err:  # noqa: BLE001 - never mask the run's own error
            log.error("could not mark MLflow run %s %s: %s", run.run_id, status, err)


def _ending(err: BaseException) -> tuple[str, dict[str, str]]:
    """The status and tags of a run ended by ``err``: KILLED (pruned, SIGTERM, Ctrl-C) with
    an ``end_reason``, else FAILED with a ``failure_reason`` and the traceback."""
    import optuna

    reason = f"{type(err).__name__}: {err}"
    if isinstance(err, optuna.TrialPruned):
        return "KILLED", {"end_reason": f"pruned by the sweeper: {err}"[:4000]}
    if isinstance(err, RunKilled | KeyboardInterrupt):
        return "KILLED", {"end_reason": reason[:4000]}
    return "FAILED", {"failure_reason": reason[:4000], "traceback": traceback.format_exc()[-4000:]}
