"""Batches: jittered t-k estimates, crops sampled from the context caches with one
``grid_sample`` call, and the encoded head targets (the batch contract of
:mod:`swifttrack.data.pairs`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from swifttrack import geometry as G
from swifttrack.data.pairs._context import ContextCache, gather_rows
from swifttrack.data.pairs._select import PairSet

#: An object with less than this share of its box inside the crop has left the crop (the
#: label of the network's ``lost`` head, and of the video evaluation's lost frames).
LOST_INSIDE = 0.5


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
        clean: fraction of pairs whose estimate is left exact (no pose or box jitter), in
            [0, 1): the static validation sets' regime, drawn per pair.
    """

    a_m: float = 0.0
    b_deg: float = 0.0
    c_px: float = 0.0
    extra_m: float = 0.0
    brightness: float = 0.0
    saturation: float = 0.0
    clean: float = 0.0

    def __post_init__(self) -> None:
        for name in ("a_m", "b_deg", "c_px", "extra_m", "brightness", "saturation"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"augmentation.{name} must be a finite number >= 0, got {value!r}")
        if not 0 <= self.clean < 1:
            raise ValueError(f"augmentation.clean must be in [0, 1), got {self.clean!r}")
        if self.b_deg >= 180:
            raise ValueError(f"augmentation.b_deg must be below 180 degrees, got {self.b_deg!r}")
        if self.brightness >= 1 or self.saturation >= 1:
            raise ValueError(
                "augmentation.brightness and augmentation.saturation must be in [0, 1), "
                f"got {self.brightness!r} and {self.saturation!r}"
            )

    @classmethod
    def from_config(cls, node: Any) -> JitterConfig:
        """From an ``augmentation`` config node: its seven settings, by name."""
        return cls(**{f.name: node[f.name] for f in fields(cls)})

    @property
    def active(self) -> bool:
        return any((self.a_m, self.b_deg, self.c_px, self.extra_m))

    @property
    def color(self) -> bool:
        return bool(self.brightness or self.saturation)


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
    translation ``U(-extra, extra)`` applied to the pose only. With ``jitter.clean`` a
    fraction of the pairs (each with that probability) keeps its exact estimate.

    Returns:
        dict with ``R_prev`` (B, 3, 3), ``t_prev`` (B, 3) mm and ``box_prev`` (B, 4) cxcywh px.
    """
    R = torch.from_numpy(pairs.R_prev[index])
    t = torch.from_numpy(pairs.t_prev[index])
    box_exact = torch.from_numpy(pairs.box_prev[index])
    box = box_exact.clone()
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
    if jitter.clean:  # drawn only when asked, so clean=0 draws the same numbers as before
        keep = torch.rand(B, generator=generator, dtype=torch.float64) < jitter.clean  # (B,)
        R_bar = torch.where(keep[:, None, None], R, R_bar)
        t_bar = torch.where(keep[:, None], t, t_bar)
        box = torch.where(keep[:, None], box_exact, box)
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
            "inside": G.inside_fraction(box_cur, crop).to(f32),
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
