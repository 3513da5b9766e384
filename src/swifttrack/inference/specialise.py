"""Exact inference specialisation of a SwiftTrack network for its fixed input size.

At a fixed crop size most of a backbone's deepest weights multiply zero padding only.
FlowNetS@64 ends at 2 x 2 -> 1 x 1 maps: ``conv6`` (3 x 3, stride 2, 2 x 2 input) reads
4 of its 9 taps, and ``conv6_1`` (3 x 3 on a 1 x 1 map) only its centre tap, so 8.4 M of
the model's 24.9 M parameters never touch data. Batch-1 inference on a CPU is bound by
reading the weights, so dropping them is the largest single saving, and it is exact:

- BatchNorm (eval) is folded into the preceding convolution;
- every convolution keeps only the kernel taps that some output reads inside the input
  (the padding shrinks by the taps dropped at the border, the output size is unchanged);
- the four heads become one ``Linear`` (their weights stacked);
- a convolution whose output is 1 x 1 and whose (pruned) kernel covers its whole input
  becomes a ``Linear`` on the flattened input (an oneDNN GEMV instead of a convolution),
  a depthwise one on a 1 x 1 map a per-channel affine map.

:func:`specialise` checks the result against the original model in float32 before it
returns (a backbone whose ``forward`` is not its leaf modules in order is refused).
"""

from __future__ import annotations

import copy
import logging

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

log = logging.getLogger(__name__)

_ELEMENTWISE = (nn.ReLU, nn.LeakyReLU, nn.Identity, nn.Dropout)


class ChannelAffine(nn.Module):
    """``y = x * weight + bias`` per channel: a depthwise 1 x 1 conv on a 1 x 1 map.

    Shapes: ``(B, C) -> (B, C)``.
    """

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor) -> None:
        super().__init__()
        self.weight = nn.Parameter(weight.reshape(1, -1).clone())  # (1, C)
        self.bias = nn.Parameter(bias.reshape(1, -1).clone())  # (1, C)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C) -> (B, C)."""
        return torch.addcmul(self.bias, x, self.weight)


class FlattenLinear(nn.Linear):
    """``Linear`` on ``x.flatten(1)``: a convolution whose output is 1 x 1.

    Shapes: ``(B, C, h, w)`` or ``(B, C * h * w) -> (B, out_features)``.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, h, w) or (B, C*h*w) -> (B, out_features)."""
        return super().forward(x.flatten(1))


def out_len(size: int, kernel: int, stride: int, padding: int = 0) -> int:
    """Output length of a convolution or pooling along one axis (dilation 1, floor)."""
    return (size + 2 * padding - kernel) // stride + 1


def used_taps(size: int, kernel: int, stride: int, padding: int) -> tuple[int, int, int]:
    """The kernel taps along one axis that read inside the input.

    Args:
        size: input length along the axis, px.
        kernel, stride, padding: the convolution's along that axis (dilation 1).

    Returns:
        ``(first, last, out_size)``: the first and last tap (inclusive) that some output
        position reads at an index in ``[0, size)``, and the output length.
    """
    out = out_len(size, kernel, stride, padding)
    taps = [
        k for k in range(kernel) if any(0 <= o * stride - padding + k < size for o in range(out))
    ]
    return taps[0], taps[-1], out


def _prune_conv(conv: nn.Conv2d, h: int, w: int) -> tuple[nn.Module, int, int, bool]:
    """Drop the taps of ``conv`` that read only padding at input size ``h x w``.

    Returns:
        ``(module, out_h, out_w, is_flat)``: a Conv2d with the used taps, or a
        :class:`FlattenLinear` / :class:`ChannelAffine` when the output is 1 x 1 and the
        kernel covers the whole input (then ``is_flat``: the output is ``(B, C)``).
    """
    if conv.dilation != (1, 1) or conv.padding_mode != "zeros" or isinstance(conv.padding, str):
        raise ValueError(f"cannot specialise {conv}: needs dilation 1 and integer zero padding.")
    (ky0, ky1, oh), (kx0, kx1, ow) = (
        used_taps(h, conv.kernel_size[0], conv.stride[0], conv.padding[0]),
        used_taps(w, conv.kernel_size[1], conv.stride[1], conv.padding[1]),
    )
    weight = conv.weight.detach()[:, :, ky0 : ky1 + 1, kx0 : kx1 + 1]  # (O, C/g, kh', kw')
    bias = conv.bias.detach() if conv.bias is not None else weight.new_zeros(weight.shape[0])
    pad = (conv.padding[0] - ky0, conv.padding[1] - kx0)
    kh, kw = weight.shape[2:]
    sh, sw = conv.stride
    if (out_len(h, kh, sh, pad[0]), out_len(w, kw, sw, pad[1])) != (oh, ow):
        return conv, oh, ow, False  # an asymmetric border: keep the conv whole
    if (oh, ow) == (1, 1) and pad == (0, 0) and (kh, kw) == (h, w):
        if conv.groups == 1:
            lin = FlattenLinear(weight[0].numel(), weight.shape[0])
            lin.weight.data.copy_(weight.reshape(weight.shape[0], -1))  # (O, C*kh*kw)
            lin.bias.data.copy_(bias)
            return lin, 1, 1, True
        if conv.groups == conv.in_channels == conv.out_channels and (kh, kw) == (1, 1):
            return ChannelAffine(weight.reshape(-1), bias), 1, 1, True
    new = nn.Conv2d(
        conv.in_channels, conv.out_channels, (kh, kw), conv.stride, pad, groups=conv.groups
    )
    new.weight.data.copy_(weight)
    new.bias.data.copy_(bias)
    return new, oh, ow, False


class SpecialisedSwiftTrack(nn.Module):
    """A SwiftTrack network rewritten for one input size (see the module docstring).

    Same ``forward_heads`` / ``forward`` contract as :class:`SwiftTrack`; inference only.

    Attributes:
        layers: the backbone's leaf modules after folding and pruning.
        dropped_params: parameters of the original that the rewrite dropped.
    """

    def __init__(self, model: nn.Module, layers: list[nn.Module], dropped_params: int) -> None:
        super().__init__()
        self.backbone_name = model.backbone_name
        self.input_size = model.input_size
        self.in_chs = model.in_chs
        self.register_buffer("input_mean", model.input_mean.clone(), persistent=False)
        self.layers = nn.Sequential(*layers)
        self.fc = copy.deepcopy(model.fc)
        heads = list(model.heads.values())  # HEADS order: centre, size, trans, rot_raw
        self.head = nn.Linear(heads[0].in_features, sum(h.out_features for h in heads))
        self.head.weight.data.copy_(torch.cat([h.weight.detach() for h in heads]))  # (16, fc)
        self.head.bias.data.copy_(torch.cat([h.bias.detach() for h in heads]))  # (16,)
        self.dropped_params = dropped_params
        self.outputs_from_heads = model.outputs_from_heads

    def forward_heads(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in_chs, S, S) crop pair in [0, 1] -> (B, 16) raw head outputs."""
        return self.forward_normalised(x - self.input_mean)

    def forward_normalised(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in_chs, S, S) crop pair minus ``input_mean`` -> (B, 16) raw head outputs."""
        f = self.layers(x)  # (B, C) or (B, C, h, w)
        h = self.fc(f)  # (B, fc_dim); fc's Flatten is a no-op on (B, C)
        return self.head(h)  # (B, 16): the four heads as one Linear

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """As :meth:`SwiftTrack.forward`."""
        return self.outputs_from_heads(self.forward_heads(x))


def _leaves(module: nn.Module) -> list[nn.Module]:
    kids = list(module.children())
    if not kids:
        return [module]
    return [leaf for kid in kids for leaf in _leaves(kid)]


def specialise(model: nn.Module, rtol: float = 1e-4) -> SpecialisedSwiftTrack:
    """Rewrite a SwiftTrack network exactly for its input size (inference only).

    Args:
        model: a :class:`~swifttrack.models.SwiftTrack` (any backbone made of Conv2d,
            BatchNorm2d, ReLU/LeakyReLU and MaxPool2d leaves applied in order); it is not
            modified.
        rtol: allowed max abs difference of the float32 head outputs to the original's,
            relative to their max magnitude (float reassociation only: ~1e-6).

    Returns:
        A :class:`SpecialisedSwiftTrack` in eval mode on the model's device, float32.

    Raises:
        ValueError: a leaf module cannot be specialised, or the rewrite does not
            reproduce the original (the message gives the difference).
    """
    src = copy.deepcopy(model).float().eval()
    leaves = _leaves(src.backbone)
    out: list[nn.Module] = []
    h = w = src.input_size
    flat = False
    i = 0
    while i < len(leaves):
        leaf = leaves[i]
        if isinstance(leaf, nn.Conv2d):
            conv = leaf
            if i + 1 < len(leaves) and isinstance(leaves[i + 1], nn.BatchNorm2d):
                conv = fuse_conv_bn_eval(leaf, leaves[i + 1])
                i += 1
            mod, h, w, now_flat = _prune_conv(conv, h, w)
            if flat and not now_flat:
                raise ValueError(f"cannot specialise {leaf} after a 1 x 1 map.")
            flat = now_flat
            out.append(mod)
        elif isinstance(leaf, nn.MaxPool2d) and not flat:
            out.append(leaf)
            k, s = leaf.kernel_size, leaf.stride
            if not (isinstance(k, int) and isinstance(s, int)) or leaf.padding or leaf.ceil_mode:
                raise ValueError(f"cannot specialise {leaf}: needs int kernel/stride, no padding.")
            h, w = out_len(h, k, s), out_len(w, k, s)
        elif isinstance(leaf, _ELEMENTWISE):
            if not isinstance(leaf, (nn.Identity, nn.Dropout)):
                out.append(leaf)
        else:
            raise ValueError(f"cannot specialise a backbone leaf {type(leaf).__name__}.")
        i += 1
    before = sum(p.numel() for p in src.backbone.parameters())
    after = sum(p.numel() for m in out for p in m.parameters())
    spec = SpecialisedSwiftTrack(src, out, before - after).eval()
    for p in spec.parameters():
        p.requires_grad_(False)

    g = torch.Generator().manual_seed(0)
    S = src.input_size
    x = torch.rand(2, src.in_chs, S, S, generator=g).to(src.input_mean.device)
    with torch.no_grad():
        ref, got = src.forward_heads(x), spec.forward_heads(x)
    diff = float((ref - got).abs().max()) / max(float(ref.abs().max()), 1e-12)
    if not diff <= rtol:
        raise ValueError(
            f"specialised {src.backbone_name!r}@{S} differs from the model: relative max "
            f"difference {diff:.2e} > {rtol:g} (does the backbone's forward apply its leaf "
            "modules in order?)."
        )
    log.debug(
        "specialised %s@%d: %d of %d backbone parameters dropped (rel diff %.1e).",
        src.backbone_name, S, before - after, before, diff,
    )  # fmt: skip
    return spec
