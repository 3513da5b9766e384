"""Pairs (t-k, t), context caches and batched jittered crops (thesis 2.2.1, 4.1, 4.4.2).

The hot path never decodes an image. Each pair gets two *context crops* cut once, at
cache-build time, from the decoded frames t-k and t: both centred on the ground-truth
t-k box, ``context_scale`` times its size, stored as uint8 in a memory-mapped array.
A training batch then jitters the t-k estimate, derives the crop region from it and
samples all crops of the batch with one ``grid_sample`` call.

Batch contract (what :meth:`PairSampler.batch` returns; consumed by losses and metrics):

- ``image``: (B, 6, S, S) float32 in [0, 1]; channels 0-2 the t-k crop, 3-5 the t crop.
- ``box_prev``: (B, 4) cxcywh px, the (jittered) t-k box estimate; ``box_cur``: (B, 4)
  cxcywh px, the ground-truth box at t.
- ``R_prev``, ``t_prev``: (B, 3, 3), (B, 3) mm, the (jittered) t-k pose estimate;
  ``R_cur``, ``t_cur``: the ground truth at t.
- ``K``: (B, 3, 3); ``crop``: (B, 4) cxcywh px, the crop region in the image.
- ``corners``: (B, 8, 3) mm model box corners; ``diameter``: (B,) mm; ``symmetric``: (B,) bool;
  ``obj_id``: (B,) int64.
- ``targets``: dict of the encoded head targets (see ``docs/DESIGN.md``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from swifttrack import geometry as G
from swifttrack.data.bop import save_json
from swifttrack.data.identity import instance_matches

log = logging.getLogger(__name__)

PAIRS_VERSION = 2  # 2: pairs by instance identity, manifest keys with gt indices


@dataclass(frozen=True)
class JitterConfig:
    """Jitter of the t-k estimate (thesis 4.4.2). Config units at the boundary.

    Attributes:
        a_m: translation jitter bound per axis, metres (eq. 4.9; thesis 0.003).
        b_deg: rotation jitter bound, degrees, as a rotation about a random axis (eq. 4.12).
        c_px: box size jitter bound, pixels (eq. 4.13).
        extra_m: final translation jitter bound, metres (thesis 0.001), pose only.
        brightness: colour jitter: brightness factor bound (0 = off).
        saturation: colour jitter: saturation factor bound (0 = off).
    """

    a_m: float = 0.0
    b_deg: float = 0.0
    c_px: float = 0.0
    extra_m: float = 0.0
    brightness: float = 0.0
    saturation: float = 0.0

    def __post_init__(self) -> None:
        for name in ("a_m", "b_deg", "c_px", "extra_m", "brightness", "saturation"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"augmentation.{name} must be a finite number >= 0, got {value!r}")
        if self.b_deg >= 180:
            raise ValueError(f"augmentation.b_deg must be below 180 degrees, got {self.b_deg!r}")
        if self.brightness >= 1 or self.saturation >= 1:
            raise ValueError(
                "augmentation.brightness and augmentation.saturation must be in [0, 1), "
                f"got {self.brightness!r} and {self.saturation!r}"
            )

    @property
    def active(self) -> bool:
        return any((self.a_m, self.b_deg, self.c_px, self.extra_m))

    @property
    def color(self) -> bool:
        return bool(self.brightness or self.saturation)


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
    chosen: set[tuple[int, ...]] | None = None
    if manifest is not None and manifest.exists():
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

    rng = np.random.default_rng(seed)
    cols: dict[str, list] = {k: [] for k in ("si", "ip", "ic", "ip_inst", "ic_inst")}
    keys: list[tuple[int, int, int, int, int, int]] = []
    n_low_visib = 0
    for si, scene in enumerate(dataset.scenes):
        im_ids = np.asarray(scene.im_ids)
        boxes = scene.bbox_obj if box == "obj" else scene.bbox_visib
        scene_rows = []
        for n, m in zip(*instance_pairs(scene, gap, dataset.models)):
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
            if chosen is not None and key not in chosen:
                continue
            scene_rows.append((n, m, int(f), int(f_cur), key))
        if chosen is None and max_pairs_per_scene and len(scene_rows) > max_pairs_per_scene:
            pick = np.sort(rng.choice(len(scene_rows), max_pairs_per_scene, replace=False))
            scene_rows = [scene_rows[i] for i in pick]
        for n, m, f, f_cur, key in scene_rows:
            cols["si"].append(si)
            cols["ip"].append(f)
            cols["ic"].append(f_cur)
            cols["ip_inst"].append(n)
            cols["ic_inst"].append(m)
            keys.append(key)
    if n_low_visib:
        log.info(
            "gap %d: skipped %d candidate pairs below min_visib=%.2f or min_box_px=%.0f",
            gap,
            n_low_visib,
            min_visib,
            min_box_px,
        )
    if not keys:
        raise ValueError(
            f"{dataset.root}/{dataset.split}: no pairs at gap {gap} with visib_fract >= {min_visib}"
        )
    if manifest is not None and chosen is None:
        save_json(manifest, {"gap": gap, "pairs": keys})  # atomic, no partial file left
    elif chosen is not None and len(keys) != len(chosen):
        log.warning(
            "%s: %d of %d manifest pairs found in the dataset", manifest, len(keys), len(chosen)
        )

    def gather(attr: str, inst_col: str) -> np.ndarray:
        return np.stack(
            [
                np.asarray(getattr(dataset.scenes[s], attr)[i])
                for s, i in zip(cols["si"], cols[inst_col])
            ]
        )

    box_attr = "bbox_obj" if box == "obj" else "bbox_visib"
    obj_id = np.array([k[3] for k in keys], dtype=np.int64)
    models = dataset.models
    return PairSet(
        gap=gap,
        scene_index=np.asarray(cols["si"], dtype=np.int64),
        im_prev=np.asarray(cols["ip"], dtype=np.int64),
        im_cur=np.asarray(cols["ic"], dtype=np.int64),
        obj_id=obj_id,
        K=np.stack([np.asarray(dataset.scenes[s].K[f]) for s, f in zip(cols["si"], cols["ic"])]),
        R_prev=gather("R_m2c", "ip_inst").astype(np.float64),
        t_prev=gather("t_m2c", "ip_inst").astype(np.float64),
        R_cur=gather("R_m2c", "ic_inst").astype(np.float64),
        t_cur=gather("t_m2c", "ic_inst").astype(np.float64),
        box_prev=_box_cxcywh(gather(box_attr, "ip_inst").astype(np.float64)),
        box_cur=_box_cxcywh(gather(box_attr, "ic_inst").astype(np.float64)),
        corners=np.stack([models[int(o)].corners_mm for o in obj_id]).astype(np.float32),
        diameter=np.array([models[int(o)].diameter_mm for o in obj_id], dtype=np.float64),
        symmetric=np.array([bool(models[int(o)].symmetric) for o in obj_id]),
        keys=keys,
    )


class ContextCache:
    """uint8 context crops of every pair, (N, 6, Sc, Sc) channel-first, memory-mapped.

    Context region of pair n: centre of the ground-truth t-k box, size
    ``context_scale * (w, h)``; channels 0-2 (RGB) are cut from frame t-k, 3-5 from frame t.
    """

    def __init__(self, data: np.ndarray | _Stacked, region: np.ndarray):
        self.data = data
        self.region = region  # (N, 4) cxcywh px

    @classmethod
    def concat(cls, caches: list[ContextCache]) -> ContextCache:
        """The caches of :meth:`PairSet.concat`'s sets as one, without copying their data."""
        return cls(_Stacked([c.data for c in caches]), np.concatenate([c.region for c in caches]))

    @classmethod
    def build(
        cls,
        dataset,
        pairs: PairSet,
        *,
        context_scale: float,
        resolution: int,
        path: Path | None = None,
        progress: bool = True,
    ) -> ContextCache:
        """Decode each needed frame once and cut the context crops of all its pairs.

        Args:
            context_scale: context size over box size; must leave room for the crop
                (``1 + enlarge``) plus the jitter.
            resolution: side Sc of a stored context crop, px.
            path: ``.npy`` file for the memory map; built into ``path`` atomically (a
                failure leaves neither a partial ``.npy`` nor its temporary file) and
                reused when it exists with the right shape and its sidecar
                ``<path>.sources.json`` matches the size and mtime of every image it was
                cut from. ``None`` keeps it in memory.

        Raises:
            BopFormatError: If an image is missing, corrupt or truncated (naming its path).
        """
        return cls.build_many(
            dataset,
            [pairs],
            context_scale=context_scale,
            resolution=resolution,
            paths=[path],
            progress=progress,
        )[0]

    @classmethod
    def build_many(
        cls,
        dataset,
        pair_sets: list[PairSet],
        *,
        context_scale: float,
        resolution: int,
        paths: list[Path | None],
        progress: bool = True,
    ) -> list[ContextCache]:
        """:meth:`build` for several pair sets of one dataset split (e.g. one per training
        gap), decoding each frame once for all the caches that need it.

        Args:
            pair_sets: the pair sets, one cache each.
            paths: one ``.npy`` path (or ``None``: in memory) per pair set.

        Returns:
            The caches, in the order of ``pair_sets``.
        """
        if len(paths) != len(pair_sets):
            raise ValueError(f"build_many: {len(pair_sets)} pair sets but {len(paths)} paths")
        todo: list[_Pending] = []
        out: list[ContextCache | None] = []
        for pairs, path in zip(pair_sets, paths, strict=True):
            region = pairs.box_prev.copy()
            region[:, 2:] *= context_scale
            shape = (len(pairs), 6, resolution, resolution)
            needs = _frames_needed(pairs)
            sources = _sources_key(dataset, needs) if path is not None else ""
            data = _reuse(path, shape, sources) if path is not None else None
            if data is not None:
                out.append(cls(data, region))
                continue
            todo.append(_Pending(len(out), pairs.gap, region, shape, needs, path, sources))
            out.append(None)
        if todo:
            for pending in _build_files(dataset, todo, progress):
                out[pending.slot] = cls(pending.data, pending.region)
        return out  # type: ignore[return-value]


class _Stacked:
    """Arrays (memory maps) of one row shape read as their concatenation along axis 0."""

    def __init__(self, parts: list):
        self.parts = parts
        self._offsets = np.cumsum([0] + [len(p) for p in parts])
        self.shape = (int(self._offsets[-1]), *parts[0].shape[1:])
        self.dtype = parts[0].dtype

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, index: np.ndarray) -> np.ndarray:
        index = np.asarray(index)
        out = np.empty((len(index), *self.shape[1:]), dtype=self.dtype)
        which = np.searchsorted(self._offsets, index, side="right") - 1
        for k in np.unique(which):
            mask = which == k
            out[mask] = gather_rows(self.parts[k], index[mask] - self._offsets[k])
        return out


def gather_rows(data, index: np.ndarray) -> np.ndarray:
    """``data[index]`` read in ascending row order (a memory map reads sorted rows many
    times faster than shuffled ones), returned in the order of ``index``."""
    if isinstance(data, _Stacked):
        return data[index]
    order = np.argsort(index, kind="stable")
    out = np.empty((len(index), *data.shape[1:]), dtype=data.dtype)
    out[order] = data[index[order]]
    return out


@dataclass
class _Pending:
    """A context cache to cut (:meth:`ContextCache.build_many`)."""

    slot: int
    gap: int
    region: np.ndarray
    shape: tuple[int, ...]
    needs: dict[tuple[int, int], list[tuple[int, int]]]
    path: Path | None
    sources: str
    data: np.ndarray | None = None


def _build_files(dataset, todo: list[_Pending], progress: bool) -> list[_Pending]:
    """Cut every pending cache in one pass over the frames, each into a temporary ``.npy``
    moved to its path at the end; on any failure every temporary file is removed and the
    paths are left as they were."""
    tmps: list[Path] = []
    try:
        for p in todo:
            if p.path is None:
                p.data = np.zeros(p.shape, dtype=np.uint8)
                continue
            p.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = p.path.with_name(p.path.name + f".{os.getpid()}.tmp")
            tmps.append(tmp)
            p.data = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=p.shape)
        uses: dict[tuple[int, int], list[tuple[_Pending, int, int]]] = {}
        for p in todo:
            for frame, frame_uses in p.needs.items():
                uses.setdefault(frame, []).extend((p, i, side) for i, side in frame_uses)
        gaps = ",".join(str(g) for g in sorted({p.gap for p in todo}))
        _cut_all(dataset, dict(sorted(uses.items())), f"context crops gap {gaps}", progress)
        for p, tmp in zip([p for p in todo if p.path is not None], tmps, strict=True):
            p.data.flush()
            p.data = None
            stamp = _sources_path(p.path)
            stamp.unlink(missing_ok=True)  # a .npy without its stamp is never reused
            os.replace(tmp, p.path)
            save_json(stamp, {"sources": p.sources})
            p.data = np.load(p.path, mmap_mode="r")
    finally:
        for tmp in tmps:
            tmp.unlink(missing_ok=True)
    return todo


def _frames_needed(pairs: PairSet) -> dict[tuple[int, int], list[tuple[int, int]]]:
    """Frame (scene index, frame index) -> the (pair, side) uses of it, sorted by frame."""
    needs: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for i in range(len(pairs)):
        needs.setdefault((int(pairs.scene_index[i]), int(pairs.im_prev[i])), []).append((i, 0))
        needs.setdefault((int(pairs.scene_index[i]), int(pairs.im_cur[i])), []).append((i, 1))
    return dict(sorted(needs.items()))


def _sources_key(dataset, needs: dict[tuple[int, int], list]) -> str:
    """Hash of the path, size and mtime (ns) of every image a context cache is cut from."""
    stats = []
    for si, fi in needs:
        p = dataset.scenes[si].rgb_paths[fi]
        st = os.stat(p)
        stats.append((str(p), st.st_size, st.st_mtime_ns))
    return cache_key("context-sources", stats)


def _sources_path(path: Path) -> Path:
    return path.with_name(path.name + ".sources.json")


def _reuse(path: Path, shape: tuple[int, ...], sources: str) -> np.ndarray | None:
    """The memory map at ``path`` if it has ``shape`` and was cut from ``sources``."""
    if not path.exists():
        return None
    data = np.load(path, mmap_mode="r")
    stamp = _sources_path(path)
    built_from = json.loads(stamp.read_text()).get("sources") if stamp.is_file() else None
    if data.shape == shape and built_from == sources:
        return data
    why = f"shape {data.shape}, expected {shape}" if data.shape != shape else "images changed"
    log.warning("%s: %s since it was built: rebuilding", path, why)
    return None


def _cut_all(dataset, uses: dict, desc: str, progress: bool) -> None:
    """Decode each needed frame once and write the context crops of all its uses.

    Args:
        uses: frame (scene index, frame index) -> ``(pending cache, pair, side)`` uses.
    """
    for (si, fi), frame_uses in tqdm(
        uses.items(), desc=desc, disable=not progress, unit="frame", leave=False
    ):
        pyramid = [dataset.scenes[si].load_rgb(fi)]
        for p, i, side in frame_uses:
            crop = _cut_context(pyramid, p.region[i], p.shape[-1])  # (S, S, 3)
            p.data[i, 3 * side : 3 * side + 3] = crop.transpose(2, 0, 1)


def _cut_context(pyramid: list[np.ndarray], region: np.ndarray, S: int) -> np.ndarray:
    """Cut an S x S crop of region (cxcywh px) from a frame, anti-aliased.

    Strong downscales read from an image pyramid (built lazily into ``pyramid``) so that
    bilinear sampling does not alias.
    """
    cx, cy, w, h = (float(v) for v in region)
    sx, sy = S / w, S / h
    # Affine map image -> crop with cv2's convention of pixel centres at integers.
    A = np.diag([sx, sy])
    b = np.array([S / 2 - sx * cx + 0.5 * sx - 0.5, S / 2 - sy * cy + 0.5 * sy - 0.5])
    level = 0
    s = min(sx, sy)
    if s < 0.5:
        level = min(int(math.floor(math.log2(1.0 / s))), 4)
    while len(pyramid) <= level:
        pyramid.append(cv2.pyrDown(pyramid[-1]))
    f = 2.0**level
    # src_0 = (src_L + 0.5) f - 0.5
    M = np.concatenate([A * f, (b + A @ np.full(2, 0.5 * (f - 1)))[:, None]], axis=1)
    return cv2.warpAffine(
        pyramid[level],
        M,
        (S, S),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(0, 0, 0),
    )


def jitter_estimate(
    pairs: PairSet,
    index: np.ndarray,
    jitter: JitterConfig,
    generator: torch.Generator,
) -> dict[str, torch.Tensor]:
    """Jittered t-k estimates of some pairs (thesis eq. 4.9-4.13).

    Translation ``t + U(-a, a)`` per axis; the box centre follows the projection of the
    shifted translation (eq. 4.10-4.11); rotation ``R_j R`` with ``R_j`` a rotation about a
    random axis by ``U(0, b)``; box size ``s + U(-c, c)`` per side; finally an extra
    translation ``U(-extra, extra)`` applied to the pose only.

    Returns:
        dict with ``R_prev`` (B, 3, 3), ``t_prev`` (B, 3) mm and ``box_prev`` (B, 4) cxcywh px.
    """
    R = torch.from_numpy(pairs.R_prev[index])
    t = torch.from_numpy(pairs.t_prev[index])
    box = torch.from_numpy(pairs.box_prev[index]).clone()
    K = torch.from_numpy(pairs.K[index])
    if not jitter.active:
        return {"R_prev": R, "t_prev": t, "box_prev": box}
    B = R.shape[0]
    dt = (torch.rand(B, 3, generator=generator, dtype=torch.float64) * 2 - 1) * jitter.a_m * 1000.0
    t_bar = t + dt
    dc = G.encode_translation(t, t_bar, K)[:, :2]  # px shift of the projected centre
    box[:, :2] += dc
    R_j = G.random_rotation_small(B, math.radians(jitter.b_deg), generator=generator)
    R_bar = R_j @ R
    ds = (torch.rand(B, 2, generator=generator, dtype=torch.float64) * 2 - 1) * jitter.c_px
    box[:, 2:] = (box[:, 2:] + ds).clamp_min(2.0)
    extra = (torch.rand(B, 3, generator=generator, dtype=torch.float64) * 2 - 1) * jitter.extra_m
    t_bar = t_bar + extra * 1000.0
    return {"R_prev": R_bar, "t_prev": t_bar, "box_prev": box}


def crop_grid(
    context_region: torch.Tensor, crop: torch.Tensor, size: int, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """``grid_sample`` grid that cuts axis-aligned crops out of a context image.

    Args:
        context_region: (B, 4) or (4,) cxcywh px, the image region the context covers.
        crop: (B, 4) cxcywh px, the regions to cut.
        size: output side S.

    Returns:
        (B, S, S, 2) normalised coordinates (``align_corners=False``).
    """
    B = crop.shape[0]
    context_region = context_region.to(dtype).expand(B, 4)
    crop = crop.to(dtype)
    scale = crop[:, 2:] / context_region[:, 2:]  # (B, 2)
    shift = (crop[:, :2] - context_region[:, :2]) / (0.5 * context_region[:, 2:])
    # Output pixel centres in normalised coordinates (align_corners=False).
    lin = (torch.arange(size, dtype=dtype) * 2 + 1) / size - 1  # (S,)
    gx = shift[:, 0:1] + scale[:, 0:1] * lin  # (B, S)
    gy = shift[:, 1:2] + scale[:, 1:2] * lin  # (B, S)
    return torch.stack(
        [gx[:, None, :].expand(B, size, size), gy[:, :, None].expand(B, size, size)], dim=-1
    )  # (B, S, S, 2), axis-aligned so the affine grid is separable


def sample_crops(
    context: torch.Tensor, context_region: torch.Tensor, crop: torch.Tensor, size: int
) -> torch.Tensor:
    """Cut crops from context crops with one ``grid_sample`` call.

    Args:
        context: (B, C, Sc, Sc) float context crops.
        context_region: (B, 4) cxcywh px, image region the contexts cover.
        crop: (B, 4) cxcywh px, image region to cut.
        size: output side S.

    Returns:
        (B, C, S, S) crops; outside the context is zero.
    """
    grid = crop_grid(context_region, crop, size, context.dtype)
    return F.grid_sample(context, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def _color_jitter(
    img: torch.Tensor, jitter: JitterConfig, generator: torch.Generator
) -> torch.Tensor:
    """Brightness and saturation jitter, the same factors on both crops of a pair.

    Args:
        img: (B, 6, S, S) float in [0, 1].
    """
    B = img.shape[0]
    x = img.view(B, 2, 3, *img.shape[-2:])  # (B, 2, 3, S, S)
    if jitter.brightness:
        f = 1 + (torch.rand(B, 1, 1, 1, 1, generator=generator) * 2 - 1) * jitter.brightness
        x = x * f
    if jitter.saturation:
        f = 1 + (torch.rand(B, 1, 1, 1, 1, generator=generator) * 2 - 1) * jitter.saturation
        grey = x.mean(dim=2, keepdim=True)
        x = grey + (x - grey) * f
    return x.clamp(0, 1).reshape_as(img)


class PairSampler:
    """Batches of network inputs and targets from a pair set and its context cache.

    Args:
        pairs: the pairs.
        cache: their context crops.
        input_size: crop side S (64 or 128).
        enlarge: crop enlargement over the t-k box (0.5 in the thesis).
        jitter: jitter of the t-k estimate; ``fixed_seed`` makes it the same every epoch
            (validation sets), otherwise fresh randomness each epoch.
    """

    def __init__(
        self,
        pairs: PairSet,
        cache: ContextCache,
        input_size: int,
        enlarge: float = 0.5,
        jitter: JitterConfig | None = None,
        fixed_seed: int | None = None,
    ):
        if enlarge < 0:
            raise ValueError(f"data.enlarge must be >= 0, got {enlarge!r}")
        self.pairs = pairs
        self.cache = cache
        self.input_size = int(input_size)
        self.enlarge = float(enlarge)
        self.jitter = jitter or JitterConfig()
        self.fixed_seed = fixed_seed
        self._fixed: dict[str, torch.Tensor] | None = None
        if fixed_seed is not None:
            g = torch.Generator().manual_seed(fixed_seed)
            self._fixed = jitter_estimate(pairs, np.arange(len(pairs)), self.jitter, g)
        self._ctx_region = torch.from_numpy(cache.region)

    def __len__(self) -> int:
        return len(self.pairs)

    def batch(self, index: np.ndarray, generator: torch.Generator | None = None) -> dict:
        """Inputs and targets of pairs ``index`` (see the module's batch contract)."""
        index = np.asarray(index)
        p = self.pairs
        if self._fixed is not None:
            est = {k: v[index] for k, v in self._fixed.items()}
        else:
            est = jitter_estimate(p, index, self.jitter, generator or torch.Generator())
        crop = G.crop_box_from_box(est["box_prev"], self.enlarge)
        # (B, 6, Sc, Sc) uint8 gathered and converted in one numpy pass.
        ctx = torch.from_numpy(gather_rows(self.cache.data, index).astype(np.float32))
        image = sample_crops(ctx, self._ctx_region[index], crop, self.input_size)
        image.mul_(1.0 / 255.0)
        if self.jitter.color:
            image = _color_jitter(image, self.jitter, generator or torch.Generator())
        R_cur = torch.from_numpy(p.R_cur[index])
        t_cur = torch.from_numpy(p.t_cur[index])
        box_cur = torch.from_numpy(p.box_cur[index])
        K = torch.from_numpy(p.K[index])
        centre, size = G.encode_box(est["box_prev"], box_cur, crop)
        v = G.encode_translation(est["t_prev"], t_cur, K)
        trans = torch.stack([v[:, 0] / crop[:, 2], v[:, 1] / crop[:, 3], v[:, 2]], dim=-1)
        R_delta = G.relative_rotation(est["R_prev"], R_cur)
        f32 = torch.float32
        return {
            "image": image.to(f32),
            "box_prev": est["box_prev"].to(f32),
            "box_cur": box_cur.to(f32),
            "R_prev": est["R_prev"].to(f32),
            "t_prev": est["t_prev"].to(f32),
            "R_cur": R_cur.to(f32),
            "t_cur": t_cur.to(f32),
            "K": K.to(f32),
            "crop": crop.to(f32),
            "corners": torch.from_numpy(p.corners[index]),
            "diameter": torch.from_numpy(p.diameter[index]).to(f32),
            "symmetric": torch.from_numpy(p.symmetric[index]),
            "obj_id": torch.from_numpy(p.obj_id[index]),
            "targets": {
                "centre": centre.to(f32),
                "size": size.to(f32),
                "trans": trans.to(f32),
                "R_delta": R_delta.to(f32),
            },
        }


class PairBatches(torch.utils.data.IterableDataset):
    """An epoch of batches: shuffled (training) or in order (validation).

    Use with ``DataLoader(PairBatches(...), batch_size=None)``.

    Args:
        sampler: the pairs' sampler.
        batch_size: pairs per batch (the last batch of an epoch may be smaller).
        shuffle: a fresh order every epoch (seeded by ``seed`` and the epoch).
        seed: seed of the order and of the sampler's jitter.
        max_batches: at most this many batches an epoch.
        keep_bytes: keep the batches in memory after the first epoch and yield them again
            when every epoch's batches are the same (in order, and the sampler's jitter
            fixed: the validation sets) and they fit in this many bytes; 0: never. A kept
            batch is yielded as it is: its consumer must not change it in place.
    """

    def __init__(
        self,
        sampler: PairSampler,
        batch_size: int,
        shuffle: bool,
        seed: int = 0,
        max_batches: int | None = None,
        keep_bytes: int = 0,
    ):
        if batch_size < 1:
            raise ValueError(f"batch size must be >= 1, got {batch_size=}")
        self.sampler = sampler
        self.batch_size = batch_size
        self.shuffle = shuffle
        self.seed = seed
        self.max_batches = max_batches
        self.epoch = 0
        # The same batches every epoch: in order, the estimates' jitter fixed and no colour
        # jitter (drawn from the epoch's generator).
        fixed = sampler.fixed_seed is not None and not sampler.jitter.color
        self.keep = keep_bytes > 0 and not shuffle and fixed
        self.keep_bytes = keep_bytes
        self._kept: list[dict] | None = None

    def __len__(self) -> int:
        n = math.ceil(len(self.sampler) / self.batch_size)
        return min(n, self.max_batches) if self.max_batches else n

    def __iter__(self):
        if self._kept is not None:
            self.epoch += 1
            yield from self._kept
            return
        n = len(self.sampler)
        g = torch.Generator().manual_seed(self.seed * 100003 + self.epoch)
        self.epoch += 1
        order = torch.randperm(n, generator=g).numpy() if self.shuffle else np.arange(n)
        kept, size = ([], 0) if self.keep else (None, 0)
        for b in range(len(self)):
            idx = order[b * self.batch_size : (b + 1) * self.batch_size]
            batch = self.sampler.batch(idx, g)
            if kept is not None:
                size += _nbytes(batch)
                kept = kept if size <= self.keep_bytes else None
                if kept is not None:
                    kept.append(batch)
            yield batch
        self._kept = kept if kept is not None and len(kept) == len(self) else None


def _nbytes(batch: dict) -> int:
    """Bytes of a batch's tensors (nested dicts included)."""
    return sum(_nbytes(v) if isinstance(v, dict) else v.nbytes for v in batch.values())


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
