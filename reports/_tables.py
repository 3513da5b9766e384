"""Table specs, run loading and aggregation over seeds (the writers are `_writers.py`).

A table row is the set of MLflow runs tagged ``table=<sweep table>`` and ``row=<row id>``
(the sweep files in ``sweeps/`` set both). Per row:

- only FINISHED runs that spent their step budget count; FAILED / KILLED runs, and runs the
  safety cap stopped early (tag ``budget_exhausted=time``, :func:`time_capped`), are counted
  and named in the notes;
- one run per seed: when a seed finished more than once, the latest finished run is kept;
- a row with fewer distinct finished seeds than expected is MISSING (its cells are empty,
  never filled in from elsewhere) and the reason says how many seeds finished / failed;
- like with like: a table holds the runs of one *regime* only (step budget and dataset,
  :func:`run_regimes`): the one with the most finished runs, the latest on a tie
  (:func:`main_regime`); runs of another budget or dataset (a smoke run, a run on another
  preset) are left out and counted in the caption, so they never change the rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import thesis_values as TV

from swifttrack.models import BACKBONES

SET_LABELS = {"ssf": "SSF", "dsf": "DSF", "s10f": "S-10F", "d10f": "D-10F"}
VIDEO_LABELS = {"video1": "Video 1", "video2": "Video 2", "video3": "Video 3"}
METRIC_LABELS = {"iou": "IoU (%)", "add": "ADD (mm)"}


@dataclass(frozen=True)
class TableSpec:
    """One thesis table: which runs (sweep tag), which rows, which column groups."""

    table: str  # thesis table id, e.g. "4.4"
    source: str  # tags.table of the runs it reads, e.g. "4.3"
    title: str
    row_header: str
    rows: tuple[tuple[str, str], ...]  # (row id, label as the thesis prints it)
    groups: dict[str, str]  # metric prefix -> column-group label
    metrics: tuple[str, ...] = ("iou", "add")

    @property
    def columns(self) -> list[str]:
        """MLflow metric names of the cells, group-major: ``ssf/iou, ssf/add, ...``."""
        return [f"{g}/{m}" for g in self.groups for m in self.metrics]


LOSS_ROWS = (
    ("mul_1_1_1_1", "L_mul, α=1 β=1 γ=1 δ=1"),
    ("mul_1_4.75_1495_1200", "L_mul, α=1 β=4.75 γ=1495 δ=1200"),
    ("mul_1_1.6_900_460", "L_mul, α=1 β=1.6 γ=900 δ=460"),
    ("ess_0.5", "L_ess, θ=0.5"),
    ("ess_0.17", "L_ess, θ=0.17"),
    ("ess_0.3", "L_ess, θ=0.3"),
)
AUG_ROWS = (("aug_no", "No"), ("aug_yes", "Yes"))
BAL_ROWS = (
    ("bal_fixed", "No Balance"),
    ("bal_rlw", "RLW"),
    ("bal_uncertainty", "Uncertainty"),
    ("bal_cagrad", "CAGrad"),
)
#: Table 4.10's rows in the thesis's order (its Table 4.9 keys), titled by the registry.
BB_ROWS = tuple((row, BACKBONES.title(row.removeprefix("bb_"))) for row in TV.TABLE_4_9)

_VIDEO_SUFFIX = ", three videos, estimator (ground truth) every 30 frames"
SPECS: dict[str, TableSpec] = {
    s.table: s
    for s in (
        TableSpec(
            "4.3", "4.3", "Multifaceted vs Essential loss", "Loss, weights", LOSS_ROWS, SET_LABELS
        ),
        TableSpec(
            "4.4",
            "4.3",
            "Multifaceted vs Essential loss" + _VIDEO_SUFFIX,
            "Loss, weights",
            LOSS_ROWS,
            VIDEO_LABELS,
        ),
        TableSpec(
            "4.5",
            "4.5",
            "Training with / without data augmentation",
            "Data Augmentation",
            AUG_ROWS,
            SET_LABELS,
        ),
        TableSpec(
            "4.6",
            "4.5",
            "Training with / without data augmentation" + _VIDEO_SUFFIX,
            "Data Augmentation",
            AUG_ROWS,
            VIDEO_LABELS,
        ),
        TableSpec("4.7", "4.7", "Multi-task learning balancers", "Balancer", BAL_ROWS, SET_LABELS),
        TableSpec(
            "4.8",
            "4.7",
            "Multi-task learning balancers" + _VIDEO_SUFFIX,
            "Balancer",
            BAL_ROWS,
            VIDEO_LABELS,
        ),
        TableSpec("4.10", "4.10", "Backbones", "Backbone", BB_ROWS, SET_LABELS),
        TableSpec("4.11", "4.10", "Backbones" + _VIDEO_SUFFIX, "Backbone", BB_ROWS, VIDEO_LABELS),
    )
}

#: Sweep file of each source table.
SWEEP_FILES = {"4.3": "table_4_3", "4.5": "table_4_5", "4.7": "table_4_7", "4.10": "table_4_10"}


# --------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------


def load_runs(tracking_uri: str, experiment: str) -> pd.DataFrame:
    """All runs of ``experiment`` that carry a ``table`` tag, as a DataFrame.

    Columns as ``mlflow.search_runs`` names them (``run_id``, ``status``, ``start_time``,
    ``tags.table``, ``tags.row``, ``tags.seed``, ``metrics.<name>`` ...); empty (with those
    columns) when the experiment does not exist or holds no table runs.
    """
    import mlflow
    from mlflow.tracking import MlflowClient

    empty = pd.DataFrame(
        columns=["run_id", "status", "start_time", "tags.table", "tags.row", "tags.seed"]
    )
    client = MlflowClient(tracking_uri=tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return empty
    mlflow.set_tracking_uri(tracking_uri)
    df = mlflow.search_runs(
        experiment_ids=[exp.experiment_id],
        filter_string="tags.table != ''",
        run_view_type=1,  # ACTIVE_ONLY
        output_format="pandas",
    )
    if df.empty:
        return empty
    for col in empty.columns:
        if col not in df:
            df[col] = None
    return df


def expected_seeds(sweep_file: Path) -> int | None:
    """Number of seeds a sweep file's ``hydra.sweeper.params.seed`` lists (None if absent)."""
    from omegaconf import OmegaConf

    if not sweep_file.is_file():
        return None
    cfg = OmegaConf.load(sweep_file)
    seeds = OmegaConf.select(cfg, "hydra.sweeper.params.seed")
    if seeds is None:
        return None
    return len([s for s in str(seeds).split(",") if s.strip()])


# --------------------------------------------------------------------------------------
# Aggregation
# --------------------------------------------------------------------------------------


@dataclass
class RowResult:
    """One table row's runs summarised over seeds."""

    row: str
    label: str
    n: int = 0  # finished runs used (one per seed)
    n_failed: int = 0  # FAILED or KILLED runs
    n_capped: int = 0  # FINISHED runs the safety cap stopped before their step budget
    n_running: int = 0
    seeds: list[str] = field(default_factory=list)
    run_ids: list[str] = field(default_factory=list)
    mean: dict[str, float] = field(default_factory=dict)
    sd: dict[str, float] = field(default_factory=dict)
    missing: str | None = None  # reason the row is shown as missing
    propagation: list[str] = field(default_factory=list)  # strategies of the finished runs
    regime: str = ""  # the table's budget and dataset (main_regime)
    video_frames: list[str] = field(default_factory=list)  # evaluation.max_frames of the runs
    other_regimes: int = 0  # runs of the table's source left out: another budget or dataset
    per_seed: dict[str, dict[str, float]] = field(default_factory=dict)  # metric -> seed -> value

    @property
    def note(self) -> str:
        """Human-readable status: missing reason, or counts of failed runs."""
        parts = []
        if self.missing:
            parts.append(f"missing: {self.missing}")
        elif self.n_failed:
            parts.append(f"{self.n_failed} failed run(s) excluded")
        if self.n_capped and not self.missing:
            parts.append(f"{self.n_capped} time-capped run(s) excluded")
        if self.n_running and not self.missing:
            parts.append(f"{self.n_running} still running")
        return "; ".join(parts)


def time_capped(runs: pd.DataFrame) -> pd.Series:
    """Which of ``runs`` the safety cap (``trainer.max_time_min``) stopped before their step
    budget (tag ``budget_exhausted=time``): their figures are of a shorter training than
    their budget says, so no table counts them."""
    if "tags.budget_exhausted" not in runs:
        return pd.Series(False, index=runs.index)
    return runs["tags.budget_exhausted"].astype(str) == "time"


def aggregate_row(
    runs: pd.DataFrame, row: str, label: str, columns: list[str], n_seeds: int
) -> RowResult:
    """Mean and sample standard deviation (ddof=1; 0 runs or 1 run: sd NaN) over seeds.

    Args:
        runs: the runs of one source table (``load_runs`` columns).
        row: row id (``tags.row``).
        label: the row's label.
        columns: metric names to summarise.
        n_seeds: distinct finished seeds required; fewer -> the row is missing.
    """
    res = RowResult(row, label)
    mine = runs[runs["tags.row"] == row] if len(runs) else runs
    if mine.empty:
        res.missing = "no runs"
        return res
    res.n_failed = int(mine["status"].isin(["FAILED", "KILLED"]).sum())
    res.n_running = int((mine["status"] == "RUNNING").sum())
    capped = time_capped(mine)
    res.n_capped = int((capped & (mine["status"] == "FINISHED")).sum())
    done = mine[(mine["status"] == "FINISHED") & ~capped].sort_values("start_time")
    done = done.drop_duplicates(subset="tags.seed", keep="last")  # latest run per seed
    res.seeds = sorted(str(s) for s in done["tags.seed"])
    res.run_ids = list(done["run_id"])
    res.propagation = run_propagations(done)
    frames = _column(done, "params.evaluation.max_frames")
    res.video_frames = sorted({f if f not in ("", "None", "null") else "all" for f in frames})
    for col in columns:
        key = f"metrics.{col}"
        if key in done:
            vals = zip(done["tags.seed"].astype(str), done[key].astype(float), strict=True)
            res.per_seed[col] = {s: v for s, v in vals if math.isfinite(v)}
    if len(done) < n_seeds:
        why = f"{len(done)} of {n_seeds} seeds finished"
        if res.n_failed:
            why += f", {res.n_failed} run(s) failed"
        if res.n_capped:
            why += f", {res.n_capped} stopped by the time cap"
        if res.n_running:
            why += f", {res.n_running} running"
        res.missing = why
        return res
    res.n = len(done)
    for col in columns:
        key = f"metrics.{col}"
        vals = done[key].astype(float).to_numpy() if key in done else np.array([])
        vals = vals[np.isfinite(vals)]
        if len(vals) < len(done):
            # A run without the metric (e.g. evaluation.propagation=false): not filled in.
            res.mean[col], res.sd[col] = math.nan, math.nan
            continue
        res.mean[col] = float(np.mean(vals))
        res.sd[col] = float(np.std(vals, ddof=1)) if len(vals) > 1 else math.nan
    return res


#: What a run without the ``propagation`` tag ran: the only strategy before the tag existed.
UNTAGGED_PROPAGATION = "chained"


def run_propagations(runs: pd.DataFrame) -> list[str]:
    """The distinct propagation strategies of runs (tag ``propagation``, set by the video
    evaluation: ``chained``, ``anchored``, ``anchored/<N>``), sorted; an untagged run counts
    as :data:`UNTAGGED_PROPAGATION`."""
    if runs.empty:
        return []
    tags = runs["tags.propagation"] if "tags.propagation" in runs else pd.Series([None] * len(runs))
    return sorted({str(t) if isinstance(t, str) and t else UNTAGGED_PROPAGATION for t in tags})


#: The ``tags.propagation`` of :func:`thesis_regime_runs`: how the thesis's regime tracks.
THESIS_REGIME = "chained, one network pass, no fallback (the thesis's regime)"
_VIDEO_METRICS = ("iou", "add", "adds", "lost", "iou_over_hold", "add_over_hold")


def has_thesis_regime(runs: pd.DataFrame) -> bool:
    """Whether any run logged the thesis's video regime (``evaluation.thesis_regime``)."""
    col = "metrics.video1/thesis_iou"
    return col in runs and bool(runs[col].notna().any())


def thesis_regime_runs(runs: pd.DataFrame) -> pd.DataFrame:
    """The runs as the thesis's regime saw them: each ``video<k>/thesis_<m>`` metric under
    the name of the configured tracker's ``video<k>/<m>`` (NaN for a run without it), the
    estimator's and the identity tracker's metrics unchanged (the identity tracker equals
    hold in any regime), ``tags.propagation`` = :data:`THESIS_REGIME`; so every video
    table, verdict and mark reads the thesis's regime unchanged."""
    out = runs.copy()
    for col in list(out.columns):
        head, _, metric = col.partition("/")
        if head.startswith("metrics.video") and metric in _VIDEO_METRICS:
            thesis = f"{head}/thesis_{metric}"
            out[col] = out.get(thesis, math.nan)
    out["tags.propagation"] = THESIS_REGIME
    return out


def is_video_table(spec: TableSpec) -> bool:
    """Whether a table's columns are video-protocol metrics (``video<k>/...``)."""
    return all(g.startswith("video") for g in spec.groups)


def propagation_text(spec: TableSpec, ours: list[RowResult]) -> str:
    """Which propagation strategy a video table's runs ran, for its caption:
    ``propagation: chained``; with several, per row (``propagation: mixed, No: chained,
    Yes: anchored``; a row whose seeds differ joins them with ``+``)."""
    rows = [(r.label, r.propagation) for r in ours if r.propagation]
    used = sorted({p for _, ps in rows for p in ps})
    if not used:
        return "propagation: no finished run"
    frames = sorted({f for r in ours for f in r.video_frames} - {"all"})
    # The thesis's videos are 1000 frames; a quick run follows the first few hundred.
    cut = f"; the first {'/'.join(frames)} frames of each video" if frames else ""
    if len(used) == 1:
        return f"propagation: {used[0]}{cut}"
    return "propagation: mixed, " + ", ".join(f"{lab}: {'+'.join(ps)}" for lab, ps in rows) + cut


def _column(runs: pd.DataFrame, *names: str) -> pd.Series:
    """The first of ``names`` that is a column of ``runs`` (a missing value: ""), else ""."""
    for n in names:
        if n in runs:
            return runs[n].fillna("").astype(str)
    return pd.Series([""] * len(runs), index=runs.index, dtype=str)


def run_regimes(runs: pd.DataFrame) -> pd.Series:
    """Each run's regime: ``"<steps> steps, <dataset>"`` from its budget (tag
    ``budget_steps``, else the param ``trainer.max_steps``) and its dataset (tag
    ``dataset_fingerprint``, else the folder name of ``dataset_root``); "" parts where a run
    does not say (an older run)."""
    steps = _column(runs, "tags.budget_steps", "params.trainer.max_steps")
    folder = _column(runs, "tags.dataset_root").map(lambda p: Path(p).name if p else "")
    fp = _column(runs, "tags.dataset_fingerprint")
    data = [f"{d} ({f})" if f else d for d, f in zip(folder, fp, strict=True)]
    return pd.Series(
        [f"{s or '?'} steps, {d or 'dataset ?'}" for s, d in zip(steps, data, strict=True)],
        index=runs.index,
        dtype=str,
    )


def main_regime(runs: pd.DataFrame) -> tuple[pd.DataFrame, str, int]:
    """The runs of the regime with the most FINISHED runs (on a tie, the one that finished
    a run last; all runs when none finished), the regime, and how many runs of other
    regimes were left out."""
    if runs.empty:
        return runs, "", 0
    regimes = run_regimes(runs)
    done = runs[runs["status"] == "FINISHED"]
    if done.empty:
        return runs, "", 0
    order = done.sort_values("start_time")
    counts = regimes[order.index].value_counts()
    best = counts[counts == counts.max()].index
    main = [r for r in regimes[order.index] if r in set(best)][-1]  # the latest of the most
    keep = regimes == main
    return runs[keep], main, int((~keep).sum())


def regime_text(ours: list[RowResult]) -> str:
    """A table's regime for its caption: ``"200 steps, synthetic_handheld_... (fp)"`` and,
    where runs were left out, how many."""
    if not ours or not ours[0].regime:
        return "regime: no finished run"
    text = f"budget and dataset: {ours[0].regime}"
    if ours[0].other_regimes:
        text += f"; {ours[0].other_regimes} run(s) of other budgets or datasets left out"
    return text


def aggregate(
    runs: pd.DataFrame, spec: TableSpec, n_seeds: int, identity: bool = True
) -> tuple[list[RowResult], list[RowResult]]:
    """Rows of a table: ours and (if ``identity``) the identity tracker from the same runs,
    the runs of one regime (:func:`main_regime`)."""
    src = runs[runs["tags.table"].astype(str) == spec.source] if len(runs) else runs
    src, regime, others = main_regime(src)
    ours = [aggregate_row(src, r, lab, spec.columns, n_seeds) for r, lab in spec.rows]
    for r in ours:
        r.regime, r.other_regimes = regime, others
    ident = []
    if identity:
        id_cols = [_identity(c) for c in spec.columns]
        for r, lab in spec.rows:
            rr = aggregate_row(src, r, lab, id_cols, n_seeds)
            rr.mean = {c: rr.mean.get(_identity(c), math.nan) for c in spec.columns}
            rr.sd = {c: rr.sd.get(_identity(c), math.nan) for c in spec.columns}
            ident.append(rr)
    return ours, ident


def _identity(col: str) -> str:
    prefix, metric = col.split("/")
    return f"{prefix}/identity_{metric}"


# --------------------------------------------------------------------------------------
# Noise vs row differences
# --------------------------------------------------------------------------------------


def noise_summary(spec: TableSpec, ours: list[RowResult], thesis: dict) -> list[dict]:
    """Per column: the largest difference between row means and the pooled seed sd.

    Returns:
        rows ``{column, ours_range, pooled_sd, ratio, thesis_range}``; ``ratio`` =
        ours_range / pooled_sd (below 2: the rows are not distinguishable from seed noise).
    """
    out = []
    for col in spec.columns:
        means = [r.mean[col] for r in ours if not r.missing and math.isfinite(r.mean[col])]
        sds = [r.sd[col] for r in ours if not r.missing and math.isfinite(r.sd.get(col, math.nan))]
        th = [thesis[r][col] for r, _ in spec.rows if r in thesis and col in thesis[r]]
        rng = max(means) - min(means) if len(means) > 1 else math.nan
        pooled = float(np.sqrt(np.mean(np.square(sds)))) if sds else math.nan
        out.append(
            {
                "column": col,
                "ours_range": rng,
                "pooled_sd": pooled,
                "ratio": rng / pooled if pooled and math.isfinite(pooled) else math.nan,
                "thesis_range": max(th) - min(th) if len(th) > 1 else math.nan,
            }
        )
    return out
