"""VGG16's 13 convs (Simonyan & Zisserman 2015, configuration D) with a 6-channel input,
as the SwiftTrack backbone compared in thesis 4.4.4. No ImageNet weights (they take
3 channels). Its trunk starts, like every backbone's, from the project's motion
pretraining (``backbone.init=motion``, the default); ``backbone.init=scratch`` trains it
from scratch, as the thesis did.
"""

from __future__ import annotations

import torch
from torch import nn

from swifttrack.models._registry import FeatureContractMixin, register_backbone, scale_channels

# Configuration D: channels of 3x3 convs, "M" = 2x2 max-pool with stride 2.
VGG16_CFG: tuple[int | str, ...] = (
    64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M",
)  # fmt: skip


class VGG16Features(FeatureContractMixin, nn.Module):
    """VGG16 ``features``: 13 convs 3x3 ('same' padding) + ReLU, 5 max-pools; reduction 32.

    Layer indices match torchvision's ``vgg16().features`` (``features.0.weight``, ...).

    Args:
        in_chs: input channels (6 for an image pair).
        width: channel multiplier.
        batchnorm: VGG16-BN variant (BN after each conv).

    Shapes:
        ``(B, in_chs, S, S) -> (B, num_chs, S / 32, S / 32)`` for S a multiple of 32.
    """

    backbone_name = "vgg16"

    def __init__(self, in_chs: int = 6, width: float = 1.0, batchnorm: bool = False) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        chs = in_chs
        for v in VGG16_CFG:
            if v == "M":
                layers.append(nn.MaxPool2d(2, 2))
                continue
            out = scale_channels(int(v), width)
            layers.append(nn.Conv2d(chs, out, 3, 1, 1, bias=not batchnorm))
            if batchnorm:
                layers.append(nn.BatchNorm2d(out))
            layers.append(nn.ReLU(inplace=True))
            chs = out
        self.features = nn.Sequential(*layers)
        self.num_chs = chs
        self.reduction = 32
        # torchvision's VGG initialisation. PyTorch's default (kaiming_uniform, a = sqrt(5))
        # shrinks the activations through 13 plain ReLU convs: the compact trunk's motion
        # pretraining stayed at the zero prediction for 3000 steps (motion L1 0.727
        # against 0.726); with this it leaves it by step 200 (0.42 against 0.74 at 900).
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in_chs, S, S) -> (B, num_chs, S / 32, S / 32)."""
        return self.features(x)


@register_backbone("vgg16", title="VGG16", bf16_faster_at=(64, 128))
def vgg16(in_chs: int = 6, width: float = 1.0, batchnorm: bool = False) -> VGG16Features:
    """VGG16 conv features; see :class:`VGG16Features`."""
    return VGG16Features(in_chs=in_chs, width=width, batchnorm=batchnorm)


#: Bumped when the initialisation changes: a pretrained trunk's cache key holds it
#: (swifttrack.training.pretrain), so a trunk trained from the old one is never reused.
vgg16.init_version = 2
