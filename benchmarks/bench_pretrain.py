"""Motion pretraining speed: where a trunk's build time goes (the on-the-fly generator or the
network) and what a whole build costs at the config's budget.

For each backbone at the training config's defaults (``conf/pretrain``, ``model``,
``input_size``): the generator alone (ms per batch of fresh pairs with their dense-flow
targets), the batch a step draws (from the replay pool: a quarter of it fresh), and
``--steps`` real pretraining steps (:func:`swifttrack.training.pretrain.pretrain_trunk`:
generator, forward, the L1 losses, backward, Adam), after one warm-up step; the projected
build time is s/step x ``pretrain.steps``. Run it on a quiet machine: another process on
the 2 cores distorts every figure. Prints figures; asserts nothing about time.

    python benchmarks/bench_pretrain.py [--backbones flownets,lightflow,vgg16] [--steps 40]
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import os
import time

import torch
from hydra import compose, initialize_config_dir

from swifttrack.config import project_root
from swifttrack.data import motion
from swifttrack.data.motion import MotionPairs
from swifttrack.inference import cpu_info
from swifttrack.models import list_backbones
from swifttrack.training.pretrain import pretrain_trunk, settings_from_config


def _settings(backbone: str):
    with initialize_config_dir(str(project_root() / "conf"), version_base=None):
        return settings_from_config(compose("train", overrides=[f"backbone={backbone}"]))


def _generator_ms(S: int, B: int, grid: int, batches: int) -> tuple[float, float]:
    """ms of B fresh pairs from the generator, and of the batch a step draws (the replay
    pool's, where the tree has one; else the same)."""
    gen = MotionPairs(S, seed=0)
    # What pretraining draws: the dense flow (``flow=True``; trees before it: ``dense``).
    kw = {"flow": True} if "flow" in inspect.signature(gen.__call__).parameters else {"dense": True}

    def timed(fn) -> float:
        fn()
        t0 = time.perf_counter()
        for _ in range(batches):
            fn()
        return (time.perf_counter() - t0) / batches * 1e3

    fresh = timed(lambda: gen(B, grid=grid, **kw))
    replay = getattr(motion, "MotionReplay", None)
    if replay is None:
        return fresh, fresh
    from swifttrack.training.pretrain import REPLAY_FRESH, REPLAY_POOL

    pool = replay(gen, REPLAY_POOL, max(1, round(REPLAY_FRESH * B)), grid)
    return fresh, timed(lambda: pool(B))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--backbones", default=",".join(list_backbones()))
    ap.add_argument("--steps", type=int, default=40, help="timed steps per backbone")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: all)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    cpu = cpu_info()
    load = os.getloadavg()[0]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, load average "
          f"{load:.1f}; CPU {cpu.model}, flags {', '.join(cpu.reported)}")  # fmt: skip
    print(f"{'backbone':10s} {'precision':9s} {'gen ms':>8s} {'batch ms':>8s} {'step s':>8s} "
          f"{'batch share':>11s} {'steps':>6s} {'build s':>8s}")  # fmt: skip
    for backbone in [b for b in args.backbones.split(",") if b]:
        s = _settings(backbone)
        gen_ms, batch_ms = _generator_ms(
            s.input_size, s.batch_size, s.grid, max(5, args.steps // 4)
        )
        pretrain_trunk(dataclasses.replace(s, steps=1), progress=False)  # warm-up
        out = pretrain_trunk(dataclasses.replace(s, steps=args.steps), progress=False)
        step_s = out["seconds"] / args.steps
        print(
            f"{backbone:10s} {out['precision']:9s} {gen_ms:8.1f} {batch_ms:8.1f} {step_s:8.3f} "
            f"{batch_ms / 1e3 / step_s:11.0%} {s.steps:6d} {step_s * s.steps:8.0f}"
        )


if __name__ == "__main__":
    main()
