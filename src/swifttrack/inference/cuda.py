"""CUDA graphs of the whole step on a GPU: what ``auto`` runs where ``inference.device`` is
``cuda``.

At batch 1 a small network on a GPU is bound by kernel launches, not arithmetic: each of
its ~30 kernels costs a launch from Python. A CUDA graph records the launches of the whole
step once (normalisation, network, decode and the mirror when ``model.mirror`` is set:
:class:`~swifttrack.inference.graph._Graph`) and replays them in one call. One graph per
batch bucket (the buckets of :mod:`~swifttrack.inference.compiled`), captured on first use
into static buffers; a call copies its crops in, replays, and copies the outputs out.

This module needs a CUDA GPU; the tests skip it cleanly without one, and
``benchmarks/gpu_check.sh`` runs its checks and the benchmark on a GPU machine.
"""

from __future__ import annotations

import logging

import torch

from swifttrack.inference.compiled import _bucket
from swifttrack.inference.graph import _Graph, check_input, in_chunks, outputs
from swifttrack.inference.specialise import specialise
from swifttrack.models import SwiftTrack

log = logging.getLogger(__name__)


class CudaGraphInference:
    """A CUDA-graph inference callable of a trained SwiftTrack network.

    Args:
        model: the trained network; not modified.
        device: a CUDA device (``cuda``, ``cuda:1``).
        mirror: the averaged step in the one graph (``True``: ``model.mirror``; or views,
            :func:`~swifttrack.models.mirror.views`).
        dtype: the weights' and activations' dtype (float32; bfloat16 on GPUs that have it).
        max_bucket: the largest captured batch; larger batches run in chunks of it.
        warmup_batch: captured at construction (failures surface here).

    Call:
        ``fn(x)`` with ``x: (B, C, S, S)`` float32 crop pairs in [0, 1] on any device
        returns the dict of :meth:`SwiftTrack.forward` (float32, on ``device``).

    Raises:
        RuntimeError: no CUDA device, or the capture failed.
    """

    def __init__(
        self, model: SwiftTrack, device: str = "cuda", mirror: bool | tuple[str, ...] = False,
        dtype: torch.dtype = torch.float32, max_bucket: int = 64, warmup_batch: int = 1,
    ) -> None:  # fmt: skip
        if not torch.cuda.is_available():
            raise RuntimeError("CUDA graphs need a CUDA GPU, and torch sees none here.")
        self.device = torch.device(device)
        self.in_chs, self.input_size = model.in_chs, model.input_size
        self.max_bucket = max_bucket
        self.graph = _Graph(specialise(model).to(self.device), dtype, mirror).eval()
        self._captured: dict[int, tuple] = {}
        self(torch.rand(warmup_batch, self.in_chs, self.input_size, self.input_size))

    def _capture(self, bucket: int) -> tuple:
        """(static input, (raw, R_delta) static outputs, the CUDA graph) of ``bucket``."""
        x = torch.zeros(bucket, self.in_chs, self.input_size, self.input_size,
                        device=self.device)  # fmt: skip
        side = torch.cuda.Stream(self.device)
        side.wait_stream(torch.cuda.current_stream(self.device))
        with torch.cuda.stream(side), torch.no_grad():
            for _ in range(3):  # warm up: cuDNN picks its kernels outside the capture
                self.graph(x)
        torch.cuda.current_stream(self.device).wait_stream(side)
        g = torch.cuda.CUDAGraph()
        try:
            with torch.cuda.graph(g), torch.no_grad():
                out = self.graph(x)
        except RuntimeError as err:
            raise RuntimeError(f"CUDA graph capture failed at batch {bucket}: {err}") from err
        log.info("CUDA graphs: captured batch %d on %s", bucket, self.device)
        return x, out, g

    def _run(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = x.shape[0]
        bucket = _bucket(n, self.max_bucket)
        if bucket not in self._captured:
            self._captured[bucket] = self._capture(bucket)
        static, (raw, R), g = self._captured[bucket]
        static[:n].copy_(x, non_blocking=True)
        if n < bucket:
            static[n:].zero_()
        g.replay()
        return raw[:n].clone(), R[:n].clone()

    def __call__(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        check_input(x, self.in_chs, self.input_size, "CUDA graph inference")
        return outputs(*in_chunks(self._run, x, self.max_bucket))
