"""The ONNX Runtime backend (``backend: onnx``) of a specialised network.

The whole call, normalisation to decode and the mirror when ``model.mirror`` is set
(:class:`~swifttrack.inference.graph._Graph`), is exported once with ``torch.onnx.export``
(a symbolic batch) and run by ONNX Runtime's CPU provider, an engine made for small graphs:
the per-call overhead that dominates the compact network in PyTorch (about 2 ms at batch 1
on 2 cores, against 0.3 ms of arithmetic) is gone. Measured on two CPU kinds in
docs/RESULTS.md, "Inference".

- ``onnx_fp32``: the exported float32 graph, ORT's full graph optimisation.
- ``onnx_w8a8``: the same graph quantised statically by ORT (QOperator format: int8
  weights per output channel, uint8 activations per tensor, ranges observed on the
  calibration crops) in every convolution and linear layer but the heads, which stay
  float32 like the decode (as ``aoti_w8a8``).

The ``.onnx`` files are cached under ``cache_dir`` by a hash of the weights, the
architecture, the compiled code, the calibration crops, the mirror and the torch and ORT
versions, so a second run loads one in milliseconds. A new checkpoint of an architecture
already exported (the next run of a sweep) is not traced again: its weights are written
into that architecture's graph (:func:`with_weights`, a fraction of a second against the
export's seconds), and the result is checked against PyTorch on random crops, falling
back to a full export where it differs. The session runs on
``torch.get_num_threads()`` threads (a process's share of the machine) without spinning
between calls, so the tracker's own work between two calls keeps its cores.
"""

from __future__ import annotations

import contextlib
import hashlib
import inspect
import logging
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

from swifttrack.inference.calibration import CALIBRATION_BATCH, check_calibration
from swifttrack.inference.graph import _Graph, check_input, outputs
from swifttrack.inference.specialise import specialise
from swifttrack.models import SwiftTrack
from swifttrack.models.mirror import as_views

log = logging.getLogger(__name__)

#: ``inference.weights`` this backend stores.
ONNX_WEIGHTS = ("fp32", "w8a8")
MAX_BATCH = 4096  # the exported graph's symbolic batch bound
HEAD_SCOPE = "net.spec.head"  # the module the quantiser leaves in float32


def available() -> str | None:
    """None where ONNX Runtime and the exporter's packages import, else why not."""
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError as err:
        return f"onnxruntime / onnx / onnxscript do not import ({err}); pip install -e ."
    return None


def _code_hash() -> str:
    from swifttrack.inference.compiled import CODE_HASH

    h = hashlib.sha256(CODE_HASH.encode())
    h.update(Path(inspect.getsourcefile(_code_hash)).read_bytes())
    return h.hexdigest()[:8]


@contextlib.contextmanager
def _quiet_export():
    """The exporter's progress lines (stdout), its torchvision notices and deprecation
    warnings are not the user's business: keep them out of the run's log."""
    loggers = [logging.getLogger(n) for n in ("torch.onnx", "onnxscript", "onnx_ir", "onnxruntime")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(open(os.devnull, "w")):  # noqa: SIM115
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


@contextlib.contextmanager
def _written(path: Path, *parts: str):
    """Temporary paths beside ``path`` (one per name in ``parts``: ``tmp`` first), removed
    on exit; the caller writes the first and ``os.replace``-s it onto ``path`` (atomic: a
    concurrent process sees all or nothing)."""
    tmps = [path.with_name(f".{path.name}.{os.getpid()}.{p}.onnx") for p in parts]
    try:
        yield tmps
    finally:
        for t in tmps:
            with contextlib.suppress(FileNotFoundError):
                t.unlink()


def export_graph(graph: torch.nn.Module, in_chs: int, size: int, path: Path) -> None:
    """Export ``graph`` (``(B, C, S, S)`` float32 -> ``raw (B, 16)``, ``R_delta (B, 3, 3)``)
    to ``path`` with a symbolic batch, atomically.

    Raises:
        RuntimeError: the export failed (the message names the network).
    """
    example = torch.rand(2, in_chs, size, size)  # batch 2: 1 would specialise the batch
    with _written(path, "tmp") as (tmp,):
        try:
            with _quiet_export(), torch.no_grad():
                program = torch.onnx.export(
                    graph, (example,), None, dynamo=True, verbose=False,
                    input_names=["x"], output_names=["raw", "R_delta"],
                    dynamic_shapes=({0: torch.export.Dim("batch", min=1, max=MAX_BATCH)},),
                )  # fmt: skip
                program.save(str(tmp), external_data=False)  # one file (the weights inside)
            os.replace(tmp, path)
        except Exception as err:
            raise RuntimeError(f"ONNX export failed: {type(err).__name__}: {err}") from err


def with_weights(template: Path, graph: torch.nn.Module, path: Path) -> bool:
    """Write ``template`` (an export of ``graph``'s architecture) with ``graph``'s parameters
    and buffers as its initializers to ``path``, atomically. False (nothing written) where
    an initializer named like a tensor of ``graph`` has another shape: not this graph."""
    import onnx
    from onnx import numpy_helper

    proto = onnx.load(str(template))
    tensors = {**dict(graph.named_parameters()), **dict(graph.named_buffers())}
    for init in proto.graph.initializer:
        t = tensors.get(init.name)
        if t is None:
            continue  # the exporter's own constants (shapes, scalars)
        value = t.detach().cpu().numpy()
        if tuple(init.dims) != value.shape:
            return False
        init.CopyFrom(numpy_helper.from_array(value, init.name))
    with _written(path, "tmp") as (tmp,):
        onnx.save_model(proto, str(tmp))
        os.replace(tmp, path)
    return True


def _matches(path: Path, graph: torch.nn.Module, in_chs: int, size: int) -> bool:
    """Whether the ONNX file at ``path`` computes what ``graph`` does (float32 tolerance),
    on two random crop pairs."""
    import onnxruntime as ort

    x = torch.rand(2, in_chs, size, size, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        ref = graph(x)
    so = ort.SessionOptions()
    so.log_severity_level = 3
    out = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"]).run(
        None, {"x": x.numpy()}
    )
    return all(
        np.allclose(o, r.numpy(), rtol=1e-3, atol=1e-5) for o, r in zip(out, ref, strict=True)
    )


def _quantise(src: Path, dst: Path, calibration: torch.Tensor) -> None:
    """ORT's static int8 quantisation of ``src`` into ``dst`` (see the module docstring),
    calibrated on ``calibration`` in chunks of ``CALIBRATION_BATCH``, atomically."""
    import onnx
    from onnxruntime.quantization import (
        CalibrationDataReader,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.chunks = iter(calibration.split(CALIBRATION_BATCH))

        def get_next(self) -> dict[str, np.ndarray] | None:
            chunk = next(self.chunks, None)
            return None if chunk is None else {"x": chunk.contiguous().numpy()}

    heads = [
        n.name for n in onnx.load(str(src)).graph.node
        if any(p.key == "pkg.torch.onnx.name_scopes" and HEAD_SCOPE in p.value
               for p in n.metadata_props)
    ]  # fmt: skip
    with _written(dst, "tmp", "pre") as (tmp, pre), _quiet_export():
        quant_pre_process(str(src), str(pre))
        quantize_static(
            str(pre), str(tmp), Reader(), quant_format=QuantFormat.QOperator,
            per_channel=True, activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8, op_types_to_quantize=["Conv", "Gemm", "MatMul"],
            nodes_to_exclude=heads,
        )  # fmt: skip
        os.replace(tmp, dst)


class OnnxInference:
    """An ONNX Runtime inference callable for a trained SwiftTrack network (CPU).

    Args:
        model: the trained network; not modified.
        weights: ``"fp32"`` or ``"w8a8"`` (:data:`ONNX_WEIGHTS`).
        cache_dir: where the ``.onnx`` files are kept (None = a temporary folder removed
            with this object).
        calibration: ``(N, C, S, S)`` float32 crop pairs in [0, 1] (``w8a8`` only, where it
            is required); part of the file's cache key.
        mirror: the averaged step in the one graph: ``True`` the left-right mirror
            (``model.mirror``), or views (:func:`~swifttrack.models.mirror.views`: with
            ``model.reverse``, the time reversal too).
        threads: ORT's intra-op threads (None = ``torch.get_num_threads()``).

    Call:
        ``fn(x)`` with ``x: (B, C, S, S)`` float32 crop pairs in [0, 1] (any B) returns the
        dict of :meth:`SwiftTrack.forward` (float32): ``centre`` (B, 2), ``size`` (B, 2),
        ``trans`` (B, 3), ``rot_raw`` (B, 9), ``R_delta`` (B, 3, 3).

    Raises:
        ValueError: unknown weights, or calibration missing for ``w8a8`` / given for fp32.
        RuntimeError: ONNX Runtime is not installed, or the export or session failed.
    """

    def __init__(
        self, model: SwiftTrack, weights: str = "fp32",
        cache_dir: str | os.PathLike[str] | None = None,
        calibration: torch.Tensor | None = None, mirror: bool | tuple[str, ...] = False,
        threads: int | None = None,
    ) -> None:  # fmt: skip
        if weights not in ONNX_WEIGHTS:
            raise ValueError(f"backend onnx stores weights {ONNX_WEIGHTS}, not {weights!r}.")
        if why := available():
            raise RuntimeError(why)
        import onnxruntime as ort

        from swifttrack.inference.compiled import _tensor_hash, _weights_hash

        self.name = f"{model.backbone_name!r}@{model.input_size}"
        self.in_chs, self.input_size = model.in_chs, model.input_size
        self.weights, self.mirror = weights, as_views(mirror)
        if weights == "w8a8":
            calibration = check_calibration(calibration, self.in_chs, self.input_size, self.name)
        elif calibration is not None:
            raise ValueError(f"calibration is used by weights='w8a8' only, not {weights!r}.")
        spec = specialise(model).cpu()
        self._tmp: tempfile.TemporaryDirectory | None = None
        if cache_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="swifttrack_onnx_")
            cache_dir = self._tmp.name
        self.cache_dir = Path(cache_dir)
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        from swifttrack.inference.auto_cache import architecture_hash

        tail = f"{_code_hash()}" + "".join(f"_{v}" for v in self.mirror)
        key = f"{_weights_hash(spec)}_{tail}"
        versions = f"torch{torch.__version__}_ort{ort.__version__}".replace("+", "_")
        fp32 = self.cache_dir / f"{key}_fp32_{versions}.onnx"
        template = self.cache_dir / f"arch_{architecture_hash(spec)}_{tail}_{versions}.onnx"
        if not fp32.is_file():
            graph = _Graph(spec, torch.float32, self.mirror).eval()
            shape = (self.in_chs, self.input_size)
            if not (template.is_file() and with_weights(template, graph, fp32)
                    and _matches(fp32, graph, *shape)):  # fmt: skip
                log.info("ONNX: exporting %s -> %s", self.name, fp32)
                export_graph(graph, *shape, fp32)
                if not template.is_file():  # the architecture's graph, for the next checkpoint
                    try:
                        os.link(fp32, template)
                    except OSError:
                        shutil.copyfile(fp32, template)
            else:
                log.info("ONNX: %s's weights into its architecture's graph -> %s", self.name, fp32)
        self.path = fp32
        if weights == "w8a8":
            self.path = fp32.with_name(f"{key}_{_tensor_hash(calibration)}_w8a8_{versions}.onnx")
            if not self.path.is_file():
                log.info("ONNX: w8a8 %s, %d calibration crops", self.name, len(calibration))
                _quantise(fp32, self.path, calibration)
        so = ort.SessionOptions()
        so.intra_op_num_threads = int(threads or torch.get_num_threads())
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.log_severity_level = 3
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            self.session = ort.InferenceSession(
                str(self.path), so, providers=["CPUExecutionProvider"]
            )
        except Exception as err:
            raise RuntimeError(f"ONNX Runtime could not load {self.path}: {err}") from err
        self(torch.rand(1, self.in_chs, self.input_size, self.input_size))

    def __call__(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        check_input(x, self.in_chs, self.input_size, f"ONNX inference for {self.name}")
        xn = x.detach().to("cpu", torch.float32).contiguous().numpy()
        raw, R = self.session.run(None, {"x": xn})
        return outputs(torch.from_numpy(raw), torch.from_numpy(R))
