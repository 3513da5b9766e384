"""Speed of the real training step per backbone x input size x variant (fp32, bf16, compile).

One step is what ``python src/train.py`` runs per optimizer step, without Lightning:
``PairSampler.batch`` (memmap gather, jitter, grid_sample), forward, the loss, the
balancer's backward, gradient clipping and Adam (``SwiftTrackModule.train_step``), built
from the composed Hydra config (``conf/train.yaml``, ``model=compact`` unless
``--preset``). Prints (never asserts) samples/s (batch / median step time after warm-up),
the share of the step spent on the batch, each variant's ratio to fp32 eager measured in
the same run, the compile time, the time a ``--budget``-step run would take
(compile + steps), and the CPU flags that decide bf16 speed (lscpu).

    python benchmarks/bench_train.py --quick
    python benchmarks/bench_train.py --backbones flownets --sizes 64 --variants fp32,bf16
    python benchmarks/bench_train.py --data-preset default --steps 40

Variants: ``fp32`` (eager), ``bf16`` (autocast + channels-last, what ``trainer.precision=bf16``
runs), ``compile`` (fp32 through ``torch.compile``), ``bf16_compile``. Ratios compare rows
of one run only: the machine is shared and its CPU model changes between sessions.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra import compose, initialize_config_dir

from swifttrack.config import group_options
from swifttrack.data.synthetic import PRESETS, generate
from swifttrack.training.speed import REPORTED_CPU_FLAGS, cpu_flags, native_bf16

log = logging.getLogger("bench_train")
ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ("fp32", "bf16", "compile", "bf16_compile")


def _cfg(root: Path, backbone: str, size: int, preset: str, batch: int):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(
            "train",
            overrides=[
                f"data.root={root}",
                f"backbone={backbone}",
                f"input_size={size}",
                f"model={preset}",
                f"trainer.batch_size={batch}",
                "trainer.progress=false",
            ],
        )


def _module(cfg, variant: str):
    from swifttrack.training.build import build_balancer, build_loss, build_model
    from swifttrack.training.module import SwiftTrackModule

    torch.manual_seed(0)
    model = build_model(cfg)
    loss = build_loss(cfg)
    balancer = build_balancer(cfg, loss)
    bf16 = variant.startswith("bf16")
    module = SwiftTrackModule(
        model,
        loss,
        balancer,
        [],
        lr=float(cfg.trainer.lr),
        weight_decay=float(cfg.trainer.weight_decay),
        head_lr_scale=float(cfg.trainer.head_lr_scale),
        lr_schedule="constant",  # the step alone is timed (the schedule is one scalar a step)
        max_steps=int(cfg.trainer.max_steps),
        lr_min_scale=float(cfg.trainer.lr_min_scale),
        channels_last=bf16,
        grad_clip_norm=cfg.trainer.get("grad_clip_norm"),
        compile=variant.endswith("compile"),
    )
    return module, module.configure_optimizers(), bf16


def time_variant(cfg, data, variant: str, warmup: int, steps: int) -> dict[str, float]:
    """Time ``steps`` training steps of one variant after ``warmup`` (the first one, with
    any compile, timed on its own).

    Returns:
        ``sps`` samples/s, ``batch_ms`` median sampler time, ``step_ms`` median whole-step
        time and ``first_s`` the first step's time (compile included).
    """
    module, opt, bf16 = _module(cfg, variant)
    module.train()
    B = int(cfg.trainer.batch_size)
    n = len(data.train)
    rng = np.random.default_rng(0)
    g = torch.Generator().manual_seed(0)
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else nullcontext()

    def step() -> tuple[float, float]:
        t0 = time.perf_counter()
        batch = data.train.batch(rng.choice(n, B, replace=n < B), g)
        t1 = time.perf_counter()
        with ctx:
            module.train_step(batch, opt)
        return t1 - t0, time.perf_counter() - t0

    first = step()[1]
    for _ in range(warmup):
        step()
    times = [step() for _ in range(steps)]
    step_s = statistics.median(t for _, t in times)
    return {
        "sps": B / step_s,
        "batch_ms": 1e3 * statistics.median(b for b, _ in times),
        "step_ms": 1e3 * step_s,
        "first_s": first,
    }


def _dataset(preset: str, root: Path | None, tmp: Path) -> Path:
    if root is not None:
        return root
    cache = os.environ.get("SWIFTTRACK_DATA")
    if cache:
        from swifttrack.data.synthetic import ensure_dataset

        return ensure_dataset(Path(cache), PRESETS[preset](), progress=False)
    return generate(tmp / preset, PRESETS[preset](), progress=False)


def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Benchmark every backbone x size x variant; returns the rows."""
    from swifttrack.training.run import build_data

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = _dataset(args.data_preset, args.root, Path(tmp))
        for size in args.sizes:
            for backbone in args.backbones:
                cfg = _cfg(root, backbone, size, args.preset, args.batch)
                cfg.paths.cache_dir = str(Path(tmp) / "cache")
                data = build_data(cfg, progress=False, root=root)
                base = None
                for variant in args.variants:
                    r = time_variant(cfg, data, variant, args.warmup, args.steps)
                    base = r["sps"] if variant == "fp32" else base
                    compile_s = max(0.0, r["first_s"] - r["step_ms"] / 1e3)
                    rows.append(
                        dict(
                            backbone=backbone,
                            size=size,
                            variant=variant,
                            **r,
                            ratio=r["sps"] / base if base else float("nan"),
                            compile_s=compile_s if "compile" in variant else 0.0,
                            budget_min=(compile_s + args.budget * r["step_ms"] / 1e3) / 60,
                        )
                    )
                    _print_row(rows[-1])
    return rows


def _print_row(r: dict[str, Any]) -> None:
    print(
        f"{r['backbone']:>10} {r['size']:>4} {r['variant']:>13} {r['sps']:9.0f} "
        f"{r['ratio']:6.2f}x {r['batch_ms']:8.1f} {r['step_ms']:8.1f} "
        f"{r['compile_s']:9.1f} {r['budget_min']:10.1f}",
        flush=True,
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backbones", default=",".join(group_options("backbone")))
    p.add_argument("--sizes", default="64,128")
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--preset", default="compact", help="model preset (conf/model)")
    p.add_argument("--data-preset", default="tiny", choices=sorted(PRESETS))
    p.add_argument("--root", type=Path, default=None, help="a BOP dataset instead")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--budget", type=int, default=4000, help="steps of the projected run")
    p.add_argument("--threads", type=int, default=os.cpu_count())
    p.add_argument("--quick", action="store_true", help="3 warm-up, 8 timed steps")
    args = p.parse_args()
    args.backbones = args.backbones.split(",")
    args.sizes = [int(s) for s in args.sizes.split(",")]
    args.variants = args.variants.split(",")
    bad = [v for v in args.variants if v not in VARIANTS]
    if bad:
        p.error(f"--variants: unknown {bad}, expected a list drawn from {VARIANTS}")
    if args.quick:
        args.warmup, args.steps = 3, 8
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(args.threads)
    flags = cpu_flags()
    print(
        f"torch {torch.__version__}, {args.threads} threads, batch {args.batch}, "
        f"model {args.preset}, data {args.root or args.data_preset}; native bf16: "
        f"{native_bf16('cpu')}; CPU flags: "
        + ", ".join(f"{f}={'yes' if f in flags else 'no'}" for f in REPORTED_CPU_FLAGS)
    )
    print(
        f"{'backbone':>10} {'size':>4} {'variant':>13} {'samples/s':>9} {'vs fp32':>7} "
        f"{'batch_ms':>8} {'step_ms':>8} {'compile_s':>9} {f'{args.budget}st_min':>10}"
    )
    run(args)


if __name__ == "__main__":
    main()
