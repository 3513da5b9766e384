"""Quantised weights: int8 where a GEMM is memory-bound (``weights: int8``), or every
convolution and linear layer in int8, weights and activations (``weights: w8a8``).

``int8`` keeps the compute-bound layers as they are and reads the weights of the layers
whose GEMM has at most :data:`INT8_MAX_ROWS` rows at one byte each: at batch 1 those
layers read their weights once per call, so halving the bytes halves their time.
``w8a8`` runs torchao's PT2E flow with its X86 quantizer, which inductor lowers to oneDNN's
u8 x s8 kernels (twice bf16's multiply-adds per instruction with VNNI). The activation
scales are observed once on calibration crops (:mod:`swifttrack.inference.calibration`).
The heads stay float32: quantising them put most of the error onto the outputs.
"""

from __future__ import annotations

import contextlib
import copy
import logging

import torch
import torch.nn.functional as F
from torch import nn

from swifttrack.inference.calibration import CALIBRATION_BATCH
from swifttrack.inference.graph import _Graph
from swifttrack.inference.specialise import FlattenLinear
from swifttrack.models.mirror import view_inputs

log = logging.getLogger(__name__)

INT8_MAX_ROWS = 4  # weight-only int8 where a GEMM has at most this many rows


class Int8Linear(nn.Module):
    """Weight-only int8 GEMM: ``x @ (q * scale)^T + bias``, ``q`` int8 per output channel.

    For the memory-bound layers of batch-1 inference: the weights are read at one byte each
    (``torch._weight_int8pack_mm``, activations and accumulation in bf16 / fp32).
    Symmetric per-output-channel scales ``max |w| / 127``: a relative weight error of at
    most 1/254 of the channel's largest weight.

    Shapes: ``(M, K)`` (or ``(M, C, h, w)`` flattened) -> ``(M, N)``.
    """

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor, flatten: bool = False) -> None:
        super().__init__()
        w = weight.detach().float()  # (N, K)
        scale = w.abs().amax(1).clamp_min(1e-12) / 127.0  # (N,)
        self.register_buffer("q", torch.round(w / scale[:, None]).clamp(-127, 127).to(torch.int8))
        self.register_buffer("scale", scale)
        self.register_buffer("bias", bias.detach().float().clone())
        self.flatten = flatten

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(M, K) -> (M, N) in x's dtype."""
        if self.flatten:
            x = x.flatten(1)
        return torch._weight_int8pack_mm(x.contiguous(), self.q, self.scale.to(x.dtype)) + self.bias


class Int8Conv(nn.Module):
    """A convolution with a tiny output as im2col + :class:`Int8Linear` (exact im2col).

    Shapes: ``(B, C, h, w) -> (B, O, oh, ow)``.
    """

    def __init__(self, conv: nn.Conv2d) -> None:
        super().__init__()
        self.kernel, self.stride, self.padding = conv.kernel_size, conv.stride, conv.padding
        O = conv.out_channels
        w = conv.weight.detach().permute(0, 2, 3, 1).reshape(O, -1)  # (O, kh * kw * C)
        b = conv.bias.detach() if conv.bias is not None else w.new_zeros(O)
        self.lin = Int8Linear(w, b)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, h, w) -> (B, O, oh, ow)."""
        (kh, kw), (sh, sw), (ph, pw) = self.kernel, self.stride, self.padding
        B = x.shape[0]
        x = F.pad(x, (pw, pw, ph, ph))
        patches = x.unfold(2, kh, sh).unfold(3, kw, sw)  # (B, C, oh, ow, kh, kw)
        oh, ow = patches.shape[2:4]
        rows = patches.permute(0, 2, 3, 4, 5, 1).reshape(B * oh * ow, -1)  # (B*oh*ow, kh*kw*C)
        return self.lin(rows).reshape(B, oh, ow, -1).permute(0, 3, 1, 2)  # (B, O, oh, ow)


def _int8_small_gemms(spec: nn.Module, bucket: int) -> int:
    """Replace, in place, the layers of ``spec`` whose GEMM has <= INT8_MAX_ROWS rows at
    batch ``bucket`` by int8 weight-only ones (the fc layers and the last convolutions);
    the rest, compute-bound, stay as they are. Returns the number replaced."""
    x = torch.zeros(bucket, spec.in_chs, spec.input_size, spec.input_size)
    shapes: dict[int, tuple[int, ...]] = {}

    def record(mod: nn.Module, inp: tuple, out: torch.Tensor) -> None:
        shapes[id(mod)] = tuple(out.shape)

    hooks = [
        m.register_forward_hook(record)
        for m in spec.modules()
        if isinstance(m, nn.Conv2d | nn.Linear)
    ]
    with torch.no_grad():
        spec.forward_heads(x)
    for h in hooks:
        h.remove()
    n = 0
    for seq in (spec.layers, spec.fc):
        for i, m in enumerate(seq):
            out = shapes.get(id(m))
            if out is None:
                continue
            rows = out[0] * (out[2] * out[3] if len(out) == 4 else 1)
            if rows > INT8_MAX_ROWS or m.weight.numel() < 65536:
                continue  # compute-bound, or too small to matter
            if isinstance(m, nn.Conv2d) and m.groups == 1:
                seq[i] = Int8Conv(m)
            elif isinstance(m, nn.Linear):
                seq[i] = Int8Linear(m.weight, m.bias, flatten=isinstance(m, FlattenLinear))
            else:
                continue
            n += 1
    return n


@contextlib.contextmanager
def _quiet_torchao():
    """Import torchao without its warnings that its CUDA extensions fail to load on a CPU
    build of torch (PT2E quantisation does not use them) and that an Enum it registers with
    torch's pytree is now supported natively."""
    # torchao's loader, and torch's pytree on an Enum that torchao registers.
    loggers = [logging.getLogger(n) for n in ("torchao", "torch.utils._pytree")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def _w8a8(
    spec: nn.Module, calibration: torch.Tensor, mirror: bool | tuple[str, ...] = False
) -> nn.Module:
    """The :class:`_Graph` of ``spec`` with its network quantised by PT2E: int8 weights
    (symmetric, per output channel) and uint8 activations (per tensor, ranges observed on
    ``calibration`` by the X86 quantizer's histogram observers) around every convolution and
    linear layer but the heads. The input's normalisation, the heads and the decode (the
    Cayley map's matrix products) stay in float32.

    The network is exported with a symbolic batch and calibrated once, in fixed chunks of
    ``CALIBRATION_BATCH`` rows, so every batch bucket compiled from it has the same scales.

    Shapes: ``calibration`` ``(N, C, S, S)`` float32 crop pairs in [0, 1]. With ``mirror``
    (``True`` or views) the graph is the averaged step (every pass's input calibrates too).
    """
    with _quiet_torchao():
        from torchao.quantization.pt2e.quantize_pt2e import convert_pt2e, prepare_pt2e

        # Importing the quantizer registers the inductor passes that fuse its patterns
        # into oneDNN int8 kernels.
        from torchao.quantization.pt2e.quantizer import x86_inductor_quantizer as xiq

    quantizer = xiq.X86InductorQuantizer()
    quantizer.set_global(xiq.get_default_x86_inductor_quantization_config())
    # The heads (512 -> 16, 8 k MACs) stay float32: quantising their input and weights put
    # most of the error onto the outputs (docs/RESULTS.md, Inference).
    quantizer.set_module_name_qconfig("spec.head", None)
    spec = copy.deepcopy(spec)
    for i, m in enumerate(spec.layers):  # the quantizer matches nn.Linear by exact type
        if isinstance(m, FlattenLinear):
            lin = nn.Linear(m.in_features, m.out_features)
            lin.load_state_dict(m.state_dict())
            spec.layers[i] = nn.Sequential(nn.Flatten(1), lin)
    graph = _Graph(spec, torch.float32, mirror).eval()
    if graph.passes > 1:
        calibration = view_inputs(calibration, graph.views)
    crops = (calibration - graph.mean).contiguous(memory_format=torch.channels_last)
    example = crops[torch.arange(2) % len(crops)]  # batch 2: 1 would specialise the batch
    batch = {0: torch.export.Dim("batch", min=1, max=1 << 16)}
    with torch.no_grad():  # the inductor patterns match inference graphs only
        net = torch.export.export(graph.net, (example,), dynamic_shapes=(batch,)).module()
        prepared = prepare_pt2e(net, quantizer)
        for chunk in crops.split(CALIBRATION_BATCH):
            prepared(chunk)
        graph.net = convert_pt2e(prepared)
    return graph  # in eval mode (exported modules have no train / eval switch)
