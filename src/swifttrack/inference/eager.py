"""The uncompiled and ``torch.compile`` pairs of a network: ``eager_fp32`` (the reference),
``compile_fp32`` and the dropped ``eager_bf16`` (kept for the benchmark's figure), and
:func:`export_inference`, their old one-string entry.

Unlike :mod:`~swifttrack.inference.compiled`, these run on any device and any batch without
buckets: ``eager_fp32`` is the model itself, the others its exact specialisation.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Callable

import torch
from torch import nn

from swifttrack.inference.settings import ALIASES, Combination
from swifttrack.inference.specialise import specialise
from swifttrack.models import SwiftTrack

log = logging.getLogger(__name__)

InferenceFn = Callable[[torch.Tensor], dict[str, torch.Tensor]]


def eager_fp32(model: SwiftTrack) -> InferenceFn:
    """The model itself, put in eval mode, under ``torch.no_grad``."""
    model.eval()

    def eager_fn(x: torch.Tensor) -> dict[str, torch.Tensor]:
        with torch.no_grad():
            return model(x)

    return eager_fn


def _specialised(model: SwiftTrack) -> nn.Module:
    """The exact specialisation (BN folded, padding-only taps dropped), or an eval copy of a
    backbone it cannot read."""
    try:
        return specialise(model)
    except ValueError as err:  # e.g. a registered backbone with its own forward
        log.info("export_inference: %s; using an unspecialised copy.", err)
        return copy.deepcopy(model).eval()


def eager_bf16(model: SwiftTrack) -> InferenceFn:
    """The specialised network, weights in bfloat16 and channels_last; the input is cast
    once; the head outputs are cast back to float32 before the Cayley map, so ``R_delta`` is
    an exact float32 rotation. Head outputs differ from fp32 by up to ~1.5 % of their
    scale (bf16 has an 8-bit mantissa)."""
    m = _specialised(model).to(dtype=torch.bfloat16, memory_format=torch.channels_last)

    def bf16_fn(x: torch.Tensor) -> dict[str, torch.Tensor]:
        with torch.no_grad():
            xb = x.to(dtype=torch.bfloat16, memory_format=torch.channels_last)
            raw = m.forward_heads(xb).float()  # (B, 16)
            return m.outputs_from_heads(raw)

    return bf16_fn


def compile_fp32(model: SwiftTrack) -> InferenceFn:
    """``torch.compile`` (inductor) of the specialised fp32 copy, with inductor freezing and
    ``torch.no_grad``; compiled on a warm-up call here, so failures surface here.

    Raises:
        RuntimeError: ``torch.compile`` is unavailable or compilation fails.
    """
    m = _specialised(model)
    try:
        import torch._inductor.config as inductor_config

        # Dynamo guards on each specialised copy's buffers, and every copy compiled in one
        # process (the benchmark's and auto's candidates) adds an entry to the one cache of
        # its forward: past ``recompile_limit`` it would silently run eager. A fresh cache
        # per build keeps each build compiled (earlier compiled functions recompile if
        # called again).
        torch._dynamo.reset()
        compiled = torch.compile(m, backend="inductor")
    except Exception as err:
        raise RuntimeError(f"torch.compile (inductor) is unavailable: {err}") from err

    def compiled_fn(x: torch.Tensor) -> dict[str, torch.Tensor]:
        with torch.no_grad(), inductor_config.patch(freezing=True):
            return compiled(x)

    p = next(m.parameters())
    example = torch.rand(1, m.in_chs, m.input_size, m.input_size, device=p.device)
    try:
        compiled_fn(example)
    except Exception as err:
        raise RuntimeError(
            f"torch.compile (inductor) failed for {m.backbone_name!r}@{m.input_size}: {err}"
        ) from err
    return compiled_fn


#: The pairs this module builds, each by one function.
EXPORTED: dict[Combination, Callable[[SwiftTrack], InferenceFn]] = {
    Combination("eager", "fp32"): eager_fp32,
    Combination("eager", "bf16"): eager_bf16,
    Combination("compile", "fp32"): compile_fp32,
}


def export_inference(model: SwiftTrack, mode: str) -> InferenceFn:
    """An inference callable for a trained network, by an old mode name: ``eager``
    (:func:`eager_fp32`), ``bf16`` (:func:`eager_bf16`) or ``compile`` (:func:`compile_fp32`).

    Returns:
        ``fn(x: (B, in_chs, S, S) float32 in [0, 1]) -> dict`` as :meth:`SwiftTrack.forward`.

    Raises:
        ValueError: unknown mode (the message lists the modes).
        RuntimeError: ``compile`` is unavailable or compilation fails.
    """
    modes = [m for m, pair in ALIASES.items() if pair in EXPORTED]
    if mode not in modes:
        raise ValueError(f"Unknown export mode {mode!r}; modes: {modes}.")
    return EXPORTED[ALIASES[mode]](model)
