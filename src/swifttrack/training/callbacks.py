"""Lightning callbacks: per-epoch MLflow logging in one batch, and Optuna pruning."""

from __future__ import annotations

import math

import lightning.pytorch as pl


class MlflowEpochLogger(pl.Callback):
    """Send the epoch's loss components, balancer weights and validation metrics to MLflow
    (one ``log_batch`` per epoch) and report the objective to the sweeper's trial.

    Args:
        run: a :class:`swifttrack.training.tracking_store.RunLogger`.
        reporter: the Optuna trial reporter, or None outside a sweep.
        objective: the single objective's metric name (pruning needs one), or None.
    """

    def __init__(self, run, reporter=None, objective: str | None = None):
        self.run = run
        self.reporter = reporter
        self.objective = objective

    def on_validation_end(self, trainer: pl.Trainer, pl_module) -> None:
        # After the module's on_validation_epoch_end, which fills epoch_metrics.
        if trainer.sanity_checking:
            return
        metrics = dict(pl_module.epoch_metrics)
        epoch = trainer.current_epoch
        self.run.log_metrics(metrics, step=epoch)
        if self.reporter is None or self.objective is None:
            return
        key = "val_loss" if self.objective == "val_loss" else f"epoch/{self.objective}"
        value = metrics.get(key)
        if value is not None and math.isfinite(value):
            self.reporter.report(value, epoch)  # raises optuna.TrialPruned when told to stop
