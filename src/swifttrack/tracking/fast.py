"""The optimised CPU inference path (``inference.mode: fast``).

``torch.compile`` (inductor) of a bf16, channels_last eval copy of the network's
``forward_heads`` with ``torch._inductor.config.freezing = True`` (weights folded as
constants and pre-packed for oneDNN), under ``torch.no_grad``; the 16 raw head outputs are
cast back to float32 before the Cayley map, so ``R_delta`` is an exact float32 rotation.
On CPUs with AVX512-BF16 / AMX the convolutions and linears run as bf16 oneDNN kernels.
Compiled for the batch size of the warm-up call and recompiled (dynamic=False) per new
batch size; a tracker sees a handful of sizes (1..N objects).

Outputs match the fp32 model to bf16 precision (8-bit mantissa: about 1e-2 of the
outputs' scale); ``benchmarks/bench_inference.py`` prints the max abs difference.
"""

from __future__ import annotations

import copy
import logging

import torch

from swifttrack.models import SwiftTrack

log = logging.getLogger(__name__)


def fast_inference(
    model: SwiftTrack,
    dtype: torch.dtype = torch.bfloat16,
    mode: str | None = None,
    warmup_batch: int = 1,
):
    """An optimised inference callable.

    Args:
        model: the trained network (CPU).
        dtype: weight and activation dtype (bfloat16; float32 for a pure-compile path).
        mode: ``torch.compile`` mode (None = default; ``"max-autotune-no-cudagraphs"``
            benchmarks GEMM templates at compile time: slower to compile).
        warmup_batch: batch size compiled at export time (failures surface here).

    Returns:
        ``fn(x: (B, 6, S, S) float32 in [0, 1]) -> dict`` as :meth:`SwiftTrack.forward`.

    Raises:
        RuntimeError: compilation failed.
    """
    import torch._inductor.config as inductor_config

    m = copy.deepcopy(model).eval().to(dtype=dtype, memory_format=torch.channels_last)
    for p in m.parameters():
        p.requires_grad_(False)
    kw = {"backend": "inductor", "dynamic": False}
    if mode:
        kw["mode"] = mode
    heads = torch.compile(m.forward_heads, **kw)

    def fn(x: torch.Tensor) -> dict[str, torch.Tensor]:
        with torch.no_grad(), inductor_config.patch(freezing=True):
            xb = x.to(dtype=dtype).contiguous(memory_format=torch.channels_last)
            raw = heads(xb).float()  # (B, 16)
            return SwiftTrack.outputs_from_heads(raw)

    example = torch.rand(warmup_batch, m.in_chs, m.input_size, m.input_size)
    try:
        fn(example)
    except Exception as err:
        raise RuntimeError(
            f"fast inference compile failed for {m.backbone_name!r}@{m.input_size}: {err}"
        ) from err
    return fn
