"""Timing helpers of ``bench_inference.py``: this machine's roofline with FlowNetS@64's
batch-1 bounds. The per-call timers (alone and in alternating rounds) live in
:mod:`swifttrack.inference.timing`, shared with the training run's ``latency/batch1_ms``.
Figures only; no time is ever asserted."""

from __future__ import annotations

import torch

from swifttrack.config import default_option, group_options
from swifttrack.inference import cpu_info, specialise
from swifttrack.inference.cpu import BF16_FLAGS
from swifttrack.inference.timing import time_calls
from swifttrack.models import SwiftTrack, count_macs, model_preset, model_summary

#: The network of the headline rows (bounds, end to end, targets): the default config's
#: backbone at 64 px (the thesis's FlowNetS@64).
HEADLINE = (default_option("backbone"), 64)


def roofline(device: str, quick: bool) -> dict[str, float]:
    """Peak matmul FLOP/s (fp32, bf16; on CPU also int8: oneDNN's u8 x s8 GEMM, the kernel of
    ``fast_w8a8``) and memory read bandwidth (B/s) of ``device``."""
    n = 2048
    res = {}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        if name == "bf16" and not native_bf16(device):
            # Emulated (fp32 instructions plus conversions, ~0.3 GFLOP/s on an AVX2 EPYC): a
            # 2048 x 2048 call alone took a minute there; 512 x 512 measures the same rate.
            n = 512
        a = torch.randn(n, n, device=device, dtype=dtype)
        b = torch.randn(n, n, device=device, dtype=dtype)
        ts = time_calls(lambda a=a, b=b: a @ b, 2, 5 if quick else 20, device, 3.0)
        res[f"peak_{name}_flops"] = 2 * n**3 / min(ts)
    if device == "cpu":
        x = torch.randint(0, 256, (n, n), dtype=torch.uint8)
        w = torch.ops.onednn.qlinear_prepack(
            torch.randint(-127, 128, (n, n), dtype=torch.int8), [n, n]
        )
        ws, wz = torch.ones(n), torch.zeros(n, dtype=torch.int64)
        qlinear = torch.ops.onednn.qlinear_pointwise

        def int8_mm():
            return qlinear(x, 1.0, 128, w, ws, wz, None, 1.0, 0, torch.float32, "none", [], "")

        res["peak_int8_flops"] = 2 * n**3 / min(time_calls(int8_mm, 2, 5 if quick else 20))
    numel = (64 if quick else 256) * 2**20 // 4  # fp32 elements (64 / 256 MiB)
    x = torch.rand(numel, device=device)
    ts = time_calls(lambda: x.sum(), 2, 5 if quick else 20, device, 3.0)
    res["bandwidth_Bps"] = x.numel() * 4 / min(ts)
    return res


def native_bf16(device: str) -> bool:
    """Whether bf16 matmuls run natively on ``device`` (a GPU, or a CPU with one of
    :data:`~swifttrack.inference.cpu.BF16_FLAGS`)."""
    return device != "cpu" or any(f in cpu_info().flags for f in BF16_FLAGS)


def bounds(device: str, quick: bool) -> list[dict]:
    """Print this machine's roofline and FlowNetS@64's batch-1 bounds; their rows."""
    roof = roofline(device, quick)
    int8 = roof.get("peak_int8_flops")
    print(
        f"[{device}] roofline: fp32 {roof['peak_fp32_flops'] / 1e9:.1f} GFLOP/s, "
        f"bf16 {roof['peak_bf16_flops'] / 1e9:.1f} GFLOP/s"
        + ("" if native_bf16(device) else " (emulated)")
        + ", "
        + (f"int8 {int8 / 1e9:.1f} GOP/s, " if int8 else "")
        + f"read {roof['bandwidth_Bps'] / 1e9:.1f} GB/s"
    )
    rows = []
    for preset in sorted(group_options("model"), reverse=True):  # full, then compact
        m = SwiftTrack(*HEADLINE, **model_preset(preset))
        s = model_summary(m)
        spec = specialise(m)
        n_spec = sum(p.numel() for p in spec.parameters())
        macs_spec = count_macs(spec.forward_heads, torch.rand(1, 6, 64, 64))
        kinds = [
            ("fp32", s["params"], s["macs"], 4, roof["peak_fp32_flops"]),
            ("bf16", s["params"], s["macs"], 2, roof["peak_bf16_flops"]),
            ("bf16_specialised", n_spec, macs_spec, 2, roof["peak_bf16_flops"]),
        ]
        if int8:  # aoti_w8a8: the specialised network, one byte per weight
            kinds.append(("int8_specialised", n_spec, macs_spec, 1, int8))
        for name, params, macs, nbytes, peak in kinds:
            wbytes = params * nbytes
            t_flop, t_mem = 2 * macs / peak, wbytes / roof["bandwidth_Bps"]
            bound = max(t_flop, t_mem)
            ratio8 = max(8 * t_flop, t_mem) / bound
            print(
                f"[{device}] bound FlowNetS@64 {preset} {name}: {bound * 1e3:.3f} ms "
                f"(compute {t_flop * 1e3:.3f} ms, weights {t_mem * 1e3:.3f} ms; "
                f"{2 * macs / 1e9:.3f} GFLOP, {params / 1e6:.2f} M params = "
                f"{wbytes / 1e6:.1f} MB); 8 objects / 1 object >= x{ratio8:.2f}"
            )
            rows.append(
                {"device": device, "kind": "bound", "backbone": m.backbone_name, "input_size": 64,
                 "preset": preset, "mode": name, "mean_s": bound, "params_M": params / 1e6,
                 "e2e_ratio": ratio8}
            )  # fmt: skip
    return rows
