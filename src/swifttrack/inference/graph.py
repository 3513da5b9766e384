"""What the compiled backends compile: one graph from the float32 input to the decoded outputs.

The input's normalisation, the cast to the weights' dtype and channels_last, the network
and the rotation decode are one module, so a compiler fuses the casts into the first and
last layers and the caller hands over float32 crops and gets float32 outputs. The 16 raw
head outputs are cast back to float32 before the closed-form Cayley map, so ``R_delta`` is
an exact float32 rotation whatever the weights.

With ``mirror`` (``model.mirror``; or views, :func:`~swifttrack.models.mirror.as_views`,
adding ``model.reverse``) the graph is the whole averaged step of
:func:`~swifttrack.models.mirror.averaged`: each pair and its left-right mirror image (and
time reversal) run as one batch of P * B, and each pass's outputs are brought back (a sign
per raw output) and averaged before the decode, in one call.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from swifttrack.geometry import rotation_from_raw
from swifttrack.models import HEAD_SLICES, HEADS
from swifttrack.models.mirror import as_views, raw_view_signs, view_inputs


class _Normalised(nn.Module):
    """``spec.forward_normalised`` as a module: (B, C, S, S) input minus its mean -> (B, 16)."""

    def __init__(self, spec: nn.Module) -> None:
        super().__init__()
        self.spec = spec

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, S, S) -> (B, 16) raw head outputs."""
        return self.spec.forward_normalised(x)


class _Graph(nn.Module):
    """What is compiled: fp32 input -> normalise, cast, channels_last -> network -> decode.

    ``net`` (``spec`` in ``dtype``, channels_last) maps the normalised input to the 16 raw
    outputs; w8a8 replaces it by its quantised network, which the decode stays outside of.

    Shapes: ``(B, C, S, S)`` float32 in [0, 1] -> ``raw (B, 16)`` float32 and
    ``R_delta (B, 3, 3)`` float32, the rotation head through the closed-form Cayley map;
    with views, ``raw`` is the mean of the passes' (each brought back to the pair's motion).
    """

    def __init__(
        self, spec: nn.Module, dtype: torch.dtype, mirror: bool | tuple[str, ...] = False
    ) -> None:
        super().__init__()
        self.views = as_views(mirror)
        self.register_buffer("mean", spec.input_mean.float().clone(), persistent=False)
        self.register_buffer("signs", raw_view_signs(self.views), persistent=False)  # (P, 16)
        self.net = _Normalised(spec.to(dtype=dtype, memory_format=torch.channels_last))
        self.dtype = dtype
        self.passes = int(self.signs.shape[0])
        self.rot = HEAD_SLICES["rot_raw"]

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, C, S, S) float32 -> (B, 16) raw, (B, 3, 3) R_delta."""
        B = x.shape[0]
        if self.passes > 1:
            x = view_inputs(x, self.views)  # (P * B, C, S, S): every pass in one batch
        xb = (x - self.mean).to(self.dtype).contiguous(memory_format=torch.channels_last)
        raw = self.net(xb).float()  # (P * B, 16)
        if self.passes > 1:
            parts = [raw[i * B : (i + 1) * B] * self.signs[i] for i in range(self.passes)]
            raw = sum(parts[1:], parts[0]) / self.passes
        return raw, rotation_from_raw(raw[:, self.rot])


def check_input(x: torch.Tensor, in_chs: int, size: int, what: str) -> None:
    """Raise ValueError unless ``x`` is ``(B, in_chs, size, size)`` (``what`` names the
    backend and network in the message)."""
    if x.dim() != 4 or tuple(x.shape[1:]) != (in_chs, size, size):
        raise ValueError(
            f"{what} expects input (B, {in_chs}, {size}, {size}), but got shape {tuple(x.shape)}."
        )


def in_chunks(
    run: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]], x: torch.Tensor,
    max_batch: int,
) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """``run`` (a graph's ``(B, C, S, S) -> (raw, R_delta)``) over ``x`` in chunks of at most
    ``max_batch`` rows, concatenated."""
    if len(x) <= max_batch:
        return run(x)
    parts = [run(x[i : i + max_batch]) for i in range(0, len(x), max_batch)]
    return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])


def outputs(raw: torch.Tensor, R: torch.Tensor) -> dict[str, torch.Tensor]:
    """A graph's ``raw (B, 16)`` and ``R_delta (B, 3, 3)`` as :meth:`SwiftTrack.forward`'s
    dict: ``centre``, ``size``, ``trans``, ``rot_raw`` (views of ``raw``) and ``R_delta``."""
    out = dict(zip(HEADS, raw.split(list(HEADS.values()), dim=1), strict=True))
    out["R_delta"] = R
    return out
