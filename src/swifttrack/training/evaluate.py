"""Evaluation on pair sets: IoU (%), ADD and ADD-S (mm) of SwiftTrack and of the identity
tracker (predict no motion: return the t-1 box and pose).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping

import numpy as np
import torch

from swifttrack import geometry as G
from swifttrack.data.pairs import LOST_INSIDE
from swifttrack.losses import decode_prediction
from swifttrack.metrics import (
    ADD_PARTS,
    accuracy_within,
    add,
    add_parts,
    adi,
    auc,
    iou,
    lost_detection,
)

#: The probability above which the pair evaluation calls an object lost (the tracker's
#: own threshold is ``evaluation.tracker.lost_threshold``).
LOST_THRESHOLD = 0.5


def pose_box_errors(
    box_est: torch.Tensor,
    R_est: torch.Tensor,
    t_est: torch.Tensor,
    batch: Mapping[str, torch.Tensor],
    points: torch.Tensor | None = None,
    parts: bool = False,
) -> dict[str, torch.Tensor]:
    """Per-sample errors of an estimate against the ground truth at t.

    Args:
        box_est: (B, 4) cxcywh px; R_est (B, 3, 3); t_est (B, 3) mm.
        batch: the pair batch (``box_cur``, ``R_cur``, ``t_cur``, ``corners``).
        points: optional (B, P, 3) model points, mm.
        parts: also the error parts (the final evaluation; a validation does not read them).

    Returns:
        ``iou`` (B,) in [0, 1], ``add`` and ``adds`` (B,) mm over the 8 box corners
        (thesis eq. 4.4, 4.5); with ``parts``, ``add_rot`` / ``add_xy`` / ``add_z`` (B,) mm,
        the ADD of the rotation, the x/y and the depth each alone
        (:func:`~swifttrack.metrics.add_parts`); with points, ``add_pts`` / ``adds_pts``.
    """
    R_gt, t_gt = batch["R_cur"].to(R_est.dtype), batch["t_cur"].to(t_est.dtype)
    corners = batch["corners"].to(R_est.dtype)
    out = {
        "iou": iou(G.cxcywh_to_xyxy(box_est), G.cxcywh_to_xyxy(batch["box_cur"].to(box_est.dtype))),
        "add": add(R_est, t_est, R_gt, t_gt, corners),
        "adds": adi(R_est, t_est, R_gt, t_gt, corners),
    }
    if parts:
        out.update({f"add_{k}": v for k, v in add_parts(R_est, t_est, R_gt, t_gt, corners).items()})
    if points is not None:
        out["add_pts"] = add(R_est, t_est, R_gt, t_gt, points)
        out["adds_pts"] = adi(R_est, t_est, R_gt, t_gt, points)
    return out


def summarize(errors: Mapping[str, np.ndarray], diameter: np.ndarray, prefix: str = "") -> dict:
    """Set-level metrics: mean IoU in %, mean ADD / ADD-S in mm, accuracy and AUC.

    ``<prefix>iou``, ``<prefix>add``, ``<prefix>adds``, ``<prefix>add_acc`` (ADD < 10% of
    the diameter, %), ``<prefix>adds_auc`` (area under the ADD-S accuracy curve up to
    10 cm, %), the error parts ``<prefix>add_{rot,xy,z}`` (mean mm) and the point-based
    ``add_pts`` / ``adds_pts`` when present.
    """
    res = {
        f"{prefix}iou": 100.0 * float(np.mean(errors["iou"])),
        f"{prefix}add": float(np.mean(errors["add"])),
        f"{prefix}adds": float(np.mean(errors["adds"])),
        f"{prefix}add_acc": 100.0 * float(accuracy_within(errors["add"], diameter, 0.1)),
        f"{prefix}adds_auc": 100.0 * float(auc(errors["adds"], 100.0)),
    }
    for k in (*(f"add_{p}" for p in ADD_PARTS), "add_pts", "adds_pts"):
        if k in errors:
            res[f"{prefix}{k}"] = float(np.mean(errors[k]))
    return res


@torch.no_grad()
def decoded_batches(
    predict: Callable[[torch.Tensor], dict[str, torch.Tensor]],
    sampler,
    batch_size: int = 256,
    device: torch.device | str = "cpu",
) -> Iterator[tuple[dict, dict[str, torch.Tensor]]]:
    """A validation set in order, batch by batch, with the network's decoded estimates.

    Args:
        predict: the network (``image (B, 6, S, S) -> outputs``).
        sampler: a :class:`swifttrack.data.pairs.PairSampler`.

    Yields:
        ``(batch, decoded)``: the sampler's batch and :func:`decode_prediction` of the
        outputs (``box_cxcywh`` (B, 4) px, ``R`` (B, 3, 3), ``t`` (B, 3) mm), on the CPU,
        with ``p_lost`` (B,), the probability that the object left the crop, where the
        network has a ``lost`` head.
    """
    n = len(sampler)
    for start in range(0, n, batch_size):
        b = sampler.batch(np.arange(start, min(n, start + batch_size)))
        out = predict(b["image"].to(device))
        out = {k: v.float().cpu() for k, v in out.items()}
        dec = decode_prediction(out, b["box_prev"], b["R_prev"], b["t_prev"], b["K"], b["crop"])
        if "lost" in out:
            dec["p_lost"] = torch.sigmoid(out["lost"][:, 0])
        yield b, dec


@torch.no_grad()
def evaluate_sampler(
    predict: Callable[[torch.Tensor], dict[str, torch.Tensor]],
    sampler,
    batch_size: int = 256,
    device: torch.device | str = "cpu",
    points: Mapping[int, torch.Tensor] | None = None,
) -> tuple[dict[str, float], dict[str, float]]:
    """Evaluate SwiftTrack and the identity tracker on one validation set.

    Args:
        predict: the network (``image (B, 6, S, S) -> outputs``).
        sampler: a :class:`swifttrack.data.pairs.PairSampler` with fixed jitter.
        points: optional model points per obj_id, (P, 3) mm.

    Returns:
        ``(model_metrics, identity_metrics)`` as :func:`summarize` names them; the model's
        also :func:`~swifttrack.metrics.lost_detection` of its ``lost`` head at probability
        0.5 (where it has one).
    """
    model_err: dict[str, list[np.ndarray]] = {}
    ident_err: dict[str, list[np.ndarray]] = {}
    diam: list[np.ndarray] = []
    p_lost: list[np.ndarray] = []
    inside: list[np.ndarray] = []
    for b, dec in decoded_batches(predict, sampler, batch_size, device):
        if "p_lost" in dec:
            p_lost.append(dec["p_lost"].numpy())
            inside.append(b["inside"].numpy())
        pts = None
        if points:
            pts = torch.stack([points[int(o)] for o in b["obj_id"]])
        for store, (box, R, t) in (
            (model_err, (dec["box_cxcywh"], dec["R"], dec["t"])),
            (ident_err, (b["box_prev"], b["R_prev"], b["t_prev"])),
        ):
            for k, v in pose_box_errors(box, R, t, b, pts, parts=True).items():
                store.setdefault(k, []).append(v.numpy())
        diam.append(b["diameter"].numpy())
    d = np.concatenate(diam)
    cat = {k: np.concatenate(v) for k, v in model_err.items()}
    cat_id = {k: np.concatenate(v) for k, v in ident_err.items()}
    ours = summarize(cat, d)
    if p_lost:
        is_lost = np.concatenate(inside) < LOST_INSIDE
        found = lost_detection(np.concatenate(p_lost), is_lost, LOST_THRESHOLD)
        ours.update({k: v for k, v in found.items() if np.isfinite(v)})  # none: no lost pair
    return ours, summarize(cat_id, d)
