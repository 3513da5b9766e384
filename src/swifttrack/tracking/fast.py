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
     ``cache_dir`` by a hash of the weights, the architecture, the compiled code
     (:data:`CODE_HASH`), the bucket and the torch version, so a second run loads it in
     milliseconds instead of compiling (~15 s).
   - ``compile``: ``torch.compile(dynamic=False)``, compiled in-process per bucket.

Batches are padded with zeros up to the next bucket (1, 2, 3, 4, 6, 8, 12, 16, ...: powers
of two and 1.5 times them, up to ``max_bucket``; larger batches run in chunks; padding
costs at most a third of a batch's compute), so a tracker whose object count changes
compiles a handful of sizes, not one per count. Samples are independent (eval mode), so
the padding does not change the real rows.

Outputs match the fp32 model to bf16 precision (8-bit mantissa: about 1e-2 of the outputs'
scale; the benchmark prints the max abs difference, the tests allow 5e-2).

Weights (``weights``): ``bf16``; ``int8``, weight-only int8 in the layers whose GEMM has at
most 4 rows (memory-bound); ``w8a8``, every convolution and linear layer in int8, weights
and activations, by torchao's PT2E flow and X86 quantizer, which inductor lowers to
oneDNN's u8 x s8 kernels (AVX512-VNNI: twice bf16's MACs per instruction). The activation
scales are calibrated once on crop pairs (in tracking:
:func:`~swifttrack.tracking.pipeline.split_calibration`, the training split's ground truth);
the heads stay float32, which keeps the outputs as close to fp32 as bf16's (the tests
allow 5e-2 of the scale).
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import inspect
import logging
import os
import tempfile
import warnings
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from swifttrack.geometry import rotation_from_raw
from swifttrack.models import HEADS, SwiftTrack, specialise
from swifttrack.models._specialise import FlattenLinear

log = logging.getLogger(__name__)


def _code_hash() -> str:
    """sha256 of the sources whose code is compiled into a package: this module (the graph,
    the int8 and w8a8 recipes), the specialised network's and the rotation decode's."""
    h = hashlib.sha256()
    for fn in (_code_hash, specialise, rotation_from_raw):
        h.update(Path(inspect.getsourcefile(fn)).read_bytes())
    return h.hexdigest()[:8]


# A change to what is compiled, or how, must not load a package built by the old code.
CODE_HASH = _code_hash()

FAST_BACKENDS: tuple[str, ...] = ("aoti", "compile")
FAST_WEIGHTS: tuple[str, ...] = ("bf16", "int8", "w8a8")


class _Normalised(nn.Module):
    """``spec.forward_normalised`` as a module: (B, C, S, S) input minus its mean -> (B, 16)."""

    def __init__(self, spec: nn.Module) -> None:
        super().__init__()
        self.spec = spec

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, S, S) -> (B, 16) raw head outputs."""
        return self.spec.forward_normalised(x)


class _Graph(nn.Module):
    """What is compiled: fp32 input -> normalise, cast, channels_last -> network -> decode.

    ``net`` (``spec`` in ``dtype``, channels_last) maps the normalised input to the 16 raw
    outputs; w8a8 replaces it by its quantised network, which the decode stays outside of.

    Shapes: ``(B, C, S, S)`` float32 in [0, 1] -> ``raw (B, 16)`` float32 and
    ``R_delta (B, 3, 3)`` float32, the rotation head through the closed-form Cayley map.
    """

    def __init__(self, spec: nn.Module, dtype: torch.dtype) -> None:
        super().__init__()
        self.register_buffer("mean", spec.input_mean.float().clone(), persistent=False)
        self.net = _Normalised(spec.to(dtype=dtype, memory_format=torch.channels_last))
        self.dtype = dtype
        self.rot = slice(sum(HEADS.values()) - HEADS["rot_raw"], sum(HEADS.values()))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, C, S, S) float32 -> (B, 16) raw, (B, 3, 3) R_delta."""
        xb = (x - self.mean).to(self.dtype).contiguous(memory_format=torch.channels_last)
        raw = self.net(xb).float()  # (B, 16)
        return raw, rotation_from_raw(raw[:, self.rot])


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


CALIBRATION_BATCH = 16  # rows per calibration forward pass (w8a8)


def _w8a8(spec: nn.Module, calibration: torch.Tensor) -> nn.Module:
    """The :class:`_Graph` of ``spec`` with its network quantised by PT2E: int8 weights
    (symmetric, per output channel) and uint8 activations (per tensor, ranges observed on
    ``calibration`` by the X86 quantizer's histogram observers) around every convolution and
    linear layer but the heads. The input's normalisation, the heads and the decode (the
    Cayley map's matrix products) stay in float32.

    The network is exported with a symbolic batch and calibrated once, in fixed chunks of
    ``CALIBRATION_BATCH`` rows, so every batch bucket compiled from it has the same scales.

    Shapes: ``calibration`` ``(N, C, S, S)`` float32 crop pairs in [0, 1].
    """
    with _quiet_torchao():
        from torchao.quantization.pt2e.quantize_pt2e import convert_pt2e, prepare_pt2e

        # Importing the quantizer registers the inductor passes that fuse its patterns
        # into oneDNN int8 kernels.
        from torchao.quantization.pt2e.quantizer import x86_inductor_quantizer as xiq

    quantizer = xiq.X86InductorQuantizer()
    quantizer.set_global(xiq.get_default_x86_inductor_quantization_config())
    # The heads (512 -> 16, 8 k MACs) stay float32: quantising their input and weights put
    # most of the error onto the outputs (a trained compact model on real crops: 3.3e-3 of
    # the outputs' scale quantised, 6.9e-4 kept; bf16's is 3.3e-3).
    quantizer.set_module_name_qconfig("spec.head", None)
    spec = copy.deepcopy(spec)
    for i, m in enumerate(spec.layers):  # the quantizer matches nn.Linear by exact type
        if isinstance(m, FlattenLinear):
            lin = nn.Linear(m.in_features, m.out_features)
            lin.load_state_dict(m.state_dict())
            spec.layers[i] = nn.Sequential(nn.Flatten(1), lin)
    graph = _Graph(spec, torch.float32).eval()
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


def _bucket(n: int, max_bucket: int) -> int:
    """The smallest bucket >= n (1, 2, 3, 4, 6, 8, 12, ...: 2^k and 3 * 2^k), at most
    ``max_bucket``. Padding wastes at most a third of a batch's compute, not half."""
    k = 1
    while True:
        for b in (k, 3 * k // 2) if k > 1 else (1,):
            if b >= n or b >= max_bucket:
                return min(b, max_bucket)
        k *= 2


def _hash_tensor(h, t: torch.Tensor) -> None:
    """Feed a tensor's shape, dtype and bytes to the sha256 ``h``."""
    h.update(str((tuple(t.shape), t.dtype)).encode())
    flat = t.detach().cpu().contiguous().flatten()  # stride 1 also for (O, C, 1, 1)
    h.update(flat.view(torch.uint8).numpy().tobytes())


def _tensor_hash(t: torch.Tensor) -> str:
    """sha256 of a tensor's shape, dtype and bytes (16 hex digits)."""
    h = hashlib.sha256()
    _hash_tensor(h, t)
    return h.hexdigest()[:16]


def _weights_hash(module: nn.Module) -> str:
    """sha256 over the architecture and every parameter / buffer's bytes (non-persistent
    buffers such as ``input_mean`` included)."""
    h = hashlib.sha256(repr(module).encode())
    for name, t in [*module.named_parameters(), *module.named_buffers()]:
        h.update(name.encode())
        _hash_tensor(h, t)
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
        weights: ``"bf16"`` (all weights in ``dtype``) or ``"int8"``: the layers whose GEMM
            has at most ``INT8_MAX_ROWS`` rows in a bucket (at batch 1: FlowNetS@64's
            conv5, conv5_1, conv6, conv6_1 and both fc layers, 73 % of its weights) read
            int8 weights with per-channel scales (:class:`Int8Linear`); the outputs move
            further from fp32's (the benchmark prints by how much). ``"w8a8"``: every
            convolution and linear layer in int8 (weights per output channel, activations
            per tensor with scales calibrated on ``calibration``; torchao's PT2E flow and
            X86 quantizer, oneDNN's VNNI int8 kernels; the heads stay float32): the
            fastest for the full model.
        calibration: ``(N, C, S, S)`` float32 crop pairs in [0, 1] like those the network
            will see (``weights="w8a8"`` only, where it is required): the activation ranges
            are observed on them. Part of the package's cache key.

    Call:
        ``fn(x)`` with ``x: (B, 6, S, S)`` float32 crop pairs in [0, 1] returns the dict of
        :meth:`SwiftTrack.forward` (float32): ``centre`` (B, 2), ``size`` (B, 2),
        ``trans`` (B, 3), ``rot_raw`` (B, 9), ``R_delta`` (B, 3, 3).

    Raises:
        ValueError: unknown backend or weights, ``max_bucket`` < 1, or ``calibration``
            missing for ``w8a8``, given for other weights, or of the wrong shape.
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
        weights: str = "bf16",
        calibration: torch.Tensor | None = None,
    ) -> None:
        if backend not in FAST_BACKENDS:
            raise ValueError(f"Unknown fast backend {backend!r}; backends: {list(FAST_BACKENDS)}.")
        if weights not in FAST_WEIGHTS:
            raise ValueError(f"Unknown fast weights {weights!r}; choices: {list(FAST_WEIGHTS)}.")
        if max_bucket < 1:
            raise ValueError(f"max_bucket must be >= 1, but got {max_bucket=}.")
        self.backend = backend
        self.dtype = dtype
        self.max_bucket = max_bucket
        self.name = f"{model.backbone_name!r}@{model.input_size}"
        self.in_chs, self.input_size = model.in_chs, model.input_size
        self.weights = weights
        self._calibration = self._check_calibration(calibration)
        self._spec = specialise(model).cpu()  # float32, exact; the model stays where it is
        # bf16: one graph for every bucket, built now; w8a8: one for every bucket, quantised
        # by graph() when a package is first compiled; int8: one per bucket (self._nets).
        self.net = _Graph(copy.deepcopy(self._spec), dtype).eval() if weights == "bf16" else None
        self._tmp: tempfile.TemporaryDirectory | None = None
        if cache_dir is None and backend == "aoti":
            self._tmp = tempfile.TemporaryDirectory(prefix="swifttrack_aoti_")
            cache_dir = self._tmp.name
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        # The float32 weights (and w8a8's calibration crops) identify the package, with this
        # file's code (what it compiles, how it quantises); dtype and weights are in its name.
        self._key = ""
        if backend == "aoti":
            self._key = f"{_weights_hash(self._spec)}_{CODE_HASH}"
            if self._calibration is not None:
                self._key += "_" + _tensor_hash(self._calibration)
        self._nets: dict[int, nn.Module] = {}
        self._runners: dict[int, object] = {}
        self(torch.rand(warmup_batch, self.in_chs, self.input_size, self.input_size))

    def _check_calibration(self, calibration: torch.Tensor | None) -> torch.Tensor | None:
        """The calibration crops as float32 ``(N, C, S, S)``, or None where not used."""
        if self.weights != "w8a8":
            if calibration is not None:
                raise ValueError(
                    f"calibration is used by weights='w8a8' only, not {self.weights!r}."
                )
            return None
        S, C = self.input_size, self.in_chs
        if calibration is None:
            raise ValueError(
                f"weights='w8a8' needs calibration crops (N, {C}, {S}, {S}) for {self.name}."
            )
        if (
            calibration.dim() != 4
            or tuple(calibration.shape[1:]) != (C, S, S)
            or not len(calibration)
        ):
            raise ValueError(
                f"calibration for {self.name} must be (N >= 1, {C}, {S}, {S}), "
                f"but got shape {tuple(calibration.shape)}."
            )
        return calibration.detach().float().cpu().contiguous()

    def graph(self, bucket: int) -> nn.Module:
        """The module compiled for batch ``bucket`` (int8's layers depend on the bucket)."""
        if self.net is None and self.weights == "w8a8":  # once, for the first uncached bucket
            log.info("fast inference: w8a8 %s, %d calibration crops", self.name,
                     len(self._calibration))  # fmt: skip
            self.net = _w8a8(self._spec, self._calibration)
        if self.net is not None:
            return self.net
        if bucket not in self._nets:
            spec = copy.deepcopy(self._spec)
            n = _int8_small_gemms(spec, bucket)
            log.info("fast inference: %d int8 layers in %s at batch %d", n, self.name, bucket)
            self._nets[bucket] = _Graph(spec, self.dtype).eval()
        return self._nets[bucket]

    def _compile(self, bucket: int):
        import torch._inductor.config as inductor_config

        example = torch.rand(bucket, self.in_chs, self.input_size, self.input_size)
        try:
            if self.backend == "compile":
                compiled = torch.compile(self.graph(bucket), backend="inductor", dynamic=False)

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
        tag = f"{self._key}_{str(self.dtype).removeprefix('torch.')}_{self.weights}_b{bucket}"
        path = self.cache_dir / f"{tag}_torch{torch.__version__.replace('+', '_')}.pt2"
        if not path.is_file():
            self.cache_dir.mkdir(parents=True, exist_ok=True)
            log.info("AOTInductor: compiling %s for batch %d -> %s", self.name, bucket, path)
            ep = torch.export.export(self.graph(bucket), (example,))
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.pt2")
            try:
                with inductor_config.patch(freezing=True), warnings.catch_warnings():
                    # inductor's int8 lowering copies a tensor with torch.tensor (w8a8).
                    warnings.filterwarnings("ignore", "To copy construct from a tensor")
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
    weights: str = "bf16",
    calibration: torch.Tensor | None = None,
) -> FastInference:
    """The optimised inference callable; see :class:`FastInference`."""
    return FastInference(
        model,
        backend=backend,
        dtype=dtype,
        cache_dir=cache_dir,
        warmup_batch=warmup_batch,
        weights=weights,
        calibration=calibration,
    )
