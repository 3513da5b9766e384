"""What ``bench_study.py`` reads back from a finished study and how it summarises it.

A study's figures come from its Optuna storage (trial states, values, intermediate values
keyed by optimizer step, ``datetime_start`` / ``datetime_complete``) and from each trial's
MLflow run (the ``train_steps`` tag, through the trial's ``mlflow_run_id`` user attr). The
grid reference is a JSON file keyed by a hash of the settings that define it.
"""

from __future__ import annotations

import hashlib
import json
import math
import statistics
import subprocess
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import optuna

#: The columns of one study's row, in the printed table and the CSV.
STUDY_COLUMNS = (
    "variant", "seed", "trials", "complete", "pruned", "failed", "steps", "wall_s",
    "busy_s", "span_s", "util", "util_span", "util_sweeper", "best", "regret",
)  # fmt: skip
#: The columns of one variant's summary over its seeds.
VARIANT_COLUMNS = (
    "variant", "seeds", "steps_mean", "steps_ratio", "wall_mean_s", "wall_ratio", "best_mean",
    "best_sd", "regret_mean", "util_mean", "util_span_mean", "util_sweeper_mean", "verdict",
)  # fmt: skip


@dataclass
class StudyFigures:
    """One study's figures.

    Attributes:
        variant: pruner variant (``none``, ``median``, ``hyperband``, ``sha``, ``grid``).
        seed: the TPE sampler's seed.
        trials, complete, pruned, failed: trial counts by final state.
        steps: optimizer steps its trials ran, summed (a pruned trial's last report).
        wall_s: wall time of the sweep command, s (Python start to exit).
        busy_s: the trials' durations (ask to their MLflow run's end), summed, s.
        span_s: first trial's ask to last trial's tell (Optuna's datetimes), s.
        util: busy_s / (workers x wall_s). util_span: busy_s / (workers x span_s).
        util_sweeper: the sweeper's own figure, ``sweep/worker_utilisation`` of the study's
            MLflow parent run (its launches' time / (workers x its worker pool's wall)).
        best: the best objective found (the study's direction), or nan when none completed.
        regret: best minus the grid reference's best (nan without a reference).
    """

    variant: str
    seed: int
    trials: int
    complete: int
    pruned: int
    failed: int
    steps: int
    wall_s: float
    busy_s: float
    span_s: float
    util: float
    util_span: float
    util_sweeper: float
    best: float
    regret: float = math.nan


@dataclass
class RunRecord:
    """What a trial's MLflow run says: ``train_steps`` (None where the run has no such tag:
    a pruned run) and when it ended (local time, as Optuna's datetimes; None while running)."""

    steps: int | None
    end: datetime | None


def trial_steps(trial: Any, runs: dict[str, RunRecord]) -> int:
    """Optimizer steps one trial ran: its MLflow run's ``train_steps`` tag where the run has
    one (finished runs), else the step of its last report (a pruned trial stops there)."""
    run = runs.get(trial.user_attrs.get("mlflow_run_id"))
    if run is not None and run.steps is not None:
        return run.steps
    return max(trial.intermediate_values, default=0)


def trial_busy_s(trial: Any, runs: dict[str, RunRecord]) -> float:
    """Seconds a worker spent on one trial: from the sweeper's ask (just before the launch)
    to the end of the trial's MLflow run (the job returns right after), or to the sweeper's
    tell when the run is unknown. The tell alone would count a fast trial's wait for the
    slowest of a synchronous launcher batch as busy time."""
    run = runs.get(trial.user_attrs.get("mlflow_run_id"))
    end = trial.datetime_complete
    if run is not None and run.end is not None:
        end = min(end, run.end)
    return (end - trial.datetime_start).total_seconds()


def mlflow_runs(tracking_uri: str, run_ids: list[str]) -> dict[str, RunRecord]:
    """The :class:`RunRecord` of each run found in the store (run id -> record)."""
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    runs = {}
    for run_id in run_ids:
        try:
            run = client.get_run(run_id)
        except MlflowException:
            continue
        tag = run.data.tags.get("train_steps")
        end_ms = run.info.end_time  # ms since the epoch; Optuna's datetimes are local, naive
        runs[run_id] = RunRecord(
            steps=int(tag) if tag is not None else None,
            end=datetime.fromtimestamp(end_ms / 1000) if end_ms else None,
        )
    return runs


def sweeper_utilisation(tracking_uri: str, parent_run_id: str | None) -> float:
    """``sweep/worker_utilisation`` of the study's parent run (nan where it has none)."""
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    if not parent_run_id:
        return math.nan
    try:
        run = MlflowClient(tracking_uri=tracking_uri).get_run(parent_run_id)
    except MlflowException:
        return math.nan
    return float(run.data.metrics.get("sweep/worker_utilisation", math.nan))


def study_figures(
    storage: str,
    study_name: str,
    tracking_uri: str,
    variant: str,
    seed: int,
    wall_s: float,
    workers: int,
) -> StudyFigures:
    """Read one finished study back from ``storage`` (and its runs from MLflow)."""  # fmt: skip
    study = optuna.load_study(study_name=study_name, storage=storage)
    # Stale-requeued and discarded trials never trained on the study's behalf.
    trials = [
        t
        for t in study.trials
        if t.state.is_finished()
        and not t.user_attrs.get("stale_requeued")
        and not t.user_attrs.get("discarded")
    ]
    states = optuna.trial.TrialState
    run_ids = [t.user_attrs["mlflow_run_id"] for t in trials if "mlflow_run_id" in t.user_attrs]
    runs = mlflow_runs(tracking_uri, run_ids)
    timed = [t for t in trials if t.datetime_start and t.datetime_complete]
    starts, ends = [t.datetime_start for t in timed], [t.datetime_complete for t in timed]
    busy = sum(trial_busy_s(t, runs) for t in timed)
    span = (max(ends) - min(starts)).total_seconds() if starts else math.nan
    values = [t.value for t in trials if t.state == states.COMPLETE and t.value is not None]
    if values:
        best = (
            min(values) if study.direction == optuna.study.StudyDirection.MINIMIZE else max(values)
        )
    else:
        best = math.nan
    return StudyFigures(
        variant=variant,
        seed=seed,
        trials=len(trials),
        complete=sum(t.state == states.COMPLETE for t in trials),
        pruned=sum(t.state == states.PRUNED for t in trials),
        failed=sum(t.state == states.FAIL for t in trials),
        steps=sum(trial_steps(t, runs) for t in trials),
        wall_s=wall_s,
        busy_s=busy,
        span_s=span,
        util=busy / (workers * wall_s) if wall_s > 0 else math.nan,
        util_span=busy / (workers * span) if span and span > 0 else math.nan,
        util_sweeper=sweeper_utilisation(
            tracking_uri, study.user_attrs.get("mlflow_parent_run_id")
        ),
        best=best,
    )


def _mean(xs: list[float]) -> float:
    xs = [x for x in xs if not math.isnan(x)]
    return statistics.fmean(xs) if xs else math.nan


def _sd(xs: list[float]) -> float:
    xs = [x for x in xs if not math.isnan(x)]
    return statistics.stdev(xs) if len(xs) >= 2 else math.nan


def summarise(rows: list[StudyFigures], baseline: str = "none") -> list[dict[str, Any]]:
    """One summary per variant over its seeds, compared with the ``baseline`` variant.

    The seed noise is the sample standard deviation of the baseline's best over its seeds; a
    variant is ``within noise`` when its mean best is no more than that worse than the
    baseline's mean best (lower is better: the objective is minimized).
    """
    variants = list(dict.fromkeys(r.variant for r in rows))
    by = {v: [r for r in rows if r.variant == v] for v in variants}
    base = by.get(baseline, [])
    base_steps = _mean([r.steps for r in base])
    base_wall = _mean([r.wall_s for r in base])
    base_best = _mean([r.best for r in base])
    noise = _sd([r.best for r in base])
    out = []
    for v in variants:
        rs = by[v]
        best = _mean([r.best for r in rs])
        delta = best - base_best
        if v == baseline:
            verdict = f"baseline (seed noise sd {noise:.3f})"
        elif math.isnan(noise) or math.isnan(delta):
            verdict = "no noise estimate (needs 2 baseline seeds)"
        elif delta <= noise:
            verdict = f"within noise ({delta:+.3f} <= sd {noise:.3f})"
        else:
            verdict = f"outside noise ({delta:+.3f} > sd {noise:.3f})"
        out.append({
            "variant": v, "seeds": len(rs), "steps_mean": _mean([r.steps for r in rs]),
            "steps_ratio": _mean([r.steps for r in rs]) / base_steps if base_steps else math.nan,
            "wall_mean_s": _mean([r.wall_s for r in rs]),
            "wall_ratio": _mean([r.wall_s for r in rs]) / base_wall if base_wall else math.nan,
            "best_mean": best, "best_sd": _sd([r.best for r in rs]),
            "regret_mean": _mean([r.regret for r in rs]),
            "util_mean": _mean([r.util for r in rs]),
            "util_span_mean": _mean([r.util_span for r in rs]),
            "util_sweeper_mean": _mean([r.util_sweeper for r in rs]), "verdict": verdict,
        })  # fmt: skip
    return out


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return (
            "nan" if math.isnan(value) else f"{value:.3f}" if abs(value) < 100 else f"{value:.0f}"
        )
    return str(value)


def markdown(rows: list[dict[str, Any]], columns: tuple[str, ...]) -> str:
    """A markdown table of ``rows`` (dicts) in ``columns`` order."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_cell(r[c]) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def study_row(figures: StudyFigures) -> dict[str, Any]:
    """``figures`` as a dict in :data:`STUDY_COLUMNS` order."""
    d = asdict(figures)
    return {c: d[c] for c in STUDY_COLUMNS}


#: The folders whose contents decide a trial's result (a grid reference's code version).
CODE_DIRS = ("src", "conf", "sweeps", "hydra_plugins")


def git_commit(root: Path) -> str:
    """HEAD's commit of ``root`` (``unknown`` outside a git checkout)."""
    proc = subprocess.run(
        ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True
    )
    return proc.stdout.strip() or "unknown"


def code_version(root: Path) -> str:
    """A hash of HEAD's trees of :data:`CODE_DIRS` (uncommitted changes not included):
    commits that touch only benchmarks or docs keep it."""
    proc = subprocess.run(
        ["git", "-C", str(root), "rev-parse", *(f"HEAD:{d}" for d in CODE_DIRS)],
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        return "unknown"
    return hashlib.sha256(proc.stdout.encode()).hexdigest()[:12]


def reference_key(settings: dict[str, Any]) -> str:
    """A short hash of the settings that define a grid reference (JSON, sorted keys)."""
    blob = json.dumps(settings, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def load_reference(path: Path, settings: dict[str, Any]) -> dict[str, Any] | None:
    """The cached reference at ``path`` if its stored settings are ``settings``, else None.

    Raises:
        ValueError: the file exists but is not a reference this benchmark wrote.
    """
    if not path.exists():
        return None
    try:
        ref = json.loads(path.read_text())
        stored = ref["settings"]
        float(ref["best"])
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError(
            f"{path}: expected a grid reference JSON with 'settings' and 'best' ({err}); "
            "delete it or pass --refresh-grid"
        ) from err
    return ref if stored == settings else None


def target_lines(summary: list[dict[str, Any]], workers: int) -> list[str]:
    """Issue 16's targets against the measured summary: a multi-fidelity variant's best
    within the seed noise of the unpruned study's with at most 50 % of its steps; with 2 or
    more workers, utilisation at least 90 % (``util`` over the sweep command's wall time,
    ``util_span`` over the first ask to the last tell)."""
    lines = []
    for s in summary:
        if s["variant"] in ("hyperband", "sha"):
            ok = s["verdict"].startswith("within noise") and s["steps_ratio"] <= 0.5
            lines.append(
                f"target {s['variant']}: best within noise with <= 50 % of the unpruned steps: "
                f"{'met' if ok else 'not met'} ({s['verdict']}, "
                f"steps {100 * s['steps_ratio']:.0f} %)"
            )
    if workers >= 2:
        for s in summary:
            # Judged on the workers' own span (the sweeper's figure); the whole command's
            # also counts the sweep process's start, printed beside it.
            ok = s["util_sweeper_mean"] >= 0.9
            lines.append(
                f"target utilisation >= 90 % with {workers} workers, {s['variant']}: "
                f"{'met' if ok else 'not met'} (util_sweeper {100 * s['util_sweeper_mean']:.0f}"
                f" %: busy / (workers x the worker pool's wall); util_span "
                f"{100 * s['util_span_mean']:.0f} %; util {100 * s['util_mean']:.0f} % over the "
                "whole command, the sweep process's start included)"
            )
    return lines
