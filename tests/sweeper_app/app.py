"""Toy Hydra app for the sweeper tests: a quadratic with fake per-epoch reports.

Faults are injected by trial number so tests are deterministic:
``nan_on`` returns NaN, ``raise_on`` raises, ``terrible_on`` reports huge intermediate values
(pruned by a ThresholdPruner), ``slow_on`` sleeps ``slow_s`` in its first epoch, ``die_on``
ends its process at once (``os._exit``: a job killed, out of memory). With ``pid_dir`` each
job writes its process id to ``<pid_dir>/<trial number>.pid``.
With ``mlflow=true`` each trial is one MLflow run (experiment ``mlflow_experiment``) logged like
``train()`` logs it: params from the flattened config, the trial's id in the run's tags and
the run id in the trial's ``mlflow_run_id`` user attr, FAILED with ``failure_reason`` on errors.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from swifttrack.config import flatten
from swifttrack.training.speed import train_threads
from swifttrack.training.trial import TrialReporter

log = logging.getLogger(__name__)


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> float | list[float] | None:
    """Return (x - 2)^2 + (y + 1)^2 (and x + y as a 2nd objective when ``multi``)."""
    reporter = TrialReporter.from_config(cfg)
    if not cfg.mlflow:
        return _objective(cfg, reporter, None)
    from swifttrack.training.mlflow_store import RunLogger, init_store

    uri = os.environ.get("MLFLOW_TRACKING_URI") or cfg.optuna_trial.mlflow_tracking_uri
    client, exp_id = init_store(uri, cfg.mlflow_experiment)
    tags = {"app": "sweeper_app"}
    if reporter is not None:
        tags.update(optuna_study=reporter.study_name, optuna_trial=str(reporter.number))
    run = RunLogger.start(
        client, exp_id, None, tags, parent_run_id=reporter and reporter.mlflow_parent_run_id
    )
    if reporter is not None:
        reporter.set_user_attr("mlflow_run_id", run.run_id)
    status = "FAILED"
    try:
        run.log_params(flatten(cfg))
        value = _objective(cfg, reporter, run)
        status = "FINISHED"
        return value
    except BaseException as err:
        run.set_tags({"failure_reason": f"{type(err).__name__}: {err}"[:4000]})
        raise
    finally:
        try:
            run.end(status)
        except Exception as err:  # noqa: BLE001 - keep the job's own error
            log.error("could not end MLflow run %s: %s", run.run_id, err)


def _objective(cfg: DictConfig, reporter: TrialReporter | None, run) -> float | list[float] | None:
    number = reporter.number if reporter is not None else -1
    if cfg.pid_dir:  # where a test finds the job's process
        Path(cfg.pid_dir, f"{number}.pid").write_text(str(os.getpid()))
    objective = (cfg.x - 2.0) ** 2 + (cfg.y + 1.0) ** 2
    for epoch in range(cfg.epochs):
        time.sleep(cfg.slow_s if (number == cfg.slow_on and epoch == 0) else cfg.sleep_s)
        value = objective + (cfg.epochs - 1 - epoch)
        if number == cfg.terrible_on:
            value = 1e6
        if run is not None:
            run.log_metrics({"value": value}, step=epoch)
        if reporter is not None:
            reporter.report(value, step=epoch)
    if reporter is not None:
        reporter.set_user_attr("job_pid", os.getpid())
        reporter.set_user_attr("train_threads", train_threads(None))
        reporter.set_user_attr("output_dir", HydraConfig.get().runtime.output_dir)
        if reporter.mlflow_parent_run_id:
            reporter.set_user_attr("seen_parent", reporter.mlflow_parent_run_id)
    if number == cfg.die_on:
        os._exit(1)
    if number == cfg.nan_on:
        return float("nan")
    if number == cfg.raise_on:
        raise RuntimeError(f"injected failure in trial {number}")
    if cfg.multi:
        return [objective, cfg.x + cfg.y]
    log.info("objective %s", objective)
    return objective


if __name__ == "__main__":
    # A hung sweep prints every thread's stack once (the tests set this below their timeout).
    if os.environ.get("SWEEPER_APP_STACKS_AFTER_S"):
        import faulthandler

        faulthandler.dump_traceback_later(float(os.environ["SWEEPER_APP_STACKS_AFTER_S"]))
    main()
