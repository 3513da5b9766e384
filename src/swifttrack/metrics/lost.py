"""How well the tracker knows it has lost the object: precision and recall of the
``lost`` head's call against the frames (or pairs) whose object has left the crop."""

from __future__ import annotations

import math

import numpy as np


def lost_detection(p_lost: np.ndarray, is_lost: np.ndarray, threshold: float) -> dict[str, float]:
    """Precision, recall and average precision of calling "lost" where ``p_lost > threshold``.

    Args:
        p_lost: (N,) the network's probability that the object has left the crop.
        is_lost: (N,) bool, the truth (less than ``LOST_INSIDE`` of the box in the crop).
        threshold: the call's probability threshold.

    Returns:
        ``lost_precision``, ``lost_recall`` (NaN where undefined: nothing called, or nothing
        lost), ``lost_ap`` (average precision over all thresholds; NaN without a lost
        sample), ``lost_recall_at_p80`` (the highest recall at precision >= 0.8 over all
        thresholds; 0 if none reaches it), ``lost_positives`` (how many are lost) and
        ``lost_share`` (their share, %).
    """
    p = np.asarray(p_lost, dtype=np.float64).ravel()
    y = np.asarray(is_lost, dtype=bool).ravel()
    if p.shape != y.shape:
        raise ValueError(f"p_lost and is_lost differ in length: {p.shape} and {y.shape}")
    called = p > threshold
    tp = float(np.sum(called & y))
    pos, n_called = float(np.sum(y)), float(np.sum(called))
    res = {
        "lost_precision": tp / n_called if n_called else math.nan,
        "lost_recall": tp / pos if pos else math.nan,
        "lost_positives": pos,
        "lost_share": 100.0 * pos / len(y) if len(y) else math.nan,
    }
    if not pos:
        return {**res, "lost_ap": math.nan, "lost_recall_at_p80": math.nan}
    order = np.argsort(-p, kind="stable")
    hits = np.cumsum(y[order])
    last = np.r_[p[order][1:] != p[order][:-1], True]  # one point per distinct threshold
    precision = hits[last] / (np.flatnonzero(last) + 1)
    recall = hits[last] / pos
    ap = float(np.sum(np.diff(np.r_[0.0, recall]) * precision))
    ok = precision >= 0.8
    at_p80 = float(recall[ok].max()) if ok.any() else 0.0
    return {**res, "lost_ap": ap, "lost_recall_at_p80": at_p80}
