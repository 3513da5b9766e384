"""Study benchmark: one study of the project run by the real ``swifttrack_optuna`` sweeper
without pruning, with the median pruner and with multi-fidelity pruners (Hyperband,
successive halving; the resource is optimizer steps), over several TPE sampler seeds.

Each (variant, seed) is one ``python src/train.py -m sweeps=<study>`` command with its own
study name in the benchmark's storage (``<out>/optuna.db``), its trials validating every
``--every`` steps (the pruners' rungs) up to ``--steps``. Per study it prints the optimizer
steps its trials ran (summed; a pruned trial stops at its last report), the sweep's wall
time, worker utilisation (the trials' durations, ask to their MLflow run's end, summed /
(workers x wall time); ``util_span`` divides by the first ask to the last tell instead, leaving
out the sweep process's start; ``util_sweeper`` is the sweeper's own figure from the parent run),
the best objective and its regret against a dense grid over the searched parameters
(``GridSampler``, same per-trial budget, unpruned), computed once and cached in
``<out>/grid_<hash>.json`` keyed by the settings that define it. Per variant: mean steps
and their ratio to the unpruned study's, mean best, the seed noise (the unpruned best's
standard deviation over seeds) and whether the variant's mean best is within it. A
markdown table and a CSV; prints figures, asserts nothing.

    python benchmarks/bench_study.py                       # 4 variants x 3 seeds + the grid
    python benchmarks/bench_study.py --workers 2           # joblib launcher, 2 trials at once
    python benchmarks/bench_study.py --quick               # seconds per trial (the smoke test)
    python benchmarks/bench_study.py --variants none,sha --seeds 0,1,2 -- balancer=fixed

``--data tiny`` (the default) runs on ``debug=smoke``'s tiny dataset and narrow model so a
whole benchmark fits a 2-core machine; ``--data default`` on the project's defaults.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import optuna

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _study_results import (  # noqa: E402
    CODE_DIRS,
    STUDY_COLUMNS,
    VARIANT_COLUMNS,
    StudyFigures,
    code_version,
    git_commit,
    load_reference,
    markdown,
    reference_key,
    study_figures,
    study_row,
    summarise,
    target_lines,
)

ROOT = Path(__file__).resolve().parents[1]
#: The studies this benchmark can run: their searched parameters and bounds (from their
#: ``sweeps/<study>.yaml``) for the grid reference. Each minimizes its objective.
STUDIES = {
    "essential_theta": {"loss.theta": (0.01, 0.99)},
    "jitter_bounds": {
        "augmentation.a_m": (0.0005, 0.01),
        "augmentation.b_deg": (0.25, 8.0),
        "augmentation.c_px": (0.0, 15.0),
    },
}
#: Pruner variants (``sha``: successive halving); ``none`` is the baseline of the others.
VARIANTS = ("none", "median", "hyperband", "sha")
#: What ``--data`` adds to every trial.
DATA = {"tiny": ["debug=smoke"], "default": []}
#: The defaults, and what ``--quick`` changes (flags given explicitly win).
FULL = {"steps": 300, "every": 25, "trials": 10, "seeds": "0,1,2", "grid": 11, "startup": 4}
QUICK = {"steps": 6, "every": 2, "trials": 3, "seeds": "0,1", "grid": 2, "startup": 2}


#: Each variant's ``optuna.pruners`` class.
PRUNERS = {
    "none": "NopPruner",
    "median": "MedianPruner",
    "hyperband": "HyperbandPruner",
    "sha": "SuccessiveHalvingPruner",
}


def pruner_fields(variant: str, args: argparse.Namespace) -> dict[str, int]:
    """The keyword arguments of ``variant``'s pruner (resources in optimizer steps)."""
    return {
        "none": {},
        "median": {"n_startup_trials": args.median_startup, "n_warmup_steps": args.warmup},
        "hyperband": {
            "min_resource": args.min_resource,
            "max_resource": args.steps,
            "reduction_factor": args.reduction,
        },
        "sha": {"min_resource": args.min_resource, "reduction_factor": args.reduction},
    }[variant]


def pruner_overrides(variant: str, args: argparse.Namespace) -> list[str]:
    """Replace the study file's pruner by ``variant``'s (field by field: a whole-dict
    override would be merged into the file's), whatever pruner the file names."""
    from omegaconf import OmegaConf

    node = OmegaConf.load(ROOT / "sweeps" / f"{args.study}.yaml").hydra.sweeper.get("pruner")
    fields = [k for k in (node or {}) if k != "_target_"]
    return [
        *(f"~hydra.sweeper.pruner.{k}" for k in fields),
        f"hydra.sweeper.pruner._target_=optuna.pruners.{PRUNERS[variant]}",
        *(f"+hydra.sweeper.pruner.{k}={v}" for k, v in pruner_fields(variant, args).items()),
    ]


def trial_overrides(args: argparse.Namespace) -> list[str]:
    """What every trial of every study (the grid's too) trains with."""
    return [
        *DATA[args.data],
        f"trainer.max_steps={args.steps}",
        f"trainer.val_every_steps={args.every}",
        "trainer.patience=1000000",  # the step budget or a pruner ends a trial, not patience
        "trainer.num_threads=1",
        "trainer.progress=false",
        "evaluation.propagation=false",
        *args.overrides,
    ]


def sweep(args: argparse.Namespace, name: str, n_trials: int, extra: list[str]) -> float:
    """Run one study (a ``src/train.py -m`` subprocess, its log in ``<out>/<tag>/``);
    returns its wall time, s. Exits with the log's tail when the sweep fails."""
    workers = [f"hydra.sweeper.n_jobs={args.workers}"]
    if args.workers > 1:
        workers += ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={args.workers}"]
    cmd = [
        sys.executable, str(ROOT / "src" / "train.py"), "-m", f"sweeps={args.study}",
        *trial_overrides(args), f"hydra.sweeper.study_name={name}",
        f"hydra.sweeper.n_trials={n_trials}", f"hydra.sweeper.storage={args.storage}",
        f"hydra.sweeper.sweep_dir={args.run_dir / name}", *workers, *extra,
    ]  # fmt: skip
    log_path = args.run_dir / f"{name}.log"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    with log_path.open("w") as log:
        proc = subprocess.run(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = log_path.read_text()[-3000:]
        sys.exit(f"bench_study: study {name} failed (exit {proc.returncode}), {log_path}:\n{tail}")
    return wall


def grid_values(args: argparse.Namespace) -> dict[str, list[float]]:
    """``--grid`` evenly spaced values per searched parameter, ends included."""
    n = args.grid
    return {
        p: [round(lo + (hi - lo) * i / (n - 1), 6) for i in range(n)]
        for p, (lo, hi) in STUDIES[args.study].items()
    }


def reference(args: argparse.Namespace) -> dict:
    """The grid reference: cached when a file with the same settings exists, else run."""
    grid = grid_values(args)
    settings = {"study": args.study, "grid": grid, "trial_overrides": trial_overrides(args)}
    path = args.out / f"grid_{reference_key(settings)}.json"
    ref = None if args.refresh_grid else load_reference(path, settings)
    if ref is not None:
        # Settings make the key; the code is checked here and said, never silently reused.
        note = ""
        if ref.get("code") != code_version(ROOT):
            note = f"; computed at {ref['commit'][:9]}, other code in {', '.join(CODE_DIRS)}"
        print(f"grid reference: cached {path} ({ref['date']}{note})", flush=True)
        return ref
    n = math.prod(len(v) for v in grid.values())
    name = f"{args.tag}-grid"
    print(f"grid reference: {n} points, study {name} ...", flush=True)
    extra = [
        "hydra.sweeper.sampler._target_=optuna.samplers.GridSampler",
        *pruner_overrides("none", args),
        *(f"{p}=choice({','.join(map(str, v))})" for p, v in grid.items()),
    ]
    wall = sweep(args, name, n, extra)
    fig = study_figures(args.storage, name, args.tracking_uri, "grid", 0, wall, args.workers)
    ref = {
        "settings": settings, "best": fig.best, "study": name, "storage": args.storage,
        "steps": fig.steps, "wall_s": wall, "commit": git_commit(ROOT), "code": code_version(ROOT),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "trials": fig.trials,
        "values": _grid_points(args.storage, name),
    }  # fmt: skip
    path.write_text(json.dumps(ref, indent=1))
    print(f"grid reference: best {fig.best:.3f} in {wall:.0f} s, written to {path}", flush=True)
    return ref


def _grid_points(storage: str, name: str) -> list[dict]:
    study = optuna.load_study(study_name=name, storage=storage)
    return [{"params": t.params, "value": t.value} for t in study.trials if t.value is not None]


def run_variants(args: argparse.Namespace, ref_best: float) -> list[StudyFigures]:
    """Every (variant, seed) study, printed as it finishes."""
    rows = []
    for variant, seed in itertools.product(args.variants, args.seeds):
        name = f"{args.tag}-{variant}-s{seed}"
        extra = [
            f"hydra.sweeper.sampler.seed={seed}",
            f"+hydra.sweeper.sampler.n_startup_trials={args.startup}",
            *pruner_overrides(variant, args),
        ]
        wall = sweep(args, name, args.trials, extra)
        fig = study_figures(
            args.storage, name, args.tracking_uri, variant, seed, wall, args.workers
        )
        fig.regret = fig.best - ref_best
        rows.append(fig)
        print(
            f"  {variant:>9} seed {seed}: {fig.steps} steps, {wall:.0f} s, best {fig.best:.3f}, "
            f"regret {fig.regret:+.3f}, util {fig.util:.2f} ({fig.pruned} pruned)",
            flush=True,
        )
    return rows


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", default="essential_theta", choices=sorted(STUDIES))
    p.add_argument("--variants", default=",".join(VARIANTS), help=f"from {VARIANTS}")
    p.add_argument("--seeds", help=f"TPE sampler seeds (default {FULL['seeds']})")
    p.add_argument("--trials", type=int, help="trials per study")
    p.add_argument("--steps", type=int, help="per-trial budget, optimizer steps")
    p.add_argument("--every", type=int, help="validate (report to the pruner) every N steps")
    p.add_argument("--grid", type=int, help="grid reference: points per parameter")
    p.add_argument("--startup", type=int, help="TPE n_startup_trials")
    p.add_argument("--median-startup", type=int, default=3, help="MedianPruner n_startup_trials")
    p.add_argument("--warmup", type=int, help="MedianPruner n_warmup_steps (default 2 x every)")
    p.add_argument("--min-resource", type=int, help="Hyperband / SHA first rung (default every)")
    p.add_argument("--reduction", type=int, default=3, help="Hyperband / SHA reduction factor")
    p.add_argument("--workers", type=int, default=1, help="trials at once (>1: joblib)")
    p.add_argument("--data", default="tiny", choices=sorted(DATA))
    p.add_argument("--out", type=Path, help="benchmark folder (default <outputs>/bench_study)")
    p.add_argument("--csv", type=Path, help="CSV file (default <out>/<tag>/bench_study.csv)")
    p.add_argument("--refresh-grid", action="store_true", help="recompute the grid reference")
    p.add_argument("--quick", action="store_true", help=f"the smoke settings {QUICK}")
    p.add_argument("overrides", nargs="*", help="extra train.py overrides (after --)")
    args = p.parse_args(argv)
    for key, value in (QUICK if args.quick else FULL).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    args.warmup = 2 * args.every if args.warmup is None else args.warmup
    args.min_resource = args.every if args.min_resource is None else args.min_resource
    _check(p, args)
    return args


def _check(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Fail before any work on a bad flag, naming it."""
    args.variants = args.variants.split(",")
    bad = [v for v in args.variants if v not in VARIANTS]
    if bad or "none" not in args.variants:
        p.error(
            f"--variants: expected names from {VARIANTS} including 'none', "
            f"got {bad or args.variants}"
        )
    try:
        args.seeds = [int(s) for s in str(args.seeds).split(",")]
    except ValueError:
        p.error(f"--seeds: expected comma-separated integers, got {args.seeds!r}")
    for flag in ("trials", "steps", "every", "workers", "reduction"):
        if getattr(args, flag) < 1:
            p.error(f"--{flag}: expected a positive integer, got {getattr(args, flag)}")
    if args.every > args.steps:
        p.error(
            f"--every {args.every}: expected at most --steps {args.steps} (no report otherwise)"
        )
    if args.grid < 2:
        p.error(f"--grid: expected at least 2 points per parameter, got {args.grid}")
    if args.min_resource > args.steps:
        p.error(f"--min-resource {args.min_resource}: expected at most --steps {args.steps}")


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    outputs = Path(os.environ.get("SWIFTTRACK_OUTPUTS", ROOT / "outputs"))
    args.out = (args.out or outputs / "bench_study").resolve()
    args.tag = time.strftime("%Y%m%d-%H%M%S") + f"-{os.getpid()}"
    args.run_dir = args.out / args.tag
    args.run_dir.mkdir(parents=True, exist_ok=True)
    args.storage = f"sqlite:///{args.out / 'optuna.db'}"
    args.tracking_uri = os.environ.get("MLFLOW_TRACKING_URI", f"sqlite:///{outputs / 'mlflow.db'}")
    print(
        f"study {args.study}, {args.trials} trials x {args.steps} steps (reports every "
        f"{args.every}), seeds {args.seeds}, {args.workers} worker(s), data {args.data}; "
        f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}; logs in {args.run_dir}",
        flush=True,
    )
    for v in args.variants:
        fields = ", ".join(f"{k}={x}" for k, x in pruner_fields(v, args).items())
        print(f"  {v}: {PRUNERS[v]}({fields}), TPE n_startup_trials={args.startup}")
    t0 = time.perf_counter()
    ref = reference(args)
    rows = run_variants(args, float(ref["best"]))
    summary = summarise(rows)
    print(f"\nPer study (grid reference best {float(ref['best']):.3f}, {ref['steps']} steps):")
    print(markdown([study_row(r) for r in rows], STUDY_COLUMNS))
    print("\nPer variant (ratios to 'none'; the objective is minimized):")
    print(markdown(summary, VARIANT_COLUMNS))
    print("", *target_lines(summary, args.workers), sep="\n")
    print(
        f"\nbenchmark wall {time.perf_counter() - t0:.0f} s, load {os.getloadavg()[0]:.1f}",
        flush=True,
    )
    write_csv(args.csv or args.run_dir / "bench_study.csv", rows, summary)


def write_csv(path: Path, rows: list[StudyFigures], summary: list[dict]) -> None:
    """Studies (``kind=study``) and variant summaries (``kind=variant``) in one CSV."""
    columns = ["kind", *dict.fromkeys([*STUDY_COLUMNS, *VARIANT_COLUMNS])]
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, restval="")
        w.writeheader()
        w.writerows({"kind": "study", **study_row(r)} for r in rows)
        w.writerows({"kind": "variant", **s} for s in summary)
    print(f"CSV: {path}")


if __name__ == "__main__":
    main()
