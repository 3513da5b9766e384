"""The compiled backends (``backend: aoti | compile``) of a specialised network.

The network is first rewritten exactly for its crop size
(:func:`~swifttrack.inference.specialise.specialise`), its weights stored as ``weights``
says (:mod:`~swifttrack.inference.quantise`), and the whole call, normalisation to decode
(:mod:`~swifttrack.inference.graph`), compiled with inductor freezing (weights folded as
constants and pre-packed for oneDNN):

- ``aoti``: AOTInductor (``torch.export`` + ``aoti_compile_and_package``), a shared
  library called from C++: no Dynamo guards and no Python wrapper per call. One package
  per batch bucket, cached on disk under ``cache_dir`` by a hash of the weights, the
  architecture, the compiled code (:data:`CODE_HASH`), the bucket and the torch version,
  so a second run loads it instead of compiling.
- ``compile``: ``torch.compile(dynamic=False)``, compiled in-process per bucket.

Batches are padded with zeros up to the next bucket (1, 2, 3, 4, 6, 8, 12, 16, ...: powers
of two and 1.5 times them, up to ``max_bucket``; larger batches run in chunks), so a
tracker whose object count changes compiles a handful of sizes, not one per count, and
padding costs at most a third of a batch. Samples are independent (eval mode), so the
padding does not change the real rows.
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
from torch import nn

from swifttrack.geometry import rotation_from_raw
from swifttrack.inference import graph as _graph_module
from swifttrack.inference import quantise as _quantise_module
from swifttrack.inference.calibration import check_calibration
from swifttrack.inference.graph import _Graph, check_input, in_chunks, outputs
from swifttrack.inference.quantise import _int8_small_gemms, _w8a8
from swifttrack.inference.settings import BACKENDS, WEIGHTS
from swifttrack.inference.specialise import specialise
from swifttrack.models import SwiftTrack
from swifttrack.models.mirror import as_views, view_passes

log = logging.getLogger(__name__)


def _code_hash() -> str:
    """sha256 of the sources whose code is compiled into a package: this module, the graph,
    the int8 and w8a8 recipes, the specialised network's and the rotation decode's."""
    h = hashlib.sha256()
    for obj in (_code_hash, _graph_module, _quantise_module, specialise, rotation_from_raw):
        h.update(Path(inspect.getsourcefile(obj)).read_bytes())
    return h.hexdigest()[:8]


# A change to what is compiled, or how, must not load a package built by the old code.
CODE_HASH = _code_hash()
COMPILED_BACKENDS = tuple(b for b in BACKENDS if b != "eager")  # what FastInference runs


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
    """A compiled inference callable for a trained SwiftTrack network (CPU).

    Args:
        model: the trained network (CPU); not modified.
        backend: ``"aoti"`` (AOTInductor, default) or ``"compile"`` (torch.compile).
        dtype: activation dtype of ``bf16`` and ``int8`` (bfloat16).
        cache_dir: where ``aoti`` keeps its packages (``<hash>_b<bucket>.pt2``); None = a
            temporary folder removed with this object.
        max_bucket: the largest compiled batch; larger batches run in chunks of it.
        warmup_batch: batch size compiled at construction (failures surface here).
        weights: one of :data:`~swifttrack.inference.settings.WEIGHTS`: ``"fp32"`` and
            ``"bf16"`` (every weight in that dtype); ``"int8"``: the layers whose GEMM has
            at most ``INT8_MAX_ROWS`` rows in a bucket read int8 weights with per-channel
            scales (:class:`~swifttrack.inference.quantise.Int8Linear`), the rest bf16;
            ``"w8a8"``: every convolution and linear layer but the heads in int8, weights
            and activations (:func:`~swifttrack.inference.quantise._w8a8`).
        calibration: ``(N, C, S, S)`` float32 crop pairs in [0, 1] like those the network
            will see (``weights="w8a8"`` only, where it is required): the activation ranges
            are observed on them. Part of the package's cache key.
        mirror: compile the averaged step: ``True`` the left-right mirror
            (``model.mirror``), or views (:func:`~swifttrack.models.mirror.views`, with
            ``model.reverse`` the time reversal too); a call of batch B runs every pass as
            one batch of P * B in one graph (:class:`~swifttrack.inference.graph._Graph`).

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
        mirror: bool | tuple[str, ...] = False,
    ) -> None:
        if backend not in COMPILED_BACKENDS:
            raise ValueError(
                f"Unknown compiled backend {backend!r}; backends: {list(COMPILED_BACKENDS)}."
            )
        if weights not in WEIGHTS:
            raise ValueError(f"Unknown weights {weights!r}; weights: {list(WEIGHTS)}.")
        if max_bucket < 1:
            raise ValueError(f"max_bucket must be >= 1, but got {max_bucket=}.")
        self.backend = backend
        self.dtype = torch.float32 if weights == "fp32" else dtype
        self.max_bucket = max_bucket
        self.name = f"{model.backbone_name!r}@{model.input_size}"
        self.in_chs, self.input_size = model.in_chs, model.input_size
        self.weights = weights
        self.mirror = as_views(mirror)
        self._calibration = self._check_calibration(calibration)
        self._spec = specialise(model).cpu()  # float32, exact; the model stays where it is
        # fp32 / bf16: one graph for every bucket, built now; w8a8: one for every bucket,
        # quantised by graph() when a package is first compiled; int8: one per bucket.
        plain = weights in ("fp32", "bf16")
        self.net = (
            _Graph(copy.deepcopy(self._spec), self.dtype, self.mirror).eval() if plain else None
        )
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
        if self.weights == "w8a8":
            return check_calibration(calibration, self.in_chs, self.input_size, self.name)
        if calibration is not None:
            raise ValueError(f"calibration is used by weights='w8a8' only, not {self.weights!r}.")
        return None

    def graph(self, bucket: int) -> nn.Module:
        """The module compiled for batch ``bucket`` (int8's layers depend on the bucket)."""
        if self.net is None and self.weights == "w8a8":  # once, for the first uncached bucket
            log.info("compiled inference: w8a8 %s, %d calibration crops", self.name,
                     len(self._calibration))  # fmt: skip
            self.net = _w8a8(self._spec, self._calibration, self.mirror)
        if self.net is not None:
            return self.net
        if bucket not in self._nets:
            spec = copy.deepcopy(self._spec)
            rows = bucket * len(view_passes(self.mirror))  # each view pass adds the GEMMs' rows
            n = _int8_small_gemms(spec, rows)
            log.info("compiled inference: %d int8 layers in %s at batch %d", n, self.name, rows)
            self._nets[bucket] = _Graph(spec, self.dtype, self.mirror).eval()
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
                f"compiled inference ({self.backend}) failed to compile {self.name} for batch "
                f"{bucket}: {type(err).__name__}: {err}"
            ) from err

    def _aoti(self, bucket: int, example: torch.Tensor, inductor_config):
        import torch._inductor

        assert self.cache_dir is not None
        tag = f"{self._key}_{str(self.dtype).removeprefix('torch.')}_{self.weights}_b{bucket}"
        tag += "".join(f"_{v}" for v in self.mirror)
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
        check_input(x, self.in_chs, self.input_size, f"compiled inference for {self.name}")
        with torch.no_grad():
            return outputs(*in_chunks(self._run, x.float(), self.max_bucket))


def fast_inference(
    model: SwiftTrack,
    backend: str = "aoti",
    dtype: torch.dtype = torch.bfloat16,
    cache_dir: str | os.PathLike[str] | None = None,
    warmup_batch: int = 1,
    weights: str = "bf16",
    calibration: torch.Tensor | None = None,
    mirror: bool = False,
) -> FastInference:
    """The compiled inference callable; see :class:`FastInference`."""
    return FastInference(
        model,
        backend=backend,
        dtype=dtype,
        cache_dir=cache_dir,
        warmup_batch=warmup_batch,
        weights=weights,
        calibration=calibration,
        mirror=mirror,
    )
