"""The motion pretraining's objective: the SwiftTrack trunk with temporary heads (a linear
flow-grid and central-motion head on ``fc``, 1x1-conv dense flow heads on the backbone's
stride-8 and stride-16 maps), and the targets they are trained on, every one of order 1.
Used by :mod:`swifttrack.training.pretrain`; the heads are dropped after it."""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

#: Target scales: flow and central translation in units of 4 px of a 64-px crop,
#: rotation and log-scale x 10, so every target is of order 1.
_PX_UNIT_AT_64 = 4.0
_ANGLE_GAIN = 10.0


class MotionObjective(nn.Module):
    """The trunk of a SwiftTrack network plus temporary motion heads (dropped afterwards).

    A linear head on the ``fc`` output predicts the G x G flow grid and the central shape's
    motion. Deep supervision besides: a 1x1-conv flow head on the backbone's last feature
    map at each stride of :data:`AUX_STRIDES` predicts the flow averaged over its cells.
    Through the ``fc`` head alone a narrow, deep trunk (the compact widths) stayed at the
    zero prediction for over a thousand steps; the short paths from the early layers to a
    dense target end that plateau after a few hundred.

    Args:
        model: the SwiftTrack network whose ``backbone`` and ``fc`` are trained (its heads
            are not used).
        grid: side G of the flow grid of the ``fc`` head.
    """

    def __init__(self, model: nn.Module, grid: int) -> None:
        super().__init__()
        self.model, self.grid = model, grid
        self.head = nn.Linear(model.fc[1].out_features, 2 * grid * grid + 4)
        taps = feature_taps(model.backbone, model.input_size, model.in_chs)
        self._maps: dict[int, torch.Tensor] = {}
        self.aux = nn.ModuleDict()
        for stride, (module, chs) in taps.items():
            self.aux[str(stride)] = nn.Conv2d(chs, 2, 1)
            module.register_forward_hook(self._keep(stride))

    def _keep(self, stride: int):
        def hook(_module: nn.Module, _inp: Any, out: torch.Tensor) -> None:
            self._maps[stride] = out

        return hook

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, dict[int, torch.Tensor]]:
        """(B, 6, S, S) crop pair in [0, 1] -> the ``fc`` head's (B, 2 G G + 4) scaled
        predictions, and per auxiliary stride r the (B, 2, S / r, S / r) scaled flow."""
        f = self.model.backbone(x - self.model.input_mean)  # (B, C, S/R, S/R)
        out = self.head(self.model.fc(f))  # (B, 2 G G + 4)
        aux = {r: self.aux[str(r)](self._maps.pop(r)) for r in list(self._maps)}
        return out, aux


#: Strides of the backbone feature maps that get an auxiliary dense flow head.
AUX_STRIDES: tuple[int, ...] = (8, 16)


def feature_taps(backbone: nn.Module, S: int, in_chs: int) -> dict[int, tuple[nn.Module, int]]:
    """Per stride r in :data:`AUX_STRIDES`, the last module (in forward order) of ``backbone``
    whose output is an (B, C, S / r, S / r) map, and its C; found by one forward pass on
    zeros (training mode kept off)."""
    order: list[tuple[nn.Module, tuple[int, ...]]] = []
    hooks = [
        m.register_forward_hook(lambda m, _i, o: order.append((m, tuple(o.shape))))
        for m in backbone.modules()
        if not list(m.children())
    ]
    was = backbone.training
    try:
        backbone.eval()
        with torch.no_grad():
            backbone(torch.zeros(1, in_chs, S, S))
    finally:
        backbone.train(was)
        for h in hooks:
            h.remove()
    taps: dict[int, tuple[nn.Module, int]] = {}
    for m, shape in order:
        for r in AUX_STRIDES:
            if len(shape) == 4 and shape[-1] == S // r and S % r == 0:
                taps[r] = (m, shape[1])
    return taps


def motion_targets(batch: dict[str, torch.Tensor], S: int) -> torch.Tensor:
    """(B, 2 G G + 4) targets of :class:`MotionObjective`'s ``fc`` head from a generator
    batch: the grid flow and the central translation in 4-px units of a 64-px crop, the
    rotation (rad) and log-scale change x 10."""
    unit = _PX_UNIT_AT_64 * S / 64
    central = batch["central"]  # (B, 4)
    return torch.cat(
        [
            batch["flow_grid"].flatten(1) / unit,  # (B, 2 G G)
            central[:, :2] / unit,
            central[:, 2:] * _ANGLE_GAIN,
        ],
        1,
    )


def aux_targets(flow: torch.Tensor, S: int, strides: Any) -> dict[int, torch.Tensor]:
    """Per stride r, the dense (B, 2, S, S) flow (px) averaged over r x r cells, in the
    units of :func:`motion_targets`: (B, 2, S / r, S / r)."""
    unit = _PX_UNIT_AT_64 * S / 64
    return {r: F.avg_pool2d(flow, r) / unit for r in strides}
