"""``python -m swifttrack.data.synthetic``: generate a dataset, print its statistics or
check an existing BOP root (usage in the package docstring)."""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path
from typing import Any

from swifttrack.data._check import check_dataset
from swifttrack.data.synthetic._config import DEFAULT_PRESET, PRESETS, SPLITS
from swifttrack.data.synthetic._generate import generate
from swifttrack.data.synthetic._stats import dataset_stats


def main(argv: list[str] | None = None) -> int:
    """Command-line entry: generate a dataset and optionally print its statistics."""
    from swifttrack.data import synthetic  # the package: its docstring describes the command

    ap = argparse.ArgumentParser(
        prog="python -m swifttrack.data.synthetic", description=synthetic.__doc__.split("\n")[0]
    )
    ap.add_argument("--out", type=Path, required=True, help="dataset root to create")
    ap.add_argument("--preset", choices=sorted(PRESETS), default=DEFAULT_PRESET)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--video-frames", type=int, default=None, help="frames per test video")
    ap.add_argument("--workers", type=int, default=None, help="processes (0 = all cores)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    ap.add_argument("--stats", action="store_true", help="print dataset statistics")
    ap.add_argument(
        "--check",
        action="store_true",
        help="print the ground-truth self-check's report (an existing --out without "
        "--overwrite is checked, not generated; exit status 1 if it fails)",
    )
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.check and args.out.exists() and not args.overwrite:
        return _print_check(args.out)
    overrides: dict[str, Any] = {}
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.video_frames is not None:
        overrides["test_frames"] = args.video_frames
    if args.workers is not None:
        overrides["workers"] = args.workers
    cfg = PRESETS[args.preset](**overrides)
    t0 = time.perf_counter()
    generate(args.out, cfg, progress=True, overwrite=args.overwrite)
    dt = time.perf_counter() - t0
    n = sum(cfg.scenes(s)[0] * len(cfg.rendered_frames(s)) for s in SPLITS)
    print(f"generated {args.out} ({n} frames) in {dt:.1f} s = {n / dt:.1f} frames/s")
    if args.stats:
        print(json.dumps(dataset_stats(args.out), indent=2))
    return _print_check(args.out) if args.check else 0


def _print_check(root: Path) -> int:
    """Prints :func:`check_dataset`'s report on ``root``; 0 if it passed, else 1."""
    report = check_dataset(root)
    print(report.summary())
    return 0 if report.ok else 1
