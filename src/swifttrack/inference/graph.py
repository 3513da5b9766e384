"""What the compiled backends compile: one graph from the float32 input to the decoded outputs.

The input's normalisation, the cast to the weights' dtype and channels_last, the network
and the rotation decode are one module, so a compiler fuses the casts into the first and
last layers and the caller hands over float32 crops and gets float32 outputs. The 16 raw
head outputs are cast back to float32 before the closed-form Cayley map, so ``R_delta`` is
an exact float32 rotation whatever the weights.

With ``mirror`` (``model.mirror``) the graph is the whole mirror-averaged step of
:func:`~swifttrack.models.mirror.mirror_averaged`: each pair and its left-right mirror
image run as one batch of 2B, and the mirrored outputs are mirrored back (a sign per raw
output) and averaged before the decode, in one call.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from swifttrack.geometry import rotation_from_raw
from swifttrack.models import HEAD_SLICES, HEADS
from swifttrack.models.mirror import raw_mirror_signs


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
    with ``mirror``, ``raw`` is the mean of the pair's and its mirror's (mirrored back).
    """

    def __init__(self, spec: nn.Module, dtype: torch.dtype, mirror: bool = False) -> None:
        super().__init__()
        self.register_buffer("mean", spec.input_mean.float().clone(), persistent=False)
        self.register_buffer("signs", raw_mirror_signs(), persistent=False)
        self.net = _Normalised(spec.to(dtype=dtype, memory_format=torch.channels_last))
        self.dtype = dtype
        self.mirror = bool(mirror)
        self.rot = HEAD_SLICES["rot_raw"]

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, C, S, S) float32 -> (B, 16) raw, (B, 3, 3) R_delta."""
        B = x.shape[0]
        if self.mirror:
            x = torch.cat([x, x.flip(-1)])  # (2B, C, S, S): both passes in one batch
        xb = (x - self.mean).to(self.dtype).contiguous(memory_format=torch.channels_last)
        raw = self.net(xb).float()  # (B or 2B, 16)
        if self.mirror:
            raw = 0.5 * (raw[:B] + raw[B:] * self.signs)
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
