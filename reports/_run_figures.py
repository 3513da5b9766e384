"""Figures drawn from the runs' records: loss components per validation (Figs. 4.7, 4.8), the
propagated 8-frame strips (Figs. 4.9-4.11, 4.14) and the error against frames since the
estimator update per video table (SwiftTrack against hold).
"""

from __future__ import annotations

from pathlib import Path

import _figures
import _tables
import pandas as pd
from _report import Report
from _tables import SPECS
from _writers import fmt

LOSS_FIGS = (
    ("4.7", "a", "mul_1_1_1_1"),
    ("4.7", "b", "mul_1_4.75_1495_1200"),
    ("4.7", "c", "mul_1_1.6_900_460"),
    ("4.8", "a", "ess_0.5"),
    ("4.8", "b", "ess_0.17"),
    ("4.8", "c", "ess_0.3"),
)
STRIP_FIGS = (
    ("4.9", "4.3", "ess_0.17", 2, "Essential loss θ=0.17"),
    ("4.10", "4.5", "aug_yes", 1, "data augmentation"),
    ("4.11", "4.7", "bal_rlw", 1, "Random Loss Weighting"),
    ("4.14", "4.10", "bb_lightflow", 3, "Light Flow backbone"),
)


def _first_run(runs: pd.DataFrame, table: str, row: str) -> pd.Series | None:
    """The finished run of the lowest seed of a row (None if there is none)."""
    if runs.empty:
        return None
    m = runs[
        (runs["tags.table"].astype(str) == table)
        & (runs["tags.row"] == row)
        & (runs["status"] == "FINISHED")
    ]
    if m.empty:
        return None
    return m.sort_values("tags.seed", key=lambda s: s.astype(int)).iloc[0]


def run_figures(rep: Report, out: Path, client, runs: pd.DataFrame) -> None:
    """Figs. 4.7, 4.8 (weighted loss components per validation) and 4.9-4.11, 4.14 (propagated
    strips) from each shown row's lowest-seed finished run; a missing one says why."""
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    rep.heading("Loss components (Figs. 4.7, 4.8)")
    for fig, sub, row in LOSS_FIGS:
        r = _first_run(runs, "4.3", row)
        label = dict(_tables.LOSS_ROWS)[row]
        if r is None:
            rep.para(f"Fig. {fig}{sub} ({label}): missing, no finished run of table 4.3 row {row}.")
            continue
        path = figs / f"fig_{fig.replace('.', '_')}{sub}_{row}.png"
        title = f"Fig. {fig}{sub}: {label} (run {r['run_id'][:8]}, seed {r['tags.seed']})"
        _figures.loss_curves(client, r["run_id"], path, title)
        rep.image(
            path,
            title + ": weighted train components w_i·L_i, the mean over the optimizer steps "
            "between two validations, against the step",
        )
    rep.heading("Propagated 8-frame strips (Figs. 4.9-4.11, 4.14)")
    for fig, table, row, video, what in STRIP_FIGS:
        r = _first_run(runs, table, row)
        if r is None:
            rep.para(f"Fig. {fig} ({what}): missing, no finished run of table {table} row {row}.")
            continue
        path = figs / f"fig_{fig.replace('.', '_')}_{row}.png"
        got, used = _figures.download_strip(client, r["run_id"], video, path)
        if got is None:
            rep.para(
                f"Fig. {fig} ({what}): missing, run {r['run_id'][:8]} logged no strips "
                "(evaluation.propagation=false?)."
            )
            continue
        note = "" if used == video else f" (the dataset has no video {video}: video {used} shown)"
        rep.image(
            got,
            f"Fig. {fig}: video {used}, {what} (run {r['run_id'][:8]}, seed "
            f"{r['tags.seed']}): estimator frame then 7 propagated frames{note}",
        )


#: Error curves between updates: one figure per video table (rows as the table's), the
#: table holding the default setting (conf/train.yaml: Light Flow, L_ess θ=0.5, RLW,
#: jitter = table 4.11's bb_lightflow row) first.
CURVE_TABLES = ("4.11", "4.4", "4.6", "4.8")


def curve_figures(rep: Report, out: Path, client, runs: pd.DataFrame) -> None:
    """Per video table: IoU / ADD against frames since the estimator update, SwiftTrack of
    each row's first finished run against hold, from the runs' ``error_vs_frames.csv``."""
    rep.heading("Error between estimator updates (SwiftTrack against hold)")
    rep.para(
        "Per frame, pooled over each run's test videos: IoU (%) and ADD (mm, 8 box corners) "
        "against the frames since the last estimator (ground truth) update; frame 0 is the "
        "update itself, where both hold the estimate. Hold is the estimator-only baseline "
        "(the identity tracker coincides with it); it depends on the videos only, so one "
        "run's is drawn. Each row: its lowest-seed finished run."
    )
    for table in CURVE_TABLES:
        spec = SPECS[table]
        name = f"curve_table_{table.replace('.', '_')}"
        curves, lacking, absent = [], [], []
        for row, label in spec.rows:
            r = _first_run(runs, spec.source, row)
            c = None if r is None else _figures.load_curve(client, r["run_id"])
            if c is not None:
                curves.append((f"{label} ({r['run_id'][:8]}, seed {r['tags.seed']})", c))
            elif r is not None:
                lacking.append(f"{label} (run {r['run_id'][:8]})")
            else:
                absent.append(label)
        what = f"Error vs frames since the update, table {table} ({spec.title.split(',')[0]})"
        if not curves:
            why = f"no finished run of table {spec.source}"
            if lacking:
                why = f"runs without error_vs_frames.csv: {', '.join(lacking)}"
            rep.para(f"{what}: missing, {why}.")
            continue
        data = _figures.error_curve_figure(curves, out / "figures" / f"{name}.png", what)
        data.to_csv(out / f"{name}.csv", index=False)
        means = "; ".join(
            f"{label}: {fmt(_figures.propagated_mean(c, 'swifttrack', 'add'))} mm"
            for label, c in curves
        )
        hold = fmt(_figures.propagated_mean(curves[0][1], "estimator", "add"))
        note = f" No curve logged by: {', '.join(lacking)}." if lacking else ""
        note += f" No finished run: {', '.join(absent)}." if absent else ""
        if not _figures.same_hold(curves):
            note += f" The runs' holds differ (other videos or frames): {curves[0][0]}'s drawn."
        rep.image(
            out / "figures" / f"{name}.png",
            f"{what}: mean ADD over the propagated frames, SwiftTrack {means}; hold {hold} mm "
            f"(data: {name}.csv).{note}",
        )
