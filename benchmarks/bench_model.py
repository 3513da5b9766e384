"""Size and CPU speed of every registered backbone x input size x preset.

Prints (never asserts) one row per configuration: parameters (M), MB, MACs per sample,
training throughput (samples/s: forward + backward + Adam step with an L1 loss on all
heads, after warm-up; batch / median step time) and batch-1 inference latency (mean,
std and median ms, fps from the median; torch.no_grad). Medians resist the noise of a
shared machine; compare rows from one run only.

    python benchmarks/bench_model.py --quick
    python benchmarks/bench_model.py --precision bf16 --csv bench.csv
    python benchmarks/bench_model.py --device cuda --presets full

``--precision bf16`` trains under CPU bf16 autocast with channels_last and times
inference through ``export_inference(model, "bf16")``; fp32 times eager inference.
"""

from __future__ import annotations

import argparse
import csv
import logging
import os
import statistics
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from typing import Any

import torch

from swifttrack.inference import export_inference
from swifttrack.models import (
    HEADS,
    SwiftTrack,
    list_backbones,
    model_preset,
    model_summary,
)

log = logging.getLogger("bench_model")

COLUMNS = (
    "backbone", "size", "preset", "params_M", "MB", "MMACs", "batch", "train_sps",
    "lat_mode", "lat_ms", "lat_std_ms", "lat_p50_ms", "fps",
)  # fmt: skip


def _autocast(precision: str, device: torch.device) -> AbstractContextManager[Any]:
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return nullcontext()


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def train_throughput(
    model: SwiftTrack, batch: int, warmup: int, steps: int, precision: str
) -> float:
    """Training samples/s: batch / median time of ``steps`` timed Adam steps, after
    ``warmup`` untimed ones."""
    model.train()
    S = model.input_size
    device = next(model.parameters()).device
    fmt = torch.channels_last if precision == "bf16" else torch.contiguous_format
    model.to(memory_format=fmt)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    x = torch.rand(batch, model.in_chs, S, S, device=device).contiguous(memory_format=fmt)
    targets = {k: 0.1 * torch.randn(batch, n, device=device) for k, n in HEADS.items()}

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        with _autocast(precision, device):
            out = model(x)
            loss = sum((out[k].float() - t).abs().mean() for k, t in targets.items())
        loss.backward()
        opt.step()

    for _ in range(warmup):
        step()
    _sync(device)
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        step()
        _sync(device)
        times.append(time.perf_counter() - t0)
    model.to(memory_format=torch.contiguous_format)
    return batch / statistics.median(times)


def latency(
    fn: Callable[[torch.Tensor], Any], x: torch.Tensor, warmup: int, iters: int
) -> tuple[float, float, float]:
    """Latency of ``fn(x)``: (mean ms, std ms, median ms)."""
    for _ in range(warmup):
        fn(x)
    _sync(x.device)
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        fn(x)
        _sync(x.device)
        times.append((time.perf_counter() - t0) * 1e3)
    std = statistics.stdev(times) if len(times) > 1 else 0.0
    return statistics.mean(times), std, statistics.median(times)


def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Benchmark every configuration; returns the table rows."""
    rows = []
    for backbone in args.backbones:
        for size in args.sizes:
            for preset in args.presets:
                torch.manual_seed(0)
                model = SwiftTrack(backbone, size, **model_preset(preset)).to(args.device)
                s = model_summary(model)
                sps = train_throughput(
                    model, args.batch, args.train_warmup, args.train_steps, args.precision
                )
                mode = "bf16" if args.precision == "bf16" else "eager"
                fn = export_inference(model, mode)
                x1 = torch.rand(1, model.in_chs, size, size, device=args.device)
                mean_ms, std_ms, p50_ms = latency(fn, x1, args.lat_warmup, args.lat_iters)
                row = {
                    "backbone": backbone,
                    "size": size,
                    "preset": preset,
                    "params_M": round(s["params"] / 1e6, 3),
                    "MB": round(s["mb"], 2),
                    "MMACs": round(s["macs"] / 1e6, 1),
                    "batch": args.batch,
                    "train_sps": round(sps, 1),
                    "lat_mode": mode,
                    "lat_ms": round(mean_ms, 2),
                    "lat_std_ms": round(std_ms, 2),
                    "lat_p50_ms": round(p50_ms, 2),
                    "fps": round(1e3 / p50_ms, 1),
                }
                log.info("%s", row)
                rows.append(row)
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    """Rows as an aligned text table."""
    widths = {c: max(len(c), *(len(str(r[c])) for r in rows)) for c in COLUMNS}
    lines = ["  ".join(c.rjust(widths[c]) for c in COLUMNS)]
    lines += ["  ".join(str(r[c]).rjust(widths[c]) for c in COLUMNS) for r in rows]
    return "\n".join(lines)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--quick", action="store_true", help="few steps/iterations (a short run)")
    p.add_argument("--csv", metavar="PATH", help="also write the table as CSV")
    p.add_argument("--precision", choices=("fp32", "bf16"), default="fp32")
    p.add_argument("--batch", type=int, default=64, help="training batch size (default 64)")
    p.add_argument("--backbones", nargs="+", default=list_backbones(), choices=list_backbones())
    p.add_argument("--sizes", nargs="+", type=int, default=[64, 128])
    p.add_argument("--presets", nargs="+", default=["compact", "full"])
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--threads", type=int, default=os.cpu_count(), help="torch threads")
    args = p.parse_args(argv)
    if args.quick:
        args.train_warmup, args.train_steps, args.lat_warmup, args.lat_iters = 1, 3, 3, 20
    else:
        args.train_warmup, args.train_steps, args.lat_warmup, args.lat_iters = 2, 5, 10, 100
    return args


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    log.info(
        "torch %s, device %s, %d threads, precision %s, batch %d, %s run",
        torch.__version__, args.device, torch.get_num_threads(), args.precision, args.batch,
        "quick" if args.quick else "full",
    )  # fmt: skip
    rows = run(args)
    print(format_table(rows))
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=COLUMNS)
            w.writeheader()
            w.writerows(rows)
        log.info("wrote %s", args.csv)


if __name__ == "__main__":
    main()
