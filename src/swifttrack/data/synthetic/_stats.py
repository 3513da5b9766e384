"""Statistics of a BOP dataset (synthetic or real): box-centre shifts, visibility, size."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from swifttrack.data.bop import BopDataset, list_splits


def centre_shifts(scene: Any, gap: int, models: dict) -> np.ndarray:
    """Box-centre shifts between frames ``gap`` apart, per object track.

    Args:
        scene: A :class:`~swifttrack.data.bop.BopScene`.
        gap: Frame gap (im_id difference).
        models: ``{obj_id: ObjectModel}`` (the identity gate, :func:`instance_pairs`).

    Returns:
        (M,) float64 shifts of the bbox_obj centre, px, over instance pairs whose both
        instances are at least partly visible.
    """
    from swifttrack.data.pairs import instance_pairs

    a, b = instance_pairs(scene, gap, models)
    keep = (scene.visib_fract[a] > 0) & (scene.visib_fract[b] > 0)
    a, b = a[keep], b[keep]
    c = scene.bbox_obj[:, :2] + scene.bbox_obj[:, 2:] / 2
    return np.linalg.norm(c[b] - c[a], axis=1).astype(np.float64)


def dataset_stats(root: Path) -> dict[str, Any]:
    """Statistics of a BOP dataset (synthetic or real) for reports and the CLI.

    Args:
        root: Dataset root.

    Returns:
        ``{"root", "disk_mb", "splits": {split: {"scenes", "frames", "instances",
        "visib_fract_mean", "occluded_fract" (visib < 0.95), "shift_gap1_mean_px",
        "shift_gap1_median_px", "shift_gap10_mean_px", "shift_gap10_median_px"}}}``.
    """
    root = Path(root)
    disk = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    stats: dict[str, Any] = {"root": str(root), "disk_mb": round(disk / 2**20, 2), "splits": {}}
    for split in list_splits(root):
        ds = BopDataset.open(root, split, load_points=False)
        s1 = np.concatenate([centre_shifts(s, 1, ds.models) for s in ds.scenes])
        s10 = np.concatenate([centre_shifts(s, 10, ds.models) for s in ds.scenes])
        vf = np.concatenate([s.visib_fract for s in ds.scenes])

        def _m(x: np.ndarray, fn: Any) -> float:
            return round(float(fn(x)), 3) if len(x) else float("nan")

        stats["splits"][split] = {
            "scenes": len(ds.scenes),
            "frames": sum(s.num_frames for s in ds.scenes),
            "instances": int(len(vf)),
            "visib_fract_mean": _m(vf, np.mean),
            "occluded_fract": _m(vf < 0.95, np.mean),
            "shift_gap1_mean_px": _m(s1, np.mean),
            "shift_gap1_median_px": _m(s1, np.median),
            "shift_gap10_mean_px": _m(s10, np.mean),
            "shift_gap10_median_px": _m(s10, np.median),
        }
    return stats
