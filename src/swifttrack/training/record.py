"""A training run's MLflow record, start to end: :func:`recorded_run`.

The run is FINISHED when its block ends, KILLED when pruned or terminated (SIGTERM,
Ctrl-C) and FAILED with a ``failure_reason`` and ``traceback`` tag when anything else
raises (a NaN loss included); whatever it logged before stays. The block runs under a
SIGTERM handler that turns the signal into :class:`RunKilled`; inputs (datasets, caches,
pretrained trunks) are prepared before it, never under it.
"""

from __future__ import annotations

import logging
import signal
import traceback
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from swifttrack.training.mlflow_store import RunLogger, init_store, unique_run_name

log = logging.getLogger(__name__)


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
