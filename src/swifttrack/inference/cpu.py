"""What this CPU can run natively, from its flags (``/proc/cpuinfo``, else ``lscpu``): the
first cut of ``auto``'s candidates, before any measurement.

bfloat16 without AVX512-BF16 or AMX is emulated in fp32 instructions plus conversions, so
``bf16`` and ``int8`` (whose activations are bf16) lose to fp32 there; oneDNN's int8
kernels (``w8a8``) need x86 with AVX2 at least and are fastest with VNNI (AVX512-VNNI,
AVX-VNNI, AMX-INT8).
"""

from __future__ import annotations

import functools
import platform
import subprocess
from pathlib import Path
from typing import NamedTuple

from swifttrack.inference.settings import Combination

BF16_FLAGS = ("avx512_bf16", "amx_bf16")
INT8_FLAGS = ("avx2", "avx512f")  # oneDNN's u8 x s8 kernels: at least one
VNNI_FLAGS = ("avx512_vnni", "avx_vnni", "amx_int8")
#: The flags auto prints and keys its cache by.
REPORTED_FLAGS = ("avx2", "avx512f", *BF16_FLAGS, *VNNI_FLAGS, "avx512_fp16")


class CpuInfo(NamedTuple):
    """The CPU's model name and its feature flags (empty where they cannot be read)."""

    model: str
    flags: frozenset[str]

    @property
    def reported(self) -> list[str]:
        """The flags of :data:`REPORTED_FLAGS` this CPU has."""
        return [f for f in REPORTED_FLAGS if f in self.flags]


def _parse(text: str, model_key: str, flags_key: str) -> CpuInfo | None:
    model, flags = "", ""
    for line in text.splitlines():
        name, _, value = line.partition(":")
        name = name.strip().lower()
        if name == model_key and not model:
            model = value.strip()
        elif name == flags_key and not flags:
            flags = value
    return CpuInfo(model, frozenset(flags.split())) if model or flags else None


@functools.cache
def cpu_info() -> CpuInfo:
    """This machine's CPU (read once per process)."""
    path = Path("/proc/cpuinfo")
    if path.is_file():
        info = _parse(path.read_text(errors="replace"), "model name", "flags")
        if info is not None:
            return info
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        out = ""
    info = _parse(out, "model name", "flags")
    return info if info is not None else CpuInfo(platform.processor(), frozenset())


def unsupported(pair: Combination, flags: frozenset[str]) -> str | None:
    """Why ``pair`` cannot win on a CPU with ``flags`` (None: it may)."""
    if pair.weights in ("bf16", "int8") and not any(f in flags for f in BF16_FLAGS):
        return f"bf16 is emulated here (none of {', '.join(BF16_FLAGS)})"
    if pair.weights == "w8a8" and not any(f in flags for f in INT8_FLAGS):
        return f"no x86 int8 kernels here (none of {', '.join(INT8_FLAGS)})"
    return None
