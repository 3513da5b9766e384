"""Encoding of ground truth into network targets and decoding of network outputs.

Both follow ``docs/DESIGN.md`` ("Network targets") exactly and are exact inverses of each
other: ``decode_prediction(encode_targets(...), ...)`` returns the ground truth at t.
"""

from __future__ import annotations

import torch

from swifttrack.geometry import (
    decode_box,
    decode_translation,
    encode_box,
    encode_translation,
    raw_from_rotation,
    relative_rotation,
)


def decode_prediction(
    out: dict[str, torch.Tensor],
    box_prev_cxcywh: torch.Tensor,
    R_prev: torch.Tensor,
    t_prev: torch.Tensor,
    K: torch.Tensor,
    crop_cxcywh: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """Turn the network's head outputs into a box and a pose at t.

    Args:
        out: network outputs; uses ``centre`` (B, 2), ``size`` (B, 2), ``trans`` (B, 3) and
            ``R_delta`` (B, 3, 3) (the Cayley rotation of ``rot_raw``).
        box_prev_cxcywh: (B, 4) box at t-k (estimate) the crop was built from, px.
        R_prev: (B, 3, 3) rotation model to camera at t-k (estimate).
        t_prev: (B, 3) translation model to camera at t-k (estimate), mm.
        K: (B, 3, 3) intrinsics.
        crop_cxcywh: (B, 4) crop region, px.

    Returns:
        dict with ``box_cxcywh`` (B, 4) px, ``R`` (B, 3, 3) and ``t`` (B, 3) mm, all at t.
    """
    box = decode_box(box_prev_cxcywh, out["centre"], out["size"], crop_cxcywh)
    trans = out["trans"]
    v = torch.stack(
        [trans[:, 0] * crop_cxcywh[:, 2], trans[:, 1] * crop_cxcywh[:, 3], trans[:, 2]], dim=-1
    )  # (B, 3): vx px, vy px, vz
    t = decode_translation(t_prev, v, K)
    R = out["R_delta"] @ R_prev  # (B, 3, 3)
    return {"box_cxcywh": box, "R": R, "t": t}


def encode_targets(
    box_prev_cxcywh: torch.Tensor,
    box_cur_cxcywh: torch.Tensor,
    R_prev: torch.Tensor,
    R_cur: torch.Tensor,
    t_prev: torch.Tensor,
    t_cur: torch.Tensor,
    K: torch.Tensor,
    crop_cxcywh: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """What the heads should regress for a pair; exact inverse of :func:`decode_prediction`.

    Args:
        box_prev_cxcywh: (B, 4) box at t-k (estimate, possibly jittered), px.
        box_cur_cxcywh: (B, 4) ground-truth box at t, px.
        R_prev: (B, 3, 3) rotation at t-k (estimate); R_cur: (B, 3, 3) ground truth at t.
        t_prev: (B, 3) translation at t-k (estimate), mm; t_cur: (B, 3) ground truth at t, mm.
        K: (B, 3, 3) intrinsics.
        crop_cxcywh: (B, 4) crop region, px.

    Returns:
        dict with ``centre`` (B, 2), ``size`` (B, 2), ``trans`` (B, 3)
        ``(vx / crop_w, vy / crop_h, vz)``, ``R_delta`` (B, 3, 3) and ``rot_raw`` (B, 9), the
        skew-symmetric raw head output whose Cayley transform is ``R_delta`` (valid for
        relative rotations below pi).
    """
    centre, size = encode_box(box_prev_cxcywh, box_cur_cxcywh, crop_cxcywh)
    v = encode_translation(t_prev, t_cur, K)  # (B, 3): vx px, vy px, vz
    trans = torch.stack([v[:, 0] / crop_cxcywh[:, 2], v[:, 1] / crop_cxcywh[:, 3], v[:, 2]], dim=-1)
    R_delta = relative_rotation(R_prev, R_cur)
    return {
        "centre": centre,
        "size": size,
        "trans": trans,
        "R_delta": R_delta,
        "rot_raw": raw_from_rotation(R_delta),
    }
