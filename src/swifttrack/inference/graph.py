"""What the compiled backends compile: one graph from the float32 input to the decoded outputs.

The input's normalisation, the cast to the weights' dtype and channels_last, the network
and the rotation decode are one module, so a compiler fuses the casts into the first and
last layers and the caller hands over float32 crops and gets float32 outputs. The 16 raw
head outputs are cast back to float32 before the closed-form Cayley map, so ``R_delta`` is
an exact float32 rotation whatever the weights.
"""

from __future__ import annotations

import torch
from torch import nn

from swifttrack.geometry import rotation_from_raw
from swifttrack.models import HEAD_SLICES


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
    ``R_delta (B, 3, 3)`` float32, the rotation head through the closed-form Cayley map.
    """

    def __init__(self, spec: nn.Module, dtype: torch.dtype) -> None:
        super().__init__()
        self.register_buffer("mean", spec.input_mean.float().clone(), persistent=False)
        self.net = _Normalised(spec.to(dtype=dtype, memory_format=torch.channels_last))
        self.dtype = dtype
        self.rot = HEAD_SLICES["rot_raw"]

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, C, S, S) float32 -> (B, 16) raw, (B, 3, 3) R_delta."""
        xb = (x - self.mean).to(self.dtype).contiguous(memory_format=torch.channels_last)
        raw = self.net(xb).float()  # (B, 16)
        return raw, rotation_from_raw(raw[:, self.rot])
