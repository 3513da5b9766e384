"""The sweeper's side of the config: its settings checked, secrets masked, the jobs' overrides.

``check_settings`` validates the ``hydra.sweeper`` fields once, naming the field;
``mask_config_secrets`` keeps URL passwords out of every saved config; ``job_overrides`` are
the overrides a trial's job receives (the job channel, see ``sweeps/README.md``).
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import optuna
from hydra_plugins.swifttrack_sweeper.search_space import SearchSpace, format_override_value
from omegaconf import DictConfig, ListConfig, OmegaConf, open_dict, read_write

from swifttrack.sweeps_api import mask_secrets


def to_container(cfg: Any) -> Any:
    """A plain (resolved) container of an OmegaConf node; anything else as it is."""
    if isinstance(cfg, (DictConfig, ListConfig)):
        return OmegaConf.to_container(cfg, resolve=True)
    return cfg


def check_settings(
    n_trials: int,
    n_jobs: int,
    max_failure_rate: float,
    heartbeat_interval: int,
    grace_period: int,
    study_name: str,
    direction: Any,
) -> list[str]:
    """Validate the ``hydra.sweeper`` numbers; return the directions as a list of strings.

    Raises:
        ValueError: Naming the ``hydra.sweeper`` field and the value it got.
    """
    if n_trials < 1:
        raise ValueError(f"hydra.sweeper.n_trials must be >= 1, but got {n_trials=}.")
    if n_jobs < 1:
        raise ValueError(f"hydra.sweeper.n_jobs must be >= 1, but got {n_jobs=}.")
    if not 0.0 <= max_failure_rate <= 1.0:
        raise ValueError(
            f"hydra.sweeper.max_failure_rate must be in [0, 1], but got {max_failure_rate=}."
        )
    if heartbeat_interval < 1 or grace_period <= heartbeat_interval:
        raise ValueError(
            "hydra.sweeper needs heartbeat_interval >= 1 and grace_period > heartbeat_interval,"
            f" but got {heartbeat_interval=}, {grace_period=}."
        )
    if not study_name:
        raise ValueError(f"hydra.sweeper.study_name must be set, but got {study_name=}.")
    is_list = isinstance(direction, (list, tuple, ListConfig))
    directions = list(direction) if is_list else [direction]
    for d in directions:
        if str(d) not in ("minimize", "maximize"):
            raise ValueError(
                f"hydra.sweeper.direction entries must be 'minimize' or 'maximize', but got {d!r}."
            )
    return [str(d) for d in directions]


def import_callable(path: str) -> Any:
    """The function ``module.function`` of ``hydra.sweeper.custom_search_space``."""
    module_name, _, attr = path.rpartition(".")
    if not module_name:
        raise ValueError(f"custom_search_space must be 'module.function', but got {path!r}.")
    fn = getattr(importlib.import_module(module_name), attr, None)
    if not callable(fn):
        raise ValueError(f"custom_search_space {path!r} is not a callable.")
    return fn


def mask_config_secrets(config: DictConfig) -> None:
    """Mask URL passwords in the Hydra overrides and ``hydra.sweeper`` of the master config.

    Hydra re-composes every job's config from ``hydra.overrides.hydra`` and saves it in the
    job's ``.hydra/hydra.yaml`` (and the sweeper saves ``multirun.yaml``); the sweeper has
    read its settings already, so the copies only need the masked form.
    """
    node = config.hydra
    with read_write(node), open_dict(node):
        node.overrides.hydra = [mask_secrets(str(o)) for o in node.overrides.hydra]
        for key in ("storage", "mlflow_tracking_uri"):
            # An interpolation (``${oc.env:...}``) is kept: it is saved unresolved.
            raw = node.sweeper._get_node(key) if key in node.sweeper else None
            if raw is not None and not raw._is_interpolation():
                value = raw._value()
                if isinstance(value, str):
                    node.sweeper[key] = mask_secrets(value)


def output_dir(config: DictConfig) -> Path | None:
    """The task's ``paths.output_dir`` (experiment artifacts go under it), if it has one."""
    try:
        value = OmegaConf.select(config, "paths.output_dir")
    except Exception:  # noqa: BLE001 - an app without the project's paths group
        return None
    return Path(str(value)) if value else None


def study_settings(
    study_name: str, directions: list[str], sampler_cfg: Any, pruner_cfg: Any, space: SearchSpace
) -> dict[str, Any]:
    """The study's fixed settings, logged once as params of its parent run."""
    sampler = to_container(sampler_cfg) or {}
    pruner = to_container(pruner_cfg) or {}
    settings: dict[str, Any] = {
        "study_name": study_name,
        "directions": ",".join(directions),
        "sampler": sampler.get("_target_", "optuna.samplers.TPESampler"),
        "sampler_seed": sampler.get("seed"),
        "pruner": pruner.get("_target_", "none"),
    }
    settings.update({f"space/{k}": str(d) for k, d in space.distributions.items()})
    settings.update({f"fixed/{o.split('=', 1)[0]}": o.split("=", 1)[-1] for o in space.fixed})
    return settings


def _quote(value: str) -> str:
    """Quote a string for the override grammar."""
    escaped = value.replace("\\", "\\\\").replace("'", "\\'")
    return f"'{escaped}'"


def job_overrides(
    trial: optuna.trial.Trial,
    space: SearchSpace,
    study_name: str,
    storage_url: str,
    sweep_dir: Path,
    mlflow_parent: tuple[str, str],
) -> list[str]:
    """The overrides of a trial's job: the fixed ones, the sampled ones, the channel's.

    Args:
        trial: The asked trial.
        space: The search space (fixed overrides, parameter name -> config key).
        study_name: The study's name.
        storage_url: The storage URL the job opens (password masked), '' if not shareable.
        sweep_dir: The study's output folder; the job runs in ``trial_<number>`` under it.
        mlflow_parent: ``(parent run id, tracking URI)``, ``("", "")`` without a parent run.
    """
    overrides = list(space.fixed)
    for name, value in trial.params.items():
        key = space.keys.get(name, name)
        overrides.append(f"{key}={format_override_value(value)}")
    run_id, tracking_uri = mlflow_parent
    overrides += [
        f"++optuna_trial.storage={_quote(storage_url)}",
        f"++optuna_trial.study_name={_quote(study_name)}",
        f"++optuna_trial.trial_id={trial._trial_id}",
        f"++optuna_trial.number={trial.number}",
        f"++optuna_trial.mlflow_parent_run_id={_quote(run_id)}",
        f"++optuna_trial.mlflow_tracking_uri={_quote(mask_secrets(tracking_uri))}",
        f"hydra.sweep.dir={_quote(str(sweep_dir))}",
        f"hydra.sweep.subdir=trial_{trial.number}",
    ]
    return overrides
