"""Propagation strategies of one trained SwiftTrack on the test videos, against holding.

Runs the video protocol of the training's final evaluation (estimator every ``--period``
frames, SwiftTrack propagating in between) once per strategy (``chained``, ``anchored``,
``anchored/N``: re-anchor every N propagated frames) on the same checkpoint and prints, per
strategy, the mean over the videos of IoU (%) and ADD (mm) for SwiftTrack and for holding
the estimate, with the ratio ADD / hold ADD and the per-video figures. Prints figures;
asserts nothing.

    python benchmarks/bench_strategies.py CHECKPOINT [--strategies chained anchored anchored/10]
        [--period 30] [--max-frames N] [--no-mirror]

``--no-mirror`` runs the network one pass a pair where the checkpoint's ``model.mirror`` says
two (so the strategy and the mirror can be measured apart). Each line also gives the
thesis's regime (chained, one pass) of the same evaluation where the config runs it.

CHECKPOINT is a ``model.pt`` path or an MLflow run id; the dataset is the run's own (the
``dataset_root`` of the config saved beside its ``model.pt``, else the synthetic default).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from omegaconf import OmegaConf

from swifttrack.tracking.io import load_checkpoint
from swifttrack.tracking.video_evaluation import evaluate_videos

ROOT = Path(__file__).resolve().parents[1]


def strategy_settings(label: str) -> dict:
    """``chained`` | ``anchored`` | ``anchored/N`` -> the ``evaluation.tracker`` block."""
    name, _, every = label.partition("/")
    return {"propagation": name, "anchor_every": int(every) if every else None}


def _config(meta: dict, args: argparse.Namespace):
    """The training config beside the checkpoint (or composed defaults), set for the videos."""
    saved = Path(meta["path"]).parent / "config_resolved.yaml"
    if saved.is_file():
        cfg = OmegaConf.load(saved)
    else:
        from hydra import compose, initialize_config_dir

        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            cfg = compose("train", overrides=[f"input_size={meta['input_size']}"])
    cfg.evaluation.period = args.period
    cfg.evaluation.max_frames = args.max_frames
    cfg.evaluation.inference_mode = None  # an old run's saved alias: replaced by the group
    cfg.inference = {"backend": "eager", "weights": "fp32"}
    return cfg


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", help="model.pt or an MLflow run id")
    p.add_argument("--strategies", nargs="+", default=["chained", "anchored", "anchored/10"])
    p.add_argument("--period", type=int, default=30)
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--dataset-root", default=None, help="default: the run's dataset")
    p.add_argument("--no-mirror", action="store_true", help="one network pass a pair")
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)

    model, meta = load_checkpoint(args.checkpoint)
    if args.no_mirror:
        model.mirror = False
    cfg = _config(meta, args)
    root = args.dataset_root
    if root is None:
        from swifttrack.data.root import dataset_root

        root = dataset_root(cfg)
    out = Path(meta["path"]).parent / "strategies"
    rows = []
    for label in args.strategies:
        cfg.evaluation.tracker = strategy_settings(label)
        res = evaluate_videos(cfg, model, Path(root), None, out / label.replace("/", "_"))
        rows.append((label, res))
    vids = sorted(
        {k.split("/")[0] for k in rows[0][1] if k.startswith("video") and k[5:6].isdigit()}
    )
    mirror = "mirror-averaged" if getattr(model, "mirror", False) else "one pass"
    print(f"\n{meta['path']}: {len(vids)} videos, estimator every {args.period} frames, "
          f"network {mirror}")  # fmt: skip
    print(
        f"{'strategy':>14} {'IoU':>6} {'hold':>6} {'ADD':>6} {'hold':>6} {'ADD/hold':>8}"
        "  per video IoU / ADD"
    )
    for label, r in rows:
        per = "  ".join(f"{r[f'{v}/iou']:.1f}/{r[f'{v}/add']:.1f}" for v in vids)
        print(
            f"{label:>14} {r['video/iou']:6.2f} {r['video/estimator_iou']:6.2f} "
            f"{r['video/add']:6.2f} {r['video/estimator_add']:6.2f} "
            f"{r['video/add'] / r['video/estimator_add']:8.2f}  {per}"
        )
        if "video/thesis_iou" in r:
            print(f"{'(thesis regime)':>14} {r['video/thesis_iou']:6.2f} {'':6} "
                  f"{r['video/thesis_add']:6.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
