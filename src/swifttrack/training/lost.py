"""The lost-object detector's training set and training, after SwiftTrack's.

The training pairs show one way of losing the object: it leaves a crop cut at its own
t-k box (2.6 % of the default preset's pairs). On the test videos most lost frames are
the other way: the tracker's reference box has drifted off the object, so neither crop
shows it, a pair training never drew (issue 26; docs/RESULTS.md). So the detector
(:class:`~swifttrack.models.lost.LostDetector`) trains on a *lost set*: training pairs as
they are, and as many again whose t-k box is moved off the object
(:func:`displaced_pairs`), labelled "less than :data:`~swifttrack.data.pairs.LOST_INSIDE`
of the t box inside the crop".
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from swifttrack import geometry as G
from swifttrack.data.pairs import LOST_INSIDE, PairSampler, PairSet
from swifttrack.models.lost import LostDetector

log = logging.getLogger(__name__)

#: The displacement of :func:`displaced_pairs`, in units of the box's larger side.
DISPLACEMENT = (0.5, 2.0)


def subset(pairs: PairSet, index: np.ndarray) -> PairSet:
    """The pairs ``index`` of ``pairs``, in that order."""
    arrays = {
        f.name: getattr(pairs, f.name)[index]
        for f in dataclasses.fields(PairSet)
        if f.name not in ("gap", "keys")
    }
    keys = [pairs.keys[i] for i in index] if pairs.keys else []
    return PairSet(gap=pairs.gap, keys=keys, **arrays)


def pair_inside(pairs: PairSet, enlarge: float) -> np.ndarray:
    """(N,) the share of each pair's t box inside the crop cut at its t-k box enlarged by
    ``enlarge`` (the label: below :data:`LOST_INSIDE`, lost)."""
    box_prev = torch.from_numpy(pairs.box_prev)
    return G.inside_fraction(
        torch.from_numpy(pairs.box_cur), G.crop_box_from_box(box_prev, enlarge)
    ).numpy()


def lost_set(pairs: PairSet, n: int, seed: int, enlarge: float = 0.5) -> tuple[PairSet, PairSet]:
    """The two halves of a lost set of ``n`` pairs drawn from ``pairs``: ``n // 2`` as they
    are, half of them (as far as there are) pairs whose object left the crop, and
    ``n - n // 2`` displaced (:func:`displaced_pairs`). The natural lost pairs are few
    (2.6 % of the default preset's), and they are the other way of losing the object: it
    is in the t-k crop and not in the t crop."""
    rng = np.random.default_rng(seed)
    inside = pair_inside(pairs, enlarge)
    gone, kept = np.flatnonzero(inside < LOST_INSIDE), np.flatnonzero(inside >= LOST_INSIDE)
    m = n // 2
    n_gone = min(m // 2, len(gone)) if len(kept) else m
    pick = [rng.choice(gone, size=n_gone, replace=False)] if n_gone else []
    if m - n_gone:
        pool = kept if len(kept) else np.arange(len(pairs))
        pick.append(rng.choice(pool, size=m - n_gone, replace=m - n_gone > len(pool)))
    natural = subset(pairs, np.sort(np.concatenate(pick)) if pick else np.zeros(0, np.int64))
    return natural, displaced_pairs(pairs, n - m, seed + 1)


def displaced_pairs(pairs: PairSet, n: int, seed: int) -> PairSet:
    """``n`` pairs drawn from ``pairs`` whose t-k box is moved off the object.

    Each box centre moves by ``r * max(w, h)`` px, ``r ~ U(DISPLACEMENT)``, in a uniform
    direction; poses and the t box stay the truth (only the crop, cut at the moved box,
    and its label are used).

    Args:
        pairs: the pairs to draw from (N >= 1).
        n: how many to draw (with replacement when ``n > N``).
        seed: the draw's seed.

    Returns:
        a :class:`PairSet` of ``n`` pairs.
    """
    if len(pairs) == 0:
        raise ValueError("displaced_pairs needs at least one pair to draw from")
    rng = np.random.default_rng(seed)
    moved = subset(pairs, rng.choice(len(pairs), size=n, replace=n > len(pairs)))
    box = moved.box_prev.copy()
    r = rng.uniform(*DISPLACEMENT, size=n) * box[:, 2:].max(axis=1)
    angle = rng.uniform(0, 2 * np.pi, size=n)
    box[:, 0] += r * np.cos(angle)
    box[:, 1] += r * np.sin(angle)
    return dataclasses.replace(moved, box_prev=box)


def train_lost_detector(
    sampler: PairSampler,
    input_size: int,
    steps: int,
    batch_size: int = 128,
    lr: float = 1e-3,
    seed: int = 0,
    progress: bool = True,
) -> tuple[LostDetector, dict[str, float]]:
    """Train a :class:`~swifttrack.models.lost.LostDetector` on the lost set.

    Adam on the binary cross-entropy of "less than :data:`LOST_INSIDE` of the t box inside
    the crop"; each batch is ``batch_size`` pairs drawn at random, each mirrored with
    probability 1/2 (the detector is evaluated as the mean over both).

    Args:
        sampler: the lost set (a :class:`PairSampler` without jitter).
        input_size: crop side S.
        steps: optimizer steps.
        progress: show a progress bar (runs of 100 steps or more).

    Returns:
        ``(detector in eval mode, metrics)``: ``lost/train_pairs``, ``lost/train_positives``
        (% of the set that is lost), ``lost/train_bce`` (the mean over the last tenth of the
        steps).
    """
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    det = LostDetector(input_size)
    opt = torch.optim.Adam(det.parameters(), lr=lr)
    lost_share = float(np.mean(pair_inside(sampler.pairs, sampler.enlarge) < LOST_INSIDE))
    tail: list[float] = []
    det.train()
    quiet = not progress or steps < 100
    for step in tqdm(range(int(steps)), desc="lost detector", leave=False, disable=quiet):
        idx = torch.randint(len(sampler), (batch_size,), generator=g).numpy()
        b = sampler.batch(idx)
        x = b["image"]
        flip = torch.rand(len(x), generator=g) < 0.5
        x = torch.where(flip[:, None, None, None], x.flip(-1), x)
        loss = F.binary_cross_entropy_with_logits(det(x)[:, 0], (b["inside"] < LOST_INSIDE).float())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step >= steps - max(1, steps // 10):
            tail.append(float(loss.detach()))
    det.eval()
    res = {
        "lost/train_pairs": float(len(sampler)),
        "lost/train_positives": 100.0 * lost_share,
        "lost/train_bce": float(np.mean(tail)) if tail else math.nan,
    }
    log.debug(  # its figures are the run's lost/train_* metrics
        "lost detector: %d steps on %d pairs (%.1f %% lost), BCE %.3f at the end",
        steps, len(sampler), res["lost/train_positives"], res["lost/train_bce"],
    )  # fmt: skip
    return det, res
