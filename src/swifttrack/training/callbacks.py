"""Lightning callbacks: per-validation MLflow logging in one batch, Optuna pruning, and a
progress bar that counts optimizer steps to the budget."""

from __future__ import annotations

import math
import sys

import lightning.pytorch as pl
from tqdm.auto import tqdm


class StepProgress(pl.Callback):
    """One bar for the run: optimizer steps against ``trainer.max_steps`` with its ETA, the
    latest training loss and ``val_loss`` (Lightning's own bar counts the batches of an
    epoch, and a run here is one long epoch of a sampler, so its total says nothing).

    Args:
        desc: the bar's label (the run's name).
        enabled: False draws nothing (``trainer.progress=false``: sweeps, ``make run``).
    """

    def __init__(self, desc: str, enabled: bool = True) -> None:
        self.desc, self.enabled = desc, enabled
        self.bar: tqdm | None = None
        self._post: dict[str, str] = {}

    def on_train_start(self, trainer: pl.Trainer, pl_module) -> None:
        if self.enabled:
            total = trainer.max_steps if trainer.max_steps and trainer.max_steps > 0 else None
            self.bar = tqdm(total=total, desc=self.desc, unit="step", file=sys.stderr,
                            dynamic_ncols=True, initial=trainer.global_step)  # fmt: skip

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module, outputs, batch, idx) -> None:
        if self.bar is None:
            return
        loss = trainer.callback_metrics.get("loss")
        if loss is not None:
            self._post["loss"] = f"{float(loss):.4g}"
        self.bar.set_postfix(self._post, refresh=False)
        self.bar.update(trainer.global_step - self.bar.n)

    def on_validation_end(self, trainer: pl.Trainer, pl_module) -> None:
        val = trainer.callback_metrics.get("val_loss")
        if self.bar is not None and val is not None and not trainer.sanity_checking:
            self._post["val_loss"] = f"{float(val):.4g}"

    def on_train_end(self, trainer: pl.Trainer, pl_module) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def on_exception(self, trainer: pl.Trainer, pl_module, exception: BaseException) -> None:
        self.on_train_end(trainer, pl_module)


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
        run: a :class:`swifttrack.training.mlflow_store.RunLogger`.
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
