"""Statistics of a BOP dataset (synthetic or real): box-centre shifts, visibility, size."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from swifttrack.data.bop import BopDataset, list_splits


def visible_pairs(scene: Any, gap: int, models: dict) -> tuple[np.ndarray, np.ndarray]:
    """``(a, b)``: (M,) instance indices of each pair ``gap`` image ids apart
    (:func:`~swifttrack.data.pairs.instance_pairs`) whose both instances are at least
    partly visible: the pairs the shift and crop statistics count."""
    from swifttrack.data.pairs import instance_pairs

    a, b = instance_pairs(scene, gap, models)
    keep = (scene.visib_fract[a] > 0) & (scene.visib_fract[b] > 0)
    return a[keep], b[keep]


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
    a, b = visible_pairs(scene, gap, models)
    c = scene.bbox_obj[:, :2] + scene.bbox_obj[:, 2:] / 2
    return np.linalg.norm(c[b] - c[a], axis=1).astype(np.float64)


#: Where the object's box at t falls in the crop from its box at t-k (:func:`crop_outcomes`).
CROP_OUTCOMES = ("found", "partial", "missed")


def crop_outcomes(box_prev: np.ndarray, box_now: np.ndarray, enlarge: float) -> np.ndarray:
    """Where the object's box at t falls in the crop made from its box at t-k (thesis
    Tables 4.1, 4.2).

    Args:
        box_prev: (M, 4) xywh px, box at t-k.
        box_now: (M, 4) xywh px, box at t.
        enlarge: relative enlargement of the crop (0.1 = 10 %), same centre, w and h times
            ``1 + enlarge`` (:func:`swifttrack.geometry.crop_box_from_box`).

    Returns:
        (M,) int: 0 found (box at t fully inside the crop), 1 partially found (overlapping),
        2 missed (no overlap).
    """
    c = box_prev[:, :2] + box_prev[:, 2:] / 2
    half = box_prev[:, 2:] * (1 + enlarge) / 2
    lo, hi = c - half, c + half
    blo, bhi = box_now[:, :2], box_now[:, :2] + box_now[:, 2:]
    inside = np.all((blo >= lo) & (bhi <= hi), axis=1)
    overlap = np.all((blo < hi) & (bhi > lo), axis=1)
    return np.where(inside, 0, np.where(overlap, 1, 2))


def outcome_table(
    boxes: dict[int, tuple[np.ndarray, np.ndarray]], cells
) -> dict[tuple[int, int], dict[str, float]]:
    """Tables 4.1 / 4.2 of box pairs: % found / partially found / missed per cell.

    Args:
        boxes: ``{gap: (box at t-k, box at t)}``, each (M, 4) xywh px.
        cells: ``(gap, enlarge_pct)`` keys.

    Returns:
        ``{(gap, enlarge_pct): {"found", "partial", "missed", "pairs"}}`` (percentages).
    """
    out = {}
    for gap, e in cells:
        prev, now = boxes[gap]
        o = crop_outcomes(prev, now, e / 100)
        n = len(o)
        pct = [100.0 * float(np.mean(o == k)) if n else float("nan") for k in range(3)]
        out[(gap, e)] = {**dict(zip(CROP_OUTCOMES, pct, strict=True)), "pairs": n}
    return out


def crop_stats(root: Path, split: str, cells) -> dict[tuple[int, int], dict[str, float]]:
    """Tables 4.1 / 4.2 of a BOP split's ground truth: :func:`outcome_table` over the
    bbox_obj of every :func:`visible_pairs` pair."""
    ds = BopDataset.open(Path(root), split, load_points=False)
    boxes = {}
    for gap in sorted({g for g, _ in cells}):
        prev, now = [np.zeros((0, 4))], [np.zeros((0, 4))]
        for s in ds.scenes:
            a, b = visible_pairs(s, gap, ds.models)
            prev.append(s.bbox_obj[a].astype(np.float64))
            now.append(s.bbox_obj[b].astype(np.float64))
        boxes[gap] = (np.concatenate(prev), np.concatenate(now))
    return outcome_table(boxes, cells)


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
