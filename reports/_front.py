"""The accuracy-speed front (not in the thesis): the study ``sweeps/accuracy_speed.yaml``
read from its Optuna storage, its non-dominated settings drawn and named, and which
setting to deploy at N ms.

Objectives (the study's ``metric_names``, set by the sweeper): ``video/iou_over_hold``
(percentage points, maximize) and ``latency/batch1_ms`` (ms, minimize), both measured by
each trial on the machine that ran the study. Only COMPLETE trials count.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pandas as pd
from _figures import _plt
from _report import Report, write_simple
from _writers import fmt

log = logging.getLogger(__name__)

STUDY = "accuracy_speed"
ACCURACY, LATENCY = "video/iou_over_hold", "latency/batch1_ms"
#: The search space's parameters, in a label's order.
SETTING_KEYS = ("backbone", "model.width", "input_size", "inference.pair")


def setting_label(params: dict) -> str:
    """``lightflow w0.25 @64 aoti_bf16`` from a trial's params (absent ones left out)."""
    parts = [
        str(params["backbone"]) if "backbone" in params else "",
        f"w{params['model.width']:g}" if "model.width" in params else "",
        f"@{params['input_size']}" if "input_size" in params else "",
        str(params["inference.pair"]) if "inference.pair" in params else "",
    ]
    return " ".join(p for p in parts if p)


def non_dominated(accuracy: np.ndarray, latency: np.ndarray) -> np.ndarray:
    """(N,) bool: no other point is at least as accurate and as fast and better in one.

    Args:
        accuracy: (N,) higher is better.
        latency: (N,) lower is better, ms.
    """
    acc, lat = np.asarray(accuracy, float), np.asarray(latency, float)
    keep = np.ones(len(acc), bool)
    for i in range(len(acc)):
        dominated = (acc >= acc[i]) & (lat <= lat[i]) & ((acc > acc[i]) | (lat < lat[i]))
        keep[i] = not dominated.any()
    return keep


def load_study_trials(storage: str, study_name: str = STUDY) -> pd.DataFrame:
    """The COMPLETE trials of a two-objective (accuracy max, latency min) study.

    Returns:
        One row per trial: ``number``, ``accuracy``, ``latency_ms``, the params of
        :data:`SETTING_KEYS`, ``label``, ``minutes`` (trial wall time), ``mlflow_run_id``,
        ``start`` / ``end`` (datetimes), ``front`` (non-dominated); sorted by latency.
        Empty (with a log line) where the storage has no such study.

    Raises:
        ValueError: the study does not have the two objectives in the expected directions.
    """
    import optuna

    if storage.startswith("sqlite:///") and not Path(storage[len("sqlite:///") :]).is_file():
        # Reading a report never creates a database (nor fails where outputs/ is absent).
        log.info("no study storage at %s", storage)
        return pd.DataFrame()
    try:
        study = optuna.load_study(study_name=study_name, storage=storage)
    except KeyError:
        log.info("no study %r in %s", study_name, storage)
        return pd.DataFrame()
    dirs = [d.name.lower() for d in study.directions]
    if dirs != ["maximize", "minimize"]:
        raise ValueError(
            f"study {study_name!r} in {storage}: expected directions [maximize, minimize] "
            f"(accuracy, latency), but got {dirs}."
        )
    rows = []
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
        done = t.datetime_complete and t.datetime_start
        rows.append({
            "number": t.number, "accuracy": float(t.values[0]), "latency_ms": float(t.values[1]),
            **{k: t.params.get(k) for k in SETTING_KEYS}, "label": setting_label(t.params),
            "minutes": (t.datetime_complete - t.datetime_start).total_seconds() / 60
            if done else math.nan,
            "mlflow_run_id": t.user_attrs.get("mlflow_run_id", ""),
            "start": t.datetime_start, "end": t.datetime_complete,
        })  # fmt: skip
    df = pd.DataFrame(rows)
    if df.empty:
        return df
    df["front"] = non_dominated(df["accuracy"].to_numpy(), df["latency_ms"].to_numpy())
    return df.sort_values(["latency_ms", "number"]).reset_index(drop=True)


def budgets_ms(latency_ms: np.ndarray) -> list[float]:
    """Latency budgets of the 1-2-5 series from the fastest trial's latency up to the first
    budget that holds every trial (ms)."""
    lat = np.asarray(latency_ms, float)
    lat = lat[np.isfinite(lat) & (lat > 0)]
    if not len(lat):
        return []
    lo, hi = lat.min(), lat.max()
    out: list[float] = []
    for e in range(math.floor(math.log10(lo)) - 1, math.ceil(math.log10(hi)) + 2):
        for m in (1, 2, 5):
            n = m * 10.0**e
            if n >= lo and (not out or out[-1] < hi):
                out.append(round(n, 6))
    return out


def deploy_table(trials: pd.DataFrame, budgets: list[float]) -> pd.DataFrame:
    """For each budget N (ms), the most accurate trial whose latency is within N.

    Returns:
        Columns ``budget_ms``, ``number``, ``label``, ``accuracy``, ``latency_ms`` (NaN /
        empty where no trial is within N); ties on accuracy go to the faster trial.
    """
    rows = []
    for n in budgets:
        fit = trials[trials["latency_ms"] <= n]
        if fit.empty:
            rows.append({"budget_ms": n, "number": None, "label": "", "accuracy": math.nan,
                         "latency_ms": math.nan})  # fmt: skip
            continue
        best = fit.sort_values(["accuracy", "latency_ms"], ascending=[False, True]).iloc[0]
        rows.append({"budget_ms": n, "number": int(best["number"]), "label": best["label"],
                     "accuracy": float(best["accuracy"]),
                     "latency_ms": float(best["latency_ms"])})  # fmt: skip
    return pd.DataFrame(rows)


def _log_ms_axis(ax) -> None:
    """A log x axis with ticks at 1, 2, 5 x 10^k ms written as plain numbers."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    ax.set_xscale("log")
    ax.xaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())


def front_figure(trials: pd.DataFrame, path: Path, title: str) -> Path:
    """All trials (grey) and the non-dominated ones (a step line, each labelled with its
    setting and trial number): latency (ms, log scale) against IoU over hold (points)."""
    plt = _plt()
    front = trials[trials["front"]].sort_values("latency_ms")
    rest = trials[~trials["front"]]
    fig, ax = plt.subplots(figsize=(12, 5.6), dpi=120)
    ax.scatter(rest["latency_ms"], rest["accuracy"], s=22, c="#aaaaaa", label="dominated trial")
    ax.step(front["latency_ms"], front["accuracy"], where="post", c="#1f77b4", lw=1, alpha=0.6)
    ax.scatter(front["latency_ms"], front["accuracy"], s=46, c="#d62728", zorder=3,
               label="non-dominated (the front)")  # fmt: skip
    # Labels in a column right of the axes, in the points' accuracy order, each joined to its
    # point by a thin line: they never overlap, however close the points lie.
    by_acc = front.sort_values(["accuracy", "latency_ms"]).reset_index(drop=True)
    for k, r in by_acc.iterrows():
        ax.annotate(f"#{r['number']} {r['label']}  ({r['accuracy']:.3f} pt, "
                    f"{r['latency_ms']:.2f} ms)", (r["latency_ms"], r["accuracy"]),
                    xytext=(1.03, (k + 0.5) / len(by_acc)), textcoords="axes fraction",
                    va="center", fontsize=8, annotation_clip=False,
                    arrowprops={"arrowstyle": "-", "color": "#d62728", "lw": 0.6,
                                "alpha": 0.6})  # fmt: skip
    ax.axhline(0.0, c="k", lw=0.8, ls="--", label="hold the estimate (0)")
    _log_ms_axis(ax)
    ax.set_xlabel("batch-1 latency, median (ms, log scale)  [latency/batch1_ms]")
    ax.set_ylabel("video IoU minus hold's (points)  [video/iou_over_hold]")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=8, loc="lower right")  # slow and inaccurate: no front point there
    lo, hi = trials["accuracy"].min(), trials["accuracy"].max()
    pad = max(hi - lo, 0.5) * 0.15
    ax.set_ylim(min(lo, 0) - pad, max(hi, 0) + pad)
    fig.subplots_adjust(left=0.07, right=0.6, top=0.93, bottom=0.1)
    fig.savefig(path)
    plt.close(fig)
    return path


def _summary(trials: pd.DataFrame, storage: str, study: str) -> str:
    n_front = int(trials["front"].sum())
    minutes = trials["minutes"].sum()
    span = (trials["end"].max() - trials["start"].min()).total_seconds() / 60
    return (
        f"Study `{study}` in `{storage}` (`sweeps/{STUDY}.yaml`): {len(trials)} complete "
        f"trial(s), {n_front} non-dominated; {minutes:.1f} min of complete trials' time, "
        f"{span:.1f} min from the first one's start to the last one's end (a trunk's "
        "pretraining, and the dataset's generation on first use, count in the trial that "
        "needed it). Accuracy = `video/iou_over_hold`, the video "
        "protocol's IoU minus holding the estimate's, in points (> 0 beats hold); latency = "
        "`latency/batch1_ms`, the median batch-1 time of the trial's network under its "
        "inference pair, timed by the inference benchmark's routine on the machine and "
        "threads that ran the study (other load on it shows in these figures). The "
        "accuracies come from the study's short budget (see the sweep file)."
        + (" Fewer than 5 settings are non-dominated." if n_front < 5 else "")
        + (
            " Some neighbours on the front differ by less than 0.01 points: the same network "
            "under pairs of other numerics (fp32, bf16, int8), a rounding difference, not a "
            "tracking one."
            if (np.diff(np.sort(trials.loc[trials["front"], "accuracy"].to_numpy())) < 0.01).any()
            else ""
        )
    )


def front_section(rep: Report, out: Path, storage: str, study: str = STUDY) -> pd.DataFrame:
    """The front's figure (``figures/accuracy_speed_front.png``), its table and the deploy
    table (``accuracy_speed_front.*``, ``accuracy_speed_deploy.*``) in the report.

    Returns:
        the study's complete trials (empty where the study was not run).
    """
    rep.heading("Accuracy-speed front (study accuracy_speed)")
    trials = load_study_trials(storage, study)
    if trials.empty:
        rep.para(f"No complete trial of study `{study}` in `{storage}`: run "
                 f"`python src/train.py -m sweeps={STUDY}` first.")  # fmt: skip
        return trials
    rep.para(_summary(trials, storage, study))
    png = front_figure(trials, out / "figures" / "accuracy_speed_front.png",
                       f"{study}: {len(trials)} trials, {int(trials['front'].sum())} "
                       "non-dominated")  # fmt: skip
    what = "backbone, width, input size, inference pair"
    rep.image(png, "Accuracy-speed front: every complete trial, the non-dominated ones in red "
                   f"with their settings ({what}).")  # fmt: skip
    front = trials[trials["front"]]
    header = ["trial", "setting", "IoU over hold (points)", "batch-1 latency (ms)",
              "MLflow run"]  # fmt: skip
    body = [[str(r["number"]), r["label"], fmt(r["accuracy"], 3), fmt(r["latency_ms"], 3),
             str(r["mlflow_run_id"])[:8]] for _, r in front.iterrows()]  # fmt: skip
    caption = "The non-dominated settings, fastest first."
    rep.para(caption)
    rep.table(header, body)
    write_simple(out, "accuracy_speed_front", header, body, caption, front)
    deploy = deploy_table(trials, budgets_ms(trials["latency_ms"].to_numpy()))
    header = ["budget N (ms)", "deploy", "trial", "IoU over hold (points)", "latency (ms)"]
    body = [
        [f"{r['budget_ms']:g}", r["label"] or "none within N",
         "" if r["number"] is None or pd.isna(r["number"]) else str(int(r["number"])),
         fmt(r["accuracy"], 3), fmt(r["latency_ms"], 3)]
        for _, r in deploy.iterrows()
    ]  # fmt: skip
    caption = "Which tracker to deploy at N ms: the most accurate trial within each budget."
    rep.para(caption)
    rep.table(header, body)
    write_simple(out, "accuracy_speed_deploy", header, body, caption, deploy)
    return trials
