"""One training run from a composed Hydra config: data, model, Lightning fit, final
evaluation, MLflow logging. :func:`train` is what ``src/train.py`` calls.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from swifttrack.config import flatten, mask_secrets, objective_names, project_root, validate
from swifttrack.data.bop import BopDataset
from swifttrack.data.pairs import (
    VALIDATION_SETS,
    ContextCache,
    JitterConfig,
    PairBatches,
    PairSampler,
    PairSet,
    build_pairs,
    cache_key,
)

log = logging.getLogger(__name__)

#: Memory each validation set's batches may keep between validations (PairBatches).
VAL_KEEP_BYTES = 256 * 2**20

TAG_KEYS = ("backbone", "loss", "balancer", "augmentation", "input_size", "model")


class RunKilled(RuntimeError):
    """The run received SIGTERM."""


@dataclass
class TrainData:
    """Everything the loop and the final evaluation read."""

    root: Path
    train: PairSampler
    val: dict[str, PairSampler]
    models: dict


def dataset_root(cfg: DictConfig, progress: bool = True) -> Path:
    """The dataset folder: the configured BOP root, or the cached synthetic dataset."""
    d = cfg.data
    if d.name == "bop" or d.root:
        return Path(d.root)
    from swifttrack.data.synthetic import PRESETS, ensure_dataset

    overrides: dict[str, Any] = {"seed": int(d.seed)}
    if d.video_frames:
        overrides["test_frames"] = int(d.video_frames)
    syn = PRESETS[d.preset](**overrides)
    return ensure_dataset(Path(cfg.paths.data_dir), syn, progress=progress)


_DATASET_FILES = ("camera.json", "models/*", "*/*/scene_*.json", "*/*/rgb/*")
"""Globs of every file a dataset's caches are built from (annotations, models, images)."""


def dataset_fingerprint(root: Path) -> str:
    """Short hash of a dataset's identity: its path and the size and mtime (ns) of every
    file the caches are built from (:data:`_DATASET_FILES`: annotations, models and
    images), so caches of a regenerated, edited or re-imaged dataset are never reused.
    One ``stat`` per file, no file is read."""
    root = Path(root).resolve()
    parts: list = [str(root)]
    for pattern in _DATASET_FILES:
        for f in sorted(root.glob(pattern)):
            st = f.stat()
            parts.append((str(f.relative_to(root)), st.st_size, st.st_mtime_ns))
    return cache_key(parts)


def train_gaps(value) -> list[int]:
    """The training gaps of ``data.train_gap``: an int k, or a list of them (a gap listed n
    times is drawn n times as often)."""
    return [int(value)] if isinstance(value, int) else [int(g) for g in value]


def build_data(cfg: DictConfig, progress: bool = True, root: Path | None = None) -> TrainData:
    """Open the dataset, select pairs (manifests), build or reuse the context caches.

    ``root`` is the dataset folder when the caller already has it (else
    :func:`dataset_root`).
    """
    d = cfg.data
    root = dataset_root(cfg, progress) if root is None else Path(root)
    S = int(cfg.input_size)
    resolution = int(round(S * d.context_scale / (1 + d.enlarge)))
    cache_dir = Path(cfg.paths.cache_dir) / f"{root.name}_{dataset_fingerprint(root)}"

    opened: dict[str, BopDataset] = {}

    def select(split: str, gap: int, max_pairs: int | None, seed: int):
        """(pairs, their context cache path) of one split and gap."""
        if split not in opened:  # read and validate each split's annotations once
            opened[split] = BopDataset.open(root, split)
        sel = dict(
            split=split,
            gap=gap,
            min_visib=d.min_visib,
            min_box_px=d.min_box_px,
            box=d.box,
            max_pairs=max_pairs,
            seed=seed,
        )
        key = cache_key(sel)
        pairs = build_pairs(
            opened[split],
            gap,
            min_visib=d.min_visib,
            min_box_px=d.min_box_px,
            box=d.box,
            max_pairs_per_scene=max_pairs,
            seed=seed,
            manifest=cache_dir / "manifests" / f"{split}_gap{gap}_{key}.json",
        )
        log.info("%s gap %d: %d pairs", split, gap, len(pairs))
        name = f"context_{split}_gap{gap}_{key}_{resolution}_{d.context_scale}.npy"
        return pairs, cache_dir / name

    def pair_sets(split: str, gaps: list[int], max_pairs: int | None, seed: int) -> dict:
        """``{gap: (pairs, context cache)}`` of a split, each frame decoded once for all."""
        selected = [select(split, g, max_pairs, seed) for g in gaps]
        caches = ContextCache.build_many(
            opened[split],
            [pairs for pairs, _ in selected],
            context_scale=d.context_scale,
            resolution=resolution,
            paths=[path for _, path in selected],
            progress=progress,
        )
        return {g: (pairs, c) for g, (pairs, _), c in zip(gaps, selected, caches, strict=True)}

    aug = cfg.augmentation
    jitter = JitterConfig(aug.a_m, aug.b_deg, aug.c_px, aug.extra_m, aug.brightness, aug.saturation)
    gaps = sorted(set(train_gaps(d.train_gap)))
    per_gap = pair_sets(d.train_split, gaps, d.max_pairs_per_scene, 0)
    mix = [per_gap[g] for g in train_gaps(d.train_gap)]  # a gap listed twice: twice as often
    if len(mix) > 1:
        mix = [(PairSet.concat([p for p, _ in mix]), ContextCache.concat([c for _, c in mix]))]
    train = PairSampler(*mix[0], S, d.enlarge, jitter)
    # Validation jitter: the thesis bounds (DSF, D-10F are defined with them), fixed seeds.
    val_jitter = JitterConfig(0.003, 2.0, 5.0, 0.001)
    val_gaps = sorted({gap for gap, _ in VALIDATION_SETS.values()})
    by_gap = pair_sets(d.val_split, val_gaps, d.val_max_pairs_per_scene, 1)
    val: dict[str, PairSampler] = {}
    for i, (name, (gap, jit)) in enumerate(VALIDATION_SETS.items()):
        vp, vc = by_gap[gap]
        val[name] = PairSampler(
            vp,
            vc,
            S,
            d.enlarge,
            val_jitter if jit else None,
            fixed_seed=int(cfg.evaluation.val_seed) + i,
        )
    return TrainData(root=root, train=train, val=val, models=opened[d.train_split].models)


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


def _build_model(cfg: DictConfig):
    from swifttrack.models import SwiftTrack

    return SwiftTrack(
        cfg.backbone.name,
        int(cfg.input_size),
        width=float(cfg.model.width),
        fc_dim=int(cfg.model.fc_dim),
        dropout=float(cfg.model.dropout),
    )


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
    from swifttrack.models import load_flownets_checkpoint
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
    if is_trunk_file(init):
        load_trunk(model, init)
    elif cfg.backbone.name == "flownets":
        load_flownets_checkpoint(model.backbone, init)
    else:
        raise ValueError(
            f"config key 'backbone.init' must be a pretrained trunk file for backbone "
            f"{cfg.backbone.name} (a FlowNetPytorch checkpoint fits only flownets), got {init!r}"
        )
    return {"backbone_init": "checkpoint", "init_checkpoint": str(init)}


def _loss_and_balancer(cfg: DictConfig):
    from swifttrack.losses import create_balancer, create_loss

    params = {k: v for k, v in OmegaConf.to_container(cfg.loss).items() if k != "name"}
    loss = create_loss(cfg.loss.name, **params)
    bparams = {k: v for k, v in OmegaConf.to_container(cfg.balancer).items() if k != "name"}
    balancer = create_balancer(cfg.balancer.name, len(loss.weights), loss.weights, **bparams)
    return loss, balancer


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


def _on_sigterm(signum, frame):  # pragma: no cover - exercised by the soak benchmark
    raise RunKilled(f"received signal {signum}")


def train(cfg: DictConfig) -> float | list[float]:
    """Train SwiftTrack as configured; return the configured objective(s).

    The dataset is generated (or found in its cache) first, before the MLflow run starts
    and before the run's SIGTERM handler is installed: preparing inputs is not part of a run.
    The MLflow run is FINISHED on success, KILLED when pruned or terminated and FAILED with
    a ``failure_reason`` tag when anything raises (a NaN loss included); whatever it logged
    before stays.

    Raises:
        ValueError: an impossible config value (before anything is generated or trained).
        optuna.TrialPruned: the sweeper's pruner stopped this trial.
    """
    import lightning.pytorch as pl
    from lightning.pytorch.callbacks import EarlyStopping, ModelCheckpoint

    from swifttrack.models import model_summary
    from swifttrack.training.callbacks import MlflowEpochLogger
    from swifttrack.training.module import SwiftTrackModule
    from swifttrack.training.speed import device_type, resolve_compile, resolve_precision
    from swifttrack.training.tracking_store import RunLogger, init_store, unique_run_name
    from swifttrack.training.trial import TrialReporter

    validate(cfg)
    objectives = objective_names(cfg)
    torch.set_num_threads(int(cfg.trainer.num_threads or os.cpu_count() or 1))
    pl.seed_everything(int(cfg.seed), workers=True, verbose=False)
    # Build what can fail on config before the data: the network checks the input size.
    model = _build_model(cfg)
    loss, balancer = _loss_and_balancer(cfg)
    init = init_trunk(cfg, model, progress=bool(cfg.trainer.progress))
    precision = resolve_precision(
        str(cfg.trainer.precision),
        str(cfg.backbone.name),
        int(cfg.input_size),
        device_type(str(cfg.trainer.accelerator)),
    )
    compiled = resolve_compile(cfg.trainer.get("compile", False))
    root = dataset_root(cfg, progress=bool(cfg.trainer.progress))
    out_dir = _output_dir(cfg)
    reporter = TrialReporter.from_config(cfg)

    client, exp_id = init_store(
        cfg.logger.tracking_uri, cfg.logger.experiment, Path(cfg.paths.output_dir)
    )
    tags = {k: str(cfg[k].name) if k != "input_size" else str(cfg.input_size) for k in TAG_KEYS}
    tags.update(
        seed=str(cfg.seed),
        git_commit=_git_commit(),
        dataset=str(cfg.data.name),
        output_dir=str(out_dir),
        backbone_init=init["backbone_init"],
        precision=precision,  # what trainer.precision (auto included) resolved to
        compiled=str(compiled).lower(),
    )
    tags.update({str(k): str(v) for k, v in (cfg.get("tags") or {}).items()})
    if reporter is not None:
        tags.update(optuna_study=reporter.study_name, optuna_trial=str(reporter.number))
    run = RunLogger.start(
        client,
        exp_id,
        unique_run_name(client, exp_id, run_name(cfg, reporter)),
        tags,
        parent_run_id=reporter.mlflow_parent_run_id if reporter else None,
    )
    if reporter is not None:
        reporter.set_user_attr("mlflow_run_id", run.run_id)
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    status, reason = "FAILED", None
    try:
        resolved = OmegaConf.to_container(cfg, resolve=True)
        run.log_params(flatten(cfg))
        run.log_params({k: v for k, v in init.items() if k != "backbone_init"})
        (out_dir / "config_resolved.yaml").write_text(mask_secrets(OmegaConf.to_yaml(resolved)))
        run.log_artifact(out_dir / "config_resolved.yaml")
        summary = model_summary(model)
        run.log_metrics(
            {
                "model/parameters": summary["params"],
                "model/bytes": summary["bytes"],
                "model/macs": summary.get("macs", 0),
            }
        )
        run.set_tags({"model_parameters_M": f"{summary['params'] / 1e6:.3f}"})

        data = build_data(cfg, progress=bool(cfg.trainer.progress), root=root)
        run.set_tags({"dataset_root": str(data.root), "train_pairs": str(len(data.train))})
        val_names = list(data.val)
        module = SwiftTrackModule(
            model,
            loss,
            balancer,
            val_names,
            lr=float(cfg.trainer.lr),
            weight_decay=float(cfg.trainer.weight_decay),
            head_lr_scale=float(cfg.trainer.get("head_lr_scale", 1.0)),
            channels_last=precision == "bf16",
            grad_clip_norm=cfg.trainer.get("grad_clip_norm"),
            compile=compiled,
        )
        loaders = _loaders(cfg, data)
        ckpt = ModelCheckpoint(
            dirpath=out_dir / "checkpoints",
            filename="best",
            monitor="val_loss",
            mode="min",
            save_top_k=1,
            save_last=True,
        )
        timer = _time_cap(cfg)
        callbacks = [
            EarlyStopping(monitor="val_loss", mode="min", patience=int(cfg.trainer.patience)),
            ckpt,
            MlflowEpochLogger(run, reporter, objectives[0] if len(objectives) == 1 else None),
            *([timer] if timer is not None else []),
        ]
        trainer = pl.Trainer(
            **_budget(cfg),
            accelerator=cfg.trainer.accelerator,
            devices=1,
            precision="bf16-mixed" if precision == "bf16" else "32-true",
            logger=False,
            callbacks=callbacks,
            enable_progress_bar=bool(cfg.trainer.progress),
            enable_model_summary=False,
            num_sanity_val_steps=0,
            default_root_dir=str(out_dir),
        )
        trainer.fit(module, train_dataloaders=loaders["train"], val_dataloaders=loaders["val"])
        if trainer.interrupted:
            raise RunKilled("training interrupted")
        run.set_tags(budget_tags(cfg, trainer.global_step, timer))
        module.model.to(memory_format=torch.contiguous_format)
        best = ckpt.best_model_path
        if best:
            state = torch.load(best, map_location="cpu", weights_only=False)["state_dict"]
            module.load_state_dict(state)
        final = final_evaluation(cfg, module.model.cpu().eval(), data)
        run.log_metrics(final, step=trainer.global_step)
        weights_path = out_dir / "model.pt"
        torch.save(
            {
                "config": module.model.config,
                "state_dict": module.model.state_dict(),
                "input_size": int(cfg.input_size),
                "enlarge": float(cfg.data.enlarge),
            },
            weights_path,
        )
        if cfg.logger.log_checkpoint:
            run.log_artifact(weights_path, "model")
            if best:
                run.log_artifact(Path(best), "checkpoints")
        if cfg.evaluation.propagation:
            final.update(_propagation(cfg, module.model, data, run, out_dir))
        values = [
            final[name] if name in final else module.epoch_metrics.get(name, float("nan"))
            for name in objectives
        ]
        (out_dir / "metrics.json").write_text(json.dumps(final, indent=1))
        status = "FINISHED"
        log.info(
            "run %s finished: %s",
            run.run_id,
            ", ".join(
                f"{k}={final[k]:.3f}" for k in sorted(final) if "/" in k and k.count("/") == 1
            ),
        )
        return values[0] if len(values) == 1 else values
    except BaseException as err:
        import optuna

        if isinstance(err, optuna.TrialPruned):
            status, reason = "KILLED", f"pruned by the sweeper: {err}"
        elif isinstance(err, RunKilled | KeyboardInterrupt):
            status, reason = "KILLED", f"{type(err).__name__}: {err}"
        else:
            reason = f"{type(err).__name__}: {err}"
        run.set_tags(
            {"failure_reason": reason[:4000], "traceback": traceback.format_exc()[-4000:]}
            if status == "FAILED"
            else {"end_reason": reason[:4000]}
        )
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
        try:
            run.end(status)
        except Exception as err:  # noqa: BLE001 - never mask the run's own error
            log.error("could not mark MLflow run %s %s: %s", run.run_id, status, err)


def _budget(cfg: DictConfig) -> dict[str, Any]:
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


def _time_cap(cfg: DictConfig) -> Any:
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
        timer: the run's ``Timer`` from :func:`_time_cap`, or None.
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


def _loaders(cfg: DictConfig, data: TrainData) -> dict:
    from torch.utils.data import DataLoader

    train = DataLoader(
        PairBatches(data.train, int(cfg.trainer.batch_size), shuffle=True, seed=int(cfg.seed)),
        batch_size=None,
        num_workers=0,
    )
    # Validation batches are the same at every validation: kept after the first (about
    # 90 MB a set for the default dataset at 64 px; its 128 px sets, ~360 MB each, exceed
    # VAL_KEEP_BYTES and are recomputed).
    val = [
        DataLoader(
            PairBatches(
                s, int(cfg.trainer.val_batch_size), shuffle=False, keep_bytes=VAL_KEEP_BYTES
            ),
            batch_size=None,
        )
        for s in data.val.values()
    ]
    return {"train": train, "val": val}


def final_evaluation(cfg: DictConfig, model: torch.nn.Module, data: TrainData) -> dict[str, float]:
    """IoU / ADD / ADD-S on the four validation sets, and the identity tracker beside them."""
    from swifttrack.training.evaluate import evaluate_sampler

    points = {}
    have = [m for m in data.models.values() if m.points_mm is not None and len(m.points_mm)]
    if len(have) == len(data.models):
        # A fixed subsample of P points per model (the same P for all) keeps ADD cheap.
        P = min(500, *(len(m.points_mm) for m in have))
        for m in have:
            pts = np.asarray(m.points_mm, dtype=np.float32)
            pick = np.random.default_rng(m.obj_id).choice(len(pts), P, replace=False)
            points[m.obj_id] = torch.from_numpy(pts[np.sort(pick)])
    res: dict[str, float] = {}
    for name in cfg.evaluation.val_sets:
        ours, ident = evaluate_sampler(model, data.val[name], batch_size=256, points=points or None)
        res.update({f"{name}/{k}": v for k, v in ours.items()})
        res.update({f"{name}/identity_{k}": v for k, v in ident.items()})
    return res


def _propagation(cfg, model, data, run, out_dir) -> dict[str, float]:
    """Video protocol after training (issue 5); absent until the tracking package exists."""
    try:
        from swifttrack.tracking.propagation import evaluate_videos
    except ImportError:
        log.info("propagation evaluation not available: skipped")
        return {}
    return evaluate_videos(cfg, model, data.root, run, out_dir)
