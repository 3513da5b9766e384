"""The ``lost`` head fitted after training, on the trained network's frozen features.

The training pairs teach it one way of losing the object: the object leaves a crop that
was cut at its own t-k box (2.6 % of the default preset's pairs). On the test videos
most lost frames are the other way: the tracker's reference box has drifted off the
object, so neither crop shows it, a pair training never drew (issue 26; docs/RESULTS.md).
So after training, the head is fitted again on a *lost set*: training pairs as they are,
and as many again whose t-k box is moved off the object (:func:`displaced_pairs`), each
seen as a pair and as its mirror image (the evaluation averages the two). The fit is a
logistic regression of the label "less than :data:`~swifttrack.data.pairs.LOST_INSIDE`
of the t box inside the crop" on the fc features, which the motion heads read unchanged.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import torch
import torch.nn.functional as F

from swifttrack.data.pairs import LOST_INSIDE, PairSampler, PairSet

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


def lost_set(pairs: PairSet, n: int, seed: int) -> tuple[PairSet, PairSet]:
    """The two halves of a lost set of ``n`` pairs drawn from ``pairs``: ``n // 2`` as they
    are, and ``n - n // 2`` displaced (:func:`displaced_pairs`)."""
    rng = np.random.default_rng(seed)
    natural = subset(pairs, rng.choice(len(pairs), size=n // 2, replace=n // 2 > len(pairs)))
    return natural, displaced_pairs(pairs, n - n // 2, seed + 1)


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


@torch.no_grad()
def _features(model: torch.nn.Module, sampler: PairSampler, batch_size: int):
    """(N', fc_dim) fc features of every pair of ``sampler`` and of its mirror image, and
    (N',) labels, N' = 2N."""
    feats, labels = [], []
    for start in range(0, len(sampler), batch_size):
        b = sampler.batch(np.arange(start, min(len(sampler), start + batch_size)))
        x = b["image"]
        for img in (x, x.flip(-1)):
            f = model.backbone(img - model.input_mean)
            feats.append(model.fc(f))
            labels.append(b["inside"] < LOST_INSIDE)
    return torch.cat(feats), torch.cat(labels).float()


def fit_lost_head(
    model: torch.nn.Module,
    sampler: PairSampler,
    steps: int = 300,
    lr: float = 0.01,
    batch_size: int = 256,
) -> dict[str, float]:
    """Fit ``model.heads["lost"]`` on the frozen features of ``sampler``'s pairs.

    Full-batch Adam on the binary cross-entropy, from the head's current weights; the
    rest of the network is untouched.

    Args:
        model: a :class:`~swifttrack.models.SwiftTrack` (eval mode is set and restored).
        sampler: the lost set (``PairSampler`` without jitter).
        steps: Adam steps.
        lr: Adam's learning rate.

    Returns:
        ``lost/fit_pairs`` (samples fitted, mirrors included), ``lost/fit_positives``
        (their lost share, %), ``lost/fit_bce_before`` and ``lost/fit_bce`` (the loss
        before and after).
    """
    was = model.training
    model.eval()
    try:
        h, y = _features(model, sampler, batch_size)
    finally:
        model.train(was)
    head = model.heads["lost"]
    w = head.weight.detach().clone().requires_grad_(True)
    b = head.bias.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([w, b], lr=lr)

    def bce() -> torch.Tensor:
        return F.binary_cross_entropy_with_logits((h @ w.T + b)[:, 0], y)

    with torch.no_grad():
        before = float(bce())
    for _ in range(int(steps)):
        opt.zero_grad(set_to_none=True)
        loss = bce()
        loss.backward()
        opt.step()
    with torch.no_grad():
        head.weight.copy_(w)
        head.bias.copy_(b)
        after = float(bce())
    res = {
        "lost/fit_pairs": float(len(y)),
        "lost/fit_positives": 100.0 * float(y.mean()),
        "lost/fit_bce_before": before,
        "lost/fit_bce": after,
    }
    log.info(
        "lost head fitted on %d samples (%.1f %% lost): BCE %.4f -> %.4f",
        len(y), res["lost/fit_positives"], before, res["lost/fit_bce"],
    )  # fmt: skip
    return res
