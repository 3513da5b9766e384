"""The main job: a small but complete reproduction of the thesis's chapter 4.

``python src/reproduce.py`` runs, on the embedded synthetic dataset (generated on first
use): the table sweeps 4.3, 4.5, 4.7 and 4.10 (one seed, a short training budget of
optimizer steps per run, each with the video propagation evaluation; the report borrows
its seed noise from the shipped full reproduction at 3 seeds a row), a short Optuna study,
the inference-speed benchmark, and finally ``reports/make_tables.py``. It prints where
``REPORT.md`` is and how to open optuna-dashboard and the MLflow UI on the same stores.

``--full`` is the full-size reproduction: every row with 3 seeds (``--seeds``) and the
default training budget (or ``--steps-per-run``), whole videos. It resumes where it
stopped: a (table, row, seed) that already FINISHED in the store at the same budget on the
same dataset is not run again, so it can be run in parts (``--tables`` picks some).
``reports/bundle.py`` then writes its runs as a dated bundle that ships with the project.

Every step is a real command of the project (what a user would type); a step that fails is
reported and the others still run, so nothing already computed is lost.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from swifttrack.config import group_options
from swifttrack.training.mlflow_store import StopRequested

ROOT = Path(__file__).resolve().parents[1]
TABLES = ("table_4_3", "table_4_5", "table_4_7", "table_4_10")


#: Expected minutes of each stage of the quick reproduction (``make run``, 200 steps a run,
#: ``model.reverse``) with the data folder's dataset and caches in place, from a first
#: ``make run`` on the default ``handheld`` preset (README, "A first run": 2 cores of an AMD
#: EPYC with AVX512-BF16, 2026-12-22, runs that repeat a finished one reused) less what only
#: a first run does; a first run on an empty data folder adds the dataset's generation and
#: first crops (:data:`FIRST_RUN_MIN`). A stage's last measured time
#: (``<outputs>/reproduce_stages.json``) replaces its estimate.
STAGE_MIN = {
    "table_4_3": 7.4,
    "table_4_5": 1.7,
    "table_4_7": 3.1,
    "table_4_10": 3.3,
    "optuna study essential_theta": 2.6,
    "inference benchmark": 0.5,
    "report": 0.5,
}
FIRST_RUN_MIN = {"table_4_3": 3.4}
#: The full reproduction's estimate of one run, minutes: start-up, evaluation and whole
#: videos in both regimes (about 1.1 min on 2 cores), plus about 0.2 s an optimizer step
#: (measured at 300 steps, 2026-12-21, AMD EPYC with AVX512). A stage's measured time replaces it.
FULL_RUN_MIN, FULL_STEP_S = 1.1, 0.2
STAGES_FILE = "reproduce_stages.json"
#: Frames of each test video the quick reproduction's runs track (``evaluation.max_frames``).
QUICK_VIDEO_FRAMES = 300
#: Optimizer steps of each quick run. Not the shipped bundle's 300: a fresh-clone
#: ``make run`` at 300 steps (2026-12-22, 6319039) took 24.0 min after the install (13.5 at
#: 200 the day before, on a machine of the same kind that generated the dataset in 2.5 min
#: against 3.4), its validation metrics equal the bundle's seed 0 to the
#: digit, and it does not lift video 2 over hold: 7 of 18 runs fall below hold's IoU there
#: (5 of 18 at 200). Over the first 300 frames video 2 holds a still stretch at the image's
#: bottom edge after a jump, where the 300-step network drifts ~5 mm a frame upward
#: (docs/RESULTS.md, 2026-12-22); over whole videos every bundle run beats hold.
QUICK_STEPS = 200
#: How the quick runs' networks predict: the mirror (the default) and the time reversal
#: (``model.reverse``). At 200 steps, without it 5 of a first ``make run``'s 18 runs fell
#: below hold's IoU on video 2; with it all 9 runs of Tables 4.3 and 4.10 beat hold on every
#: video, IoU by 5.1 points or more (docs/RESULTS.md, 2026-12-22). The shipped bundle (300
#: steps) tracked without it; the report says so beside it. Not the config's default: at
#: 4000 steps it measured even (4 checkpoints, mean video IoU +0.3 points, ADD +0.02 mm).
QUICK_VIEWS = ("model.reverse=true",)


class Plan:
    """The stages to run with their expected minutes; prints each stage's expected time and
    the whole run's ETA, and records what each took for the next run's estimates."""

    def __init__(self, names: list[str], outputs: Path, first_run: bool) -> None:
        self.path = outputs / STAGES_FILE
        try:
            measured = json.loads(self.path.read_text())
        except (OSError, ValueError):
            measured = {}
        self.expected = {
            n: measured.get(
                n, STAGE_MIN.get(n, 2.0) + (FIRST_RUN_MIN.get(n, 0) if first_run else 0)
            )
            for n in names
        }
        self.measured = measured
        self.names = names
        self.t0 = time.perf_counter()

    def summary(self) -> str:
        total = sum(self.expected.values())
        return f"{len(self.names)} stages, expected about {total:.0f} min in all:\n" + "\n".join(
            f"  {m:5.1f} min  {n}" for n, m in self.expected.items()
        )

    def start(self, name: str) -> str:
        i = self.names.index(name)
        left = sum(self.expected[n] for n in self.names[i:])
        eta = time.strftime("%H:%M", time.localtime(time.time() + 60 * left))
        return (
            f"stage {i + 1}/{len(self.names)}, expected {self.expected[name]:.1f} min; "
            f"{left:.0f} min left in all, ETA {eta}"
        )

    def done(self, name: str, minutes: float) -> None:
        self.measured[name] = round(minutes, 2)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(json.dumps(self.measured, indent=1))
        except OSError:
            pass


def _run(name: str, cmd: list[str], log: list[tuple[str, float, int]], plan: Plan) -> int:
    t0 = time.perf_counter()
    print(f"\n=== {name} ({plan.start(name)})\n$ {shlex.join(cmd)}", flush=True)
    child = subprocess.Popen(cmd, cwd=ROOT)
    # A stop request to this process (SIGTERM) goes to the stage, which marks its run KILLED
    # and exits 143; then no further stage starts.
    previous = signal.signal(signal.SIGTERM, lambda signum, _f: child.send_signal(signum))
    try:
        rc = child.wait()
    finally:
        signal.signal(signal.SIGTERM, previous)
    dt = time.perf_counter() - t0
    log.append((name, dt, rc))
    if rc == 0:
        plan.done(name, dt / 60)
    print(
        f"=== {name}: {'ok' if rc == 0 else f'FAILED (exit {rc})'} in {dt / 60:.1f} min", flush=True
    )
    if rc == StopRequested.EXIT_STATUS or rc < 0:  # stopped (SIGTERM): the job stops here
        raise SystemExit(rc if rc > 0 else 128 - rc)
    return rc


def _tracking_uri(outputs: Path) -> str:
    """The store the runs write to: ``MLFLOW_TRACKING_URI`` (as in conf/logger/mlflow.yaml),
    else ``<outputs>/mlflow.db``."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{outputs / 'mlflow.db'}"


def _mlflow_url(outputs: Path) -> str:
    """The runs table of the project's experiment in the MLflow UI (Model-training view)."""
    from swifttrack.training.mlflow_store import ui_url

    return ui_url(_tracking_uri(outputs), "swifttrack")


def _parse(argv: list[str] | None) -> argparse.Namespace:
    """The command line, checked (a budget in minutes is refused: steps only)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--full", action="store_true", help="every row at --seeds seeds, resumable (see above)"
    )
    p.add_argument(
        "--steps-per-run",
        type=int,
        default=None,
        help=f"training budget of each table run, in optimizer steps (default: {QUICK_STEPS} in the"
        " quick reproduction; the config's trainer.max_steps with --full)",
    )
    p.add_argument("--seeds", type=int, default=3, help="seeds per row with --full (default 3)")
    p.add_argument("--minutes-per-run", type=float, default=None, help=argparse.SUPPRESS)
    p.add_argument("--tables", default=",".join(TABLES), help="comma list of table sweeps")
    p.add_argument("--study-trials", type=int, default=3, help="trials of the quick study")
    p.add_argument("--skip-bench", action="store_true")
    p.add_argument(
        "--parts",
        nargs="+",
        type=Path,
        default=[],
        metavar="BUNDLE",
        help="with --full: bundle folders of runs made elsewhere (reports/bundle.py); their"
        " FINISHED seeds at this budget on this dataset count as done (a reproduction in parts,"
        " across machines; bundle.py --add joins them into one bundle)",
    )
    p.add_argument(
        "overrides",
        nargs="*",
        metavar="KEY=VALUE",
        help="Hydra overrides for every training run of the reproduction (e.g."
        " trainer.max_time_min=null, for rows slower than the safety cap on this CPU; after"
        " --parts, put them after --)",
    )
    args = p.parse_args(argv)
    for o in args.overrides:
        if "=" not in o or o.startswith("="):
            p.error(f"override {o!r}: expected KEY=VALUE (a Hydra override, e.g. "
                    "trainer.max_time_min=null)")  # fmt: skip
    for part in args.parts:
        if not (part / "runs.csv").is_file():
            p.error(f"--parts {part}: no runs.csv there (a folder that reports/bundle.py wrote)")
    if args.minutes_per_run is not None:
        p.error(
            "--minutes-per-run is gone: a run's budget is optimizer steps, so its result does not"
            f" depend on the machine's load; use --steps-per-run (default {QUICK_STEPS})"
        )
    if args.steps_per_run is not None and args.steps_per_run <= 0:
        p.error(f"--steps-per-run must be > 0, got {args.steps_per_run}")
    if args.seeds < 1:
        p.error(f"--seeds must be >= 1, got {args.seeds}")
    if not args.full and args.steps_per_run is None:
        args.steps_per_run = QUICK_STEPS
    return args


def _stages(args: argparse.Namespace, outputs: Path) -> list[tuple[str, list[str]]]:
    """``(name, command)`` of each stage: the table sweeps, the study, the inference
    benchmark, the report."""
    py = sys.executable
    # The tables compare accuracy: their video evaluations run the float32 network in ONNX
    # Runtime (outputs within 1e-6 of eager, 3-4x faster; no int8, no measuring
    # inference.backend/weights=auto for every checkpoint).
    common = ["trainer.progress=false", "inference.backend=onnx", "inference.weights=fp32"]
    common += args.overrides
    if not args.full:
        # The quick runs follow each object over the first QUICK_VIDEO_FRAMES frames of each
        # (1000-frame) test video: the whole videos would add ~0.5 min a run.
        common += [
            f"trainer.max_steps={args.steps_per_run}",
            f"evaluation.max_frames={QUICK_VIDEO_FRAMES}",
            *QUICK_VIEWS,
        ]
    seed = [] if args.full else ["seed=0"]
    stages: list[tuple[str, list[str]]] = []
    if args.full:
        if args.steps_per_run is not None:
            common.append(f"trainer.max_steps={args.steps_per_run}")
        stages += _resumed_rows(args, outputs, common)
    for table in [t for t in args.tables.split(",") if t and not args.full]:
        # One seed a row: the report compares row differences with the seed sd of the
        # shipped full reproduction (reports/bundles/), which it shows beside these runs.
        stages.append((table, [py, "src/train.py", "-m", f"sweeps={table}", *common, *seed]))
    study = [] if args.full else [
        "hydra.sweeper.study_name=essential_theta_quick",
        f"hydra.sweeper.n_trials={args.study_trials}",
    ]  # fmt: skip
    study_cmd = [py, "src/train.py", "-m", "sweeps=essential_theta", *common, *seed, *study]
    if args.study_trials > 0:
        stages.append(("optuna study essential_theta", study_cmd))
    if not args.skip_bench:
        bench = [py, "benchmarks/bench_inference.py", "--csv", str(outputs / "bench_inference.csv")]
        if not args.full:
            # The reference, what auto picks on this machine (bf16 only where the CPU runs
            # it natively) and the default configuration's tracking step (its mirror
            # included): the table runs' own network, not a fixed guess.
            backbones = ",".join(group_options("backbone"))
            bench += ["--quick", "--backbones", backbones, "--sizes", "64",
                      "--presets", "compact", "--modes", "eager,auto,default"]  # fmt: skip
        stages.append(("inference benchmark", bench))
    seeds = ["--seeds", str(args.seeds if args.full else 1)]
    report = [py, "reports/make_tables.py", "--out", str(outputs / "reports"), *seeds]
    stages.append(("report", report))
    return stages


def _sweep_rows(table: str) -> tuple[str, list[str]]:
    """A table sweep's ``tags.table`` and its row ids (``+sweeps/rows`` of its file)."""
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(ROOT / "sweeps" / f"{table}.yaml")
    rows = cfg.hydra.sweeper.params["+sweeps/rows"]
    return str(cfg.tags.table), [r.strip() for r in str(rows).split(",") if r.strip()]


#: The columns :func:`_done_seeds` matches on (a bundle's ``runs.csv`` has them all).
MATCH_COLUMNS = ("status", "tags.table", "tags.row", "tags.seed", "tags.budget_steps",
                 "tags.dataset_root")  # fmt: skip


def _done_seeds(runs: Any, tag: str, row: str, steps: int, dataset: str) -> set[str]:
    """Seeds of a table row, among ``runs`` (a DataFrame with :data:`MATCH_COLUMNS`, strings),
    that FINISHED at ``steps`` optimizer steps on the dataset folder named ``dataset``; a run
    that the safety cap stopped (``tags.budget_exhausted = time``) did not spend its budget
    and is not done."""
    import pandas as pd

    folder = runs["tags.dataset_root"].map(lambda p: Path(p).name)
    capped = runs.get("tags.budget_exhausted", pd.Series("", index=runs.index)) == "time"
    hit = runs[(runs["status"] == "FINISHED") & (runs["tags.table"] == tag)
               & (runs["tags.row"] == row) & (runs["tags.budget_steps"] == str(steps))
               & (folder == dataset) & ~capped]  # fmt: skip
    return set(hit["tags.seed"])


def _finished_seeds(outputs: Path, tag: str, row: str, steps: int, dataset: str) -> set[str]:
    """:func:`_done_seeds` of the runs' MLflow store (:func:`_tracking_uri`)."""
    import pandas as pd
    from mlflow.tracking import MlflowClient

    uri = _tracking_uri(outputs)
    if uri.startswith("sqlite:///") and not Path(uri.removeprefix("sqlite:///")).is_file():
        return set()
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("swifttrack")
    if exp is None:
        return set()
    found = client.search_runs([exp.experiment_id], f"tags.table = '{tag}'", max_results=1000)
    tags = [c.removeprefix("tags.") for c in MATCH_COLUMNS[1:]] + ["budget_exhausted"]
    runs = pd.DataFrame(
        [[r.info.status] + [r.data.tags.get(t, "") for t in tags] for r in found],
        columns=[MATCH_COLUMNS[0]] + [f"tags.{t}" for t in tags],
    )
    return _done_seeds(runs, tag, row, steps, dataset)


def _part_seeds(parts: list[Path], tag: str, row: str, steps: int, dataset: str) -> set[str]:
    """:func:`_done_seeds` of the bundles ``parts`` (runs made elsewhere)."""
    import pandas as pd

    seeds: set[str] = set()
    for part in parts:
        runs = pd.read_csv(part / "runs.csv", dtype=str, keep_default_na=False)
        missing = [c for c in MATCH_COLUMNS if c not in runs]
        if missing:
            raise ValueError(f"{part / 'runs.csv'}: missing column(s) {missing}")
        seeds |= _done_seeds(runs, tag, row, steps, dataset)
    return seeds


def _resumed_rows(
    args: argparse.Namespace, outputs: Path, common: list[str]
) -> list[tuple[str, list[str]]]:  # fmt: skip
    """The full reproduction's stages: per table row, a multirun of the seeds that have not
    FINISHED yet at this budget on this dataset (rows with every seed done are skipped)."""
    from hydra import compose, initialize_config_dir

    from swifttrack.data.root import planned_root

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        # The budget and the dataset folder as the runs will have them: the trainer keys and
        # the user's overrides (a data.preset= names another folder).
        keys = [o for o in common if o.startswith("trainer.") or o in args.overrides]
        cfg = compose("train", overrides=keys)
    steps, dataset = int(cfg.trainer.max_steps), planned_root(cfg).name
    stages = []
    for table in [t for t in args.tables.split(",") if t]:
        tag, rows = _sweep_rows(table)
        for row in rows:
            done = _finished_seeds(outputs, tag, row, steps, dataset)
            elsewhere = _part_seeds(args.parts, tag, row, steps, dataset) - done
            todo = [str(s) for s in range(args.seeds) if str(s) not in done | elsewhere]
            in_parts = f" ({len(elsewhere)} in --parts)" if elsewhere else ""
            print(f"{table} row {row}: {args.seeds - len(todo)} of {args.seeds} seeds finished"
                  f"{in_parts} at {steps} steps on {dataset}", flush=True)  # fmt: skip
            if todo:
                cmd = [sys.executable, "src/train.py", "-m", f"sweeps={table}",
                       f"+sweeps/rows={row}", f"seed={','.join(todo)}", *common]  # fmt: skip
                name = f"{table} row {row}, seeds {','.join(todo)}"
                STAGE_MIN.setdefault(name, len(todo) * (FULL_RUN_MIN + steps * FULL_STEP_S / 60))
                stages.append((name, cmd))
    return stages


def _summary(log: list[tuple[str, float, int]], outputs: Path, minutes: float) -> None:
    """Each stage's outcome and time, then where the report, studies and runs are."""
    print(f"\n=== done in {minutes:.1f} min")
    for name, dt, rc in log:
        print(f"  {'ok    ' if rc == 0 else 'FAILED'} {dt / 60:6.1f} min  {name}")
    print(f"\nReport:          {outputs / 'reports' / 'REPORT.md'}")
    print(f"Optuna studies:  optuna-dashboard sqlite:///{outputs / 'optuna.db'}")
    print(
        f"MLflow runs:     mlflow ui --backend-store-uri {_tracking_uri(outputs)} --host 127.0.0.1"
    )
    print(f"                 then open {_mlflow_url(outputs)}")


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    # Absolute, so that the printed optuna-dashboard and mlflow commands work from any folder,
    # and handed on so that the stages (run in ROOT) write where this process reads.
    outputs = Path(os.environ.get("SWIFTTRACK_OUTPUTS", ROOT / "outputs")).resolve()
    if "SWIFTTRACK_OUTPUTS" in os.environ:
        os.environ["SWIFTTRACK_OUTPUTS"] = str(outputs)
    stages = _stages(args, outputs)
    first_run = not any(Path(os.environ.get("SWIFTTRACK_DATA", ROOT / "data")).glob("synthetic_*"))
    plan = Plan([n for n, _ in stages], outputs, first_run and not args.full)
    print(plan.summary(), flush=True)
    log: list[tuple[str, float, int]] = []
    t0 = time.perf_counter()
    for name, cmd in stages:
        _run(name, cmd, log, plan)
    _summary(log, outputs, (time.perf_counter() - t0) / 60)
    return 0 if all(rc == 0 for _, _, rc in log) else 1


if __name__ == "__main__":
    sys.exit(main())
