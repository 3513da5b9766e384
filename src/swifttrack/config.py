"""Config helpers: OmegaConf resolvers, early validation, flattening for MLflow.

Validation runs before any data is generated or any model trained, and every message
names the config key, the accepted range and the value it got.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

VAL_SETS = ("ssf", "dsf", "s10f", "d10f")
METRICS = ("iou", "add", "adds")
#: Objectives the video protocol logs (``swifttrack.tracking.video_evaluation``): SwiftTrack's
#: means over videos and the two against holding the estimate (IoU minus hold's, points;
#: ADD over hold's, ratio).
VIDEO_OBJECTIVES = (
    *(f"video/{m}" for m in METRICS), "video/iou_over_hold", "video/add_over_hold",
)  # fmt: skip
#: ... and its batch-1 timing (``evaluation.latency``): median and mean ms per call.
LATENCY_OBJECTIVES = ("latency/batch1_ms", "latency/batch1_mean_ms")
# trainer.precision: auto resolves per device and backbone (swifttrack.training.speed).
PRECISIONS = ("auto", "fp32", "bf16")
# trainer.compile: torch.compile of the training step; auto resolves in training.speed.
COMPILES = ("auto", True, False)
#: ``trainer.lr_schedule`` values (SwiftTrackModule).
LR_SCHEDULES = ("constant", "cosine")
# tracker.propagation / evaluation.tracker.propagation: what a propagated frame's motion is
# relative to (swifttrack.tracking.Tracker): the previous frame's output (chained, t-1 -> t)
# or the last estimator frame's pose (anchored, k -> t).
PROPAGATIONS = ("chained", "anchored")
# tracker.fallback / evaluation.tracker.fallback: what the tracker does with an object whose
# lost probability passes tracker.lost_threshold: hold its previous pose, or ask the
# estimator for this frame.
FALLBACKS = ("hold", "estimator")
# backbone.init: how the trunk starts, besides the path of a checkpoint file: random, or the
# motion-pretrained trunk (swifttrack.training.pretrain).
BACKBONE_INITS = ("motion", "scratch")


def project_root() -> Path:
    """The checkout's root (holding ``conf/``), or the working directory when installed."""
    here = Path(__file__).resolve().parents[2]
    return here if (here / "conf").is_dir() else Path.cwd()


def group_options(group: str) -> list[str]:
    """The options of config group ``group``: the names of ``conf/<group>/*.yaml``, sorted
    (for a group with a registry, its keys: tests check the two agree)."""
    return sorted(p.stem for p in (project_root() / "conf" / group).glob("*.yaml"))


def default_option(group: str, config: str = "train") -> str:
    """The option of ``group`` that ``conf/<config>.yaml``'s defaults list picks.

    Raises:
        KeyError: the defaults list does not name ``group``.
    """
    path = project_root() / "conf" / f"{config}.yaml"
    for entry in OmegaConf.load(path).get("defaults", []):
        if isinstance(entry, DictConfig) and group in entry:
            return str(entry[group])
    raise KeyError(f"{path}: the defaults list names no option of group {group!r}")


def register_resolvers() -> None:
    """Register ``${swifttrack_root:}`` and ``${swifttrack_pid:}`` (idempotent)."""
    if not OmegaConf.has_resolver("swifttrack_root"):
        OmegaConf.register_new_resolver("swifttrack_root", lambda: str(project_root()))
    if not OmegaConf.has_resolver("swifttrack_pid"):
        # Part of output folder names: two processes started in the same second differ.
        OmegaConf.register_new_resolver("swifttrack_pid", lambda: str(os.getpid()), use_cache=True)


register_resolvers()

#: What :func:`mask_secrets` puts in place of a password.
MASK = "***"
_SECRET_URL = re.compile(r"(?P<scheme>[a-zA-Z][\w+.-]*://)(?P<user>[^:/@\s]+):(?P<pw>[^@/\s]+)@")


def mask_secrets(text: str) -> str:
    """Mask passwords in URLs (``postgresql://u:secret@h/db`` -> ``postgresql://u:***@h/db``)."""
    return _SECRET_URL.sub(lambda m: f"{m['scheme']}{m['user']}:{MASK}@", text)


def flatten(cfg: DictConfig | dict, prefix: str = "") -> dict[str, str]:
    """Flatten a resolved config into ``{"a.b.c": "value"}`` strings, secrets masked."""
    container = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    out: dict[str, str] = {}

    def walk(node: Any, key: str) -> None:
        if isinstance(node, dict):
            if not node and key:
                out[key] = "{}"
            for k, v in node.items():
                walk(v, f"{key}.{k}" if key else str(k))
        else:
            out[key] = mask_secrets(str(node))[:6000]

    walk(container, prefix)
    return out


def objective_names(cfg: DictConfig) -> list[str]:
    """The metric names ``train`` returns, as a list."""
    obj = cfg.objective
    names = list(obj) if isinstance(obj, ListConfig | list | tuple) else [obj]
    return [str(n) for n in names]


def propagation_settings(node: Any, key: str) -> tuple[str, int | None]:
    """The propagation strategy of a ``tracker`` config block, checked.

    Args:
        node: the block (``tracker`` of ``conf/track.yaml``, ``evaluation.tracker`` of the
            training config), or None (an older config without it: ``chained``).
        key: its config path, named in errors (``tracker``, ``evaluation.tracker``).

    Returns:
        ``(propagation, anchor_every)``: one of :data:`PROPAGATIONS`, and for ``anchored``
        the re-anchoring interval in propagated frames (None = only at estimator frames).

    Raises:
        ValueError: an unknown strategy, or an ``anchor_every`` that is not an int >= 1 or
            null (``chained`` ignores it).
    """
    node = node if node is not None else {}
    name = node.get("propagation") or "chained"
    _check(name in PROPAGATIONS, f"{key}.propagation", f"one of {PROPAGATIONS}", name)
    every = node.get("anchor_every")
    _check(
        every is None or (isinstance(every, int) and not isinstance(every, bool) and every >= 1),
        f"{key}.anchor_every",
        "an int >= 1 (propagated frames) or null",
        every,
    )
    # anchor_every re-anchors 'anchored' only: `chained` ignores it, so that
    # `tracker.propagation=chained` works beside the default `anchor_every: 10`.
    return str(name), every if name == "anchored" else None


def fallback_settings(node: Any, key: str) -> tuple[float | None, str]:
    """When and how a ``tracker`` config block's tracker falls back on a lost object.

    Args:
        node: the block (or None); reads ``lost_threshold`` (a probability in (0, 1), or
            null = never fall back) and ``fallback`` (one of
            :data:`FALLBACKS`; default ``hold``).
        key: its config path, named in errors.

    Returns:
        ``(lost_threshold, fallback)``.

    Raises:
        ValueError: a threshold outside (0, 1), or an unknown fallback.
    """
    node = node if node is not None else {}
    thr = node.get("lost_threshold")
    ok = thr is None or (isinstance(thr, int | float) and not isinstance(thr, bool) and 0 < thr < 1)
    _check(ok, f"{key}.lost_threshold", "a probability in (0, 1), or null (never)", thr)
    fallback = node.get("fallback") or "hold"
    _check(fallback in FALLBACKS, f"{key}.fallback", f"one of {FALLBACKS}", fallback)
    return (None if thr is None else float(thr)), str(fallback)


def backbone_init(backbone: Any) -> str:
    """The checked ``backbone.init`` of a ``backbone`` config block.

    ``backbone.checkpoint`` (the older key, a FlowNetPytorch checkpoint) is an alias of
    ``init=<path>``; set together with another ``init`` than ``scratch`` or that path, it
    fails.

    Returns:
        One of :data:`BACKBONE_INITS`, or the path of an existing checkpoint file.

    Raises:
        ValueError: anything else, naming ``backbone.init`` (or ``backbone.checkpoint``).
    """
    init = backbone.get("init") or "scratch"
    ckpt = backbone.get("checkpoint")
    if ckpt is not None:
        _check(
            init in ("scratch", ckpt),
            "backbone.checkpoint",
            f"null when backbone.init is set (it is an alias of backbone.init=<path>; "
            f"backbone.init={init})",
            ckpt,
        )
        init, key = ckpt, "backbone.checkpoint"
    else:
        key = "backbone.init"
    _check(
        isinstance(init, str) and (init in BACKBONE_INITS or Path(init).is_file()),
        key,
        f"one of {BACKBONE_INITS} or the path of an existing checkpoint file "
        "(a pretrained trunk .pt, or a FlowNetPytorch .pth/.pth.tar for flownets)",
        init,
    )
    return str(init)


def propagation_label(name: str, anchor_every: int | None = None) -> str:
    """How tables and run tags name a strategy: ``chained``, ``anchored``, ``anchored/10``
    (re-anchored every 10 propagated frames)."""
    return name if anchor_every is None else f"{name}/{int(anchor_every)}"


def _check(cond: bool, key: str, expected: str, value: Any) -> None:
    if not cond:
        raise ValueError(f"config key '{key}' must be {expected}, got {value!r}")


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def validate(cfg: DictConfig) -> None:
    """Fail early on impossible values of the groups that build no object (data,
    augmentation, trainer, evaluation, pretrain, objective), naming the key and the range.

    The groups built through a registry (loss, balancer, backbone, model, estimator) are
    checked by their constructors (:mod:`swifttrack.registry`);
    :func:`swifttrack.training.build.validate` runs both for a training config.

    Raises:
        ValueError: on the first impossible value.
    """
    _validate_augmentation(cfg.augmentation)
    _check(
        isinstance(cfg.input_size, int) and cfg.input_size >= 16,
        "input_size",
        "an integer crop side (64 or 128)",
        cfg.input_size,
    )
    _validate_data(cfg.data)
    _validate_trainer(cfg.trainer)
    ev = cfg.evaluation
    for s in ev.val_sets:
        _check(
            s in VAL_SETS, "evaluation.val_sets", f"a list drawn from {VAL_SETS}", list(ev.val_sets)
        )
    _check(
        isinstance(ev.period, int) and ev.period >= 1, "evaluation.period", "an int >= 1", ev.period
    )
    thesis_regime = ev.get("thesis_regime", False)
    _check(isinstance(thesis_regime, bool), "evaluation.thesis_regime", "true or false",
           thesis_regime)  # fmt: skip
    validate_inference(cfg.get("inference"), ev.get("inference_mode"))
    propagation_settings(ev.get("tracker"), "evaluation.tracker")
    fallback_settings(ev.get("tracker"), "evaluation.tracker")
    if backbone_init(cfg.backbone) == "motion":
        p = cfg.pretrain
        for k in ("steps", "batch_size", "grid"):
            _check(isinstance(p[k], int) and p[k] >= 1, f"pretrain.{k}", "an int >= 1", p[k])
        _check(_number(p.lr) and p.lr > 0, "pretrain.lr", "a number > 0", p.lr)
    _validate_objective(cfg)


def _validate_objective(cfg: DictConfig) -> None:
    """Every objective name is a metric the run logs: a validation set's, ``val_loss``, or,
    with ``evaluation.propagation``, a video one (``evaluation.latency`` for the latency)."""
    ev = cfg.evaluation
    valid = {f"{s}/{k}" for s in VAL_SETS for k in METRICS} | {"val_loss"}
    video, latency = set(VIDEO_OBJECTIVES), set(LATENCY_OBJECTIVES)
    for name in objective_names(cfg):
        _check(
            name in valid | video | latency,
            "objective",
            f"a metric name such as d10f/add (one of {sorted(valid | video | latency)})",
            name,
        )
        if name in video | latency:
            _check(bool(ev.propagation), "evaluation.propagation",
                   f"true for the objective {name!r} (the video protocol logs it)",
                   ev.propagation)  # fmt: skip
        if name in latency:
            _check(bool(ev.get("latency", False)), "evaluation.latency",
                   f"true for the objective {name!r}", ev.get("latency"))  # fmt: skip


def _validate_augmentation(aug: Any) -> None:
    for k in ("a_m", "b_deg", "c_px", "extra_m", "brightness", "saturation"):
        _check(_number(aug[k]) and aug[k] >= 0, f"augmentation.{k}", "a number >= 0", aug[k])
    _check(aug.b_deg < 180, "augmentation.b_deg", "below 180 (degrees)", aug.b_deg)
    _check(aug.a_m < 1, "augmentation.a_m", "in metres, below 1", aug.a_m)
    _check(isinstance(aug.flip, bool), "augmentation.flip", "true or false", aug.flip)
    _check(_number(aug.clean) and 0 <= aug.clean < 1, "augmentation.clean", "in [0, 1)", aug.clean)


def _validate_data(d: Any) -> None:
    _check(_number(d.enlarge) and d.enlarge >= 0, "data.enlarge", "a number >= 0", d.enlarge)
    _check(
        _number(d.context_scale) and d.context_scale > 1 + d.enlarge,
        "data.context_scale",
        f"a number > 1 + data.enlarge = {1 + d.enlarge}",
        d.context_scale,
    )
    _check(
        _number(d.min_visib) and 0 <= d.min_visib <= 1, "data.min_visib", "in [0, 1]", d.min_visib
    )
    gaps = [d.train_gap] if isinstance(d.train_gap, int) else d.train_gap
    _check(
        isinstance(gaps, (list, tuple, ListConfig))
        and len(gaps) > 0
        and all(isinstance(g, int) and not isinstance(g, bool) and g >= 1 for g in gaps),
        "data.train_gap",
        "an int >= 1 or a non-empty list of them (e.g. [1, 2, 3, 5, 10])",
        d.train_gap,
    )
    _check(d.box in ("obj", "visib"), "data.box", "'obj' or 'visib'", d.box)
    if d.name == "bop":
        root = d.root
        _check(root not in (None, "???"), "data.root", "the path of a BOP dataset", root)
        _check(Path(root).is_dir(), "data.root", "an existing BOP dataset folder", root)
        _check(
            (Path(root) / d.train_split).is_dir(),
            "data.train_split",
            f"a split folder under {root}",
            d.train_split,
        )
    elif d.name == "synthetic":
        from swifttrack.data.synthetic import PRESETS

        _check(d.preset in PRESETS, "data.preset", f"one of {sorted(PRESETS)}", d.preset)


def _validate_trainer(tr: Any) -> None:
    for k in ("max_steps", "val_every_steps", "batch_size", "val_batch_size"):
        _check(isinstance(tr.get(k), int) and tr[k] >= 1, f"trainer.{k}", "an int >= 1", tr.get(k))
    if tr.get("max_epochs") is not None:
        _check(
            isinstance(tr.max_epochs, int) and tr.max_epochs >= 1,
            "trainer.max_epochs",
            "an int >= 1 or null (the budget is trainer.max_steps)",
            tr.max_epochs,
        )
    _check(_number(tr.lr) and tr.lr > 0, "trainer.lr", "a number > 0", tr.lr)
    lp = tr.get("lost_pairs", 0)
    ok = lp is None or (isinstance(lp, int) and not isinstance(lp, bool) and lp >= 0)
    _check(ok, "trainer.lost_pairs", "an int >= 0 (0: no lost detector)", lp)
    ls = tr.get("lost_steps", 0)
    ok = isinstance(ls, int) and not isinstance(ls, bool) and ls >= 0
    _check(ok, "trainer.lost_steps", "an int >= 0 (optimizer steps)", ls)
    reuse = tr.get("reuse", False)
    _check(isinstance(reuse, bool), "trainer.reuse", "true or false", reuse)
    scale = tr.head_lr_scale
    _check(_number(scale) and 0 < scale <= 1, "trainer.head_lr_scale", "a number in (0, 1]", scale)
    _check(tr.get("lr_schedule") in LR_SCHEDULES, "trainer.lr_schedule",
           f"one of {LR_SCHEDULES}", tr.get("lr_schedule"))  # fmt: skip
    floor = tr.get("lr_min_scale")
    _check(_number(floor) and 0 <= floor <= 1, "trainer.lr_min_scale", "a number in [0, 1]", floor)
    ema = tr.get("ema_decay")
    _check(ema is None or (_number(ema) and 0 < ema < 1), "trainer.ema_decay",
           "null (off) or a number in (0, 1)", ema)  # fmt: skip
    _check(
        isinstance(tr.patience, int) and tr.patience >= 0,
        "trainer.patience",
        "an int >= 0",
        tr.patience,
    )
    _check(tr.precision in PRECISIONS, "trainer.precision", f"one of {PRECISIONS}", tr.precision)
    comp = tr.compile
    _check(
        isinstance(comp, bool | str) and comp in COMPILES,  # 1 == True: ints are not options
        "trainer.compile",
        f"one of {COMPILES}",
        comp,
    )
    if tr.max_time_min is not None:
        _check(
            _number(tr.max_time_min) and tr.max_time_min > 0,
            "trainer.max_time_min",
            "a number of minutes > 0 or null (a safety cap; the budget is trainer.max_steps)",
            tr.max_time_min,
        )


def validate_inference(node: Any, mode: str | None = None) -> None:
    """Check the ``inference`` group's keys (and the deprecated ``evaluation.inference_mode``)
    against the one list of each, :mod:`swifttrack.inference.settings` (imported here, not
    at the top: the inference package sits above this module). Raises ValueError naming
    the key."""
    from swifttrack.inference.settings import node_request, requested

    if mode:
        requested(mode=str(mode), mode_key="evaluation.inference_mode")
    else:
        node_request((node or {}).get)
