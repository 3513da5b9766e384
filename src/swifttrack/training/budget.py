"""A training run's budget: ``trainer.max_steps`` optimizer steps (validation at fixed
steps), the optional weight average, the wall-clock safety cap ``trainer.max_time_min``, and
the tags that say which of them ended the run."""

from __future__ import annotations

import logging
from typing import Any

from omegaconf import DictConfig

log = logging.getLogger(__name__)


def trainer_budget(cfg: DictConfig) -> dict[str, Any]:
    """The Lightning Trainer's budget arguments: ``trainer.max_steps`` optimizer steps,
    validation every ``trainer.val_every_steps`` steps (not per epoch, so early stopping's
    patience counts validations at fixed steps), ``trainer.max_epochs`` if set (else none).
    """
    tr = cfg.trainer
    return dict(
        max_steps=int(tr.max_steps),
        max_epochs=int(tr.max_epochs) if tr.get("max_epochs") else -1,
        val_check_interval=int(tr.val_every_steps),
        check_val_every_n_epoch=None,
        limit_train_batches=tr.get("limit_train_batches") or 1.0,
        deterministic="warn",  # CPU ops are deterministic; on CUDA a few only warn
    )


def weight_average(cfg: DictConfig) -> list[Any]:
    """An exponential moving average of the weights, or nothing (``trainer.ema_decay: null``).

    Validation, the checkpoints and the returned model use the average; training updates
    the raw weights.
    """
    decay = cfg.trainer.get("ema_decay")
    if decay is None:
        return []
    from lightning.pytorch.callbacks import EMAWeightAveraging

    return [EMAWeightAveraging(decay=float(decay))]


def time_cap(cfg: DictConfig) -> Any:
    """The wall-clock safety cap, ``trainer.max_time_min`` minutes (None: no cap), as a
    Lightning ``Timer``: checked after every optimizer step."""
    from lightning.pytorch.callbacks import Timer

    minutes = cfg.trainer.get("max_time_min")
    return Timer(duration={"minutes": float(minutes)}, verbose=False) if minutes else None


def budget_tags(cfg: DictConfig, steps: int, timer: Any) -> dict[str, str]:
    """Tags that say what ended training: ``budget_exhausted`` is ``steps`` (the step budget
    ``trainer.max_steps`` was spent), ``time`` (the safety cap ``trainer.max_time_min`` hit
    first: the result depends on the machine's speed and load, and a warning says so) or
    ``early_stopping`` (patience, or ``trainer.max_epochs`` if set, ran out first);
    ``train_steps`` is the optimizer steps run.

    Args:
        cfg: the composed config.
        steps: optimizer steps run (``trainer.global_step``).
        timer: the run's ``Timer`` from :func:`time_cap`, or None.
    """
    max_steps = int(cfg.trainer.max_steps)
    if steps >= max_steps:
        ended = "steps"
    elif timer is not None and timer.time_remaining() is not None and timer.time_remaining() <= 0:
        ended = "time"
        log.warning(
            "training stopped by the time cap trainer.max_time_min=%s after %d of "
            "trainer.max_steps=%d steps: this result depends on the machine's speed and load; "
            "raise trainer.max_time_min or lower trainer.max_steps",
            cfg.trainer.max_time_min,
            steps,
            max_steps,
        )
    else:
        ended = "early_stopping"
    return {"budget_exhausted": ended, "train_steps": str(steps)}
