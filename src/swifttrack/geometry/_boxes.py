"""2D boxes and projections. Boxes in pixels; formats named by the function.

``xywh``: BOP's top-left x, y, width, height. ``xyxy``: left, top, right, bottom.
``cxcywh``: centre x, centre y, width, height.
"""

from __future__ import annotations

import torch

MAX_LOG_SCALE = 2.0
"""Largest |log scale change| decoded (box size, depth): e^2 = 7.4x between two frames."""


def xywh_to_xyxy(b: torch.Tensor) -> torch.Tensor:
    """(..., 4) xywh -> (..., 4) xyxy."""
    x, y, w, h = b.unbind(-1)
    return torch.stack([x, y, x + w, y + h], dim=-1)


def xyxy_to_xywh(b: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyxy -> (..., 4) xywh."""
    x0, y0, x1, y1 = b.unbind(-1)
    return torch.stack([x0, y0, x1 - x0, y1 - y0], dim=-1)


def xywh_to_cxcywh(b: torch.Tensor) -> torch.Tensor:
    """(..., 4) xywh -> (..., 4) cxcywh."""
    x, y, w, h = b.unbind(-1)
    return torch.stack([x + 0.5 * w, y + 0.5 * h, w, h], dim=-1)


def cxcywh_to_xywh(b: torch.Tensor) -> torch.Tensor:
    """(..., 4) cxcywh -> (..., 4) xywh."""
    cx, cy, w, h = b.unbind(-1)
    return torch.stack([cx - 0.5 * w, cy - 0.5 * h, w, h], dim=-1)


def cxcywh_to_xyxy(b: torch.Tensor) -> torch.Tensor:
    """(..., 4) cxcywh -> (..., 4) xyxy (thesis eq. 2.10)."""
    cx, cy, w, h = b.unbind(-1)
    return torch.stack([cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h], dim=-1)


def crop_box_from_box(box_cxcywh: torch.Tensor, enlarge: float) -> torch.Tensor:
    """The crop region of a pair: same centre, width and height times ``1 + enlarge``.

    Args:
        box_cxcywh: (B, 4) box of the object at t-k (estimate), px.
        enlarge: relative enlargement (0.5 in the thesis, section 2.2.1).

    Returns:
        (B, 4) crop region cxcywh, px.
    """
    scale = torch.tensor([1.0, 1.0, 1.0 + enlarge, 1.0 + enlarge], dtype=box_cxcywh.dtype)
    return box_cxcywh * scale.to(box_cxcywh.device)


def inside_fraction(box_cxcywh: torch.Tensor, window_cxcywh: torch.Tensor) -> torch.Tensor:
    """The share of each box's area that lies inside its window (a crop region).

    Args:
        box_cxcywh: (B, 4) px; window_cxcywh: (B, 4) px.

    Returns:
        (B,) in [0, 1] (0 for an empty box).
    """
    a, w = cxcywh_to_xyxy(box_cxcywh), cxcywh_to_xyxy(window_cxcywh)
    iw = (torch.minimum(a[:, 2], w[:, 2]) - torch.maximum(a[:, 0], w[:, 0])).clamp_min(0)
    ih = (torch.minimum(a[:, 3], w[:, 3]) - torch.maximum(a[:, 1], w[:, 1])).clamp_min(0)
    area = (a[:, 2] - a[:, 0]).clamp_min(0) * (a[:, 3] - a[:, 1]).clamp_min(0)
    return torch.where(area > 0, iw * ih / area.clamp_min(1e-12), torch.zeros_like(area))


def encode_box(
    box_prev_cxcywh: torch.Tensor, box_cur_cxcywh: torch.Tensor, crop_cxcywh: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Box targets of the centre and size heads.

    Args:
        box_prev_cxcywh: (B, 4) box at t-k (estimate), px.
        box_cur_cxcywh: (B, 4) box at t, px.
        crop_cxcywh: (B, 4) crop region, px.

    Returns:
        centre (B, 2): centre shift divided by the crop size;
        size (B, 2): ``log(w_cur / w_prev), log(h_cur / h_prev)``.
    """
    centre = (box_cur_cxcywh[:, :2] - box_prev_cxcywh[:, :2]) / crop_cxcywh[:, 2:]
    size = torch.log(box_cur_cxcywh[:, 2:] / box_prev_cxcywh[:, 2:])
    return centre, size


def decode_box(
    box_prev_cxcywh: torch.Tensor,
    centre: torch.Tensor,
    size: torch.Tensor,
    crop_cxcywh: torch.Tensor,
) -> torch.Tensor:
    """Inverse of :func:`encode_box`, exact for size changes below e^``MAX_LOG_SCALE``.

    The log size ratio is clamped to +-``MAX_LOG_SCALE`` (a box 7x larger or smaller
    between two frames is no tracking target), so an untrained network's output can never
    overflow ``exp`` into an infinite box and loss.

    Returns:
        (B, 4) box at t, cxcywh px.
    """
    c = box_prev_cxcywh[:, :2] + centre * crop_cxcywh[:, 2:]
    wh = box_prev_cxcywh[:, 2:] * torch.exp(size.clamp(-MAX_LOG_SCALE, MAX_LOG_SCALE))
    return torch.cat([c, wh], dim=-1)


def project_points(
    points: torch.Tensor, R: torch.Tensor, t: torch.Tensor, K: torch.Tensor
) -> torch.Tensor:
    """Pinhole projection of model points.

    Args:
        points: (B, P, 3) or (P, 3) model points, mm.
        R: (B, 3, 3) rotation model to camera.
        t: (B, 3) translation model to camera, mm.
        K: (B, 3, 3) intrinsics.

    Returns:
        (B, P, 2) pixel coordinates.
    """
    if points.dim() == 2:
        points = points.unsqueeze(0).expand(R.shape[0], -1, -1)
    cam = points @ R.transpose(-1, -2) + t[:, None, :]  # (B, P, 3) mm
    uvw = cam @ K.transpose(-1, -2)  # (B, P, 3)
    return uvw[..., :2] / uvw[..., 2:3]


def transform_points(points: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Model points into the camera frame: ``R x + t``.

    Args:
        points: (B, P, 3) or (P, 3), mm.
        R: (B, 3, 3); t: (B, 3) mm.

    Returns:
        (B, P, 3) mm.
    """
    if points.dim() == 2:
        points = points.unsqueeze(0).expand(R.shape[0], -1, -1)
    return points @ R.transpose(-1, -2) + t[:, None, :]


def box_from_points(uv: torch.Tensor) -> torch.Tensor:
    """Axis-aligned box of 2D points.

    Args:
        uv: (B, P, 2) px.

    Returns:
        (B, 4) xyxy px.
    """
    return torch.cat([uv.amin(dim=1), uv.amax(dim=1)], dim=-1)


def box_corners_3d(min_mm: torch.Tensor, size_mm: torch.Tensor) -> torch.Tensor:
    """The 8 corners of model boxes.

    Args:
        min_mm: (B, 3) box minimum corner, mm; size_mm: (B, 3) box size, mm.

    Returns:
        (B, 8, 3) corners, mm.
    """
    bits = torch.tensor(
        [[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)],
        dtype=min_mm.dtype,
        device=min_mm.device,
    )  # (8, 3)
    return min_mm[:, None, :] + bits[None] * size_mm[:, None, :]
