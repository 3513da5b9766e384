"""The ``swifttrack_optuna`` Hydra sweeper: ask/tell over the configured Hydra launcher.

See ``sweeps/README.md`` for the trial lifecycle, the job channel and resume semantics.
"""

from __future__ import annotations

import importlib
import logging
import math
import os
import threading
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import optuna
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.utils import JobReturn, JobStatus
from hydra.plugins.launcher import Launcher
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from hydra_plugins.swifttrack_sweeper import parent_run
from hydra_plugins.swifttrack_sweeper.sampler import seeded_per_trial
from hydra_plugins.swifttrack_sweeper.search_space import (
    SearchSpace,
    SearchSpaceError,
    format_override_value,
    parse_search_space,
)
from omegaconf import DictConfig, ListConfig, OmegaConf
from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution
from optuna.exceptions import UpdateFinishedTrialError
from optuna.storages._heartbeat import is_heartbeat_enabled
from optuna.trial import TrialState

from swifttrack.config import mask_secrets
from swifttrack.training.trial import (
    JOURNAL_URL_PREFIX,
    PRUNER_ATTR,
    STORAGE_ENV,
    instantiate_pruner,
    open_storage,
)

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
#: Study user attr: MLflow run id of the study's parent run.
MLFLOW_PARENT_ATTR = "mlflow_parent_run_id"
#: Seconds a process that loaded a fresh study waits for its creator's parent run id.
PARENT_WAIT_S = 60.0
#: Trial system attr holding a UNIX time, for storages without native heartbeats (journal).
HEARTBEAT_SYSTEM_ATTR = "swifttrack:heartbeat"
#: Trial user attr set by jobs: the trial's MLflow run id (closed by the sweeper if left RUNNING).
MLFLOW_RUN_ATTR = "mlflow_run_id"

_FINISHED = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)


class SweepFailureRateError(RuntimeError):
    """Too many trials of the study FAILed: the sweep stops."""


def _absolute_sqlite_url(url: str) -> str:
    """Make a relative ``sqlite:///rel/path`` absolute and create its folder."""
    prefix = "sqlite:///"
    if not url.startswith(prefix) or url == "sqlite:///:memory:":
        return url
    path = Path(url[len(prefix) :])
    if not path.is_absolute():
        path = Path.cwd() / path
    path.parent.mkdir(parents=True, exist_ok=True)
    return prefix + str(path)


def _quote(value: str) -> str:
    """Quote a string for the override grammar."""
    escaped = value.replace("\\", "\\\\").replace("'", "\\'")
    return f"'{escaped}'"


def _to_container(cfg: Any) -> Any:
    if isinstance(cfg, (DictConfig, ListConfig)):
        return OmegaConf.to_container(cfg, resolve=True)
    return cfg


class Tally:
    """Counts of the study's trials, as the sweeper counts them toward ``n_trials``.

    Stale-requeued and discarded trials are left out of every count.

    Args:
        trials: All trials of the study.
    """

    def __init__(self, trials: Sequence[optuna.trial.FrozenTrial]) -> None:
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


class _HeartbeatThread:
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


class SwiftTrackOptunaSweeper(Sweeper):
    """Hydra sweeper running an Optuna study with ask/tell through the configured launcher.

    Args are the fields of ``SwiftTrackOptunaSweeperConf`` (see its docstring).
    """

    def __init__(
        self,
        sampler: Any,
        direction: Any,
        storage: Any,
        study_name: str,
        n_trials: int,
        n_jobs: int,
        max_failure_rate: float,
        pruner: Any,
        params: Mapping[str, Any] | None,
        custom_search_space: str | None,
        heartbeat_interval: int,
        grace_period: int,
        poll_interval: float,
        sweep_dir: str | None,
        mlflow_parent: bool,
        mlflow_experiment: str | None,
        mlflow_tracking_uri: str,
    ) -> None:
        if n_trials < 1:
            raise ValueError(f"hydra.sweeper.n_trials must be >= 1, but got {n_trials=}.")
        if n_jobs < 1:
            raise ValueError(f"hydra.sweeper.n_jobs must be >= 1, but got {n_jobs=}.")
        if not 0.0 <= max_failure_rate <= 1.0:
            raise ValueError(
                f"hydra.sweeper.max_failure_rate must be in [0, 1], but got {max_failure_rate=}."
            )
        if heartbeat_interval < 1 or grace_period <= heartbeat_interval:
            raise ValueError(
                "hydra.sweeper needs heartbeat_interval >= 1 and grace_period > heartbeat_interval,"
                f" but got {heartbeat_interval=}, {grace_period=}."
            )
        if not study_name:
            raise ValueError(f"hydra.sweeper.study_name must be set, but got {study_name=}.")
        directions = (
            list(direction) if isinstance(direction, (list, tuple, ListConfig)) else [direction]
        )
        for d in directions:
            if str(d) not in ("minimize", "maximize"):
                raise ValueError(
                    f"hydra.sweeper.direction entries must be 'minimize' or 'maximize', "
                    f"but got {d!r}."
                )
        self.directions = [str(d) for d in directions]
        self.sampler_cfg = sampler
        self.storage_cfg = storage
        self.study_name = study_name
        self.n_trials = int(n_trials)
        self.n_jobs = int(n_jobs)
        self.max_failure_rate = float(max_failure_rate)
        self.pruner_cfg = pruner
        self.params = _to_container(params) or {}
        self.custom_search_space = custom_search_space
        self.heartbeat_interval = int(heartbeat_interval)
        self.grace_period = int(grace_period)
        self.poll_interval = float(poll_interval)
        self.sweep_dir_cfg = sweep_dir
        self.mlflow_parent = bool(mlflow_parent)
        self.mlflow_experiment = mlflow_experiment
        self.mlflow_tracking_uri = mlflow_tracking_uri

        self.hydra_context: HydraContext | None = None
        self.config: DictConfig | None = None
        self.launcher: Launcher | None = None
        self.job_idx = 0

    def setup(
        self,
        *,
        hydra_context: HydraContext,
        task_function: TaskFunction,
        config: DictConfig,
    ) -> None:
        """Store the context and instantiate the configured launcher."""
        from hydra.core.plugins import Plugins

        self.hydra_context = hydra_context
        self.config = config
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config
        )

    # ------------------------------------------------------------------ building blocks

    def _mask_config_secrets(self) -> None:
        """Mask URL passwords in the Hydra overrides and ``hydra.sweeper`` of the master config.

        Hydra re-composes every job's config from ``hydra.overrides.hydra`` and saves it in the
        job's ``.hydra/hydra.yaml`` (and the sweeper saves ``multirun.yaml``); the sweeper has
        read its settings already, so the copies only need the masked form.
        """
        from omegaconf import open_dict, read_write

        assert self.config is not None
        node = self.config.hydra
        with read_write(node), open_dict(node):
            node.overrides.hydra = [mask_secrets(str(o)) for o in node.overrides.hydra]
            for key in ("storage", "mlflow_tracking_uri"):
                # An interpolation (``${oc.env:...}``) is kept: it is saved unresolved.
                raw = node.sweeper._get_node(key) if key in node.sweeper else None
                if raw is not None and not raw._is_interpolation():
                    value = raw._value()
                    if isinstance(value, str):
                        node.sweeper[key] = mask_secrets(value)

    def _close_orphan_runs(self, study: optuna.Study) -> None:
        """End the MLflow runs of FAILed trials still RUNNING (closing failed during an outage)."""
        for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)):
            if t.user_attrs.get(DISCARDED_ATTR):
                continue
            stale = bool(t.user_attrs.get(STALE_ATTR))
            self._close_mlflow_run(
                t,
                "KILLED" if stale else "FAILED",
                f"optuna trial {t.number}: {t.user_attrs.get(FAIL_REASON_ATTR, 'FAILED')}",
            )

    def _tracking_uri(self) -> str:
        return os.environ.get("MLFLOW_TRACKING_URI") or _absolute_sqlite_url(
            self.mlflow_tracking_uri
        )

    def _close_mlflow_run(self, frozen: optuna.trial.FrozenTrial, status: str, reason: str) -> None:
        """End the trial's MLflow run as ``status`` if it is still RUNNING (best effort).

        The run is the one named by the trial's ``mlflow_run_id`` user attr, else a RUNNING run
        tagged with the study and the trial number (a job killed before it set the attr).
        """
        if not self.mlflow_parent:
            return
        try:
            from mlflow.tracking import MlflowClient

            client = MlflowClient(tracking_uri=self._tracking_uri())
            run_id = frozen.user_attrs.get(MLFLOW_RUN_ATTR)
            runs = []
            if run_id:
                runs = [client.get_run(str(run_id))]
            else:
                exp_ids = [e.experiment_id for e in client.search_experiments(max_results=1000)]
                runs = client.search_runs(
                    exp_ids,
                    filter_string=(
                        f"tags.optuna_study = '{self.study_name}' "
                        f"and tags.optuna_trial = '{frozen.number}'"
                    ),
                    max_results=10,
                )
            for run in runs:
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

    def _make_storage(self) -> tuple[optuna.storages.BaseStorage | None, str]:
        """Build the storage and the URL the jobs use to open it ('' if not shareable).

        The jobs' URL has its password masked (``user:***@``); the full URL is exported as
        ``SWIFTTRACK_OPTUNA_STORAGE`` for the processes this sweeper starts (local, joblib,
        submitit launchers; SLURM's sbatch exports the submitting environment by default).
        """
        storage, url = self._make_storage_unmasked()
        masked = mask_secrets(url)
        if masked != url:
            os.environ[STORAGE_ENV] = url
        return storage, masked

    def _make_storage_unmasked(self) -> tuple[optuna.storages.BaseStorage | None, str]:
        cfg = self.storage_cfg
        if cfg is None or cfg == "":
            log.warning("No storage: in-memory study, no resume, no pruning channel for jobs.")
            return None, ""
        if isinstance(cfg, str):
            url = _absolute_sqlite_url(cfg)
            if url.startswith(JOURNAL_URL_PREFIX):
                return open_storage(url), url
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                storage = open_storage(
                    url, heartbeat_interval=self.heartbeat_interval, grace_period=self.grace_period
                )
            return storage, url
        from hydra.utils import instantiate

        storage = instantiate(cfg)
        if isinstance(storage, optuna.storages.RDBStorage):
            return storage, storage.url
        if isinstance(storage, optuna.storages.JournalStorage):
            backend = getattr(storage, "_backend", None)
            path = getattr(backend, "_file_path", None)
            if path is not None:
                return storage, JOURNAL_URL_PREFIX + str(Path(path).resolve())
        log.warning(
            "Storage %s has no URL the jobs can open: no pruning channel.", type(storage).__name__
        )
        return storage, ""

    def _make_sampler(self, space: SearchSpace) -> optuna.samplers.BaseSampler:
        from hydra.utils import instantiate

        cfg = _to_container(self.sampler_cfg) or {"_target_": "optuna.samplers.TPESampler"}
        target = str(cfg.get("_target_", ""))
        if target.endswith("GridSampler") and "search_space" not in cfg:
            cfg["search_space"] = _grid_from_space(space)
        # Every sweep process builds its own sampler: a seeded one draws per (seed, trial number).
        return seeded_per_trial(instantiate(cfg), cfg.get("seed"))

    def _name_metrics(self, study: optuna.Study) -> None:
        """Name the study's objectives after the task's ``objective`` key (a swept fixed
        value or the config's), so optuna-dashboard shows ``d10f/add``, not "Objective 0"."""
        assert self.config is not None
        raw = (self.params or {}).get("objective", self.config.get("objective"))
        if raw is None:
            return
        if isinstance(raw, str):
            names = [n.strip() for n in raw.strip("[]").split(",") if n.strip()]
        else:
            names = [str(n) for n in raw]
        if len(names) == len(self.directions):
            try:
                # Experimental since Optuna 3.2 but what optuna-dashboard reads (study.
                # metric_names): the warning it gives every sweep is silenced here only.
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                    study.set_metric_names(names)
            except Exception as err:  # noqa: BLE001 - cosmetic; never stop a sweep for it
                log.warning("could not name the study's metrics %s: %s", names, err)

    def _sweep_dir(self) -> Path:
        assert self.config is not None
        if self.sweep_dir_cfg:
            return Path(self.sweep_dir_cfg).absolute()
        return (Path(str(self.config.hydra.sweep.dir)) / self.study_name).absolute()

    def _fail_and_requeue_stale(self, study: optuna.Study) -> int:
        """Fail the study's stale RUNNING trials and re-enqueue their params.

        Returns:
            How many trials this process failed and re-enqueued.
        """
        storage = study._storage
        if is_heartbeat_enabled(storage):
            stale_ids = storage._get_stale_trial_ids(study._study_id)  # type: ignore[attr-defined]
        elif isinstance(storage, optuna.storages.InMemoryStorage):
            return 0
        else:
            now = time.time()
            stale_ids = []
            for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
                beat = t.system_attrs.get(HEARTBEAT_SYSTEM_ATTR)
                if beat is None and t.datetime_start is not None:
                    beat = t.datetime_start.timestamp()
                if beat is not None and now - float(beat) > self.grace_period:
                    stale_ids.append(t._trial_id)
        n_requeued = 0
        for trial_id in stale_ids:
            try:
                frozen = storage.get_trial(trial_id)
                if frozen.state != TrialState.RUNNING:
                    continue
                storage.set_trial_user_attr(trial_id, STALE_ATTR, True)
                storage.set_trial_user_attr(
                    trial_id,
                    FAIL_REASON_ATTR,
                    f"stale: no heartbeat for more than {self.grace_period} s "
                    "(sweep process killed?); params re-enqueued",
                )
                if not storage.set_trial_state_values(trial_id, state=TrialState.FAIL):
                    continue
            except UpdateFinishedTrialError:
                continue  # Another process failed it first; that one re-enqueues it.
            study.enqueue_trial(
                frozen.params, user_attrs={REQUEUED_FROM_ATTR: frozen.number}, skip_if_exists=False
            )
            n_requeued += 1
            log.warning(
                "Trial %d was stale (RUNNING without heartbeat): FAILed and re-enqueued %s.",
                frozen.number,
                frozen.params,
            )
            self._close_mlflow_run(
                frozen,
                "KILLED",
                f"optuna trial {frozen.number} stale: no heartbeat for {self.grace_period} s "
                "(worker killed?); re-run as a new trial",
            )
        return n_requeued

    def _is_surplus(self, study: optuna.Study, trial: optuna.trial.Trial) -> bool:
        """True if the counted trials numbered below ``trial`` already make the total."""
        ahead = sum(
            1 for t in Tally(study.get_trials(deepcopy=False)).counted if t.number < trial.number
        )
        return ahead >= self.n_trials

    def _output_dir(self) -> Path | None:
        """The task's ``paths.output_dir`` (experiment artifacts go under it), if it has one."""
        assert self.config is not None
        try:
            value = OmegaConf.select(self.config, "paths.output_dir")
        except Exception:  # noqa: BLE001 - an app without the project's paths group
            return None
        return Path(str(value)) if value else None

    def _settings(self, space: SearchSpace) -> dict[str, Any]:
        """The study's fixed settings, logged once as params of its parent run."""
        sampler = _to_container(self.sampler_cfg) or {}
        pruner = _to_container(self.pruner_cfg) or {}
        settings: dict[str, Any] = {
            "study_name": self.study_name,
            "directions": ",".join(self.directions),
            "sampler": sampler.get("_target_", "optuna.samplers.TPESampler"),
            "sampler_seed": sampler.get("seed"),
            "pruner": pruner.get("_target_", "none"),
        }
        settings.update({f"space/{k}": str(d) for k, d in space.distributions.items()})
        settings.update({f"fixed/{o.split('=', 1)[0]}": o.split("=", 1)[-1] for o in space.fixed})
        return settings

    def _mlflow_parent_run_id(
        self, study: optuna.Study, created: bool, space: SearchSpace
    ) -> tuple[str, str]:
        """Get or create the study's parent MLflow run; returns (run id, tracking URI).

        The process that created the study in the storage creates the parent run and
        records its id as a study user attr; cooperating processes that loaded the study
        wait for that attr (up to ``PARENT_WAIT_S``) while the study has no trials yet.
        The storage's unique study name is the arbiter: one parent run a study, none
        deleted, and a new study always gets a new run. A study that has trials but no
        attr (made with ``mlflow_parent=false``, or its creator died first) takes the
        oldest parent run tagged with its name, or a new one.
        """
        uri = self._tracking_uri()
        if not created:
            deadline = time.monotonic() + PARENT_WAIT_S
            while True:
                existing = study.user_attrs.get(MLFLOW_PARENT_ATTR)
                if existing:
                    return str(existing), uri
                if time.monotonic() > deadline or study.get_trials(deepcopy=False):
                    log.warning(
                        "Study %r has no %s attr; adopting or creating its parent run.",
                        self.study_name,
                        MLFLOW_PARENT_ATTR,
                    )
                    break
                time.sleep(0.2)
        from swifttrack.training.tracking_store import init_store, unique_run_name

        name = self.mlflow_experiment or self.study_name
        client, experiment_id = init_store(uri, name, self._output_dir())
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
            run_id = min(runs, key=lambda r: (r.info.start_time, r.info.run_id)).info.run_id
        else:
            run_id = client.create_run(
                experiment_id,
                run_name=unique_run_name(client, experiment_id, self.study_name),
                tags={
                    "swifttrack.optuna_study": self.study_name,
                    "swifttrack.role": "optuna_parent",
                },
            ).info.run_id
            log.info("Created MLflow parent run %s in experiment %r.", run_id, name)
            parent_run.log_settings(uri, run_id, self._settings(space))
        study.set_user_attr(MLFLOW_PARENT_ATTR, run_id)
        return run_id, uri

    def _job_overrides(
        self,
        trial: optuna.trial.Trial,
        space: SearchSpace,
        storage_url: str,
        sweep_dir: Path,
        mlflow: tuple[str, str],
    ) -> list[str]:
        overrides = list(space.fixed)
        for name, value in trial.params.items():
            key = space.keys.get(name, name)
            overrides.append(f"{key}={format_override_value(value)}")
        run_id, tracking_uri = mlflow
        overrides += [
            f"++optuna_trial.storage={_quote(storage_url)}",
            f"++optuna_trial.study_name={_quote(self.study_name)}",
            f"++optuna_trial.trial_id={trial._trial_id}",
            f"++optuna_trial.number={trial.number}",
            f"++optuna_trial.mlflow_parent_run_id={_quote(run_id)}",
            f"++optuna_trial.mlflow_tracking_uri={_quote(mask_secrets(tracking_uri))}",
            f"hydra.sweep.dir={_quote(str(sweep_dir))}",
            f"hydra.sweep.subdir=trial_{trial.number}",
        ]
        return overrides

    def _check_values(self, value: Any) -> tuple[list[float] | None, str | None]:
        """Validate a job's return value; returns (values, None) or (None, fail reason)."""
        n = len(self.directions)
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

    def _fail(self, study: optuna.Study, trial: optuna.trial.Trial, reason: str) -> None:
        reason = mask_secrets(reason)
        log.warning("Trial %d FAILED: %s", trial.number, reason)
        trial.set_user_attr(FAIL_REASON_ATTR, reason)
        study.tell(trial, state=TrialState.FAIL)
        # A job that lost its tracking server could not end its run: end it FAILED here.
        self._close_mlflow_run(
            study._storage.get_trial(trial._trial_id), "FAILED", f"trial FAILED: {reason}"
        )

    def _tell(self, study: optuna.Study, trial: optuna.trial.Trial, ret: JobReturn) -> None:
        if ret.status == JobStatus.COMPLETED:
            values, reason = self._check_values(ret._return_value)
            if reason is not None:
                self._fail(study, trial, reason)
                return
            study.tell(trial, values if len(values) > 1 else values[0])
            log.info("Trial %d COMPLETE: %s %s", trial.number, values, trial.params)
            return
        exc = ret._return_value
        if isinstance(exc, optuna.TrialPruned):
            study.tell(trial, state=TrialState.PRUNED)
            log.info("Trial %d PRUNED: %s", trial.number, exc)
            return
        self._fail(study, trial, f"{type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ the sweep

    def sweep(self, arguments: list[str]) -> list[optuna.trial.FrozenTrial]:
        """Run trials until the study has ``n_trials`` finished ones.

        Args:
            arguments: The command-line overrides (swept ones extend the search space).

        Returns:
            All trials of the study at the end.

        Raises:
            SweepFailureRateError: If FAIL / finished exceeds ``max_failure_rate``.
            SearchSpaceError: If a parameter cannot be mapped onto a distribution.
        """
        assert self.config is not None and self.launcher is not None
        assert self.hydra_context is not None
        self._mask_config_secrets()
        parser = OverridesParser.create(config_loader=self.hydra_context.config_loader)
        space = parse_search_space(self.params, list(arguments), parser)
        custom_fn = _import_callable(self.custom_search_space) if self.custom_search_space else None

        storage, storage_url = self._make_storage()
        pruner = instantiate_pruner(_to_container(self.pruner_cfg))
        sampler = self._make_sampler(space)
        try:
            study = optuna.create_study(
                storage=storage,
                sampler=sampler,
                pruner=pruner,
                study_name=self.study_name,
                directions=self.directions,
            )
            created = True  # The storage makes exactly one cooperating process the creator.
        except optuna.exceptions.DuplicatedStudyError:
            study = optuna.load_study(
                study_name=self.study_name, storage=storage, sampler=sampler, pruner=pruner
            )
            created = False
        if [d.name.lower() for d in study.directions] != self.directions:
            raise ValueError(
                f"Study {self.study_name!r} exists with directions "
                f"{[d.name.lower() for d in study.directions]}, but got {self.directions}."
            )
        study.set_user_attr(PRUNER_ATTR, _to_container(self.pruner_cfg))
        self._name_metrics(study)
        mlflow = (
            self._mlflow_parent_run_id(study, created, space) if self.mlflow_parent else ("", "")
        )
        if mlflow[0]:
            parent_run.reopen(mlflow[1], mlflow[0])

        sweep_dir = self._sweep_dir()
        sweep_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(self.config, sweep_dir / "multirun.yaml")
        log.info(
            "Study %r: %d trial(s) in total, %d in flight at once, sweep dir %s",
            self.study_name,
            self.n_trials,
            self.n_jobs,
            sweep_dir,
        )

        heartbeat = _HeartbeatThread(study._storage, self.heartbeat_interval)
        heartbeat.start()
        try:
            self._run(study, space, custom_fn, storage_url, sweep_dir, mlflow, heartbeat)
            self._close_orphan_runs(study)
            if mlflow[0]:
                # The study total is reached: close the parent run (a resume reopens it,
                # MLflow accepts children of a finished parent).
                parent_run.end(mlflow[1], mlflow[0], "FINISHED")
        except BaseException as err:
            if mlflow[0]:
                status = "FAILED" if isinstance(err, Exception) else "KILLED"
                parent_run.end(mlflow[1], mlflow[0], status, f"{type(err).__name__}: {err}")
            raise
        finally:
            heartbeat.stop()
            self._write_results(study, sweep_dir)
        return study.get_trials()

    def _run(
        self,
        study: optuna.Study,
        space: SearchSpace,
        custom_fn: Any,
        storage_url: str,
        sweep_dir: Path,
        mlflow: tuple[str, str],
        heartbeat: _HeartbeatThread,
    ) -> None:
        assert self.launcher is not None
        while True:
            self._fail_and_requeue_stale(study)
            tally = Tally(study.get_trials(deepcopy=False))
            if tally.finished and tally.failed / tally.finished > self.max_failure_rate:
                raise SweepFailureRateError(
                    f"Study {self.study_name!r}: {tally.failed} of {tally.finished} finished "
                    f"trials FAILed ({tally.failed / tally.finished:.0%}), more than "
                    f"max_failure_rate={self.max_failure_rate}; see the trials' "
                    f"'{FAIL_REASON_ATTR}' user attr. {tally.summary()}"
                )
            if tally.finished >= self.n_trials:
                return
            slots = min(self.n_jobs, self.n_trials - tally.finished - tally.running)
            if slots <= 0:
                log.debug("Remaining trials are in flight elsewhere; waiting.")
                time.sleep(self.poll_interval)
                continue

            batch: list[tuple[optuna.trial.Trial, list[str]]] = []
            for _ in range(slots):
                with warnings.catch_warnings():
                    # We run our own heartbeat thread around ask/tell, not Study.optimize.
                    warnings.filterwarnings("ignore", message="Heartbeat of storage")
                    trial = study.ask(fixed_distributions=space.distributions)
                heartbeat.add(trial._trial_id)
                if self._is_surplus(study, trial):
                    heartbeat.remove(trial._trial_id)
                    trial.set_user_attr(DISCARDED_ATTR, True)
                    trial.set_user_attr(FAIL_REASON_ATTR, "discarded: study total reached")
                    study.tell(trial, state=TrialState.FAIL)
                    break
                if custom_fn is not None:
                    custom_fn(self.config, trial)
                batch.append(
                    (trial, self._job_overrides(trial, space, storage_url, sweep_dir, mlflow))
                )
            if not batch:
                continue
            try:
                self.validate_batch_is_legal([o for _, o in batch])
            except Exception:
                for trial, _ in batch:
                    heartbeat.remove(trial._trial_id)
                    trial.set_user_attr(DISCARDED_ATTR, True)
                    trial.set_user_attr(FAIL_REASON_ATTR, "discarded: overrides do not compose")
                    study.tell(trial, state=TrialState.FAIL)
                raise
            try:
                returns = self.launcher.launch([o for _, o in batch], initial_job_idx=self.job_idx)
            except Exception as exc:
                log.exception("The launcher failed on a batch of %d trial(s).", len(batch))
                returns = [exc] * len(batch)  # type: ignore[list-item]
            self.job_idx += len(batch)
            for (trial, _), ret in zip(batch, returns, strict=True):
                heartbeat.remove(trial._trial_id)
                try:
                    if isinstance(ret, BaseException):
                        self._fail(study, trial, f"launcher error {type(ret).__name__}: {ret}")
                    else:
                        self._tell(study, trial, ret)
                except (UpdateFinishedTrialError, ValueError) as exc:
                    # Another process judged the trial stale (missed heartbeats) and
                    # re-enqueued it; its outcome here is dropped.
                    log.warning("Trial %d already finished elsewhere: %s", trial.number, exc)
            if mlflow[0]:
                parent_run.log_progress(mlflow[1], mlflow[0], study, sweep_dir)

    def _write_results(self, study: optuna.Study, sweep_dir: Path) -> None:
        tally = Tally(study.get_trials(deepcopy=False))
        log.info("Study %r: %s", self.study_name, tally.summary())
        complete = [t for t in tally.counted if t.state == TrialState.COMPLETE]
        if not complete:
            log.warning(
                "Study %r has no COMPLETE trial: no best.yaml / pareto_front.yaml.", self.study_name
            )
            return
        if len(self.directions) == 1:
            best = study.best_trial
            result = {
                "study_name": self.study_name,
                "direction": self.directions[0],
                "number": best.number,
                "value": best.value,
                "params": best.params,
                "user_attrs": best.user_attrs,
            }
            OmegaConf.save(OmegaConf.create(result), sweep_dir / "best.yaml")
            log.info("Best trial %d: value %s, params %s", best.number, best.value, best.params)
            return
        front = [
            {"number": t.number, "values": t.values, "params": t.params} for t in study.best_trials
        ]
        OmegaConf.save(
            OmegaConf.create(
                {"study_name": self.study_name, "directions": self.directions, "trials": front}
            ),
            sweep_dir / "pareto_front.yaml",
        )
        log.info("Pareto front of %d trial(s):", len(front))
        for row in front:
            log.info(
                "  trial %d: values %s, params %s", row["number"], row["values"], row["params"]
            )


def _import_callable(path: str) -> Any:
    module_name, _, attr = path.rpartition(".")
    if not module_name:
        raise ValueError(f"custom_search_space must be 'module.function', but got {path!r}.")
    fn = getattr(importlib.import_module(module_name), attr, None)
    if not callable(fn):
        raise ValueError(f"custom_search_space {path!r} is not a callable.")
    return fn


def _grid_from_space(space: SearchSpace) -> dict[str, list[Any]]:
    """The GridSampler search space of the discrete parameters."""
    grid: dict[str, list[Any]] = {}
    for name, dist in space.distributions.items():
        if isinstance(dist, CategoricalDistribution):
            grid[name] = list(dist.choices)
        elif isinstance(dist, IntDistribution) and not dist.log:
            grid[name] = list(range(dist.low, dist.high + 1, dist.step))
        elif isinstance(dist, FloatDistribution) and dist.step is not None:
            n = round((dist.high - dist.low) / dist.step) + 1
            grid[name] = [dist.low + i * dist.step for i in range(n)]
        else:
            raise SearchSpaceError(
                f"Parameter {name!r}: GridSampler needs choice() or range(), but got {dist}."
            )
    return grid
