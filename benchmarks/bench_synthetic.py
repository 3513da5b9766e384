"""Synthetic generator speed: frames/s (wall and per-core CPU) and disk size.

Usage::

    python benchmarks/bench_synthetic.py [--preset tiny|default] [--workers N] [--frames N]

Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import cv2

from swifttrack.data.synthetic import (
    DEFAULT_PRESET,
    PRESETS,
    dataset_stats,
    generate,
    plan_scene,
    render_scene,
)


def _cpu_s() -> float:
    self_ = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return self_.ru_utime + self_.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", choices=sorted(PRESETS), default="tiny")
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--frames", type=int, default=60, help="frames of the single-scene render")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    cfg = PRESETS[args.preset](workers=args.workers)
    with tempfile.TemporaryDirectory() as tmp:
        # Single scene, one core: render + JPEG write per frame.
        one = PRESETS[DEFAULT_PRESET](train_frames=args.frames)
        plan = plan_scene(one, "train", 1)
        render_scene(plan_scene(one, "train", 2), Path(tmp) / "warm", one)  # build assets
        c0, t0 = _cpu_s(), time.perf_counter()
        render_scene(plan, Path(tmp) / "one", one)
        dt, dc = time.perf_counter() - t0, _cpu_s() - c0
        print(
            f"single scene ({len(plan.obj_ids)} objects, {args.frames} frames): "
            f"{args.frames / dt:.1f} frames/s wall, {1000 * dc / args.frames:.1f} ms CPU/frame"
        )
        # Whole preset.
        n = sum(cfg.scenes(s)[0] * cfg.scenes(s)[1] for s in ("train", "val", "test"))
        c0, t0 = _cpu_s(), time.perf_counter()
        root = generate(Path(tmp) / "ds", cfg, progress=False)
        dt, dc = time.perf_counter() - t0, _cpu_s() - c0
        stats = dataset_stats(root)
        print(
            f"preset {args.preset}: {n} frames in {dt:.1f} s wall = {n / dt:.1f} frames/s "
            f"({dc:.1f} CPU s, {1000 * dc / n:.1f} ms CPU/frame), {stats['disk_mb']:.1f} MB"
        )


if __name__ == "__main__":
    main()
