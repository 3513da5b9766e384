"""The optimised CPU inference path (``inference.mode: fast``).

Three steps, each measured by ``benchmarks/bench_inference.py``:

1. :func:`swifttrack.models.specialise`: an exact rewrite for the fixed crop size (BN
   folded, kernel taps that only read zero padding dropped, 1 x 1-output convs as
   ``Linear``, the four heads as one ``Linear``): FlowNetS@64 full reads 13.8 M instead
   of 24.9 M parameters.
2. bfloat16 weights and channels_last activations; the input's normalisation and cast and
   the output's decode are in the compiled graph too: the 16 raw head outputs are cast
   back to float32 before the closed-form Cayley map, so ``R_delta`` is an exact float32
   rotation.
3. Compilation with inductor freezing (weights folded as constants, pre-packed for
   oneDNN; on CPUs with AVX512-BF16 or AMX the convolutions and GEMMs run as bf16
   kernels), by one of two backends:

   - ``aoti`` (default): AOTInductor (``torch.export`` + ``aoti_compile_and_package``), a
     shared library called from C++: no Dynamo guards and no Python wrapper per call,
     the lowest batch-1 latency. One package per batch bucket, cached on disk under
     ``cache_dir`` by a hash of the weights, the architecture, the bucket and the torch
     version, so a second run loads it in milliseconds instead of compiling (~15 s).
   - ``compile``: ``torch.compile(dynamic=False)``, compiled in-process per bucket.

Batches are padded with zeros up to the next power-of-two bucket (1, 2, 4, ... up to
``max_bucket``; larger batches run in chunks), so a tracker whose object count changes
compiles a handful of sizes, not one per count. Samples are independent (eval mode), so
the padding does not change the real rows.

Outputs match the fp32 model to bf16 precision (8-bit mantissa: about 1e-2 of the outputs'
scale; the benchmark prints the max abs difference, the tests allow 5e-2).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import tempfile
from pathlib import Path

import torch
from torch import nn

from swifttrack.geometry import rotation_from_raw
from swifttrack.models import HEADS, SwiftTrack, specialise

log = logging.getLogger(__name__)

FAST_BACKENDS: tuple[str, ...] = ("aoti", "compile")


class _Graph(nn.Module):
    """What is compiled: fp32 input -> normalise, cast, channels_last -> network -> decode.

    Shapes: ``(B, C, S, S)`` float32 in [0, 1] -> ``raw (B, 16)`` float32 and
    ``R_delta (B, 3, 3)`` float32, the rotation head through the closed-form Cayley map.
    """

    def __init__(self, spec: nn.Module, dtype: torch.dtype) -> None:
        super().__init__()
        self.register_buffer("mean", spec.input_mean.float().clone(), persistent=False)
        self.spec = spec.to(dtype=dtype, memory_format=torch.channels_last)
        self.dtype = dtype
        self.rot = slice(sum(HEADS.values()) - HEADS["rot_raw"], sum(HEADS.values()))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, C, S, S) float32 -> (B, 16) raw, (B, 3, 3) R_delta."""
        xb = (x - self.mean).to(self.dtype).contiguous(memory_format=torch.channels_last)
        raw = self.spec.forward_normalised(xb).float()  # (B, 16)
        return raw, rotation_from_raw(raw[:, self.rot])


def _bucket(n: int, max_bucket: int) -> int:
    """The smallest power of two >= n, at most ``max_bucket``."""
    b = 1
    while b < n and b < max_bucket:
        b *= 2
    return b


def _weights_hash(module: nn.Module) -> str:
    """sha256 over the architecture and every parameter / buffer's bytes."""
    h = hashlib.sha256(repr(module).encode())
    for name, t in list(module.state_dict().items()):
        h.update(name.encode())
        h.update(str((tuple(t.shape), t.dtype)).encode())
        h.update(t.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()[:16]


class FastInference:
    """An optimised inference callable for a trained SwiftTrack network (CPU).

    Args:
        model: the trained network (CPU); not modified.
        backend: ``"aoti"`` (AOTInductor, default) or ``"compile"`` (torch.compile).
        dtype: weight and activation dtype (bfloat16; float32 for an fp32 compiled path).
        cache_dir: where ``aoti`` keeps its packages (``<hash>_b<bucket>.pt2``); None = a
            temporary folder removed with this object.
        max_bucket: the largest compiled batch; larger batches run in chunks of it.
        warmup_batch: batch size compiled at construction (failures surface here).

    Call:
        ``fn(x)`` with ``x: (B, 6, S, S)`` float32 crop pairs in [0, 1] returns the dict of
        :meth:`SwiftTrack.forward` (float32): ``centre`` (B, 2), ``size`` (B, 2),
        ``trans`` (B, 3), ``rot_raw`` (B, 9), ``R_delta`` (B, 3, 3).

    Raises:
        ValueError: unknown backend, or ``max_bucket`` < 1.
        RuntimeError: compilation failed (the message names the backend and the model).
    """

    def __init__(
        self,
        model: SwiftTrack,
        backend: str = "aoti",
        dtype: torch.dtype = torch.bfloat16,
        cache_dir: str | os.PathLike[str] | None = None,
        max_bucket: int = 64,
        warmup_batch: int = 1,
    ) -> None:
        if backend not in FAST_BACKENDS:
            raise ValueError(f"Unknown fast backend {backend!r}; backends: {list(FAST_BACKENDS)}.")
        if max_bucket < 1:
            raise ValueError(f"max_bucket must be >= 1, but got {max_bucket=}.")
        self.backend = backend
        self.dtype = dtype
        self.max_bucket = max_bucket
        self.name = f"{model.backbone_name!r}@{model.input_size}"
        self.in_chs, self.input_size = model.in_chs, model.input_size
        self.net = _Graph(specialise(model.cpu()), dtype).eval()
        self._tmp: tempfile.TemporaryDirectory | None = None
        if cache_dir is None and backend == "aoti":
            self._tmp = tempfile.TemporaryDirectory(prefix="swifttrack_aoti_")
            cache_dir = self._tmp.name
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self._key = _weights_hash(self.net) if backend == "aoti" else ""
        self._runners: dict[int, object] = {}
        self(torch.rand(warmup_batch, self.in_chs, self.input_size, self.input_size))

    def _compile(self, bucket: int):
        import torch._inductor.config as inductor_config

        example = torch.rand(bucket, self.in_chs, self.input_size, self.input_size)
        try:
            if self.backend == "compile":
                compiled = torch.compile(self.net, backend="inductor", dynamic=False)

                def run(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
                    with inductor_config.patch(freezing=True):
                        return compiled(x)

                run(example)
                return run
            return self._aoti(bucket, example, inductor_config)
        except Exception as err:
            raise RuntimeError(
                f"fast inference ({self.backend}) failed to compile {self.name} for batch "
                f"{bucket}: {type(err).__name__}: {err}"
            ) from err

    def _aoti(self, bucket: int, example: torch.Tensor, inductor_config):
        import torch._inductor

        assert self.cache_dir is not None
        tag = f"{self._key}_{str(self.dtype).removeprefix('torch.')}_b{bucket}"
        path = self.cache_dir / f"{tag}_torch{torch.__version__.replace('+', '_')}.pt2"
        if not path.is_file():
            self.cache_dir.mkdir(parents=True, exist_ok=True)
            log.info("AOTInductor: compiling %s for batch %d -> %s", self.name, bucket, path)
            ep = torch.export.export(self.net, (example,))
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.pt2")
            try:
                with inductor_config.patch(freezing=True):
                    torch._inductor.aoti_compile_and_package(ep, package_path=str(tmp))
                os.replace(tmp, path)  # atomic: a concurrent process sees all or nothing
            finally:
                with contextlib.suppress(FileNotFoundError):
                    tmp.unlink()
        return torch._inductor.aoti_load_package(str(path))  # runner(x) -> [raw, R]

    def _run(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B <= max_bucket, C, S, S) float32 -> (B, 16) raw, (B, 3, 3) R_delta."""
        n = x.shape[0]
        bucket = _bucket(n, self.max_bucket)
        run = self._runners.get(bucket)
        if run is None:
            run = self._runners[bucket] = self._compile(bucket)
        if n < bucket:
            x = torch.cat([x, x.new_zeros((bucket - n, *x.shape[1:]))])
        raw, R = run(x.contiguous())
        return (raw[:n], R[:n]) if n < bucket else (raw, R)

    def __call__(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        S = self.input_size
        if x.dim() != 4 or tuple(x.shape[1:]) != (self.in_chs, S, S):
            raise ValueError(
                f"fast inference for {self.name} expects input (B, {self.in_chs}, {S}, {S}), "
                f"but got shape {tuple(x.shape)}."
            )
        x = x.float()
        with torch.no_grad():
            if len(x) <= self.max_bucket:
                raw, R = self._run(x)
            else:
                parts = [
                    self._run(x[i : i + self.max_bucket]) for i in range(0, len(x), self.max_bucket)
                ]
                raw, R = torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])
        out = dict(zip(HEADS, raw.split(list(HEADS.values()), dim=1), strict=True))
        out["R_delta"] = R
        return out


def fast_inference(
    model: SwiftTrack,
    backend: str = "aoti",
    dtype: torch.dtype = torch.bfloat16,
    cache_dir: str | os.PathLike[str] | None = None,
    warmup_batch: int = 1,
) -> FastInference:
    """The optimised inference callable; see :class:`FastInference`."""
    return FastInference(
        model, backend=backend, dtype=dtype, cache_dir=cache_dir, warmup_batch=warmup_batch
    )
