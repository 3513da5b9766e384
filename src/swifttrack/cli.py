"""What the Hydra entries share: an impossible config value ends the command with one line,

    Error: config key 'loss.theta' must be a number in [0, 1], got 2

and exit status 1. With ``HYDRA_FULL_ERROR=1`` nothing is shortened: the error is raised
where it happens and Hydra prints its whole traceback, as it does for its own errors.

- :class:`ValidateCallback` (``hydra.callbacks.validate`` in ``conf/train.yaml``) runs
  :func:`swifttrack.training.build.validate` when a run starts and, for a multirun, on the config of
  every job a basic sweep will launch (its ``hydra.sweeper.params`` and command-line sweeps
  expanded as Hydra's ``BasicSweeper`` does) before the first is launched. Other sweepers
  (``swifttrack_optuna``) sample their values in the jobs: their config is checked as
  composed, and a job that samples an impossible value fails as a trial.
- :func:`one_line_errors` does the same for a block of code (``src/track.py``).

A Hydra callback's exceptions are turned into warnings by Hydra, so the one line is written
here and the command ends with ``SystemExit(1)``, before any job or output folder exists.
"""

from __future__ import annotations

import logging
import os
import sys
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf


def full_error() -> bool:
    """``HYDRA_FULL_ERROR`` is set: errors keep their traceback."""
    return os.environ.get("HYDRA_FULL_ERROR", "") not in ("", "0")


def fail(err: Exception) -> None:
    """Write ``Error: <err>`` to stderr and exit 1."""
    sys.stderr.write(f"Error: {err}\n")
    raise SystemExit(1)


@contextmanager
def one_line_errors(*kinds: type[Exception]) -> Iterator[None]:
    """Turn ``kinds`` (default ``ValueError``, which ``BopFormatError`` is) into one line and
    exit 1; re-raise them unchanged under ``HYDRA_FULL_ERROR=1``."""
    catch = kinds or (ValueError,)
    try:
        yield
    except catch as err:
        if full_error():
            raise
        fail(err)


def basic_sweep_jobs(config: DictConfig) -> list[list[str]] | None:
    """The override lists of the jobs a ``BasicSweeper`` multirun launches (None for another
    sweeper): ``hydra.sweeper.params`` then the command line's task overrides, expanded."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    if not str(OmegaConf.select(config, "hydra.sweeper._target_", default="")).endswith(
        "BasicSweeper"
    ):
        return None
    params = OmegaConf.select(config, "hydra.sweeper.params") or {}
    args = [f"{k}={v}" for k, v in params.items()]
    args += list(OmegaConf.select(config, "hydra.overrides.task", default=[]))
    parsed = OverridesParser.create().parse_overrides(args)
    return [list(job) for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]


class ValidateCallback(Callback):
    """Validate before Hydra starts a job (see the module docstring)."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        if not full_error():
            with one_line_errors():
                _validate(config)

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        if full_error():
            return
        from hydra import compose

        jobs = basic_sweep_jobs(config)
        with one_line_errors():
            if jobs is None:
                _validate(config)
                return
            name = str(config.hydra.job.config_name)
            for overrides in jobs:
                try:
                    _validate(compose(config_name=name, overrides=overrides))
                except ValueError as err:
                    raise ValueError(f"{err} (job {' '.join(overrides)})") from err


def _validate(config: DictConfig) -> None:
    from swifttrack.training.build import validate

    validate(config)


#: Loggers whose INFO lines say nothing a run's reader needs (Lightning's banner lines and
#: advert, each also printed twice through Hydra's handler; MLflow's schema set-up).
QUIET_LOGGERS = (
    "lightning.pytorch.utilities.rank_zero",
    "lightning.fabric.utilities.rank_zero",
    "mlflow.store.db.utils",
    "alembic.runtime.migration",
)
#: Warnings raised inside the libraries by calls of theirs, not ours.
QUIET_WARNINGS = (
    r".*isinstance\(treespec, LeafSpec\)",  # Lightning's own pytree call, torch >= 2.10
    r"Your `IterableDataset` has `__len__` defined",  # our sampler has a length by design
)


def quiet_logs() -> None:
    """The project's logs at INFO, and the library lines of :data:`QUIET_LOGGERS` and
    :data:`QUIET_WARNINGS` off (the project's own warnings and every error stay)."""
    logging.getLogger("swifttrack").setLevel(logging.INFO)
    for name in QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)
    for message in QUIET_WARNINGS:
        warnings.filterwarnings("ignore", message=message)
