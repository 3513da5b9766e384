"""The dataset folder a config names: one helper for training and tracking."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def dataset_root(cfg: Any, progress: bool = True) -> Path:
    """The dataset folder of a training or tracking config.

    In order: ``dataset_root`` (``conf/track.yaml``'s override) if set; else ``data.root``
    (a BOP dataset, or a synthetic one written elsewhere); else the synthetic dataset of the
    ``data`` group (``data.preset``, ``data.seed``, ``data.video_frames``), generated on
    first use under ``paths.data_dir`` and found in that cache afterwards.

    Args:
        cfg: the composed config.
        progress: show the generator's progress bar.
    """
    fixed = _named_root(cfg)
    if fixed is not None:
        return fixed
    from swifttrack.data.synthetic import ensure_dataset

    return ensure_dataset(Path(cfg.paths.data_dir), _synthetic(cfg), progress=progress)


def planned_root(cfg: Any) -> Path:
    """The folder :func:`dataset_root` returns for ``cfg``, without generating anything
    (the synthetic dataset's folder name is its preset and config hash)."""
    fixed = _named_root(cfg)
    if fixed is not None:
        return fixed
    from swifttrack.data.synthetic import config_hash

    syn = _synthetic(cfg)
    return Path(cfg.paths.data_dir) / f"synthetic_{syn.name}_{config_hash(syn)}"


def _named_root(cfg: Any) -> Path | None:
    if cfg.get("dataset_root"):
        return Path(cfg.dataset_root)
    return Path(cfg.data.root) if cfg.data.get("root") else None


def _synthetic(cfg: Any) -> Any:
    from swifttrack.data.synthetic import PRESETS

    d = cfg.data
    overrides: dict[str, Any] = {"seed": int(d.seed)}
    if d.get("video_frames"):
        overrides["test_frames"] = int(d.video_frames)
    return PRESETS[d.preset](**overrides)
