"""Lightning callbacks: per-validation MLflow logging in one batch, and Optuna pruning."""

from __future__ import annotations

import math

import lightning.pytorch as pl


class MlflowEpochLogger(pl.Callback):
    """Send the loss components and balancer weights (means since the previous validation)
    and the validation metrics to MLflow (one ``log_batch`` per validation) and report the
    objective to the sweeper's trial.

    Both use the optimizer step (``trainer.global_step``) as their step: validation runs
    every ``trainer.val_every_steps`` steps, so a pruner's ``n_warmup_steps`` and the
    metrics' history are in optimizer steps, the same on a fast or a loaded machine.

    The value reported to the pruner is the objective of the checkpoint the run would
    return if it stopped now: the one with the lowest ``val_loss`` so far (the checkpoint
    that training reloads before its final evaluation). A pruner then ranks trials on the
    curve their result comes from, not on the current step's value, which can rise while
    the kept checkpoint stays.

    Args:
        run: a :class:`swifttrack.training.tracking_store.RunLogger`.
        reporter: the Optuna trial reporter, or None outside a sweep.
        objective: the single objective's metric name (pruning needs one), or None.
    """

    def __init__(self, run, reporter=None, objective: str | None = None):
        self.run = run
        self.reporter = reporter
        self.objective = objective
        self._best_loss = math.inf
        self._kept: float | None = None  # the objective at the lowest val_loss so far

    def on_validation_end(self, trainer: pl.Trainer, pl_module) -> None:
        # After the module's on_validation_epoch_end, which fills epoch_metrics.
        if trainer.sanity_checking:
            return
        metrics = dict(pl_module.epoch_metrics)
        step = trainer.global_step
        self.run.log_metrics(metrics, step=step)
        if self.reporter is None or self.objective is None:
            return
        key = "val_loss" if self.objective == "val_loss" else f"epoch/{self.objective}"
        value, loss = metrics.get(key), metrics.get("val_loss", math.nan)
        if value is None or not math.isfinite(value):
            return
        if self._kept is None or (math.isfinite(loss) and loss < self._best_loss):
            self._best_loss, self._kept = loss, value
        self.reporter.report(self._kept, step)  # raises optuna.TrialPruned when told to stop
