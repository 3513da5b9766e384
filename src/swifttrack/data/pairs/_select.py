"""Pair selection: which (t-k, t) instance pairs a split yields, recorded in a manifest."""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from swifttrack.data.bop import save_json
from swifttrack.data.identity import instance_matches

log = logging.getLogger(__name__)

PAIRS_VERSION = 2  # 2: pairs by instance identity, manifest keys with gt indices


@dataclass
class PairSet:
    """Pairs (t-k, t) of one split as a struct of arrays over N pairs.

    Poses are ground truth; boxes cxcywh px from ``bbox_obj`` (or ``bbox_visib``).
    """

    gap: int | tuple[int, ...]  # k; a concatenation (:meth:`concat`) holds its sets' gaps
    scene_index: np.ndarray  # (N,) index into the dataset's scenes
    im_prev: np.ndarray  # (N,) frame index within the scene, t-k
    im_cur: np.ndarray  # (N,) frame index within the scene, t
    obj_id: np.ndarray  # (N,)
    K: np.ndarray  # (N, 3, 3)
    R_prev: np.ndarray  # (N, 3, 3)
    t_prev: np.ndarray  # (N, 3) mm
    R_cur: np.ndarray
    t_cur: np.ndarray
    box_prev: np.ndarray  # (N, 4) cxcywh px
    box_cur: np.ndarray
    corners: np.ndarray  # (N, 8, 3) mm
    diameter: np.ndarray  # (N,) mm
    symmetric: np.ndarray  # (N,) bool
    # scene_id, im_id prev, im_id cur, obj_id, gt index prev, gt index cur (the instances'
    # positions in their images' scene_gt lists: copies of one object differ there)
    keys: list[tuple[int, int, int, int, int, int]] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.obj_id.shape[0])

    @classmethod
    def concat(cls, sets: list[PairSet]) -> PairSet:
        """The pairs of several sets of one split, in order (a set listed twice is in it
        twice); ``gap`` becomes the tuple of the sets' gaps."""
        arrays = {
            f: np.concatenate([getattr(p, f) for p in sets])
            for f in cls.__dataclass_fields__
            if f not in ("gap", "keys")
        }
        gaps = tuple(g for p in sets for g in (p.gap if isinstance(p.gap, tuple) else (p.gap,)))
        return cls(gap=gaps, keys=[k for p in sets for k in p.keys], **arrays)


def _box_cxcywh(xywh: np.ndarray) -> np.ndarray:
    x, y, w, h = xywh.T
    return np.stack([x + 0.5 * w, y + 0.5 * h, w, h], axis=-1)


def instance_pairs(scene, gap: int, models) -> tuple[np.ndarray, np.ndarray]:
    """Instances of the same physical object ``gap`` image ids apart in one scene.

    Identity follows :mod:`swifttrack.data.identity`: per obj_id a one-to-one assignment
    by translation (gt order where it agrees), matches beyond the gate dropped; several
    copies of one object give one pair each, never all copies paired to one.

    Args:
        scene: a :class:`swifttrack.data.bop.BopScene`.
        gap: image-id difference k >= 1.
        models: ``{obj_id: ObjectModel}`` of the dataset (diameters set the gate).

    Returns:
        ``(a, b)``: (M,) instance indices at t-k and at t, in scene order.
    """
    return instance_matches(scene, gap, models)


def build_pairs(
    dataset,
    gap: int,
    *,
    min_visib: float = 0.3,
    min_box_px: float = 12.0,
    box: str = "obj",
    max_pairs_per_scene: int | None = None,
    seed: int = 0,
    manifest: Path | None = None,
) -> PairSet:
    """Select pairs (t-k, t) of every visible object instance.

    A pair is one physical instance at t-k and t (:func:`instance_pairs`: copies of one
    object are told apart by :mod:`swifttrack.data.identity`), with ``visib_fract >=
    min_visib`` in both and a box of at least ``min_box_px`` in both sides. With
    ``max_pairs_per_scene`` a random subset per video is taken (thesis 4.1); the selection
    is recorded in ``manifest`` (JSON, one key per pair: ``PairSet.keys``) and re-read from
    it when it exists, so every experiment sees the same samples.

    Args:
        dataset: a :class:`swifttrack.data.bop.BopDataset`.
        gap: frame gap k >= 1.
        box: ``obj`` (projection of the model, BOP ``bbox_obj``) or ``visib``.

    Returns:
        The pair set.
    """
    if gap < 1:
        raise ValueError(f"pairs gap must be >= 1, got {gap=}")
    if box not in ("obj", "visib"):
        raise ValueError(f"data.box must be 'obj' or 'visib', got {box!r}")
    chosen = _read_manifest(manifest) if manifest is not None and manifest.exists() else None
    rng = np.random.default_rng(seed)
    rows: list[_Row] = []
    n_low_visib = 0
    for si, scene in enumerate(dataset.scenes):
        scene_rows, n_low = _scene_rows(si, scene, gap, dataset.models, min_visib, min_box_px, box)
        n_low_visib += n_low
        if chosen is not None:
            scene_rows = [r for r in scene_rows if r.key in chosen]
        elif max_pairs_per_scene and len(scene_rows) > max_pairs_per_scene:
            pick = np.sort(rng.choice(len(scene_rows), max_pairs_per_scene, replace=False))
            scene_rows = [scene_rows[i] for i in pick]
        rows += scene_rows
    if n_low_visib:
        log.debug(
            "gap %d: skipped %d candidate pairs below min_visib=%.2f or min_box_px=%.0f",
            gap,
            n_low_visib,
            min_visib,
            min_box_px,
        )
    if not rows:
        raise ValueError(
            f"{dataset.root}/{dataset.split}: no pairs at gap {gap} with visib_fract >= {min_visib}"
        )
    keys = [r.key for r in rows]
    if manifest is not None and chosen is None:
        save_json(manifest, {"gap": gap, "pairs": keys})  # atomic, no partial file left
    elif chosen is not None and len(keys) != len(chosen):
        log.warning(
            "%s: %d of %d manifest pairs found in the dataset", manifest, len(keys), len(chosen)
        )
    return _pair_set(dataset, gap, box, rows)


def _read_manifest(manifest: Path) -> set[tuple[int, ...]]:
    """The pair keys a manifest lists (see ``PairSet.keys``).

    Raises:
        ValueError: If its ``pairs`` field is not a list of 6-tuples of ints.
    """
    try:
        rows = json.loads(manifest.read_text())["pairs"]
        chosen = {tuple(int(v) for v in r) for r in rows}
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise ValueError(
            f"{manifest}: field 'pairs' expected a list of 6-tuples of ints ({err})"
        ) from err
    bad = next((r for r in chosen if len(r) != 6), None)
    if bad is not None:
        raise ValueError(
            f"{manifest}: field 'pairs' expected 6-tuples (scene_id, im_id prev, im_id cur, "
            f"obj_id, gt index prev, gt index cur), got {list(bad)}"
        )
    return chosen


class _Row(NamedTuple):
    """One selected pair: scene index, instance and frame indices at t-k and t, its key."""

    scene: int
    inst_prev: int
    inst_cur: int
    im_prev: int
    im_cur: int
    key: tuple[int, int, int, int, int, int]


def _scene_rows(
    si: int, scene, gap: int, models, min_visib: float, min_box_px: float, box: str
) -> tuple[list[_Row], int]:
    """The pairs of scene ``si`` visible enough in both frames, and how many were not."""
    im_ids = np.asarray(scene.im_ids)
    boxes = scene.bbox_obj if box == "obj" else scene.bbox_visib
    rows, n_low_visib = [], 0
    for n, m in zip(*instance_pairs(scene, gap, models)):
        f, f_cur, o = int(scene.inst_im[n]), int(scene.inst_im[m]), int(scene.obj_id[n])
        ok_visib = scene.visib_fract[n] >= min_visib and scene.visib_fract[m] >= min_visib
        ok_size = min(boxes[n][2:].min(), boxes[m][2:].min()) >= min_box_px
        if not (ok_visib and ok_size):
            n_low_visib += 1
            continue
        key = (
            int(scene.scene_id), int(im_ids[f]), int(im_ids[f_cur]), int(o),
            int(scene.inst_gt[n]), int(scene.inst_gt[m]),
        )  # fmt: skip
        rows.append(_Row(si, int(n), int(m), f, f_cur, key))
    return rows, n_low_visib


def _pair_set(dataset, gap: int, box: str, rows: list[_Row]) -> PairSet:
    """The struct of arrays of the selected pairs (poses, boxes, intrinsics at t, models)."""
    scenes = [dataset.scenes[r.scene] for r in rows]

    def gather(attr: str, inst: list[int]) -> np.ndarray:
        return np.stack([np.asarray(getattr(s, attr)[i]) for s, i in zip(scenes, inst)])

    prev, cur = [r.inst_prev for r in rows], [r.inst_cur for r in rows]
    box_attr = "bbox_obj" if box == "obj" else "bbox_visib"
    obj_id = np.array([r.key[3] for r in rows], dtype=np.int64)
    models = dataset.models
    return PairSet(
        gap=gap,
        scene_index=np.asarray([r.scene for r in rows], dtype=np.int64),
        im_prev=np.asarray([r.im_prev for r in rows], dtype=np.int64),
        im_cur=np.asarray([r.im_cur for r in rows], dtype=np.int64),
        obj_id=obj_id,
        K=gather("K", [r.im_cur for r in rows]),
        R_prev=gather("R_m2c", prev).astype(np.float64),
        t_prev=gather("t_m2c", prev).astype(np.float64),
        R_cur=gather("R_m2c", cur).astype(np.float64),
        t_cur=gather("t_m2c", cur).astype(np.float64),
        box_prev=_box_cxcywh(gather(box_attr, prev).astype(np.float64)),
        box_cur=_box_cxcywh(gather(box_attr, cur).astype(np.float64)),
        corners=np.stack([models[int(o)].corners_mm for o in obj_id]).astype(np.float32),
        diameter=np.array([models[int(o)].diameter_mm for o in obj_id], dtype=np.float64),
        symmetric=np.array([bool(models[int(o)].symmetric) for o in obj_id]),
        keys=[r.key for r in rows],
    )


VALIDATION_SETS = {
    # name: (gap, jitter on)
    "ssf": (1, False),
    "dsf": (1, True),
    "s10f": (10, False),
    "d10f": (10, True),
}


def cache_key(*parts) -> str:
    """Short stable hash of JSON-able parts, for cache file names."""
    blob = json.dumps([PAIRS_VERSION, *parts], sort_keys=True, default=str).encode()
    return hashlib.sha1(blob).hexdigest()[:12]
