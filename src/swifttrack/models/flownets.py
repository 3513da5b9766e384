"""FlowNetSimple encoder (Dosovitskiy et al. 2015), its first ten convs, as the
SwiftTrack backbone (thesis 2.2.2 and 4.3), plus the public checkpoint loader.

Module names follow the public FlowNetPytorch layout (ClementPinard/FlowNetPytorch,
``models/FlowNetS.py``): each ``convN`` is ``nn.Sequential(conv, LeakyReLU(0.1))``
(FlowNetS) or ``nn.Sequential(conv(bias=False), BatchNorm2d, LeakyReLU(0.1))``
(FlowNetSBN), so the encoder keys of a FlowNetS checkpoint (``conv1.0.weight``, ...,
``conv6_1.0.bias``) load unchanged.
"""

from __future__ import annotations

import logging
import os
import pickle
from pathlib import Path

import torch
from torch import nn

from swifttrack.models._registry import FeatureContractMixin, register_backbone, scale_channels

log = logging.getLogger(__name__)

# (name, out channels at width 1, kernel, stride): FlowNetS conv1 .. conv6_1.
FLOWNETS_LAYERS: tuple[tuple[str, int, int, int], ...] = (
    ("conv1", 64, 7, 2),
    ("conv2", 128, 5, 2),
    ("conv3", 256, 5, 2),
    ("conv3_1", 256, 3, 1),
    ("conv4", 512, 3, 2),
    ("conv4_1", 512, 3, 1),
    ("conv5", 512, 3, 2),
    ("conv5_1", 512, 3, 1),
    ("conv6", 1024, 3, 2),
    ("conv6_1", 1024, 3, 1),
)
FLOWNETS_ENCODER_NAMES: tuple[str, ...] = tuple(n for n, *_ in FLOWNETS_LAYERS)


def _conv(in_chs: int, out_chs: int, kernel: int, stride: int, batchnorm: bool) -> nn.Sequential:
    """FlowNetPytorch's ``conv``: conv with 'same' padding + (BN) + LeakyReLU(0.1)."""
    pad = (kernel - 1) // 2
    if batchnorm:
        return nn.Sequential(
            nn.Conv2d(in_chs, out_chs, kernel, stride, pad, bias=False),
            nn.BatchNorm2d(out_chs),
            nn.LeakyReLU(0.1, inplace=True),
        )
    return nn.Sequential(
        nn.Conv2d(in_chs, out_chs, kernel, stride, pad, bias=True),
        nn.LeakyReLU(0.1, inplace=True),
    )


class FlowNetSEncoder(FeatureContractMixin, nn.Module):
    """FlowNetS conv1 .. conv6_1: ten convs, six with stride 2 (reduction 64).

    Args:
        in_chs: input channels (6 for an image pair).
        width: channel multiplier (1.0 = FlowNetS, the only width a checkpoint fits).
        batchnorm: FlowNetSBN layout (conv without bias, BatchNorm, LeakyReLU).

    Shapes:
        ``(B, in_chs, S, S) -> (B, num_chs, S / 64, S / 64)`` for S a multiple of 64.
    """

    backbone_name = "flownets"

    def __init__(self, in_chs: int = 6, width: float = 1.0, batchnorm: bool = False) -> None:
        super().__init__()
        self.in_chs = in_chs
        self.width = width
        self.batchnorm = batchnorm
        chs = in_chs
        for name, out, k, s in FLOWNETS_LAYERS:
            out = scale_channels(out, width)
            self.add_module(name, _conv(chs, out, k, s, batchnorm))
            chs = out
        self.num_chs = chs
        self.reduction = 64

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in_chs, S, S) -> (B, num_chs, S / 64, S / 64)."""
        for name in FLOWNETS_ENCODER_NAMES:
            x = getattr(self, name)(x)
        return x


@register_backbone("flownets", title="FlowNet Simple", bf16_faster_at=(64, 128))
def flownets(in_chs: int = 6, width: float = 1.0, batchnorm: bool = False) -> FlowNetSEncoder:
    """FlowNetSimple encoder (first ten convs); see :class:`FlowNetSEncoder`."""
    return FlowNetSEncoder(in_chs=in_chs, width=width, batchnorm=batchnorm)


def _deconv(in_chs: int, out_chs: int) -> nn.Sequential:
    return nn.Sequential(
        nn.ConvTranspose2d(in_chs, out_chs, 4, 2, 1, bias=False), nn.LeakyReLU(0.1, inplace=True)
    )


def _predict_flow(in_chs: int) -> nn.Conv2d:
    return nn.Conv2d(in_chs, 2, 3, 1, 1, bias=False)


class FlowNetSFull(nn.Module):
    """The whole FlowNetS (encoder + flow decoder) in the public FlowNetPytorch layout.

    Used only to count parameters (thesis Table 4.9) and to build checkpoints in the
    public layout for tests; its ``forward`` is not needed by SwiftTrack and is omitted.

    Args:
        batchnorm: FlowNetSBN layout for the encoder convs.
    """

    def __init__(self, batchnorm: bool = False) -> None:
        super().__init__()
        enc = FlowNetSEncoder(in_chs=6, width=1.0, batchnorm=batchnorm)
        for name in FLOWNETS_ENCODER_NAMES:
            self.add_module(name, getattr(enc, name))
        self.deconv5 = _deconv(1024, 512)
        self.deconv4 = _deconv(1026, 256)
        self.deconv3 = _deconv(770, 128)
        self.deconv2 = _deconv(386, 64)
        self.predict_flow6 = _predict_flow(1024)
        self.predict_flow5 = _predict_flow(1026)
        self.predict_flow4 = _predict_flow(770)
        self.predict_flow3 = _predict_flow(386)
        self.predict_flow2 = _predict_flow(194)
        self.upsampled_flow6_to_5 = nn.ConvTranspose2d(2, 2, 4, 2, 1, bias=False)
        self.upsampled_flow5_to_4 = nn.ConvTranspose2d(2, 2, 4, 2, 1, bias=False)
        self.upsampled_flow4_to_3 = nn.ConvTranspose2d(2, 2, 4, 2, 1, bias=False)
        self.upsampled_flow3_to_2 = nn.ConvTranspose2d(2, 2, 4, 2, 1, bias=False)


def flownets_full_parameter_count(batchnorm: bool = False) -> int:
    """Parameters of the whole FlowNetS (encoder conv1..conv6_1 + flow decoder).

    Args:
        batchnorm: count FlowNetSBN instead (BN affine parameters, no conv biases).

    Returns:
        38,675,536 for FlowNetS (24,050,752 encoder + 14,624,784 decoder). The thesis'
        39.5 M for "FlowNet Simple" (Table 4.9) is this plus SwiftTrack's ~0.8 M head.
    """
    with torch.device("meta"):
        model = FlowNetSFull(batchnorm=batchnorm)
    return sum(p.numel() for p in model.parameters())


def _torch_load(path: Path, allow_pickle: bool) -> object:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        if not allow_pickle:
            raise ValueError(
                f"{path}: not loadable with weights_only=True ({err}). If the file is trusted, "
                "pass allow_pickle=True to load it with full unpickling."
            ) from err
        log.warning("%s: loading with weights_only=False (allow_pickle=True).", path)
        return torch.load(path, map_location="cpu", weights_only=False)


def load_flownets_checkpoint(
    backbone: FlowNetSEncoder, path: str | os.PathLike[str], allow_pickle: bool = False
) -> int:  # the ``external_checkpoint`` trait of ``flownets`` (``backbone.init=<file>``)
    """Load the encoder weights (conv1 .. conv6_1) of a FlowNetPytorch checkpoint.

    The checkpoint is ``{'state_dict': ..., ...}`` (as FlowNetPytorch saves it, e.g.
    ``flownets_EPE1.951.pth.tar``) or a bare state dict; a ``module.`` prefix
    (DataParallel) is stripped; decoder keys (``deconv*``, ``predict_flow*``,
    ``upsampled_flow*``) are ignored.

    Args:
        backbone: a ``flownets`` backbone with ``width=1.0`` and ``in_chs=6``, in the
            same layout (BN or not) as the checkpoint.
        path: checkpoint file.
        allow_pickle: fall back to ``weights_only=False`` for trusted legacy files.

    Returns:
        The number of tensors loaded.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: a key is missing, or a shape differs (the message names the key and
            both shapes; typically ``width != 1.0`` or ``in_chs != 6``).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"FlowNetS checkpoint not found: {path}")
    ckpt = _torch_load(path, allow_pickle)
    if not isinstance(ckpt, dict):
        raise ValueError(f"{path}: expected a dict or {{'state_dict': ...}}, got {type(ckpt)}.")
    sd = ckpt.get("state_dict", ckpt)
    sd = {k.removeprefix("module."): v for k, v in sd.items()}
    enc = {k: v for k, v in sd.items() if k.split(".")[0] in FLOWNETS_ENCODER_NAMES}
    own = backbone.state_dict()
    missing = [k for k in own if k not in enc and not k.endswith("num_batches_tracked")]
    if missing:
        raise ValueError(
            f"{path}: checkpoint lacks {len(missing)} encoder keys, e.g. {missing[:3]} "
            f"(backbone batchnorm={backbone.batchnorm}; FlowNetS vs FlowNetSBN layout?)."
        )
    for k, v in enc.items():
        if k not in own:
            raise ValueError(
                f"{path}: unexpected key {k!r} for this backbone "
                f"(batchnorm={backbone.batchnorm}; FlowNetS vs FlowNetSBN layout?)."
            )
        if own[k].shape != v.shape:
            raise ValueError(
                f"{path}: shape mismatch at {k!r}: checkpoint {tuple(v.shape)} vs backbone "
                f"{tuple(own[k].shape)} (checkpoints need width=1.0 and in_chs=6; got "
                f"width={backbone.width}, in_chs={backbone.in_chs})."
            )
    backbone.load_state_dict(enc, strict=False)
    log.info("Loaded %d FlowNetS encoder tensors from %s.", len(enc), path)
    return len(enc)


#: ``backbone.init=<file>`` of a file that is not a trunk: a FlowNetPytorch checkpoint.
flownets.external_checkpoint = load_flownets_checkpoint
#: The whole published network's parameter count (what the thesis's Table 4.9 counts).
flownets.full_parameter_count = flownets_full_parameter_count
