"""From the ``conf/inference`` keys to the tracker's predict function: the one entry that
tracking and the video evaluation call (:func:`make_predict`, :func:`predict_from_config`).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from typing import Any

import torch

from swifttrack.inference.auto import PredictFn, auto_inference
from swifttrack.inference.calibration import CalibrationSource
from swifttrack.inference.settings import (
    ALIASES,
    AUTO,
    BACKENDS,
    EAGER,
    Combination,
    node_request,
    requested,
)
from swifttrack.models.mirror import views

log = logging.getLogger(__name__)


def build(
    model: torch.nn.Module, pair: Combination, cache_dir: str | os.PathLike[str] | None = None,
    warmup_batch: int = 1, calibration: torch.Tensor | None = None,
    mirror: bool | tuple[str, ...] = False,
) -> PredictFn:  # fmt: skip
    """The predict function of one pair, offered or dropped (the benchmark times those).

    Args:
        model: the trained network, on the device it runs on (compiled pairs: CPU).
        pair: (backend, weights).
        cache_dir: where ``aoti`` and ``onnx`` keep their files (None = a temporary folder).
        warmup_batch: the batch a compiled pair compiles first.
        calibration: ``(N, C, S, S)`` crops; used by w8a8 only.
        mirror: the averaged step in one call, ``True`` (the left-right mirror,
            ``model.mirror``) or views (:func:`~swifttrack.models.mirror.views`, with
            ``model.reverse`` the time reversal too): every pass as one batch of P * B
            (``aoti`` and ``onnx``: in the one graph; eager and ``compile``:
            :func:`~swifttrack.models.mirror.averaged`).

    Raises:
        ValueError: a pair nothing builds, or w8a8 without calibration crops.
        RuntimeError: compilation failed.
    """
    from swifttrack.inference.compiled import FastInference
    from swifttrack.inference.eager import EXPORTED

    cal = calibration if pair.weights == "w8a8" else None
    if pair in EXPORTED:
        fn = EXPORTED[pair](model)
        if mirror:
            from swifttrack.models.mirror import as_views, averaged

            fn = averaged(fn, as_views(mirror))
        return fn
    if pair.backend == "eager":
        raise ValueError(f"no eager path stores {pair.weights} weights ({pair.label}).")
    if pair.backend == "onnx":
        from swifttrack.inference.onnx import OnnxInference

        return OnnxInference(model, pair.weights, cache_dir, cal, mirror)
    return FastInference(
        model, backend=pair.backend, cache_dir=cache_dir, warmup_batch=warmup_batch,
        weights=pair.weights, calibration=cal, mirror=mirror,
    )  # fmt: skip


def _crops(calibration: CalibrationSource | None, what: str) -> torch.Tensor:
    """The calibration crops, or a ValueError saying ``what`` needs them."""
    crops = calibration() if calibration is not None else None
    if crops is None or not len(crops):
        raise ValueError(
            f"{what} calibrates on crop pairs, but got none "
            "(no calibration source, or no object of its split lies in the image)."
        )
    return crops


def make_predict(
    model: torch.nn.Module, backend: str = "eager", weights: str = "fp32", device: str = "cpu",
    cache_dir: str | os.PathLike[str] | None = None, warmup_batch: int = 1,
    calibration: CalibrationSource | None = None, *, mode: str | None = None,
    batch_sizes: Sequence[int] | None = None, auto_dir: str | os.PathLike[str] | None = None,
    key: str = "inference", mode_key: str | None = None,
) -> PredictFn:  # fmt: skip
    """The network's inference function for the tracker.

    Args:
        model: the trained network.
        backend, weights: ``inference.backend`` / ``inference.weights``: a name of
            :data:`~swifttrack.inference.settings.BACKENDS` / ``WEIGHTS`` or ``auto``
            (:mod:`swifttrack.inference.auto`). An old mode string as ``backend``
            (``make_predict(model, "fast")``) is read as ``mode``.
        device: ``cpu`` or ``cuda`` (compiled pairs are CPU only; ``auto`` on another
            device is eager).
        cache_dir: where ``aoti`` keeps its packages (None = a temporary folder).
        warmup_batch: the batch a compiled pair compiles first (the expected object count).
        calibration: returns ``(N, 6, S, S)`` crop pairs (e.g.
            :func:`swifttrack.tracking.calibration_crops.split_calibration`); called only by
            ``w8a8`` and ``auto``.
        mode: an old ``inference.mode`` value (deprecated alias of the two keys).
        batch_sizes: what ``auto`` chooses for (default: 1 and ``warmup_batch``).
        auto_dir: where ``auto`` caches its choice (None = not cached).
        key: the config node, for messages.
        mode_key: the old key ``mode`` came from (default ``<key>.mode``).

    Raises:
        ValueError: a bad value (the message names the config key), a compiled pair on a
            non-CPU device, or w8a8 without calibration crops.
    """
    if backend not in (AUTO, *BACKENDS) and backend in ALIASES and mode is None:
        mode = backend
    backend, weights = requested(backend, weights, mode, key, mode_key)
    if AUTO not in (backend, weights) and backend != "eager" and device != "cpu":
        raise ValueError(
            f"{key}.backend={backend} ({backend}_{weights}) is the CPU path, but got {device=}."
        )
    model = model.to(device).eval()
    mirror = views(model)  # model.mirror / model.reverse: every pass in one call
    if AUTO in (backend, weights):
        fn = _auto(model, backend, weights, device, cache_dir, warmup_batch, calibration,
                   batch_sizes, auto_dir, mirror)  # fmt: skip
    else:
        crops = _crops(calibration, f"{key}.weights=w8a8") if weights == "w8a8" else None
        fn = build(model, Combination(backend, weights), cache_dir, warmup_batch, crops, mirror)
    return fn if device == "cpu" else _on_device(fn, device)


def _auto(
    model: torch.nn.Module, backend: str, weights: str, device: str,
    cache_dir: str | os.PathLike[str] | None, warmup_batch: int,
    calibration: CalibrationSource | None, batch_sizes: Sequence[int] | None,
    auto_dir: str | os.PathLike[str] | None, mirror: tuple[str, ...] = (),
) -> PredictFn:  # fmt: skip
    """``auto`` on the CPU; CUDA graphs on a GPU (eager where they fail or differ); eager
    elsewhere (the compiled pairs are CPU only)."""
    if device.startswith("cuda"):
        return _cuda_graphs(model, device, mirror, warmup_batch)
    if device != "cpu":
        log.info("auto: eager on %s (the compiled pairs are CPU only).", device)
        return build(model, EAGER, mirror=mirror)
    sizes = sorted({1, int(warmup_batch), *(batch_sizes or ())})
    crops: list[torch.Tensor | None] = []

    def source() -> torch.Tensor | None:
        """The crops, once; None where there are none (auto then goes on without w8a8)."""
        if not crops:
            try:
                crops.append(calibration() if calibration is not None else None)
            except (OSError, ValueError) as err:  # e.g. no training split beside the video
                log.warning("auto: no calibration crops (%s); w8a8 is not considered.", err)
                crops.append(None)
        return crops[0]

    def make(pair: Combination, batch: int) -> PredictFn:
        cal = _crops(source, "auto's w8a8") if pair.weights == "w8a8" else None
        return build(model, pair, cache_dir, batch, cal, mirror)

    return auto_inference(model, backend, weights, sizes, make, source, auto_dir)


def _cuda_graphs(
    model: torch.nn.Module, device: str, mirror: tuple[str, ...], batch: int
) -> PredictFn:
    """CUDA graphs of the step, checked against eager on random crops; eager (with a
    warning saying why) where the capture fails or the outputs differ."""
    from swifttrack.inference.auto import rel_diff
    from swifttrack.inference.cuda import CudaGraphInference
    from swifttrack.inference.settings import TOLERANCE

    eager = build(model, EAGER, mirror=mirror)
    try:
        fn = CudaGraphInference(model, device, mirror, warmup_batch=batch)
    except RuntimeError as err:
        log.warning("auto: eager on %s (%s)", device, err)
        return eager
    x = torch.rand(8, model.in_chs, model.input_size, model.input_size, device=device)
    with torch.no_grad():
        ref = eager(x)
    if (d := rel_diff(fn, ref, x, batch=1)) > TOLERANCE["fp32"]:
        log.warning("auto: eager on %s (CUDA graphs' outputs %.1e from eager)", device, d)
        return eager
    log.info("auto: CUDA graphs on %s (outputs within %.1e of eager)", device, d)
    return fn


def _on_device(fn: PredictFn, device: str) -> PredictFn:
    def on_device(x: torch.Tensor) -> dict[str, torch.Tensor]:
        return fn(x.to(device, non_blocking=True))

    return on_device


def predict_from_config(
    model: torch.nn.Module, node: Any, calibration: CalibrationSource | None = None,
    warmup_batch: int = 1, batch_sizes: Sequence[int] | None = None,
    mode: str | None = None, mode_key: str | None = None,
) -> PredictFn:  # fmt: skip
    """:func:`make_predict` with the keys of a ``conf/inference`` node (``backend``,
    ``weights``, ``pair``, ``mode``, ``device``, ``cache_dir``, ``auto_dir``; absent keys:
    eager fp32 on the CPU, nothing cached; ``pair``, a ``<backend>_<weights>`` label, sets
    both keys). ``mode`` (an old alias from elsewhere, named by
    ``mode_key``, e.g. ``evaluation.inference_mode``) overrides the node's keys."""
    get: Callable[[str, Any], Any] = (node or {}).get
    if mode:
        backend, weights = requested(mode=str(mode), mode_key=mode_key)
    else:
        backend, weights = node_request(get)
    return make_predict(
        model, backend, weights, str(get("device", "cpu")), get("cache_dir", None),
        warmup_batch, calibration, batch_sizes=batch_sizes, auto_dir=get("auto_dir", None),
    )  # fmt: skip
