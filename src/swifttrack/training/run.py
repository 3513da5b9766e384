"""One training run from a composed Hydra config: inputs prepared first (network, loss,
balancer, trunk, dataset, caches), then the MLflow run (:mod:`swifttrack.training.mlflow_store`)
holding the Lightning fit, the final evaluation and the saved network. :func:`train` is
what ``src/train.py`` calls.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from swifttrack.config import flatten, mask_secrets, objective_names, project_root
from swifttrack.training import reuse
from swifttrack.training.budget import budget_tags, time_cap, trainer_budget, weight_average
from swifttrack.training.build import build_balancer, build_loss, build_model, validate

# build_data, dataset_fingerprint, train_gaps, RunKilled and _on_sigterm: importable here too.
from swifttrack.training.data import (  # noqa: F401
    TrainData,
    build_data,
    dataset_fingerprint,
    loaders,
    train_gaps,
)
from swifttrack.training.mlflow_store import RunKilled, _on_sigterm, recorded_run  # noqa: F401
from swifttrack.training.speed import train_threads

log = logging.getLogger(__name__)

TAG_KEYS = ("backbone", "loss", "balancer", "augmentation", "input_size", "model")


def _git_commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=project_root(),
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def init_trunk(cfg: DictConfig, model: Any, progress: bool = True) -> dict[str, str]:
    """Start the network's trunk as ``backbone.init`` says, building the motion-pretrained
    trunk on first use (before the run: preparing inputs is not part of a run).

    Returns:
        What the run records: tag ``backbone_init`` (``scratch``, ``motion`` or
        ``checkpoint``) and, for ``motion``, ``pretrain_file`` and ``pretrain_hash``; for a
        checkpoint, ``init_checkpoint`` (its path).

    Raises:
        ValueError: a checkpoint that does not fit the network (naming ``backbone.init``).
    """
    from swifttrack.config import backbone_init
    from swifttrack.models import BACKBONES
    from swifttrack.training.pretrain import (
        ensure_pretrained,
        is_trunk_file,
        load_trunk,
        settings_from_config,
    )

    init = backbone_init(cfg.backbone)
    if init == "scratch":
        return {"backbone_init": "scratch"}
    if init == "motion":
        s = settings_from_config(cfg)
        path = ensure_pretrained(Path(cfg.paths.data_dir) / "pretrain", s, progress=progress)
        load_trunk(model, path)
        return {"backbone_init": "motion", "pretrain_file": str(path), "pretrain_hash": s.hash()}
    load_external = BACKBONES.trait(cfg.backbone.name, "external_checkpoint")
    if is_trunk_file(init):
        load_trunk(model, init)
    elif load_external is not None:
        load_external(model.backbone, init)
    else:
        takers = [b for b in BACKBONES.names() if BACKBONES.trait(b, "external_checkpoint")]
        raise ValueError(
            f"config key 'backbone.init' must be a pretrained trunk file for backbone "
            f"{cfg.backbone.name} (a FlowNetPytorch checkpoint is only valid for backbone "
            f"{' or '.join(repr(b) for b in takers)}), got {init!r}"
        )
    return {"backbone_init": "checkpoint", "init_checkpoint": str(init)}


def _output_dir(cfg: DictConfig) -> Path:
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except (ValueError, ImportError):
        out = Path(cfg.paths.output_dir) / "runs" / time.strftime("%Y-%m-%d_%H-%M-%S")
        out = out.with_name(f"{out.name}_{os.getpid()}")
        out.mkdir(parents=True, exist_ok=True)
        return out


def run_name(cfg: DictConfig, reporter: Any = None) -> str:
    """The MLflow run's name: ``logger.run_name`` if set, else what tells the run apart.

    A study trial is ``<study>-t<number>``, a table row ``table<table>-<row>-s<seed>``
    (``tags.table`` / ``tags.row`` of ``sweeps/``), any other run
    ``<backbone>-<loss>-<balancer>-s<seed>``. MLflow's own random names would all be equal:
    ``seed_everything`` seeds the generator it draws them from.

    Args:
        cfg: the composed config.
        reporter: the run's ``TrialReporter`` inside a study, else None.
    """
    if cfg.logger.get("run_name"):
        return str(cfg.logger.run_name)
    if reporter is not None:
        return f"{reporter.study_name}-t{reporter.number}"
    tags = cfg.get("tags") or {}
    if tags.get("table") is not None and tags.get("row") is not None:
        return f"table{tags.table}-{tags.row}-s{cfg.seed}"
    return f"{cfg.backbone.name}-{cfg.loss.name}-{cfg.balancer.name}-s{cfg.seed}"


@dataclass
class Prepared:
    """What a run needs, prepared before it starts (preparing inputs is not part of a run).

    Attributes:
        model, loss, balancer: built from ``model``/``backbone``, ``loss``, ``balancer``.
        init: :func:`init_trunk`'s record (how the trunk started).
        precision: what ``trainer.precision`` resolved to (``fp32`` or ``bf16``).
        compiled: what ``trainer.compile`` resolved to.
        data: the dataset's pairs and caches.
    """

    model: Any
    loss: Any
    balancer: Any
    init: dict[str, str]
    precision: str
    compiled: bool
    data: TrainData


def prepare(cfg: DictConfig) -> Prepared:
    """Build the objects, start the trunk (pretraining it on first use), generate or find
    the dataset and build its caches: everything a run reads, before the run."""
    from swifttrack.training.speed import device_type, resolve_compile, resolve_precision

    progress = bool(cfg.trainer.progress)
    model = build_model(cfg)
    loss = build_loss(cfg)
    balancer = build_balancer(cfg, loss)
    init = init_trunk(cfg, model, progress=progress)
    precision = resolve_precision(
        str(cfg.trainer.precision),
        str(cfg.backbone.name),
        int(cfg.input_size),
        device_type(str(cfg.trainer.accelerator)),
    )
    compiled = resolve_compile(cfg.trainer.compile)
    data = build_data(cfg, progress=progress)  # the dataset generated on first use
    return Prepared(model, loss, balancer, init, precision, compiled, data)


def train(cfg: DictConfig) -> float | list[float]:
    """Train SwiftTrack as configured; return the configured objective(s).

    The config is checked, then every input is prepared (:func:`prepare`: the dataset is
    generated or found in its cache, its caches built, a motion-pretrained trunk built on
    first use) before the MLflow run starts and before the run's SIGTERM handler is
    installed. The run's record is :func:`~swifttrack.training.mlflow_store.recorded_run`:
    FINISHED on success, KILLED when pruned or terminated, FAILED with a
    ``failure_reason`` tag when anything raises (a NaN loss included).

    Raises:
        ValueError: an impossible config value (before anything is generated or trained).
        optuna.TrialPruned: the sweeper's pruner stopped this trial.
    """
    import lightning.pytorch as pl

    from swifttrack.training.trial import TrialReporter

    validate(cfg)
    objectives = objective_names(cfg)
    torch.set_num_threads(train_threads(cfg.trainer.num_threads))
    pl.seed_everything(int(cfg.seed), workers=True, verbose=False)
    setup = prepare(cfg)
    out_dir = _output_dir(cfg)
    reporter = TrialReporter.from_config(cfg)
    tags = run_tags(cfg, setup, out_dir, reporter)
    tags["config_key"] = reuse.config_key(cfg, setup.data.fingerprint, project_root())
    same = None
    if cfg.trainer.get("reuse") and reporter is None:  # a study's trials always train
        same = reuse.find_identical(cfg.logger.tracking_uri, cfg.logger.experiment,
                                    tags["config_key"])  # fmt: skip
    with recorded_run(cfg, run_name(cfg, reporter), tags, reporter) as run:
        log_setup(run, cfg, setup, out_dir)
        if same is not None:  # the same network was trained: its record, not a new training
            final = reuse.copy_record(same, run, out_dir, tags)
            steps = int(same.data.tags.get("train_steps") or cfg.trainer.max_steps)
            values = [final.get(n, same.data.metrics.get(n, float("nan"))) for n in objectives]
            log.info("%s\n  reused   the record of run %s (%s): the same config (all but its tags),"
                     " seed, dataset, code, torch and CPU (trainer.reuse=false trains again)",
                     closing_block(cfg, run.run_id, out_dir, steps, final),
                     same.info.run_name, same.info.run_id)  # fmt: skip
            return values[0] if len(values) == 1 else values
        module, steps, best = fit(cfg, setup, run, reporter, objectives, out_dir)
        final = finish(cfg, module.model, setup.data, run, out_dir, steps, best)
        values = [final.get(n, module.epoch_metrics.get(n, float("nan"))) for n in objectives]
        log.info("%s", closing_block(cfg, run.run_id, out_dir, steps, final))
        return values[0] if len(values) == 1 else values


#: The validation sets of the closing block, in the thesis's order, with their names.
_SHOWN_SETS = {"ssf": "SSF", "dsf": "DSF", "s10f": "S-10F", "d10f": "D-10F"}


def closing_block(
    cfg: DictConfig, run_id: str, out_dir: Path, steps: int, final: dict[str, float]
) -> str:
    """The few lines a finished run ends with: its name, folder and MLflow address (the
    run's page in the model-training view, and the command that serves it), and the
    headline metrics against the identity tracker and, on the videos, holding the estimate.
    Every metric is in ``metrics.json`` and MLflow."""
    from mlflow.tracking import MlflowClient

    from swifttrack.training.mlflow_store import UI_TRAINING_VIEW, mlflow_ui_command, ui_base

    uri = str(cfg.logger.tracking_uri)
    try:
        info = MlflowClient(tracking_uri=uri).get_run(run_id).info
        name, exp = info.run_name, info.experiment_id
    except Exception:  # noqa: BLE001 - an address to print, never a reason to fail
        name, exp = run_id, None
    base = ui_base(uri)
    page = f"{base}/#/experiments/{exp}/runs/{run_id}?{UI_TRAINING_VIEW}" if exp else base
    lines = [
        f"Run {name} finished: {steps} steps.",
        f"  folder   {out_dir}  (model.pt, metrics.json)",
        f"  MLflow   {mlflow_ui_command(uri)}",
        f"           then open {page}",
    ]
    for key, label in _SHOWN_SETS.items():
        if f"{key}/iou" not in final:
            continue
        iou, id_iou = final[f"{key}/iou"], final.get(f"{key}/identity_iou", float("nan"))
        add, id_add = (
            final.get(f"{key}/add", float("nan")),
            final.get(f"{key}/identity_add", float("nan")),
        )
        lines.append(
            f"  {label:<7s}  IoU {iou:6.2f} % (identity {id_iou:6.2f})   ADD {add:6.2f} mm "
            f"(identity {id_add:6.2f}, x{add / id_add if id_add else float('nan'):.2f})"
        )
    if "video/iou" in final:
        nan = float("nan")
        hold_iou, hold_add = (
            final.get("video/estimator_iou", nan),
            final.get("video/estimator_add", nan),
        )
        lines.append(
            f"  videos   IoU {final['video/iou']:6.2f} % (hold {hold_iou:6.2f})   ADD "
            f"{final.get('video/add', nan):6.2f} mm (hold {hold_add:6.2f})"
        )
        if "video/thesis_iou" in final:  # the same videos, the thesis's tracker
            lines.append(
                f"  thesis's regime (chained, one pass)  IoU {final['video/thesis_iou']:6.2f} %"
                f"   ADD {final.get('video/thesis_add', nan):6.2f} mm"
            )
    return "\n".join(lines)


def run_tags(cfg: DictConfig, setup: Prepared, out_dir: Path, reporter: Any) -> dict[str, str]:
    """The tags a run starts with: its groups' options, seed, commit, dataset and what the
    ``auto`` settings resolved to; ``tags`` of the config; the study and trial in a study."""
    tags = {k: str(cfg[k].name) if k != "input_size" else str(cfg.input_size) for k in TAG_KEYS}
    tags.update(
        seed=str(cfg.seed),
        git_commit=_git_commit(),
        dataset=str(cfg.data.name),
        output_dir=str(out_dir),
        backbone_init=setup.init["backbone_init"],
        precision=setup.precision,  # what trainer.precision (auto included) resolved to
        compiled=str(setup.compiled).lower(),
        dataset_root=str(setup.data.root),
        # What the report groups runs by (a table never mixes budgets or datasets).
        dataset_fingerprint=setup.data.fingerprint,
        budget_steps=str(int(cfg.trainer.max_steps)),
        train_pairs=str(len(setup.data.train)),
    )
    tags.update({str(k): str(v) for k, v in (cfg.get("tags") or {}).items()})
    if reporter is not None:
        tags.update(optuna_study=reporter.study_name, optuna_trial=str(reporter.number))
    return tags


def log_setup(run: Any, cfg: DictConfig, setup: Prepared, out_dir: Path) -> None:
    """Log the flattened config (and its resolved YAML), the trunk's origin and the
    network's size."""
    from swifttrack.models import model_summary

    run.log_params(flatten(cfg))
    run.log_params({k: v for k, v in setup.init.items() if k != "backbone_init"})
    resolved = OmegaConf.to_container(cfg, resolve=True)
    (out_dir / "config_resolved.yaml").write_text(mask_secrets(OmegaConf.to_yaml(resolved)))
    run.log_artifact(out_dir / "config_resolved.yaml")
    summary = model_summary(setup.model)
    run.log_metrics(
        {
            "model/parameters": summary["params"],
            "model/bytes": summary["bytes"],
            "model/macs": summary.get("macs", 0),
        }
    )
    run.set_tags({"model_parameters_M": f"{summary['params'] / 1e6:.3f}"})


def build_trainer(
    cfg: DictConfig, setup: Prepared, run: Any, reporter: Any, objectives: list[str],
    out_dir: Path,
) -> tuple[Any, Any, Any]:  # fmt: skip
    """Lightning's ``Trainer`` for a run: the step budget (and the wall-clock cap), early
    stopping on ``val_loss`` after ``trainer.patience`` validations, the best and last
    checkpoints, the MLflow logger of each validation, the step progress bar.

    Returns:
        ``(trainer, its checkpoint callback, the wall-clock timer or None)``.
    """
    import lightning.pytorch as pl
    from lightning.pytorch.callbacks import EarlyStopping, ModelCheckpoint

    from swifttrack.training.callbacks import MlflowEpochLogger, StepProgress

    ckpt = ModelCheckpoint(
        dirpath=out_dir / "checkpoints", filename="best", monitor="val_loss", mode="min",
        save_top_k=1, save_last=True,
    )  # fmt: skip
    timer = time_cap(cfg)
    callbacks = [
        *weight_average(cfg),
        EarlyStopping(monitor="val_loss", mode="min", patience=int(cfg.trainer.patience)),
        ckpt,
        MlflowEpochLogger(run, reporter, objectives[0] if len(objectives) == 1 else None),
        StepProgress(f"train {out_dir.name}", enabled=bool(cfg.trainer.progress)),
        *([timer] if timer is not None else []),
    ]
    trainer = pl.Trainer(
        **trainer_budget(cfg),
        accelerator=cfg.trainer.accelerator,
        devices=1,
        precision="bf16-mixed" if setup.precision == "bf16" else "32-true",
        logger=False,
        callbacks=callbacks,
        enable_progress_bar=False,  # StepProgress: steps against max_steps
        enable_model_summary=False,
        num_sanity_val_steps=0,
        default_root_dir=str(out_dir),
    )
    return trainer, ckpt, timer


def fit(
    cfg: DictConfig,
    setup: Prepared,
    run: Any,
    reporter: Any,
    objectives: list[str],
    out_dir: Path,
) -> tuple[Any, int, str]:
    """The Lightning fit within the step budget, early stopping on the S-10F loss.

    Returns:
        ``(module, optimizer steps run, path of the best checkpoint or "")``.

    Raises:
        RunKilled: training was interrupted.
    """
    from swifttrack.training.module import SwiftTrackModule

    module = SwiftTrackModule.from_config(
        cfg, setup.model, setup.loss, setup.balancer, list(setup.data.val),
        channels_last=setup.precision == "bf16", compile=setup.compiled,
    )  # fmt: skip
    trainer, ckpt, timer = build_trainer(cfg, setup, run, reporter, objectives, out_dir)
    loads = loaders(cfg, setup.data)
    trainer.fit(module, train_dataloaders=loads["train"], val_dataloaders=loads["val"])
    if trainer.interrupted:
        raise RunKilled("training interrupted")
    run.set_tags(budget_tags(cfg, trainer.global_step, timer))
    best = ckpt.best_model_path
    if best:
        module.load_state_dict(
            torch.load(best, map_location="cpu", weights_only=False)["state_dict"]
        )
    module.model.to(memory_format=torch.contiguous_format)
    return module, trainer.global_step, best


def finish(
    cfg: DictConfig, model: Any, data: TrainData, run: Any, out_dir: Path, steps: int, best: str
) -> dict[str, float]:
    """Evaluate the best network, save it (``model.pt``), run the video protocol, write
    ``metrics.json``.

    Returns:
        The final metrics (``<set>/<metric>``, ``video...`` when ``evaluation.propagation``).
    """
    final: dict[str, float] = {}
    detector = None
    if data.lost is not None and int(cfg.trainer.get("lost_steps") or 0):
        from swifttrack.training.lost import train_lost_detector

        detector, found = train_lost_detector(
            data.lost, int(cfg.input_size), int(cfg.trainer.lost_steps), seed=int(cfg.seed),
            progress=bool(cfg.trainer.progress),
        )  # fmt: skip
        final.update(found)
    final.update(final_evaluation(cfg, model.cpu().eval(), data, detector))
    run.log_metrics(final, step=steps)
    weights_path = out_dir / "model.pt"
    torch.save(
        {
            "config": model.config,
            "state_dict": model.state_dict(),
            "input_size": int(cfg.input_size),
            "enlarge": float(cfg.data.enlarge),
            # What it was trained on: track.py follows it unless told otherwise.
            "data": OmegaConf.to_container(cfg.data, resolve=True),
            "dataset_root": str(data.root),
            **(
                {"lost_detector": {"config": detector.config, "state_dict": detector.state_dict()}}
                if detector is not None
                else {}
            ),
        },
        weights_path,
    )
    if cfg.logger.log_checkpoint:
        run.log_artifact(weights_path, "model")
        if best:
            run.log_artifact(Path(best), "checkpoints")
    if cfg.evaluation.propagation:
        from swifttrack.tracking.video_evaluation import evaluate_videos
        from swifttrack.training.data import parsed_split

        def open_split(split: str):  # the test split from the parsed-annotation cache
            return parsed_split(cfg, data.root, data.fingerprint, split, load_points=False)

        final.update(evaluate_videos(cfg, model, data.root, run, out_dir, detector, open_split))
    (out_dir / "metrics.json").write_text(json.dumps(final, indent=1))
    return final


def final_evaluation(
    cfg: DictConfig, model: torch.nn.Module, data: TrainData, detector: Any = None
) -> dict[str, float]:
    """IoU / ADD / ADD-S on the four validation sets, and the identity tracker beside them;
    with a lost-object ``detector``, its precision and recall on the sets' lost pairs."""
    from swifttrack.models.lost import with_lost
    from swifttrack.models.mirror import predictor
    from swifttrack.training.evaluate import evaluate_sampler

    points = {}
    # Every object of the validation sets has points (build_data checked); others may not.
    have = [m for m in data.models.values() if m.points_mm is not None and len(m.points_mm)]
    if have:
        # A fixed subsample of P points per model (the same P for all) keeps ADD cheap.
        P = min(500, *(len(m.points_mm) for m in have))
        for m in have:
            pts = np.asarray(m.points_mm, dtype=np.float32)
            pick = np.random.default_rng(m.obj_id).choice(len(pts), P, replace=False)
            points[m.obj_id] = torch.from_numpy(pts[np.sort(pick)])
    res: dict[str, float] = {}
    for name in cfg.evaluation.val_sets:
        ours, ident = evaluate_sampler(
            with_lost(predictor(model), detector), data.val[name], batch_size=256,
            points=points or None,
        )  # fmt: skip
        res.update({f"{name}/{k}": v for k, v in ours.items()})
        res.update({f"{name}/identity_{k}": v for k, v in ident.items()})
    return res
