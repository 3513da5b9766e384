"""Time to accuracy: optimizer steps a SwiftTrack needs, per ``backbone.init``, to reach the
identity tracker's S-10F IoU plus a margin (issue 14: motion pretraining must get there in
at most a quarter of the steps training from scratch needs).

Each init trains one run of ``src/train.py`` (the project's own entry, logged to MLflow and
tagged ``bench=time_to_accuracy``) with the same seed and step budget, validating every
``--every`` steps; the S-10F IoU of each validation is read back from the run's MLflow
history. A run that never reaches the threshold prints ``>budget``. Prints figures;
asserts nothing.

    python benchmarks/bench_time_to_accuracy.py [--backbone flownets] [--inits motion scratch]
        [--steps 4000] [--every 100] [--margin 5] [--seed 0] [-- extra overrides]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _tracking_uri() -> str:
    out = Path(os.environ.get("SWIFTTRACK_OUTPUTS", ROOT / "outputs"))
    return os.environ.get("MLFLOW_TRACKING_URI", f"sqlite:///{out / 'mlflow.db'}")


def train_one(init: str, args: argparse.Namespace, tag: str) -> float:
    """Train one run (a subprocess of ``src/train.py``); returns its wall time, s."""
    cmd = [
        sys.executable,
        str(ROOT / "src" / "train.py"),
        f"backbone={args.backbone}",
        f"backbone.init={init}",
        f"seed={args.seed}",
        f"trainer.max_steps={args.steps}",
        f"trainer.val_every_steps={args.every}",
        "trainer.patience=1000000",  # the budget, not early stopping, ends every run
        "evaluation.propagation=false",
        f"logger.run_name=tta-{args.backbone}-{init.replace('/', '_')}-s{args.seed}",
        "+tags.bench=time_to_accuracy",
        f"+tags.bench_id={tag}",
        *args.overrides,
    ]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT)
    return time.perf_counter() - t0


def first_step(history: list[tuple[int, float]], threshold: float) -> int | None:
    """First step whose value reaches ``threshold`` (history sorted by step), or None."""
    return next((s for s, v in sorted(history) if v >= threshold), None)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backbone", default="flownets")
    p.add_argument("--inits", nargs="+", default=["motion", "scratch"])
    p.add_argument("--steps", type=int, default=4000, help="step budget of every run")
    p.add_argument("--every", type=int, default=100, help="validate every this many steps")
    p.add_argument("--margin", type=float, default=5.0, help="IoU points over identity")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("overrides", nargs="*", help="extra train.py overrides (after --)")
    args = p.parse_args()

    from mlflow.tracking import MlflowClient

    tag = time.strftime("%Y%m%d-%H%M%S")
    walls = {init: train_one(init, args, tag) for init in args.inits}
    client = MlflowClient(tracking_uri=_tracking_uri())
    exp = client.get_experiment_by_name(os.environ.get("SWIFTTRACK_EXPERIMENT", "swifttrack"))
    runs = client.search_runs([exp.experiment_id], f"tags.bench_id = '{tag}'")
    by_init = {
        r.data.tags.get("backbone_init", r.data.params.get("backbone.init")): r for r in runs
    }
    print(
        f"\nTime to S-10F IoU = identity + {args.margin:g} points, {args.backbone}, "
        f"seed {args.seed}, budget {args.steps} steps, validated every {args.every}:"
    )
    print(f"{'init':>24} {'identity IoU':>12} {'threshold':>9} {'steps':>7} "
          f"{'final IoU':>9} {'wall s':>7}")  # fmt: skip
    reached: dict[str, int | None] = {}
    for init in args.inits:
        run = by_init.get(init)
        if run is None:
            print(f"{init:>24} (no run found)")
            continue
        ident = run.data.metrics["s10f/identity_iou"]
        hist = [
            (m.step, m.value) for m in client.get_metric_history(run.info.run_id, "epoch/s10f/iou")
        ]
        steps = first_step(hist, ident + args.margin)
        reached[init] = steps
        shown = str(steps) if steps is not None else f">{args.steps}"
        print(f"{init:>24} {ident:12.2f} {ident + args.margin:9.2f} {shown:>7} "
              f"{run.data.metrics['s10f/iou']:9.2f} {walls[init]:7.0f}")  # fmt: skip
    if len(reached) >= 2 and "scratch" in reached:
        base = reached["scratch"]
        for init, steps in reached.items():
            if init == "scratch" or steps is None:
                continue
            if base is None:
                print(f"{init}: {steps} steps; scratch did not reach it in {args.steps}")
            else:
                print(f"{init}: {steps / base:.2f} of scratch's steps ({steps} / {base})")


if __name__ == "__main__":
    main()
