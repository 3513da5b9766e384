"""The ``swifttrack_optuna`` Hydra sweeper: ask/tell over the configured Hydra launcher.

This module is the sweep loop. The trial lifecycle (heartbeats, stale trials, requeue,
outcomes) is :mod:`.lifecycle`, the study's storage, sampler and result files
:mod:`.study`, the link to MLflow :mod:`.mlflow_link` (and :mod:`.parent_run`). What the
plugin uses of the app comes through ``swifttrack.sweeps_api`` only. See
``sweeps/README.md`` for the trial lifecycle, the job channel and resume semantics.
"""

from __future__ import annotations

import logging
import threading
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import optuna
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.plugins.launcher import Launcher
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from hydra_plugins.swifttrack_sweeper import lifecycle, settings, workers
from hydra_plugins.swifttrack_sweeper import study as study_setup
from hydra_plugins.swifttrack_sweeper.lifecycle import (  # noqa: F401 - re-exported
    FAIL_REASON_ATTR,
    REQUEUED_FROM_ATTR,
    STALE_ATTR,
    HeartbeatThread,
    SweepFailureRateError,
    Tally,
)
from hydra_plugins.swifttrack_sweeper.mlflow_link import MlflowLink
from hydra_plugins.swifttrack_sweeper.search_space import SearchSpace, parse_search_space
from omegaconf import DictConfig, OmegaConf

from swifttrack.sweeps_api import (
    PRUNER_ATTR,
    absolute_sqlite,
    instantiate_pruner,
    mask_secrets,
    mlflow_ui_command,
)

log = logging.getLogger(__name__)

#: A launched trial and the overrides of its job.
Batch = list[tuple[optuna.trial.Trial, list[str]]]


class _Sweep:
    """What one ``sweep()`` call works on: the study, its search space, the custom search
    space function (or None), the storage URL the jobs open ('' if not shareable), the sweep
    folder and the heartbeat thread. (Not a dataclass: Hydra's plugin scan executes this
    module outside ``sys.modules``, where ``dataclasses`` cannot resolve annotations.)"""

    def __init__(
        self,
        study: optuna.Study,
        space: SearchSpace,
        custom_fn: Any,
        storage_url: str,
        sweep_dir: Path,
        heartbeat: HeartbeatThread,
    ) -> None:
        self.study = study
        self.space = space
        self.custom_fn = custom_fn
        self.storage_url = storage_url
        self.sweep_dir = sweep_dir
        self.heartbeat = heartbeat
        self.utilisation = workers.Utilisation(1)
        self.slots: workers.ProcessSlots | None = None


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
        self.directions = settings.check_settings(
            n_trials, n_jobs, max_failure_rate, heartbeat_interval, grace_period, study_name,
            direction,
        )  # fmt: skip
        self.sampler_cfg = sampler
        self.storage_cfg = storage
        self.study_name = study_name
        self.n_trials = int(n_trials)
        self.n_jobs = int(n_jobs)
        self.max_failure_rate = float(max_failure_rate)
        self.pruner_cfg = pruner
        self.params = settings.to_container(params) or {}
        self.custom_search_space = custom_search_space
        self.heartbeat_interval = int(heartbeat_interval)
        self.grace_period = int(grace_period)
        self.poll_interval = float(poll_interval)
        self.sweep_dir_cfg = sweep_dir
        self.mlflow = MlflowLink(
            bool(mlflow_parent), study_name, mlflow_experiment, mlflow_tracking_uri
        )
        self.hydra_context: HydraContext | None = None
        self.config: DictConfig | None = None
        self.launcher: Launcher | None = None
        self.job_idx = 0
        # Guards the study, the job counter and MLflow between the worker threads.
        self._lock = threading.Lock()
        self._compose_lock = threading.Lock()  # Hydra's config loader, one worker at a time
        self._progress_lock = threading.Lock()  # the parent run's progress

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

    def _make_sampler(self, space: SearchSpace) -> optuna.samplers.BaseSampler:
        return study_setup.make_sampler(settings.to_container(self.sampler_cfg), space)

    def _name_metrics(self, study: optuna.Study) -> None:
        """Name the study's objectives after the task's ``objective`` key."""
        assert self.config is not None
        raw = (self.params or {}).get("objective", self.config.get("objective"))
        study_setup.name_metrics(study, raw, len(self.directions))

    def _sweep_dir(self) -> Path:
        assert self.config is not None
        if self.sweep_dir_cfg:
            return Path(self.sweep_dir_cfg).absolute()
        return (Path(str(self.config.hydra.sweep.dir)) / self.study_name).absolute()

    def _job_overrides(
        self, trial: optuna.trial.Trial, space: SearchSpace, storage_url: str, sweep_dir: Path
    ) -> list[str]:
        return settings.job_overrides(
            trial, space, self.study_name, storage_url, sweep_dir, self.mlflow.parent
        )

    def _open_study(self, space: SearchSpace) -> tuple[optuna.Study, str]:
        """Create or load the study, name its metrics, open its parent run; (study, jobs' URL)."""
        storage, storage_url = study_setup.make_storage(
            self.storage_cfg, self.heartbeat_interval, self.grace_period
        )
        pruner = instantiate_pruner(settings.to_container(self.pruner_cfg))
        sampler = self._make_sampler(space)
        study, created = study_setup.create_or_load(
            self.study_name, self.directions, storage, sampler, pruner
        )
        study.set_user_attr(PRUNER_ATTR, settings.to_container(self.pruner_cfg))
        self._name_metrics(study)
        study_settings = settings.study_settings(
            self.study_name, self.directions, self.sampler_cfg, self.pruner_cfg, space
        )
        self.mlflow.open_parent(study, created, study_settings, settings.output_dir(self.config))
        return study, storage_url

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
        settings.mask_config_secrets(self.config)
        parser = OverridesParser.create(config_loader=self.hydra_context.config_loader)
        space = parse_search_space(self.params, list(arguments), parser)
        custom_fn = None
        if self.custom_search_space:
            custom_fn = settings.import_callable(self.custom_search_space)
        study, storage_url = self._open_study(space)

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
        heartbeat = HeartbeatThread(study._storage, self.heartbeat_interval)
        heartbeat.start()
        done = False
        try:
            self._run(_Sweep(study, space, custom_fn, storage_url, sweep_dir, heartbeat))
            self.mlflow.close_orphan_runs(study)
            # The study total is reached: close the parent run (a resume reopens it).
            self.mlflow.end_parent("FINISHED")
            done = True
        except BaseException as err:
            status = "FAILED" if isinstance(err, Exception) else "KILLED"
            self.mlflow.end_parent(status, f"{type(err).__name__}: {err}")
            raise
        finally:
            heartbeat.stop()
            study_setup.write_results(study, self.directions, sweep_dir)
        if done:
            log.info("%s", self._closing_block(study, storage_url, sweep_dir))
        return study.get_trials()

    def _jobs_tracking_uri(self) -> str | None:
        """The MLflow store the jobs log to (the app's ``logger.tracking_uri``), if any."""
        try:
            uri = OmegaConf.select(self.config, "logger.tracking_uri", default=None)
        except Exception:  # noqa: BLE001 - an interpolation only a job resolves
            return None
        return str(uri) if uri else None

    def _closing_block(self, study: optuna.Study, storage_url: str, sweep_dir: Path) -> str:
        """What a finished study ends with: its tally, the best trial (or the Pareto front's
        size), where its results are, and the commands that show it and its runs."""
        tally = Tally(study.get_trials(deepcopy=False))
        states = ", ".join(
            f"{name} {n}" for name, n in sorted((s.name, n) for s, n in tally.by_state.items()) if n
        )
        lines = [f"Study {self.study_name!r} done: {tally.finished} trial(s) ({states})."]
        complete = [t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
        if complete and len(self.directions) == 1:
            best = study.best_trial
            lines.append(f"  best     trial {best.number}: {best.value:.4g} with {best.params}")
        elif complete:
            lines.append(f"  Pareto   {len(study.best_trials)} trial(s) on the front")
        results = "best.yaml" if len(self.directions) == 1 else "pareto_front.yaml"
        lines.append(f"  folder   {sweep_dir}  ({results})")
        lines.append(f"  Optuna   optuna-dashboard {mask_secrets(absolute_sqlite(storage_url))}")
        uri = self.mlflow.tracking_uri() if self.mlflow.enabled else self._jobs_tracking_uri()
        if uri:
            lines.append(f"  MLflow   {mlflow_ui_command(uri)}")
        return "\n".join(lines)

    def _run(self, sw: _Sweep) -> None:
        """Run the workers until the study total is reached (:mod:`.workers`)."""
        assert self.launcher is not None
        n = workers.worker_count(self.launcher, self.n_jobs)
        workers.share_cores(self.launcher, n)
        sw.utilisation = workers.Utilisation(n)
        if workers.ProcessSlots.wanted(self.launcher, n):
            sw.slots = workers.ProcessSlots(self.launcher, n)
        stop = threading.Event()
        try:
            workers.run_workers(lambda i: self._work(sw, i, stop), n, stop)
        finally:
            if sw.slots is not None:
                sw.slots.close()
            sw.utilisation.stop()
            log.info("Study %r: %s", self.study_name, sw.utilisation.summary())
            self.mlflow.log_utilisation(sw.utilisation.fraction)

    def _work(self, sw: _Sweep, worker: int, stop: threading.Event) -> None:
        """One worker: ask a trial, launch it alone, tell its outcome; until the study
        total is reached (or ``stop`` is set by another worker's error)."""
        while not stop.is_set():
            with self._lock:
                end_run = self.mlflow.end_trial_run
                lifecycle.fail_and_requeue_stale(sw.study, self.grace_period, end_run)
                tally = Tally(sw.study.get_trials(deepcopy=False))
                lifecycle.check_failure_rate(tally, self.max_failure_rate, self.study_name)
                if tally.finished >= self.n_trials:
                    return
                free = self.n_trials - tally.finished - tally.running
                batch = self._ask_batch(sw, 1) if free > 0 else None
            if batch is None:
                log.debug("Remaining trials are in flight elsewhere; waiting.")
                stop.wait(self.poll_interval)
                continue
            if not batch:
                continue
            started = time.monotonic()
            self._launch_and_tell(sw, batch, worker)
            sw.utilisation.add(worker, time.monotonic() - started)
            with self._progress_lock:  # MLflow I/O, off the study's lock
                self.mlflow.log_progress(sw.study, sw.sweep_dir)

    def _ask_batch(self, sw: _Sweep, slots: int) -> Batch:
        """Ask up to ``slots`` trials (fewer once the study total is reached elsewhere)."""
        batch: Batch = []
        for _ in range(slots):
            with warnings.catch_warnings():
                # We run our own heartbeat thread around ask/tell, not Study.optimize.
                warnings.filterwarnings("ignore", message="Heartbeat of storage")
                trial = sw.study.ask(fixed_distributions=sw.space.distributions)
            sw.heartbeat.add(trial._trial_id)
            if lifecycle.is_surplus(sw.study, trial, self.n_trials):
                sw.heartbeat.remove(trial._trial_id)
                lifecycle.discard(sw.study, trial, "study total reached")
                break
            if sw.custom_fn is not None:
                sw.custom_fn(self.config, trial)
            overrides = self._job_overrides(trial, sw.space, sw.storage_url, sw.sweep_dir)
            batch.append((trial, overrides))
        return batch

    def _launch_and_tell(self, sw: _Sweep, batch: Batch, worker: int = 0) -> None:
        """Launch one batch of jobs (in ``worker``'s process slot when the sweep has
        :class:`~.workers.ProcessSlots`) and tell each trial its outcome."""
        assert self.launcher is not None
        with self._compose_lock:  # not the study's lock: the other workers ask and tell
            try:
                self.validate_batch_is_legal([o for _, o in batch])
            except Exception:
                for trial, _ in batch:
                    sw.heartbeat.remove(trial._trial_id)
                    lifecycle.discard(sw.study, trial, "overrides do not compose")
                raise
        with self._lock:
            job_idx = self.job_idx
            self.job_idx += len(batch)
        try:
            if sw.slots is not None:
                ((_, overrides),) = batch
                returns = sw.slots.launch(worker, overrides, job_idx)
            else:
                returns = self.launcher.launch([o for _, o in batch], initial_job_idx=job_idx)
        except Exception as exc:
            log.exception("The launcher failed on a batch of %d trial(s).", len(batch))
            returns = [exc] * len(batch)  # type: ignore[list-item]
        except BaseException as exc:  # a stop request (SIGTERM, Ctrl-C): the study ends here
            with self._lock:
                for trial, _ in batch:
                    sw.heartbeat.remove(trial._trial_id)
                    lifecycle.stopped(sw.study, trial, f"{type(exc).__name__}: {exc}")
            raise
        with self._lock:
            for (trial, _), ret in zip(batch, returns, strict=True):
                sw.heartbeat.remove(trial._trial_id)
                lifecycle.tell_return(
                    sw.study, trial, ret, len(self.directions), self.mlflow.end_trial_run
                )
