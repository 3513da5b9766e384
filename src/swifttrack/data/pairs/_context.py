"""Context caches: every pair's two context crops, cut once from the decoded frames and
kept as a uint8 memory map that is reused while its source images are unchanged."""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm.auto import tqdm

from swifttrack.data._digest import file_digests
from swifttrack.data.bop import save_json
from swifttrack.data.pairs._select import PairSet, cache_key

log = logging.getLogger(__name__)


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
            sources = (
                _sources_key(dataset, needs, Path(path).parent / ".digests.json")
                if path is not None
                else ""
            )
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


def _sources_key(dataset, needs: dict[tuple[int, int], list], memo: Path) -> str:
    """Hash of the path and content digest of every image a context cache is cut from
    (digests memoised in ``memo``: :func:`~swifttrack.data._digest.file_digests`)."""
    paths = [dataset.scenes[si].rgb_paths[fi] for si, fi in needs]
    return cache_key("context-sources", list(zip(map(str, paths), file_digests(paths, memo))))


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
