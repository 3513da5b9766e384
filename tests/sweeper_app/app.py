"""Toy Hydra app for the sweeper tests: a quadratic with fake per-epoch reports.

Faults are injected by trial number so tests are deterministic:
``nan_on`` returns NaN, ``raise_on`` raises, ``terrible_on`` reports huge intermediate values
(pruned by a ThresholdPruner), ``slow_on`` sleeps ``slow_s`` in its first epoch.
"""

from __future__ import annotations

import logging
import os
import time

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from swifttrack.training.trial import TrialReporter

log = logging.getLogger(__name__)


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> float | list[float] | None:
    """Return (x - 2)^2 + (y + 1)^2 (and x + y as a 2nd objective when ``multi``)."""
    reporter = TrialReporter.from_config(cfg)
    number = reporter.number if reporter is not None else -1
    objective = (cfg.x - 2.0) ** 2 + (cfg.y + 1.0) ** 2
    for epoch in range(cfg.epochs):
        time.sleep(cfg.slow_s if (number == cfg.slow_on and epoch == 0) else cfg.sleep_s)
        value = objective + (cfg.epochs - 1 - epoch)
        if number == cfg.terrible_on:
            value = 1e6
        if reporter is not None:
            reporter.report(value, step=epoch)
    if reporter is not None:
        reporter.set_user_attr("job_pid", os.getpid())
        reporter.set_user_attr("output_dir", HydraConfig.get().runtime.output_dir)
        if reporter.mlflow_parent_run_id:
            reporter.set_user_attr("seen_parent", reporter.mlflow_parent_run_id)
    if number == cfg.nan_on:
        return float("nan")
    if number == cfg.raise_on:
        raise RuntimeError(f"injected failure in trial {number}")
    if cfg.multi:
        return [objective, cfg.x + cfg.y]
    log.info("objective %s", objective)
    return objective


if __name__ == "__main__":
    main()
