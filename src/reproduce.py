"""The main job: a small but complete reproduction of the thesis's chapter 4.

``python src/reproduce.py`` runs, on the embedded synthetic dataset (generated on first
use): the table sweeps 4.3, 4.5, 4.7 and 4.10 (one seed, a short training budget of
optimizer steps per run, each with the video propagation evaluation; one row of Table 4.3
with two more seeds, for the report's seed-noise sentences), a short Optuna study,
the inference-speed benchmark, and finally ``reports/make_tables.py``. It prints where
``REPORT.md`` is and how to open optuna-dashboard and the MLflow UI on the same stores.

``--full`` is the full-size reproduction: every row with 3 seeds and the default training
budget (see the README for its expected CPU and GPU time).

Every step is a real command of the project (what a user would type); a step that fails is
reported and the others still run, so nothing already computed is lost.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TABLES = ("table_4_3", "table_4_5", "table_4_7", "table_4_10")
#: The quick reproduction runs one seed a row; this row of this table also runs these
#: extra seeds, so that the report can say how row differences compare with seed noise.
NOISE_ROW = ("table_4_3", "ess_0.17", "1,2")


def _run(name: str, cmd: list[str], log: list[tuple[str, float, int]]) -> int:
    t0 = time.perf_counter()
    print(f"\n=== {name}\n$ {shlex.join(cmd)}", flush=True)
    rc = subprocess.call(cmd, cwd=ROOT)
    dt = time.perf_counter() - t0
    log.append((name, dt, rc))
    print(
        f"=== {name}: {'ok' if rc == 0 else f'FAILED (exit {rc})'} in {dt / 60:.1f} min", flush=True
    )
    return rc


def _mlflow_url(outputs: Path) -> str:
    """The runs table of the project's experiment in the MLflow UI (Model-training view)."""
    from swifttrack.training.tracking_store import ui_url

    return ui_url(f"sqlite:///{outputs / 'mlflow.db'}", "swifttrack")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--full", action="store_true", help="3 seeds, default training budget")
    p.add_argument(
        "--steps-per-run",
        type=int,
        default=200,
        help="training budget of each table run in the quick reproduction, in optimizer steps"
        " (default 200: from the motion-pretrained trunk the compact flownets is 3.7 S-10F IoU"
        " points over identity at step 200)",
    )
    p.add_argument("--minutes-per-run", type=float, default=None, help=argparse.SUPPRESS)
    p.add_argument("--tables", default=",".join(TABLES), help="comma list of table sweeps")
    p.add_argument("--study-trials", type=int, default=3, help="trials of the quick study")
    p.add_argument("--skip-bench", action="store_true")
    args = p.parse_args(argv)
    if args.minutes_per_run is not None:
        p.error(
            "--minutes-per-run is gone: a run's budget is optimizer steps, so its result does not"
            " depend on the machine's load; use --steps-per-run (default 200)"
        )
    if args.steps_per_run <= 0:
        p.error(f"--steps-per-run must be > 0, got {args.steps_per_run}")

    py = sys.executable
    outputs = Path(os.environ.get("SWIFTTRACK_OUTPUTS", ROOT / "outputs"))
    common = ["trainer.progress=false"]
    if not args.full:
        # The tables compare accuracy: their video evaluations run the reference eager fp32
        # network rather than measuring inference.backend/weights=auto for every checkpoint.
        common += [
            f"trainer.max_steps={args.steps_per_run}",
            "inference.backend=eager",
            "inference.weights=fp32",
        ]
    log: list[tuple[str, float, int]] = []
    t0 = time.perf_counter()
    seed = [] if args.full else ["seed=0"]
    for table in [t for t in args.tables.split(",") if t]:
        _run(table, [py, "src/train.py", "-m", f"sweeps={table}", *common, *seed], log)
        if not args.full and table == NOISE_ROW[0]:
            _, row, seeds = NOISE_ROW
            extra = [f"+sweeps/rows={row}", f"seed={seeds}"]
            _run(f"{table} row {row}, seeds {seeds} (seed noise)",
                 [py, "src/train.py", "-m", f"sweeps={table}", *common, *extra], log)  # fmt: skip
    study = (
        [
            "hydra.sweeper.study_name=essential_theta_quick",
            f"hydra.sweeper.n_trials={args.study_trials}",
        ]
        if not args.full
        else []
    )
    _run(
        "optuna study essential_theta",
        [py, "src/train.py", "-m", "sweeps=essential_theta", *common, *seed, *study],
        log,
    )
    if not args.skip_bench:
        bench = [py, "benchmarks/bench_inference.py", "--csv", str(outputs / "bench_inference.csv")]
        if not args.full:
            bench += [
                "--quick",
                "--backbones",
                "flownets,lightflow,vgg16",
                "--sizes",
                "64",
                "--modes",
                "eager,bf16",
            ]
        _run("inference benchmark", bench, log)
    seeds = [] if args.full else ["--seeds", "1"]
    _run("report", [py, "reports/make_tables.py", "--out", str(outputs / "reports"), *seeds], log)

    print(f"\n=== done in {(time.perf_counter() - t0) / 60:.1f} min")
    for name, dt, rc in log:
        print(f"  {'ok    ' if rc == 0 else 'FAILED'} {dt / 60:6.1f} min  {name}")
    print(f"\nReport:          {outputs / 'reports' / 'REPORT.md'}")
    print(f"Optuna studies:  optuna-dashboard sqlite:///{outputs / 'optuna.db'}")
    print(
        f"MLflow runs:     mlflow ui --backend-store-uri sqlite:///{outputs / 'mlflow.db'}"
        " --host 127.0.0.1"
    )
    print(f"                 then open {_mlflow_url(outputs)}")
    return 0 if all(rc == 0 for _, _, rc in log) else 1


if __name__ == "__main__":
    sys.exit(main())
