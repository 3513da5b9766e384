"""Data pipeline speed: jittered crop pairs per second at 64x64 and 128x128.

Measures what training consumes: ``PairSampler.batch`` on the cached context crops (no
image decoding), jitter on, batches of 512, on the synthetic dataset (``--preset``) or a
BOP dataset (``--root``). Prints figures; asserts nothing.

    python benchmarks/bench_pairs.py [--preset tiny|default] [--root DIR] [--batches 20]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from swifttrack.data.bop import BopDataset
from swifttrack.data.pairs import ContextCache, JitterConfig, PairSampler, build_pairs
from swifttrack.data.synthetic import DEFAULT_PRESET, PRESETS


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default=DEFAULT_PRESET, choices=sorted(PRESETS))
    p.add_argument("--root", type=Path, default=None, help="a BOP dataset instead")
    p.add_argument("--split", default="train")
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--batches", type=int, default=20)
    p.add_argument("--threads", type=int, default=os.cpu_count())
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    root = args.root
    if root is None:
        from swifttrack.data.synthetic import ensure_dataset

        cache = Path(
            os.environ.get("SWIFTTRACK_DATA", Path(__file__).resolve().parents[1] / "data")
        )
        root = ensure_dataset(cache, PRESETS[args.preset]())
    ds = BopDataset.open(root, args.split)
    pairs = build_pairs(ds, 10)
    print(f"{root}/{args.split}: {len(pairs)} pairs at gap 10; torch threads {args.threads}")
    jitter = JitterConfig(0.003, 2.0, 5.0, 0.001)
    with tempfile.TemporaryDirectory() as tmp:
        for size in (64, 128):
            res = round(size * 1.9 / 1.5)
            t0 = time.perf_counter()
            ctx = ContextCache.build(
                ds,
                pairs,
                context_scale=1.9,
                resolution=res,
                path=Path(tmp) / f"ctx{size}.npy",
                progress=False,
            )
            build = time.perf_counter() - t0
            sampler = PairSampler(pairs, ctx, size, 0.5, jitter)
            g = torch.Generator().manual_seed(0)
            rng = np.random.default_rng(0)
            B = min(args.batch, len(pairs))
            sampler.batch(rng.permutation(len(pairs))[:B], g)  # warm-up
            t0 = time.perf_counter()
            for _ in range(args.batches):
                sampler.batch(rng.permutation(len(pairs))[:B], g)
            dt = time.perf_counter() - t0
            print(
                f"  {size}x{size}: {args.batches * B / dt:8.0f} pairs/s (batch {B}, jitter on);"
                f" context cache {res}px built once in {build:.1f} s"
            )


if __name__ == "__main__":
    main()
