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
    if cfg.get("dataset_root"):
        return Path(cfg.dataset_root)
    d = cfg.data
    if d.get("root"):
        return Path(d.root)
    from swifttrack.data.synthetic import PRESETS, ensure_dataset

    overrides: dict[str, Any] = {"seed": int(d.seed)}
    if d.get("video_frames"):
        overrides["test_frames"] = int(d.video_frames)
    syn = PRESETS[d.preset](**overrides)
    return ensure_dataset(Path(cfg.paths.data_dir), syn, progress=progress)
