"""A training run's inputs: the dataset's pairs, their context caches and the loaders.

:func:`build_data` opens the dataset, selects the pairs of each split and gap (cached
manifests) and builds or reuses the context caches, keyed by the dataset's fingerprint
(:func:`dataset_fingerprint`), so a regenerated or edited dataset never reuses them. The
parsed splits and the selected pair sets are cached in the same folder (:func:`_parsed`),
keyed also by the source of the code that parses and selects them, so a run start reads
1,200 scenes' annotations once per dataset, not once per run.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import pickle
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig

from swifttrack.data._digest import file_digests
from swifttrack.data.bop import BopDataset, BopFormatError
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
from swifttrack.data.root import dataset_root

log = logging.getLogger(__name__)

#: Memory each validation set's batches may keep between validations (PairBatches).
VAL_KEEP_BYTES = 256 * 2**20
#: The jitter of the DSF and D-10F estimates: the thesis's bounds (the sets are defined
#: with them), whatever the training augmentation; fixed seeds per set.
VAL_JITTER = JitterConfig(0.003, 2.0, 5.0, 0.001)


@dataclass
class TrainData:
    """Everything the loop and the final evaluation read."""

    root: Path
    train: PairSampler
    val: dict[str, PairSampler]
    models: dict
    lost: PairSampler | None = None  # the lost detector's training set (trainer.lost_pairs)
    fingerprint: str = ""  # the dataset's content fingerprint (dataset_fingerprint)


#: The content-digest memo of every dataset's files, in ``paths.cache_dir``.
DIGEST_MEMO = "digests.json"

_DATASET_FILES = ("camera.json", "models/*", "*/*/scene_*.json", "*/*/rgb/*")
"""Globs of every file a dataset's caches are built from (annotations, models, images)."""


def dataset_fingerprint(root: Path, memo: Path | None = None) -> str:
    """Short hash of a dataset's identity: its path and the content digest of every file
    the caches are built from (:data:`_DATASET_FILES`: annotations, models and images), so
    caches of a regenerated, edited or re-imaged dataset are never reused. A file is read
    only when its ``stat`` identity is not in ``memo`` (:func:`~swifttrack.data._digest.
    file_digests`)."""
    root = Path(root).resolve()
    files = [f for pattern in _DATASET_FILES for f in sorted(root.glob(pattern))]
    digests = file_digests(files, memo)
    return cache_key([str(root), *((str(f.relative_to(root)), d) for f, d in zip(files, digests))])


#: What a dataset's cache folder was built from (read by ``python -m swifttrack.data.caches``).
CACHE_SOURCE = "source.json"


def _write_source(cache_dir: Path, root: Path, fingerprint: str) -> None:
    """Record in ``cache_dir`` the dataset root and fingerprint its caches are cut from."""
    path = cache_dir / CACHE_SOURCE
    if not path.is_file():
        cache_dir.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        tmp.write_text(json.dumps({"root": str(Path(root).resolve()), "fingerprint": fingerprint}))
        os.replace(tmp, path)


def train_gaps(value) -> list[int]:
    """The training gaps of ``data.train_gap``: an int k, or a list of them (a gap listed n
    times is drawn n times as often)."""
    return [int(value)] if isinstance(value, int) else [int(g) for g in value]


@functools.cache
def _code_key() -> str:
    """Short hash of the source of the BOP reader and the pair selection: a parsed split or
    pair set cached by another version of them is not reused."""
    import swifttrack.data.bop as bop
    import swifttrack.data.identity as identity
    import swifttrack.data.pairs._select as select

    files = sorted(Path(bop.__file__).parent.glob("*.py")) + [
        Path(identity.__file__),
        Path(select.__file__),
    ]
    h = hashlib.blake2b(digest_size=6)
    for f in files:
        h.update(f.read_bytes())
    return h.hexdigest()


def _parsed(path: Path, make: Callable[[], object]) -> object:
    """``make()``, pickled at ``path`` (atomically) and read back from there the next time.

    ``path`` lies in a cache folder named by the dataset's content fingerprint and carries
    :func:`_code_key`, so the pickle is of these bytes parsed by this code; an unreadable
    one is rebuilt.
    """
    if path.is_file():
        try:
            with open(path, "rb") as f:
                return pickle.load(f)
        except Exception as err:  # noqa: BLE001 - any damage: parse again
            log.warning("%s: unreadable (%s): parsing the dataset again", path, err)
    value = make()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        pickle.dump(value, f, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)
    return value


def parsed_split(
    cfg: DictConfig, root: Path, fingerprint: str, split: str, load_points: bool = True
) -> BopDataset:
    """``BopDataset.open(root, split, load_points=...)``, from the dataset's parsed-annotation
    cache (``paths.cache_dir/<root name>_<fingerprint>/parsed/``, :func:`_parsed`): what
    the training splits and the video evaluation's test split are read from after the first
    time (a 1000-frame test split: 1.7 s to parse)."""
    cache_dir = Path(cfg.paths.cache_dir) / f"{Path(root).name}_{fingerprint}"
    tag = "" if load_points else "_nopoints"
    return _parsed(
        cache_dir / "parsed" / f"{split}{tag}_{_code_key()}.pkl",
        lambda: BopDataset.open(root, split, load_points=load_points),
    )


class _Selection:
    """The pairs of a dataset's splits and gaps, and their context caches, built or reused
    under ``<paths.cache_dir>/<root name>_<fingerprint>/`` (each split's annotations read
    and validated once)."""

    def __init__(self, cfg: DictConfig, root: Path, progress: bool) -> None:
        self.cfg, self.d, self.root, self.progress = cfg, cfg.data, root, progress
        self.resolution = int(
            round(int(cfg.input_size) * self.d.context_scale / (1 + self.d.enlarge))
        )
        self.fingerprint = dataset_fingerprint(root, Path(cfg.paths.cache_dir) / DIGEST_MEMO)
        self.cache_dir = Path(cfg.paths.cache_dir) / f"{root.name}_{self.fingerprint}"
        _write_source(self.cache_dir, root, self.fingerprint)
        self.opened: dict[str, BopDataset] = {}

    def split(self, split: str) -> BopDataset:
        """The parsed split (read once)."""
        if split not in self.opened:
            self.opened[split] = parsed_split(self.cfg, self.root, self.fingerprint, split)
        return self.opened[split]

    def select(self, split: str, gap: int, max_pairs: int | None, seed: int):
        """(pairs, their context cache path) of one split and gap."""
        d, dataset = self.d, self.split(split)
        sel = dict(split=split, gap=gap, min_visib=d.min_visib, min_box_px=d.min_box_px,
                   box=d.box, max_pairs=max_pairs, seed=seed)  # fmt: skip
        key = cache_key(sel)
        pairs = _parsed(
            self.cache_dir / "parsed" / f"{split}_gap{gap}_{key}_{_code_key()}.pkl",
            lambda: build_pairs(
                dataset, gap, min_visib=d.min_visib, min_box_px=d.min_box_px, box=d.box,
                max_pairs_per_scene=max_pairs, seed=seed,
                manifest=self.cache_dir / "manifests" / f"{split}_gap{gap}_{key}.json",
            ),
        )  # fmt: skip
        log.debug("%s gap %d: %d pairs", split, gap, len(pairs))
        name = f"context_{split}_gap{gap}_{key}_{self.resolution}_{d.context_scale}.npy"
        return pairs, self.cache_dir / name

    def caches(self, split: str, pair_sets: list, paths: list[Path]) -> list:
        """The context caches of ``pair_sets`` of ``split`` (each frame decoded once)."""
        return ContextCache.build_many(
            self.split(split), pair_sets, context_scale=self.d.context_scale,
            resolution=self.resolution, paths=paths, progress=self.progress,
        )  # fmt: skip

    def by_gap(self, split: str, gaps: list[int], max_pairs: int | None, seed: int) -> dict:
        """``{gap: (pairs, context cache)}`` of a split."""
        selected = [self.select(split, g, max_pairs, seed) for g in gaps]
        counts = ", ".join(f"{g}: {len(p)}" for g, (p, _) in zip(gaps, selected, strict=True))
        log.info("%s pairs by gap (%s): %s", split, self.root.name, counts)
        caches = self.caches(split, [p for p, _ in selected], [path for _, path in selected])
        return {g: (pairs, c) for g, (pairs, _), c in zip(gaps, selected, caches, strict=True)}

    def lost(self, train: PairSampler, n_lost: int) -> PairSampler:
        """The lost detector's training set: ``n_lost`` pairs, half as drawn, half displaced."""
        from swifttrack.training.lost import DISPLACEMENT, lost_set

        d = self.d
        halves = lost_set(train.pairs, n_lost, seed=0, enlarge=d.enlarge)
        key = cache_key({"train_gap": list(train_gaps(d.train_gap)), "n": n_lost,
                         "displacement": list(DISPLACEMENT), "enlarge": d.enlarge,
                         "lost": 2})  # fmt: skip
        paths = [
            self.cache_dir / f"context_lost{h}_{key}_{self.resolution}_{d.context_scale}.npy"
            for h in ("natural", "displaced")
        ]
        caches = self.caches(d.train_split, list(halves), paths)
        S = int(self.cfg.input_size)
        return PairSampler(PairSet.concat(list(halves)), ContextCache.concat(caches), S, d.enlarge)


def build_data(cfg: DictConfig, progress: bool = True, root: Path | None = None) -> TrainData:
    """Open the dataset, select pairs (manifests), build or reuse the context caches.

    ``root`` is the dataset folder when the caller already has it (else
    :func:`swifttrack.data.root.dataset_root`).
    """
    d = cfg.data
    root = dataset_root(cfg, progress) if root is None else Path(root)
    S = int(cfg.input_size)
    sel = _Selection(cfg, root, progress)
    jitter = JitterConfig.from_config(cfg.augmentation)
    per_gap = sel.by_gap(
        d.train_split, sorted(set(train_gaps(d.train_gap))), d.max_pairs_per_scene, 0
    )
    mix = [per_gap[g] for g in train_gaps(d.train_gap)]  # a gap listed twice: twice as often
    if len(mix) > 1:
        mix = [(PairSet.concat([p for p, _ in mix]), ContextCache.concat([c for _, c in mix]))]
    train = PairSampler(*mix[0], S, d.enlarge, jitter)
    val_gaps = sorted({gap for gap, _ in VALIDATION_SETS.values()})
    by_gap = sel.by_gap(d.val_split, val_gaps, d.val_max_pairs_per_scene, 1)
    val: dict[str, PairSampler] = {}
    for i, (name, (gap, jit)) in enumerate(VALIDATION_SETS.items()):
        vp, vc = by_gap[gap]
        seed = int(cfg.evaluation.val_seed) + i
        val[name] = PairSampler(vp, vc, S, d.enlarge, VAL_JITTER if jit else None, fixed_seed=seed)
    models = sel.split(d.train_split).models
    _check_model_points(root, models, {int(o) for vp, _ in by_gap.values() for o in vp.obj_id})
    n_lost = int(cfg.trainer.get("lost_pairs") or 0)
    lost = sel.lost(train, n_lost) if n_lost else None
    return TrainData(
        root=root, train=train, val=val, models=models, lost=lost, fingerprint=sel.fingerprint
    )


def _check_model_points(root: Path, models: dict, used: set[int]) -> None:
    """Fail, naming the file, where an object of the validation sets (``used``) has no model
    points (its ADD / ADD-S need them); say in the log where an unused object has none.

    Raises:
        BopFormatError: a PLY of a validation object is missing or empty.
    """
    none = sorted(o for o, m in models.items() if m.points_mm is None or not len(m.points_mm))
    if missing := [o for o in none if o in used]:
        ply = Path(root) / "models" / f"obj_{missing[0]:06d}.ply"
        raise BopFormatError(
            f"{ply}: missing or empty; the validation sets track object(s) {missing}, whose "
            "ADD / ADD-S need the model's points (models_info.json lists it)."
        )
    if none:
        log.info(
            "Model PLY(s) of object(s) %s missing: none of them is in the validation sets, "
            "so every metric is computed.", none,
        )  # fmt: skip


def loaders(cfg: DictConfig, data: TrainData) -> dict:
    """``{"train": DataLoader, "val": [DataLoader per validation set]}`` of batches of
    ``trainer.batch_size`` / ``trainer.val_batch_size``."""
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
