"""Motion pretraining of the SwiftTrack trunk (backbone + ``fc``), cached by its settings.

The role FlowNetS's FlyingChairs training plays in the thesis: before any tracking run,
the trunk learns motion on :class:`~swifttrack.data.motion.MotionPairs` (textured shapes
over textured backgrounds, analytic flow). A temporary linear head on the ``fc`` output
predicts the flow on a coarse G x G grid and the central shape's motion (translation,
rotation, scale change); 1x1-conv heads on the backbone's stride-8 and stride-16 maps
predict the cell-averaged flow (deep supervision, as FlowNetS's multi-scale loss). All L1;
the heads are dropped afterwards. The taps are found by shape, so every backbone fits.

``backbone.init=motion`` (see :func:`swifttrack.training.run.init_trunk`) loads the trunk
named ``<backbone>_w<width>_s<input_size>_<hash>.pt``, the hash over every setting
(:class:`PretrainSettings`). The trunks of the default width and input size ship with the
project (:data:`SHIPPED_DIR`, fp16 weights, built by ``python -m swifttrack.training.pretrain
--ship``); any other is built on first use into ``<data_dir>/pretrain`` under a file lock
(a temporary file renamed at the end: a killed build leaves no partial file) and shared
by every run and trial. Either is used only when the settings stored inside equal the
config's. ``python -m swifttrack.training.pretrain --backbone flownets --width 0.25
--input-size 64`` builds one explicitly.
"""

from __future__ import annotations

import argparse
import fcntl
import hashlib
import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn
from tqdm import tqdm

from swifttrack.data.motion import MotionConfig, MotionPairs, MotionReplay
from swifttrack.data.synthetic import _lock, _pid_alive
from swifttrack.training.motion_objective import (  # noqa: F401 - the objective's parts
    AUX_STRIDES,
    MotionObjective,
    aux_targets,
    feature_taps,
    motion_targets,
)

log = logging.getLogger(__name__)

#: Bumped whenever the objective or the training loop changes (part of the cache key).
#: 3: the learning rate warms up and decays at the end (:func:`lr_factor`; was constant).
#: 4: batches from a replay pool with the square's symmetries (:data:`REPLAY_POOL`).
OBJECTIVE_VERSION = 4
#: Pairs of the replay pool (:class:`~swifttrack.data.motion.MotionReplay`) and the share of
#: a batch drawn fresh each step: the generator's time a step falls by that share.
REPLAY_POOL = 2048
REPLAY_FRESH = 0.25
#: What a cached file says it is.
FORMAT = "swifttrack-motion-pretrain"
#: The trunks that ship with the project: each backbone at the default width and input size
#: (``python -m swifttrack.training.pretrain --ship`` rebuilds them; the weights in fp16).
SHIPPED_DIR = Path(__file__).resolve().parent / "trunks"
#: Seconds between progress lines of a build (besides one every tenth of the steps).
LOG_EVERY_S = 30.0


@dataclass(frozen=True)
class PretrainSettings:
    """Everything a pretrained trunk depends on (all in its cache key). No defaults: they
    are the config's (``conf/pretrain/default.yaml``, ``conf/model``), read by
    :func:`settings_from_config`.

    Args:
        backbone: registry key.
        width: backbone channel multiplier.
        fc_dim: width of the two fully connected layers.
        input_size: crop side S, px.
        steps: optimizer steps (the budget).
        batch_size: pairs a step.
        lr: Adam learning rate.
        seed: seeds the network's initialisation and the generator.
        grid: side G of the coarse flow grid the head predicts.
    """

    backbone: str
    width: float
    fc_dim: int
    input_size: int
    steps: int
    batch_size: int
    lr: float
    seed: int
    grid: int

    def key(self) -> dict[str, Any]:
        """The settings, the generator's and the objective's versions and, where the
        backbone's factory has one, its ``init_version``; JSON-able."""
        from swifttrack.models._registry import BACKBONES

        init = getattr(BACKBONES[self.backbone], "init_version", None)
        return {
            **asdict(self),
            "motion": MotionConfig().key(),
            "objective": OBJECTIVE_VERSION,
            **({"init": init} if init is not None else {}),
        }

    def hash(self) -> str:
        """12 hex digits of :meth:`key`."""
        blob = json.dumps(self.key(), sort_keys=True).encode()
        return hashlib.sha1(blob).hexdigest()[:12]

    def file_name(self) -> str:
        """``<backbone>_w<width>_s<input_size>_<hash>.pt``."""
        return f"{self.backbone}_w{self.width:g}_s{self.input_size}_{self.hash()}.pt"


def settings_from_config(cfg: Any) -> PretrainSettings:
    """The pretraining settings of a composed training config (``backbone``, ``model``,
    ``input_size`` and the ``pretrain`` group; a backbone's ``pretrain_lr`` and
    ``pretrain_steps`` replace ``pretrain.lr`` and ``pretrain.steps``)."""
    p = cfg.pretrain
    for key, kind in (("pretrain_lr", float), ("pretrain_steps", int)):
        v = cfg.backbone.get(key)
        if v is not None and not (isinstance(v, kind | int) and not isinstance(v, bool) and v > 0):
            raise ValueError(
                f"config key 'backbone.{key}' must be a positive number or null, got {v!r}"
            )
    return PretrainSettings(
        backbone=str(cfg.backbone.name),
        width=float(cfg.model.width),
        fc_dim=int(cfg.model.fc_dim),
        input_size=int(cfg.input_size),
        steps=int(cfg.backbone.get("pretrain_steps") or p.steps),
        batch_size=int(p.batch_size),
        lr=float(cfg.backbone.get("pretrain_lr") or p.lr),
        seed=int(p.seed),
        grid=int(p.grid),
    )


#: The shares of the budget over which the learning rate warms up from 0 and, at the end,
#: decays to 0 (constant in between).
WARMUP_SHARE, DECAY_SHARE = 0.05, 0.3


def lr_factor(step: int, steps: int) -> float:
    """The learning rate's factor at ``step`` of ``steps``: a linear warm-up over the first
    :data:`WARMUP_SHARE`, constant, then a half cosine to 0 over the last
    :data:`DECAY_SHARE`. The compact trunks leave the zero prediction only after several
    hundred steps at the full rate (a cosine from the start kept lightflow there); the
    decay at the end lowers the final motion L1."""
    warm, start = WARMUP_SHARE * steps, (1 - DECAY_SHARE) * steps
    if step < warm:
        return (step + 1) / warm
    if step <= start:
        return 1.0
    return 0.5 * (1 + math.cos(math.pi * min(1.0, (step - start) / (steps - start))))


def _bf16(s: PretrainSettings) -> bool:
    """bf16 where training's ``precision: auto`` takes it for this backbone and size (native
    bf16 and measured faster: the compact lightflow at 64 px is 2x slower in bf16)."""
    from swifttrack.training.speed import resolve_precision

    return resolve_precision("auto", s.backbone, s.input_size, "cpu") == "bf16"


def pretrain_trunk(s: PretrainSettings, progress: bool = True) -> dict[str, Any]:
    """Train a trunk as ``s`` says; bf16 autocast + channels_last where :func:`_bf16`.

    Seeded by ``s.seed`` on a forked random state: the caller's torch RNG is as before, so
    a run that built the trunk and one that found it cached draw the same numbers after.

    Returns:
        The payload a cache file holds: ``format``, ``settings`` (:meth:`~PretrainSettings.
        key`), ``backbone`` and ``fc`` state dicts, ``loss`` (mean L1 of the last 10 % of
        the steps), ``zero_loss`` (a zero prediction's on the same batches), ``seconds``
        and ``precision``.
    """
    with torch.random.fork_rng(devices=[]):
        return _pretrain_trunk(s, progress)


def _pretrain_trunk(s: PretrainSettings, progress: bool) -> dict[str, Any]:
    from swifttrack.models import SwiftTrack

    torch.manual_seed(s.seed)
    model = SwiftTrack(s.backbone, s.input_size, width=s.width, fc_dim=s.fc_dim)
    net = MotionObjective(model, s.grid)
    bf16 = _bf16(s)
    if bf16:
        net = net.to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(net.parameters(), lr=s.lr)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: lr_factor(i, s.steps))
    gen = MotionReplay(
        MotionPairs(s.input_size, seed=s.seed), REPLAY_POOL,
        max(1, round(REPLAY_FRESH * s.batch_size)), s.grid,
    )  # fmt: skip
    tail = max(1, s.steps // 10)
    losses, zeros = [], []
    t0 = last_log = time.perf_counter()
    for step in tqdm(range(s.steps), desc=f"pretrain {s.backbone}", disable=not progress):
        batch = gen(s.batch_size)
        x, target = batch["x"], motion_targets(batch, s.input_size)
        if bf16:
            x = x.contiguous(memory_format=torch.channels_last)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            pred, aux = net(x)
        dense = aux_targets(batch["flow"], s.input_size, aux)
        fc_loss = (pred.float() - target).abs().mean()
        loss = fc_loss + sum((a.float() - dense[r]).abs().mean() for r, a in aux.items())
        if not torch.isfinite(loss):
            raise FloatingPointError(f"motion pretraining: loss {loss.item()} at step {step}")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step >= s.steps - tail:
            losses.append(fc_loss.item())
            zeros.append(target.abs().mean().item())
        now = time.perf_counter()
        if (step + 1) % tail == 0 or now - last_log > LOG_EVERY_S:  # the bar is off in sweeps
            last_log, done = now, step + 1
            log.info(
                "pretrain %s: step %d/%d in %.0f s, ETA %.0f s; motion L1 %.3f (a zero "
                "prediction's %.3f)", s.backbone, done, s.steps, now - t0,
                (now - t0) / done * (s.steps - done), fc_loss.item(), target.abs().mean().item(),
            )  # fmt: skip
    return {
        "format": FORMAT,
        "settings": s.key(),
        "backbone": model.backbone.state_dict(),
        "fc": model.fc.state_dict(),
        "loss": sum(losses) / len(losses),
        "zero_loss": sum(zeros) / len(zeros),
        "seconds": time.perf_counter() - t0,
        "precision": "bf16" if bf16 else "fp32",
    }


def _cached_settings(path: Path) -> dict | None:
    """The settings a cached file was built with, or None when unreadable."""
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # a truncated or foreign file: rebuilt, never used
        log.warning("Pretrained trunk %s is unreadable (%s); rebuilding it.", path, err)
        return None
    return payload.get("settings") if isinstance(payload, dict) else None


def shipped_trunk(s: PretrainSettings) -> Path | None:
    """The trunk for ``s`` that ships with the project (:data:`SHIPPED_DIR`), or None where
    none does or its stored settings differ from ``s``."""
    path = SHIPPED_DIR / s.file_name()
    return path if path.is_file() and _cached_settings(path) == s.key() else None


def ensure_pretrained(cache_root: Path, s: PretrainSettings, progress: bool = True) -> Path:
    """The pretrained trunk for ``s``: the shipped one (:func:`shipped_trunk`), else the
    cached one, built on first use.

    A file whose stored settings differ from ``s`` (the name alone does not vouch for
    it) is rebuilt. Concurrent callers serialise on an ``fcntl`` lock; the loser waits and
    reuses the winner's file. The build writes a temporary file and renames it, so a
    killed or failed build leaves no file under the cache's name; the next builder
    removes a killed build's temporary file.

    Args:
        cache_root: folder of the cached trunks (``<data_dir>/pretrain``; created).
        s: the settings.
        progress: show a tqdm bar while building.

    Returns:
        The file's path.
    """
    if (shipped := shipped_trunk(s)) is not None:
        log.info("Pretrained trunk: %s (shipped with the project).", shipped)
        return shipped
    cache_root = Path(cache_root)
    cache_root.mkdir(parents=True, exist_ok=True)
    path = cache_root / s.file_name()
    if path.is_file() and _cached_settings(path) == s.key():
        return path
    lock_path = cache_root / f".{path.name}.lock"
    with open(lock_path, "w") as lock:
        _lock(lock, lock_path)
        try:
            if not (path.is_file() and _cached_settings(path) == s.key()):
                _remove_stale(path)
                _build(path, s, progress)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return path


def _build(path: Path, s: PretrainSettings, progress: bool) -> None:
    """Pretrain and write ``path`` atomically (temporary sibling, then rename)."""
    log.info("Pretrained trunk cache miss: pretraining %s (%d steps).", path, s.steps)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        payload = pretrain_trunk(s, progress=progress)
        torch.save(payload, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    log.info(
        "Pretrained %s in %.0f s (%s): motion L1 %.3f against a zero prediction's %.3f.",
        path,
        payload["seconds"],
        payload["precision"],
        payload["loss"],
        payload["zero_loss"],
    )


def _remove_stale(path: Path) -> None:
    """Removes temporary files of ``path`` left by builds whose process is gone."""
    for p in path.parent.glob(f".{path.name}.tmp-*"):
        if not _pid_alive(p.name.rsplit("-", 1)[1]):
            log.info("Removing %s, left by an interrupted pretraining.", p)
            p.unlink(missing_ok=True)


def is_trunk_file(path: str | Path) -> bool:
    """Whether ``path`` is a pretrained trunk written by this module."""
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:
        return False
    return isinstance(payload, dict) and payload.get("format") == FORMAT


def load_trunk(model: nn.Module, path: str | Path) -> dict[str, Any]:
    """Load a pretrained trunk's ``backbone`` and ``fc`` into a SwiftTrack network.

    Raises:
        ValueError: the file is not a pretrained trunk, or was built for another backbone,
            width, fc size or input size (the message names the file and both settings).

    Returns:
        The file's settings.
    """
    payload = torch.load(path, map_location="cpu", weights_only=True)
    if not (isinstance(payload, dict) and payload.get("format") == FORMAT):
        raise ValueError(f"{path}: not a pretrained trunk (no format={FORMAT!r}).")
    got = payload["settings"]
    want = dict(
        backbone=model.config["backbone"],
        width=float(model.config["width"]),
        fc_dim=int(model.config["fc_dim"]),
        input_size=int(model.config["input_size"]),
    )
    if {k: got[k] for k in want} != want:
        raise ValueError(
            f"{path}: pretrained for { ({k: got[k] for k in want}) }, but the network is {want}."
        )
    model.backbone.load_state_dict(payload["backbone"])
    model.fc.load_state_dict(payload["fc"])
    return got


def _half(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A state dict with its floating tensors in fp16 (others, e.g. counters, as they are)."""
    return {k: v.half() if v.is_floating_point() else v for k, v in state.items()}


def ship(data_dir: Path, backbones: list[str], overrides: tuple[str, ...] = ()) -> list[Path]:
    """Rebuild the shipped trunks: for each of ``backbones`` at the training config's
    defaults (with ``overrides``: tests), the trunk of ``data_dir/pretrain`` (built there
    when missing) copied into :data:`SHIPPED_DIR` with fp16 weights; the backbone's
    superseded shipped files of the same width and input size are removed. A shipped trunk
    that is current is kept.

    Returns:
        The shipped files, one per backbone.
    """
    from swifttrack.inference.cpu import cpu_info

    SHIPPED_DIR.mkdir(parents=True, exist_ok=True)
    out = []
    for backbone in backbones:
        s = settings_from_config(_compose([f"backbone={backbone}", *overrides]))
        dest = SHIPPED_DIR / s.file_name()
        if shipped_trunk(s) is None:
            built = _cached_or_built(data_dir / "pretrain", s)
            payload = torch.load(built, map_location="cpu", weights_only=True)
            payload.update(backbone=_half(payload["backbone"]), fc=_half(payload["fc"]))
            payload["built_on"] = cpu_info().model or "unknown CPU"
            tmp = dest.with_name(f".{dest.name}.tmp-{os.getpid()}")
            torch.save(payload, tmp)
            os.replace(tmp, dest)
        for old in SHIPPED_DIR.glob(f"{s.backbone}_w{s.width:g}_s{s.input_size}_*.pt"):
            if old != dest:
                log.info("Removing the superseded shipped trunk %s.", old)
                old.unlink()
        out.append(dest)
    return out


def _cached_or_built(cache_root: Path, s: PretrainSettings) -> Path:
    """The trunk for ``s`` in ``cache_root`` (never the shipped one), built when missing."""
    path = Path(cache_root) / s.file_name()
    if not (path.is_file() and _cached_settings(path) == s.key()):
        Path(cache_root).mkdir(parents=True, exist_ok=True)
        _build(path, s, progress=True)
    return path


def main(argv: list[str] | None = None) -> int:
    """Command-line entry: build (or find) one pretrained trunk and print its path; with
    ``--ship``, rebuild the shipped trunks of every backbone."""
    ap = argparse.ArgumentParser(
        prog="python -m swifttrack.training.pretrain", description=__doc__.split("\n")[0]
    )
    given = {"--backbone": "backbone", "--width": "model.width", "--fc-dim": "model.fc_dim",
             "--input-size": "input_size", "--steps": "pretrain.steps"}  # fmt: skip
    for flag, key in given.items():
        ap.add_argument(flag, default=None, help=f"default: the training config's {key}")
    ap.add_argument("--data-dir", type=Path, default=None, help="default: paths.data_dir")
    ap.add_argument(
        "--ship", action="store_true",
        help=f"rebuild the shipped trunks ({SHIPPED_DIR}) of every backbone at the config's "
        "defaults (or of --backbone), fp16 weights; --width etc. are not taken",
    )  # fmt: skip
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.ship:
        from swifttrack.models import list_backbones

        data_dir = args.data_dir or Path(_compose([]).paths.data_dir)
        for path in ship(data_dir, [args.backbone] if args.backbone else list_backbones()):
            p = torch.load(path, map_location="cpu", weights_only=True)
            print(
                f"{path.name}: {p['settings']['steps']} steps, motion L1 {p['loss']:.3f} "
                f"(zero prediction {p['zero_loss']:.3f}), built in {p['seconds']:.0f} s "
                f"({p['precision']}) on {p['built_on']}, {path.stat().st_size / 1e6:.1f} MB"
            )
        return 0
    values = {key: getattr(args, flag[2:].replace("-", "_")) for flag, key in given.items()}
    cfg = _compose([f"{key}={v}" for key, v in values.items() if v is not None])
    s = settings_from_config(cfg)
    root = args.data_dir if args.data_dir is not None else Path(cfg.paths.data_dir)
    path = ensure_pretrained(root / "pretrain", s)
    payload = torch.load(path, map_location="cpu", weights_only=True)
    print(
        f"{path}: {s.steps} steps, motion L1 {payload['loss']:.3f} "
        f"(zero prediction {payload['zero_loss']:.3f}), built in {payload['seconds']:.0f} s"
    )
    return 0


def _compose(overrides: list[str]) -> Any:
    """The training config (conf/train.yaml) with ``overrides``."""
    from hydra import compose, initialize_config_dir

    from swifttrack.config import project_root

    with initialize_config_dir(str(project_root() / "conf"), version_base=None):
        return compose("train", overrides=overrides)


if __name__ == "__main__":
    raise SystemExit(main())
