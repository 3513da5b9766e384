"""The study a sweep runs: its storage, sampler, creation or loading, and its result files.

The storage's unique study name makes exactly one of several cooperating sweep processes
the study's creator; the others load it. A job opens the same storage through the URL built
here (password masked; the full URL is exported as ``SWIFTTRACK_OPTUNA_STORAGE``).
"""

from __future__ import annotations

import logging
import os
import warnings
from pathlib import Path
from typing import Any

import optuna
from hydra_plugins.swifttrack_sweeper.lifecycle import Tally
from hydra_plugins.swifttrack_sweeper.sampler import seeded_per_trial
from hydra_plugins.swifttrack_sweeper.search_space import SearchSpace, SearchSpaceError
from omegaconf import OmegaConf
from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution
from optuna.trial import TrialState

from swifttrack.sweeps_api import JOURNAL_URL_PREFIX, STORAGE_ENV, mask_secrets, open_storage

log = logging.getLogger(__name__)


def absolute_sqlite_url(url: str) -> str:
    """Make a relative ``sqlite:///rel/path`` absolute and create its folder."""
    prefix = "sqlite:///"
    if not url.startswith(prefix) or url == "sqlite:///:memory:":
        return url
    path = Path(url[len(prefix) :])
    if not path.is_absolute():
        path = Path.cwd() / path
    path.parent.mkdir(parents=True, exist_ok=True)
    return prefix + str(path)


def make_storage(
    cfg: Any, heartbeat_interval: int, grace_period: int
) -> tuple[optuna.storages.BaseStorage | None, str]:
    """Build the storage and the URL the jobs use to open it ('' if not shareable).

    The jobs' URL has its password masked (``user:***@``); the full URL is exported as
    ``SWIFTTRACK_OPTUNA_STORAGE`` for the processes this sweeper starts (local, joblib,
    submitit launchers; SLURM's sbatch exports the submitting environment by default).

    Args:
        cfg: ``hydra.sweeper.storage``: a URL, a ``_target_`` config, or None / '' (in memory).
        heartbeat_interval: Seconds between heartbeats (RDB storages).
        grace_period: Seconds without heartbeat after which a RUNNING trial is stale.
    """
    storage, url = _make_storage_unmasked(cfg, heartbeat_interval, grace_period)
    masked = mask_secrets(url)
    if masked != url:
        os.environ[STORAGE_ENV] = url
    return storage, masked


def _make_storage_unmasked(
    cfg: Any, heartbeat_interval: int, grace_period: int
) -> tuple[optuna.storages.BaseStorage | None, str]:
    if cfg is None or cfg == "":
        log.warning("No storage: in-memory study, no resume, no pruning channel for jobs.")
        return None, ""
    if isinstance(cfg, str):
        url = absolute_sqlite_url(cfg)
        if url.startswith(JOURNAL_URL_PREFIX):
            return open_storage(url), url
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            storage = open_storage(
                url, heartbeat_interval=heartbeat_interval, grace_period=grace_period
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


def make_sampler(cfg: dict[str, Any] | None, space: SearchSpace) -> optuna.samplers.BaseSampler:
    """The sampler of ``hydra.sweeper.sampler`` (default TPE); a grid comes from ``space``."""
    from hydra.utils import instantiate

    cfg = cfg or {"_target_": "optuna.samplers.TPESampler"}
    target = str(cfg.get("_target_", ""))
    if target.endswith("GridSampler") and "search_space" not in cfg:
        cfg["search_space"] = grid_from_space(space)
    # Every sweep process builds its own sampler: a seeded one draws per (seed, trial number).
    return seeded_per_trial(instantiate(cfg), cfg.get("seed"))


def grid_from_space(space: SearchSpace) -> dict[str, list[Any]]:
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


def create_or_load(
    study_name: str,
    directions: list[str],
    storage: optuna.storages.BaseStorage | None,
    sampler: optuna.samplers.BaseSampler,
    pruner: optuna.pruners.BasePruner,
) -> tuple[optuna.Study, bool]:
    """Create the study, or load it if another process (or an earlier sweep) made it.

    Returns:
        ``(study, created)``: ``created`` is True in exactly one cooperating process.

    Raises:
        ValueError: If the existing study's directions differ from ``directions``.
    """
    try:
        study = optuna.create_study(
            storage=storage,
            sampler=sampler,
            pruner=pruner,
            study_name=study_name,
            directions=directions,
        )
        created = True  # The storage makes exactly one cooperating process the creator.
    except optuna.exceptions.DuplicatedStudyError:
        study = optuna.load_study(
            study_name=study_name, storage=storage, sampler=sampler, pruner=pruner
        )
        created = False
    if [d.name.lower() for d in study.directions] != directions:
        raise ValueError(
            f"Study {study_name!r} exists with directions "
            f"{[d.name.lower() for d in study.directions]}, but got {directions}."
        )
    return study, created


def name_metrics(study: optuna.Study, raw: Any, n_directions: int) -> None:
    """Name the study's objectives after the task's ``objective`` key (a swept fixed value or
    the config's), so optuna-dashboard shows ``d10f/add``, not "Objective 0"."""
    if raw is None:
        return
    if isinstance(raw, str):
        names = [n.strip() for n in raw.strip("[]").split(",") if n.strip()]
    else:
        names = [str(n) for n in raw]
    if len(names) != n_directions:
        return
    try:
        # Experimental since Optuna 3.2 but what optuna-dashboard reads (study.
        # metric_names): the warning it gives every sweep is silenced here only.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            study.set_metric_names(names)
    except Exception as err:  # noqa: BLE001 - cosmetic; never stop a sweep for it
        log.warning("could not name the study's metrics %s: %s", names, err)


def write_results(study: optuna.Study, directions: list[str], sweep_dir: Path) -> None:
    """Write ``best.yaml`` (one objective) or ``pareto_front.yaml`` (several) to ``sweep_dir``."""
    tally = Tally(study.get_trials(deepcopy=False))
    log.info("Study %r: %s", study.study_name, tally.summary())
    complete = [t for t in tally.counted if t.state == TrialState.COMPLETE]
    if not complete:
        log.warning(
            "Study %r has no COMPLETE trial: no best.yaml / pareto_front.yaml.", study.study_name
        )
        return
    if len(directions) == 1:
        best = study.best_trial
        result = {
            "study_name": study.study_name,
            "direction": directions[0],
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
            {"study_name": study.study_name, "directions": directions, "trials": front}
        ),
        sweep_dir / "pareto_front.yaml",
    )
    log.info("Pareto front of %d trial(s):", len(front))
    for row in front:
        log.info("  trial %d: values %s, params %s", row["number"], row["values"], row["params"])
