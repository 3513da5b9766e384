"""How a training run runs fast: the precision and compile settings ``auto`` resolves to.

``trainer.precision: auto`` trains under bf16 autocast with channels-last inputs only where
both hold: the device computes bf16 natively (on a CPU without AVX512-BF16 or AMX, bf16 is
emulated and several times slower than fp32) and the training-step benchmark
(``benchmarks/bench_train.py``) measured bf16 faster for the backbone and input size
(:data:`BF16_FASTER`). ``trainer.compile: auto`` resolves to eager (:data:`COMPILE_DEFAULT`).
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path

import torch

from swifttrack.models import BACKBONES

log = logging.getLogger(__name__)

#: lscpu flags that say a CPU computes bf16 natively (AVX512-BF16 dot products, AMX tiles).
BF16_CPU_FLAGS = ("avx512_bf16", "amx_bf16")
#: lscpu flags the training benchmark reports (what decides bf16 and int8 speed on a CPU).
REPORTED_CPU_FLAGS = ("avx512f", "avx512_bf16", "amx_bf16", "avx512_vnni", "amx_int8")

# (backbone, input size) -> bf16 autocast + channels-last trains faster than fp32 eager,
# from each backbone's ``bf16_faster_at`` trait (its registration in swifttrack.models).
# Measured with ``benchmarks/bench_train.py --quick --threads 1 --variants fp32,bf16`` (the
# real step: sampler batch, forward, loss, balancer backward, clip, Adam; compact, batch 64)
# on an Intel Xeon with AMX-BF16 and AVX512-BF16 (docs/training_speed.md, 2026-12-16),
# bf16 / fp32 in the same run: flownets 1.69x (64 px), 2.18x (128); vgg16 2.71x, 2.66x;
# lightflow 0.72x at 64 px (slower: fp32) and 1.66x at 128 (bench_model.py, the bare
# model: 1.02x and 1.22x).
BF16_FASTER: dict[tuple[str, int], bool] = {
    (name, size): size in BACKBONES.trait(name, "bf16_faster_at", ())
    for name in BACKBONES.names()
    for size in (64, 128)
}

# torch.compile of the training step: off unless asked for. Measured end to end with two
# side-by-side default runs (lightflow 64 px, docs/training_speed.md): two compiles (the
# batch and the epoch's last, smaller one) cost ~250 s on 2 cores, the compiled steps won
# ~0.9 s per 100 steps: not won back within 4000 steps.
COMPILE_DEFAULT = False


def cpu_flags(path: Path = Path("/proc/cpuinfo")) -> frozenset[str]:
    """The CPU's feature flags as lscpu lists them (read from ``/proc/cpuinfo``; empty
    where the file is absent, e.g. not Linux)."""
    try:
        text = path.read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


@functools.cache
def native_bf16(device_type: str) -> bool:
    """Whether ``device_type`` (``cpu`` or ``cuda``) computes bf16 natively.

    CPU: oneDNN's own check (``torch.ops.mkldnn._is_mkldnn_bf16_supported``) or one of
    :data:`BF16_CPU_FLAGS`. CUDA: ``torch.cuda.is_bf16_supported()``.
    """
    if device_type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    try:
        if torch.ops.mkldnn._is_mkldnn_bf16_supported():
            return True
    except (AttributeError, RuntimeError):
        pass
    return any(f in cpu_flags() for f in BF16_CPU_FLAGS)


#: Set by the sweeper when it runs N trials at once on this machine (joblib's processes,
#: submitit's local jobs): each job then takes cores / N torch threads unless
#: ``trainer.num_threads`` is set (two workers of two threads each on 2 cores ran 4-7x slower).
CONCURRENT_JOBS_ENV = "SWIFTTRACK_CONCURRENT_JOBS"


def concurrent_jobs() -> int:
    """How many jobs run at once on this machine: :data:`CONCURRENT_JOBS_ENV`, else, in a
    job of Hydra's joblib launcher, its ``n_jobs`` (-1: one per core), else 1."""
    import os

    if (n := os.environ.get(CONCURRENT_JOBS_ENV, "")).strip():
        return max(1, int(n))
    try:
        from hydra.core.hydra_config import HydraConfig

        launcher = HydraConfig.get().launcher
    except (ImportError, ValueError):  # not in a Hydra job
        return 1
    if "joblib" not in str(launcher.get("_target_", "")).lower():
        return 1
    n_jobs = int(launcher.get("n_jobs") or 1)
    return (os.cpu_count() or 1) if n_jobs < 0 else max(1, n_jobs)


def train_threads(num_threads: int | None) -> int:
    """Torch intra-op threads of a run: ``num_threads`` (``trainer.num_threads``) when set,
    else the cores shared evenly among :func:`concurrent_jobs` (at least 1)."""
    import os

    if num_threads:
        return int(num_threads)
    return max(1, (os.cpu_count() or 1) // concurrent_jobs())


def device_type(accelerator: str) -> str:
    """The torch device type a ``trainer.accelerator`` value trains on (``cpu``/``cuda``)."""
    if accelerator == "gpu" or (accelerator == "auto" and torch.cuda.is_available()):
        return "cuda"
    return "cpu"


def resolve_precision(requested: str, backbone: str, input_size: int, device: str) -> str:
    """The precision a run trains in: ``fp32`` or ``bf16``.

    Args:
        requested: ``trainer.precision``: ``auto``, ``fp32`` or ``bf16``.
        backbone: registry key of the backbone (``flownets``, ...).
        input_size: crop side S in px.
        device: torch device type, ``cpu`` or ``cuda``.

    ``auto`` is ``bf16`` where the device computes bf16 natively and :data:`BF16_FASTER`
    says bf16 measured faster for this backbone and size, else ``fp32``; an explicit value
    is kept (a warning says when bf16 is asked for where it is emulated).
    """
    native = native_bf16(device)
    if requested != "auto":
        if requested == "bf16" and not native:
            log.warning(
                "trainer.precision=bf16 on a %s without native bf16: emulated, slower than fp32",
                device,
            )
        return requested
    return "bf16" if native and BF16_FASTER.get((backbone, int(input_size)), False) else "fp32"


def resolve_compile(requested: str | bool) -> bool:
    """Whether a run compiles its training forward/backward (``trainer.compile``:
    ``auto`` -> :data:`COMPILE_DEFAULT`, ``true``, ``false``)."""
    return COMPILE_DEFAULT if requested == "auto" else bool(requested)
