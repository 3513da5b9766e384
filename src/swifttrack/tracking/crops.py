"""Network inputs cut from two decoded frames, every object at once.

Both decoded frames (t-1, t) live in one uint8 buffer ``(2, H, W, 3)``, as
decoded. Each step converts to float only the window of the two frames that the crops of
its objects read (their union, plus the bilinear taps' margin, clipped to the image:
about 94 x 124 px for one 60 x 80 px object, instead of the whole frame), and cuts all
B crops with ONE ``grid_sample`` call whose grid is the
:func:`swifttrack.data.pairs.sample_crops` grid with that window as the context, stacked
as ``(B*S, S, 2)`` and shared by the two frames (a batch of 2), so no per-object copy of
the frame is made (``sample_crops`` itself needs a context per object: an expanded frame
there costs a 6 x H x W copy per object). Outside the image the crops are zero, as in
training.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from swifttrack.data.pairs import crop_grid as pairs_crop_grid


def frame_size(frames: torch.Tensor) -> tuple[int, int]:
    """``(H, W)`` of the two frames of :func:`crop_pairs`: ``(2, H, W, 3)`` uint8 as decoded,
    or ``(2, 3, H, W)`` float."""
    if frames.dtype == torch.uint8:
        if frames.dim() != 4 or frames.shape[0] != 2 or frames.shape[-1] != 3:
            raise ValueError(
                f"uint8 frames must be (2, H, W, 3), but got shape {tuple(frames.shape)}."
            )
        return int(frames.shape[1]), int(frames.shape[2])
    return int(frames.shape[-2]), int(frames.shape[-1])


def crop_pairs(
    frames: torch.Tensor, prev_slot: int, crop_cxcywh: torch.Tensor, size: int
) -> torch.Tensor:
    """Network inputs of all objects with one ``grid_sample`` call.

    Args:
        frames: the two frames t-1 and t (either order), either ``(2, H, W, 3)`` uint8 RGB
            as decoded (only the window the crops read is converted to float), or
            ``(2, 3, H, W)`` float in [0, 1].
        prev_slot: which slot of ``frames`` holds frame t-1 (the other holds t).
        crop_cxcywh: (B, 4) crop regions, px (the same region in both frames).
        size: crop side S.

    Returns:
        (B, 6, S, S) float32: channels 0-2 the t-1 crop, 3-5 the t crop, in [0, 1]; zero
        outside the image.
    """
    B = crop_cxcywh.shape[0]
    if B == 0:
        return torch.zeros(0, 6, size, size)
    H, W = frame_size(frames)
    if frames.dtype == torch.uint8:
        window = crop_window(crop_cxcywh, W, H)
        if window is None:  # every crop lies outside the image
            return torch.zeros(B, 6, size, size)
        x0, y0, x1, y1 = window
        # (2, h, w, 3) -> float in one contiguous pass, seen as (2, 3, h, w) channels_last:
        # grid_sample reads it as fast as a contiguous NCHW copy, which costs a strided pass.
        both = torch.mul(frames[:, y0:y1, x0:x1], 1.0 / 255.0).permute(0, 3, 1, 2)
        region = torch.tensor(
            [0.5 * (x0 + x1), 0.5 * (y0 + y1), x1 - x0, y1 - y0], dtype=torch.float64
        )
    else:
        both = frames.float()
        region = torch.tensor([0.5 * W, 0.5 * H, W, H], dtype=torch.float64)
    C = both.shape[1]
    # float64 grid, cast once: the window's offset adds no rounding of its own.
    grid = pairs_crop_grid(region, crop_cxcywh.double(), size, torch.float64).float()
    # All B crops as one (B*S, S) grid, shared (expanded, no copy) by the two frames:
    # grid_sample parallelises over its batch, so 2 frames keep 2 cores busy (8 objects:
    # ~0.29 ms instead of ~0.5 ms as one 6-channel image).
    grid = grid.reshape(1, B * size, size, 2).expand(2, -1, -1, -1)
    out = F.grid_sample(both, grid, "bilinear", "zeros", align_corners=False)
    out = out.reshape(2, C, B, size, size)  # (slot, C, B, S, S)
    prev, cur = out[prev_slot], out[1 - prev_slot]  # (C, B, S, S)
    return torch.cat([prev, cur], dim=0).transpose(0, 1).contiguous()  # (B, 2C, S, S)


def crop_window(
    crop_cxcywh: torch.Tensor, width: int, height: int, margin: int = 2
) -> tuple[int, int, int, int] | None:
    """The pixels the bilinear crops read: their union plus ``margin`` px, in the image.

    Args:
        crop_cxcywh: (B, 4) crop regions, px.
        width, height: image size, px.
        margin: px added on every side (bilinear taps reach 1 px beyond a crop's edge).

    Returns:
        ``(x0, y0, x1, y1)`` int px, half-open, inside the image; None if empty (every
        crop is outside the image, so every crop pixel is zero).
    """
    rows = crop_cxcywh.tolist()  # B is small: Python floats beat tensor reductions here
    lo_x = min(cx - 0.5 * w for cx, _, w, _ in rows)
    lo_y = min(cy - 0.5 * h for _, cy, _, h in rows)
    hi_x = max(cx + 0.5 * w for cx, _, w, _ in rows)
    hi_y = max(cy + 0.5 * h for _, cy, _, h in rows)
    if not all(map(math.isfinite, (lo_x, lo_y, hi_x, hi_y))):
        return 0, 0, width, height  # let grid_sample zero the non-finite samples
    x0, y0 = max(0, math.floor(lo_x) - margin), max(0, math.floor(lo_y) - margin)
    x1, y1 = min(width, math.ceil(hi_x) + margin), min(height, math.ceil(hi_y) + margin)
    return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None
