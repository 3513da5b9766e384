"""The SwiftTrack network (thesis 2.2.2, Figure 2.3): a backbone on the 6-channel crop
pair, two fully connected layers, and four heads (centre 2, size 2, translation 3,
rotation 9) whose targets are defined in docs/DESIGN.md.

Also: width/fc presets and a model summary (parameters, bytes, MACs); how a trained
network runs fast is :mod:`swifttrack.inference`.
"""

from __future__ import annotations

import logging
from typing import Any

import torch
from torch import nn

from swifttrack.config import group_options
from swifttrack.geometry import rotation_from_raw
from swifttrack.models._registry import create_backbone
from swifttrack.registry import Registry, SettingError

log = logging.getLogger(__name__)

# Head name -> output width; the order of the concatenated raw head vector (B, 16).
HEADS: dict[str, int] = {"centre": 2, "size": 2, "trans": 3, "rot_raw": 9}
#: Where each head's outputs lie in the raw head vector.
HEAD_SLICES: dict[str, slice] = {}
for _k, _n in HEADS.items():
    _at = sum(s.stop - s.start for s in HEAD_SLICES.values())
    HEAD_SLICES[_k] = slice(_at, _at + _n)

# FlowNetPytorch's input normalisation: images in [0, 1] minus this per-channel mean
# (std 1), the statistics the public FlowNetS weights were trained with.
FLOWNET_RGB_MEAN: tuple[float, float, float] = (0.45, 0.432, 0.411)

#: The settings of a ``conf/model`` preset that shape the network (its ``dropout`` is how it
#: trains and its ``mirror`` how it is evaluated, not what it is).
PRESET_KEYS = ("width", "fc_dim")


def model_preset(name: str) -> dict[str, float | int]:
    """The network settings of a named preset, read from ``conf/model/<name>.yaml`` (the one
    place presets live).

    Args:
        name: a ``model`` option: ``"full"`` (width 1.0, fc 512; the thesis network) or
            ``"compact"`` (width 0.25, fc 512).

    Returns:
        ``{"width": ..., "fc_dim": ...}`` (:data:`PRESET_KEYS`), to splat
        into :class:`SwiftTrack`.

    Raises:
        ValueError: unknown preset (the message lists the presets).
    """
    from omegaconf import OmegaConf

    from swifttrack.config import project_root

    presets = group_options("model")
    if name not in presets:
        raise ValueError(f"Unknown model preset {name!r}; presets: {presets}.")
    node = OmegaConf.load(project_root() / "conf" / "model" / f"{name}.yaml")
    return {k: node[k] for k in PRESET_KEYS if k in node}


class SwiftTrack(nn.Module):
    """Backbone -> flatten -> FC(fc_dim) -> FC(fc_dim) -> heads centre/size/trans/rot.

    Input normalisation is fixed (no learned parameters): the caller passes both crops
    as float in [0, 1] (previous crop in channels 0-2, current in 3-5) and the model
    subtracts FlowNetPytorch's RGB mean (0.45, 0.432, 0.411) from each crop, std 1, as
    the public FlowNetS weights expect; for ``in_chs != 6`` it subtracts 0.5.

    The heads' last layers start with tiny weights (std 1e-3) and zero biases, so the
    initial prediction is close to "no motion" (centre 0, size 0, trans 0, R_delta = I),
    the identity-tracker baseline, while gradients still reach the backbone.

    Args:
        backbone: registry key (see :func:`swifttrack.models.list_backbones`).
        input_size: crop side S, px (64 or 128 in the thesis); must suit the backbone.
        width: backbone channel multiplier.
        fc_dim: width of the two fully connected layers (512 in the thesis).
        in_chs: input channels (6: two RGB crops).
        dropout: dropout probability after each fully connected layer (0 = none).
        mirror: predict as the mean over each pair and its left-right mirror image
            (:func:`swifttrack.models.mirror.averaged`, two passes) wherever the
            trained network is evaluated: validation, the video evaluation, tracking.
            ``forward`` itself is always the single pass that training runs.
        reverse: average each pair with its time reversal as well (the crops swapped, the
            outputs negated: :func:`swifttrack.models.mirror.averaged`), wherever ``mirror``
            applies; with ``mirror`` four passes.
        **backbone_kw: extra backbone options (e.g. ``batchnorm=True``).

    Raises:
        ValueError: the input size does not suit the backbone (the message names the
            backbone and the accepted sizes), ``width`` is not > 0 (``model.width``), or
            ``mirror`` / ``reverse`` is not a bool (``model.mirror``, ``model.reverse``).
    """

    def __init__(
        self,
        backbone: str,
        input_size: int,
        width: float = 1.0,
        fc_dim: int = 512,
        in_chs: int = 6,
        dropout: float = 0.0,
        mirror: bool = False,
        reverse: bool = False,
        **backbone_kw: Any,
    ) -> None:
        super().__init__()
        for key, value in (("mirror", mirror), ("reverse", reverse)):
            if not isinstance(value, bool):
                raise SettingError(f"model.{key}", "true or false", value, kind="")
        self.mirror = bool(mirror)
        self.reverse = bool(reverse)
        self.config = {
            "backbone": backbone,
            "input_size": input_size,
            "width": width,
            "fc_dim": fc_dim,
            "in_chs": in_chs,
            "dropout": dropout,
            "mirror": bool(mirror),
            "reverse": bool(reverse),
            **backbone_kw,
        }
        self.backbone_name = backbone
        self.input_size = input_size
        self.in_chs = in_chs
        self.backbone = create_backbone(backbone, in_chs=in_chs, width=width, **backbone_kw)
        side = self.backbone.out_spatial(input_size)
        self.feat_dim = self.backbone.num_chs * side * side

        mean = FLOWNET_RGB_MEAN * 2 if in_chs == 6 else (0.5,) * in_chs
        self.register_buffer(
            "input_mean", torch.tensor(mean).reshape(1, in_chs, 1, 1), persistent=False
        )
        self.fc = nn.Sequential(
            nn.Flatten(1),
            nn.Linear(self.feat_dim, fc_dim),
            nn.LeakyReLU(0.1, inplace=True),
            nn.Dropout(dropout),
            nn.Linear(fc_dim, fc_dim),
            nn.LeakyReLU(0.1, inplace=True),
            nn.Dropout(dropout),
        )
        self.heads = nn.ModuleDict({k: nn.Linear(fc_dim, n) for k, n in HEADS.items()})
        for head in self.heads.values():
            nn.init.normal_(head.weight, std=1e-3)
            nn.init.zeros_(head.bias)

    def forward_heads(self, x: torch.Tensor) -> torch.Tensor:
        """Raw head outputs.

        Args:
            x: (B, in_chs, S, S) crop pair, float in [0, 1].

        Returns:
            (B, 16) concatenated ``centre (2) | size (2) | trans (3) | rot_raw (9)``.
        """
        S = self.input_size
        if x.dim() != 4 or tuple(x.shape[1:]) != (self.in_chs, S, S):
            raise ValueError(
                f"SwiftTrack({self.backbone_name!r}, input_size={S}) expects input "
                f"(B, {self.in_chs}, {S}, {S}), but got shape {tuple(x.shape)}."
            )
        f = self.backbone(x - self.input_mean)  # (B, C, S/r, S/r)
        h = self.fc(f)  # (B, fc_dim)
        return torch.cat([head(h) for head in self.heads.values()], dim=1)  # (B, 16)

    @staticmethod
    def outputs_from_heads(raw: torch.Tensor) -> dict[str, torch.Tensor]:
        """Split the raw head vector and map the rotation head to a rotation.

        Args:
            raw: (B, 16) from :meth:`forward_heads`.

        Returns:
            ``centre`` (B, 2), ``size`` (B, 2), ``trans`` (B, 3), ``rot_raw`` (B, 9) and
            ``R_delta`` (B, 3, 3) = ``rotation_from_raw(rot_raw)``; meanings in DESIGN.md.
        """
        out = dict(zip(HEADS, raw.split(list(HEADS.values()), dim=1), strict=True))
        out["R_delta"] = rotation_from_raw(out["rot_raw"])
        return out

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """Predict the relative motion between the two crops.

        Args:
            x: (B, in_chs, S, S) crop pair, float in [0, 1], previous crop first.

        Returns:
            dict with ``centre`` (B, 2), ``size`` (B, 2), ``trans`` (B, 3),
            ``rot_raw`` (B, 9), ``R_delta`` (B, 3, 3).
        """
        return self.outputs_from_heads(self.forward_heads(x))

    def num_parameters(self) -> int:
        """Number of parameters (all trainable)."""
        return sum(p.numel() for p in self.parameters())

    def parameter_bytes(self) -> int:
        """Bytes taken by the parameters at their current dtypes."""
        return sum(p.numel() * p.element_size() for p in self.parameters())


MODELS: Registry[type[SwiftTrack]] = Registry("model")
"""The ``model`` group: each option (``compact``, ``full``) is one network's settings
(``width``, ``fc_dim``, ``dropout``), built as ``MODELS.from_config(cfg.model, backbone,
input_size)``."""
for _name in group_options("model"):  # every conf/model preset is one SwiftTrack
    MODELS.register(_name)(SwiftTrack)


def count_macs(model: nn.Module, x: torch.Tensor) -> int:
    """Multiply-accumulates of one forward pass, from ``FlopCounterMode`` (FLOPs / 2).

    Counts convolutions, matmuls and linears (the cost of BN, activations and the 3x3
    Cayley solve is negligible and not counted).

    Args:
        model: the module; run under ``torch.no_grad``.
        x: an example input.

    Returns:
        MACs for this input (scale with the batch size).
    """
    from torch.utils.flop_counter import FlopCounterMode

    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(x)
    return counter.get_total_flops() // 2


def model_summary(model: SwiftTrack) -> dict[str, Any]:
    """Size and cost of a SwiftTrack network at its input size.

    Returns:
        dict with ``backbone``, ``input_size``, ``params``, ``params_backbone``,
        ``bytes``, ``mb`` (bytes / 1e6) and ``macs`` (per sample, batch 1).
    """
    was_training = model.training
    model.eval()
    p = next(model.parameters())
    x = torch.rand(1, model.in_chs, model.input_size, model.input_size, dtype=p.dtype)
    try:
        macs = count_macs(model, x.to(p.device))
    finally:
        model.train(was_training)
    nbytes = model.parameter_bytes()
    return {
        "backbone": model.backbone_name,
        "input_size": model.input_size,
        "params": model.num_parameters(),
        "params_backbone": sum(q.numel() for q in model.backbone.parameters()),
        "bytes": nbytes,
        "mb": nbytes / 1e6,
        "macs": macs,
    }
