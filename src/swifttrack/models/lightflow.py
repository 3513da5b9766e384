"""Light Flow encoder (Zhu et al. 2017, "Towards High Performance Video Object Detection
for Mobiles", Table 1), a depthwise-separable variant of FlowNetS's encoder (thesis 4.4.4).

Layout (channels, stride at width 1): conv1 3x3 regular 32 s2; then 3x3
depthwise-separable blocks conv2 64 s2, conv3 128 s2, conv4a 256 s2, conv4b 256,
conv5a 512 s2, conv5b 512, conv6a 1024 s2, conv6b 1024. Six stride-2 layers, so the
total stride is 64, as for ``flownets``. Only the encoder is used (no decoder).
"""

from __future__ import annotations

from collections import OrderedDict

import torch
from torch import nn

from swifttrack.models._registry import FeatureContractMixin, register_backbone, scale_channels

# (name, out channels at width 1, stride); conv1 is a regular 3x3 conv.
LIGHTFLOW_LAYERS: tuple[tuple[str, int, int], ...] = (
    ("conv1", 32, 2),
    ("conv2", 64, 2),
    ("conv3", 128, 2),
    ("conv4a", 256, 2),
    ("conv4b", 256, 1),
    ("conv5a", 512, 2),
    ("conv5b", 512, 1),
    ("conv6a", 1024, 2),
    ("conv6b", 1024, 1),
)


class DepthwiseSeparable(nn.Sequential):
    """Depthwise 3x3 + BN + ReLU, then pointwise 1x1 + BN + ReLU.

    Shapes: ``(B, in_chs, H, W) -> (B, out_chs, H / stride, W / stride)``.
    """

    def __init__(self, in_chs: int, out_chs: int, stride: int) -> None:
        super().__init__(
            nn.Conv2d(in_chs, in_chs, 3, stride, 1, groups=in_chs, bias=False),
            nn.BatchNorm2d(in_chs),
            nn.ReLU(inplace=True),
            nn.Conv2d(in_chs, out_chs, 1, 1, 0, bias=False),
            nn.BatchNorm2d(out_chs),
            nn.ReLU(inplace=True),
        )


class LightFlowEncoder(FeatureContractMixin, nn.Module):
    """Light Flow encoder; reduction 64.

    Args:
        in_chs: input channels (6 for an image pair).
        width: channel multiplier.

    Shapes:
        ``(B, in_chs, S, S) -> (B, num_chs, S / 64, S / 64)`` for S a multiple of 64.
    """

    backbone_name = "lightflow"

    def __init__(self, in_chs: int = 6, width: float = 1.0) -> None:
        super().__init__()
        layers: list[tuple[str, nn.Module]] = []
        chs = in_chs
        for i, (name, out, stride) in enumerate(LIGHTFLOW_LAYERS):
            out = scale_channels(out, width)
            if i == 0:
                block: nn.Module = nn.Sequential(
                    nn.Conv2d(chs, out, 3, stride, 1, bias=False),
                    nn.BatchNorm2d(out),
                    nn.ReLU(inplace=True),
                )
            else:
                block = DepthwiseSeparable(chs, out, stride)
            layers.append((name, block))
            chs = out
        self.layers = nn.Sequential(OrderedDict(layers))
        self.num_chs = chs
        self.reduction = 64

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in_chs, S, S) -> (B, num_chs, S / 64, S / 64)."""
        return self.layers(x)


@register_backbone("lightflow", title="Light Flow", bf16_faster_at=(128,))
def lightflow(in_chs: int = 6, width: float = 1.0) -> LightFlowEncoder:
    """Light Flow encoder; see :class:`LightFlowEncoder`."""
    return LightFlowEncoder(in_chs=in_chs, width=width)
