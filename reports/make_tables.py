"""Regenerate the thesis's chapter-4 tables and figures from MLflow runs.

    python reports/make_tables.py [--out DIR] [--tracking-uri URI] [--experiment NAME]
                                  [--seeds N] [--data-root DIR] [--split train]
                                  [--bench-csv outputs/bench_inference.csv]

Reads the runs of the table sweeps (``python src/train.py -m sweeps=table_4_3`` ...,
tagged ``table`` / ``row``) with ``mlflow.search_runs`` and writes, under ``--out``
(default ``outputs/reports``): ``table_4_<n>.{md,csv,tex}`` for Tables 4.1-4.13,
``figures/*.png`` (Figs. 4.2-4.4, 4.7-4.11, 4.14; ``curve_table_4_<n>.png``, the error
against frames since the estimator update, with its ``curve_table_4_<n>.csv``) and
``REPORT.md`` / ``REPORT.html`` holding everything. Every number comes from a run, from
the dataset's ground truth, from the benchmark CSV, from the model code (labelled) or from
:mod:`thesis_values` (labelled "thesis").
"""

from __future__ import annotations

import argparse
import html
import logging
import math
import os
import sys
from pathlib import Path

import pandas as pd

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import _figures  # noqa: E402
import _tables  # noqa: E402
import thesis_values as TV  # noqa: E402
from _tables import SPECS, SWEEP_FILES, fmt, markdown_table  # noqa: E402

log = logging.getLogger("make_tables")


def _outputs() -> Path:
    return Path(os.environ.get("SWIFTTRACK_OUTPUTS", ROOT / "outputs"))


def default_tracking_uri() -> str:
    """``MLFLOW_TRACKING_URI``, else the project's ``sqlite:///outputs/mlflow.db``."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{_outputs() / 'mlflow.db'}"


#: The HTML report's stylesheet: bordered tables, figures at their own width at most.
REPORT_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1200px; margin: 2em auto;
       padding: 0 1em; line-height: 1.45; color: #222; }
h1, h2, h3 { line-height: 1.2; }
h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; margin-top: 2em; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #999; padding: .25em .6em; text-align: left; }
th { background: #eee; }
tr:nth-child(even) td { background: #fafafa; }
code { background: #f3f3f3; padding: 0 .2em; border-radius: 3px; }
img { max-width: 100%; height: auto; display: block; margin: 1em 0 .3em; }
"""


def markdown_to_html(md: str, title: str) -> str:
    """A standalone HTML page of a Markdown text (Python-Markdown, ``tables`` extension)."""
    import markdown

    body = markdown.markdown(md, extensions=["tables"], output_format="html")
    return (
        f"<!doctype html>\n<html><head><meta charset='utf-8'><title>{html.escape(title)}"
        f"</title>\n<style>{REPORT_CSS}</style></head>\n<body>\n{body}\n</body></html>\n"
    )


class Report:
    """Collects the sections of REPORT.md; REPORT.html is the same Markdown rendered."""

    title = "SwiftTrack thesis tables"

    def __init__(self, out: Path):
        self.out = out
        self.md: list[str] = []

    def heading(self, text: str, level: int = 2) -> None:
        self.md.append("#" * level + " " + text + "\n")

    def para(self, text: str) -> None:
        self.md.append(text + "\n")

    def table(self, header: list[str], body: list[list[str]]) -> None:
        self.md.append(markdown_table(header, body) + "\n")

    def image(self, path: Path, caption: str) -> None:
        rel = path.relative_to(self.out).as_posix()
        self.md.append(f"![{caption}]({rel})\n\n*{caption}*\n")

    def write(self) -> Path:
        path = self.out / "REPORT.md"
        text = "\n".join(self.md)
        path.write_text(text)
        (self.out / "REPORT.html").write_text(markdown_to_html(text, self.title))
        return path


def write_simple(out: Path, name: str, header, body, caption: str, csv: pd.DataFrame) -> None:
    """Markdown, CSV and LaTeX files of a non-metric table."""
    (out / f"{name}.md").write_text(f"{caption}\n\n{markdown_table(header, body)}\n")
    csv.to_csv(out / f"{name}.csv", index=False)
    (out / f"{name}.tex").write_text(_tables.simple_latex(header, body, caption))


# --------------------------------------------------------------------------------------
# Tables 4.1 / 4.2 and Figs. 4.2-4.4 (dataset)
# --------------------------------------------------------------------------------------


def dataset_section(rep: Report, out: Path, root: Path | None, split: str) -> None:
    rep.heading("Dataset statistics (Tables 4.1, 4.2; Figs. 4.2-4.4)")
    if root is None or not (Path(root) / split).is_dir():
        why = "no dataset root (pass --data-root)" if root is None else f"{root}/{split} absent"
        rep.para(f"Not computed: {why}.")
        for name in ("table_4_1", "table_4_2"):
            (out / f"{name}.md").write_text(f"not computed: {why}\n")
        return
    rep.para(
        f"Computed from the ground truth of `{root}` (split `{split}`, bbox_obj boxes, both "
        "instances at least partly visible). *Found*: the object's box at t lies fully "
        "inside the crop made from its box at t-k enlarged by p% (same centre, width and "
        "height times 1+p); *partially found*: the two overlap; *missed*: no overlap."
    )
    st = _figures.crop_stats(root, split)
    labels = {
        "found": "Objects found (%)",
        "partial": "Objects partially found (%)",
        "missed": "Missed objects (%)",
    }
    for name, caption, keys, colname in (
        (
            "table_4_1",
            "Table 4.1: box enlarged by 10%, frame gaps 1, 10, 20",
            [(1, 10), (10, 10), (20, 10)],
            lambda k: f"{k[0]} frame(s)",
        ),
        (
            "table_4_2",
            "Table 4.2: frame gap 10, box enlarged by 10, 30, 50%",
            [(10, 10), (10, 30), (10, 50)],
            lambda k: f"{k[1]}%",
        ),
    ):
        header = (
            [""] + [f"{colname(k)} ours" for k in keys] + [f"{colname(k)} thesis" for k in keys]
        )
        body = [
            [lab] + [fmt(st[k][q]) for k in keys] + [fmt(TV.CROP_STATS[k][q]) for k in keys]
            for q, lab in labels.items()
        ]
        body.append(["pairs (ours)"] + [str(st[k]["pairs"]) for k in keys] + [""] * len(keys))
        csv = pd.DataFrame(
            [{"gap": k[0], "enlarge_pct": k[1], "source": "ours", **st[k]} for k in keys]
            + [
                {"gap": k[0], "enlarge_pct": k[1], "source": "thesis", **TV.CROP_STATS[k]}
                for k in keys
            ]
        )
        write_simple(out, name, header, body, caption, csv)
        rep.heading(caption, 3)
        rep.table(header, body)
    figs = out / "figures"
    hist = _figures.shift_histograms(root, split, figs)
    for fig_no, (gap, h) in zip((2, 3, 4), hist.items(), strict=False):
        rep.image(
            h["path"],
            f"Fig. 4.{fig_no}: box-centre shift between frames t and t+{gap}: {h['pairs']} "
            f"pairs, median {fmt(h['median_px'])} px, mode bin {fmt(h['mode_px'], 1)} px, "
            f"{fmt(h['below_2px_pct'], 1)}% under 2 px (thesis: {TV.SHIFT_NOTES[gap]}).",
        )


# --------------------------------------------------------------------------------------
# Metric tables 4.3-4.11
# --------------------------------------------------------------------------------------


def metric_table(rep: Report, out: Path, runs: pd.DataFrame, table: str, n_seeds: int) -> dict:
    spec = SPECS[table]
    thesis = TV.TABLES[table]
    ours, ident = _tables.aggregate(runs, spec, n_seeds)
    name = "table_" + table.replace(".", "_")
    header, body = _tables.table_body(spec, ours, ident, thesis)
    caption = (
        f"Table {table}: {spec.title} (runs tagged table={spec.source}; IoU in %, ADD in mm; "
        f"{n_seeds} seed(s) required per row"
    )
    if _tables.is_video_table(spec):
        caption += f"; {_tables.propagation_text(spec, ours)}"
    caption += ")"
    (out / f"{name}.md").write_text(f"{caption}\n\n{markdown_table(header, body)}\n")
    _tables.long_frame(spec, ours, ident, thesis).to_csv(out / f"{name}.csv", index=False)
    (out / f"{name}.tex").write_text(_tables.latex_table(spec, ours, ident, thesis))
    rep.heading(caption, 3)
    rep.table(header, body)
    rep.para(noise_text(spec, ours, thesis))
    return {r.row: r for r in ours}


def noise_text(spec, ours, thesis) -> str:
    """Are the row differences larger than the seed spread?"""
    done = [r for r in ours if not r.missing]
    if len(done) < 2:
        return "Seed noise vs row differences: fewer than two complete rows, not assessed."
    summ = _tables.noise_summary(spec, ours, thesis)
    have = [s for s in summ if math.isfinite(s["ratio"])]
    if not have:
        return "Seed noise vs row differences: one seed per row, no spread to compare with."
    within = [s["column"] for s in have if s["ratio"] < 2]
    th_small = [
        s["column"]
        for s in have
        if math.isfinite(s["thesis_range"]) and s["thesis_range"] < 2 * s["pooled_sd"]
    ]
    detail = "; ".join(
        f"{s['column']}: range {fmt(s['ours_range'])} vs sd {fmt(s['pooled_sd'])} "
        f"(thesis range {fmt(s['thesis_range'])})"
        for s in have
    )
    return (
        f"Seed noise vs row differences: in {len(within)} of {len(have)} columns the spread of "
        f"our row means is below 2 pooled seed sd, so those rows are not distinguishable from "
        f"run-to-run noise ({', '.join(within) or 'none'}). {len(th_small)} of {len(have)} of "
        f"the thesis's between-row ranges (one run per row) are smaller than 2 of our seed sd "
        f"({', '.join(th_small) or 'none'}; different data, so indicative only). {detail}."
    )


# --------------------------------------------------------------------------------------
# Table 4.9 (model size)
# --------------------------------------------------------------------------------------


def table_4_9(rep: Report, out: Path, runs: pd.DataFrame, n_seeds: int) -> None:
    from swifttrack.models import SwiftTrack, flownets_full_parameter_count

    spec = _tables.TableSpec(
        "4.9",
        "4.10",
        "Memory usage per backbone",
        "Backbone",
        _tables.BB_ROWS,
        {"model": "model"},
        ("parameters", "bytes"),
    )
    ours, _ = _tables.aggregate(runs, spec, n_seeds, identity=False)
    header = ["", *(lab for _, lab in spec.rows)]
    runs_p = ["Parameters (M), ours: runs' model/parameters"]
    runs_b = ["Parameter size (MB), ours: runs' model/bytes / 1e6"]
    for r in ours:
        runs_p.append("missing" if r.missing else fmt(r.mean["model/parameters"] / 1e6, 3))
        runs_b.append("missing" if r.missing else fmt(r.mean["model/bytes"] / 1e6, 3))
    full_p = ["Parameters (M), model=full 64x64 (computed from the model code)"]
    full_b = ["Parameter size (MB), model=full (computed)"]
    full = {}
    for row, _ in spec.rows:
        m = SwiftTrack(row.removeprefix("bb_"), 64, width=1.0, fc_dim=512)
        bb = sum(p.numel() for p in m.backbone.parameters())
        full[row] = (m.num_parameters(), m.num_parameters() - bb, m.parameter_bytes())
        full_p.append(fmt(full[row][0] / 1e6, 3))
        full_b.append(fmt(full[row][2] / 1e6, 3))
    whole = flownets_full_parameter_count()
    head = full["bb_flownets"][1]
    whole_row = ["Parameters (M), whole FlowNetS incl. flow decoder + our head (computed)"]
    whole_row += ["", fmt((whole + head) / 1e6, 3), ""]
    th_p = ["Parameters (M), thesis"] + [fmt(TV.TABLE_4_9[r]["params_M"], 1) for r, _ in spec.rows]
    th_b = ["Parameter size (MB), thesis"] + [
        fmt(TV.TABLE_4_9[r]["size_MB"], 3) for r, _ in spec.rows
    ]
    body = [runs_p, runs_b, full_p, full_b, whole_row, th_p, th_b]
    notes = [f"{r.label}: {r.note}" for r in ours if r.note]
    caption = "Table 4.9: memory usage across backbones"
    csv = pd.DataFrame(
        [dict(zip(["quantity", *[r for r, _ in spec.rows]], b, strict=False)) for b in body]
    )
    write_simple(out, "table_4_9", header, body, caption, csv)
    rep.heading(caption, 3)
    rep.table(header, body)
    rep.para(
        f"Why FlowNet Simple differs: the thesis's 39.5 M matches the WHOLE FlowNetS "
        f"({whole / 1e6:.1f} M: encoder conv1..conv6_1 plus the flow decoder, "
        f"models.flownets_full_parameter_count()) plus the ~{head / 1e6:.1f} M head, "
        f"{(whole + head) / 1e6:.1f} M; the tracker uses only the 10 encoder convs, "
        f"{full['bb_flownets'][0] / 1e6:.1f} M with the head at full width. The runs' own counts "
        f"follow their model preset (model=compact by default is narrower). "
        + ("Row status: " + "; ".join(notes) if notes else "")
    )


# --------------------------------------------------------------------------------------
# Table 4.12 / 4.13 (speed)
# --------------------------------------------------------------------------------------


#: Table 4.12 / 4.13 rows: (key, label, decimals). ``sd_s`` is a standard deviation in s:
#: ours from the benchmark, the thesis's the square root of its printed variance (s²).
SPEED_ROWS = (
    ("mean_s", "Average Inference (s)", 5),
    ("sd_s", "Inference sd (s)", 5),
    ("fps", "Average Inference (fps)", 0),
)


def _speed(x: float, key: str, nd: int) -> str:
    """A timing cell: spreads too small for the thesis's 5 decimals in scientific form."""
    return f"{x:.2e}" if key in ("sd_s", "var_s2") and 0 < x < 1e-4 else fmt(x, nd)


def bench_sd_s(row: pd.Series) -> float:
    """A benchmark row's standard deviation of the batch-1 times (s): ``sd_s``, or the square
    root of ``var_s`` (a variance in s²) in CSVs written before ``sd_s`` existed."""
    if "sd_s" in row and pd.notna(row["sd_s"]):
        return float(row["sd_s"])
    return math.sqrt(float(row["var_s"])) if "var_s" in row else math.nan


def thesis_speed_rows(
    values: dict[str, dict], columns: tuple[str, ...], who: str = "thesis"
) -> list[list[str]]:
    """The thesis's timing rows for ``columns`` of ``values`` (``TV.TABLE_4_12`` / ``_13``):
    mean, sd (the square root of its variance, derived), fps, and the variance as printed;
    ``who`` names the source in each row label."""
    rows = []
    for key, lab, nd in SPEED_ROWS:
        if key == "sd_s":
            cells = [_speed(math.sqrt(values[c]["var_s2"]), key, nd) for c in columns]
            rows.append([f"{lab}, {who}: √ of its variance (derived)", *cells])
        else:
            rows.append([f"{lab}, {who}", *(fmt(values[c][key], nd) for c in columns)])
    rows.append(
        [f"Inference variance (s²), {who} as printed ('Inference Variance (s)')"]
        + [_speed(values[c]["var_s2"], "var_s2", 5) for c in columns]
    )
    return rows


def _bench_rows(df: pd.DataFrame, backbones: tuple[str, ...]) -> tuple[list, list]:
    """Table 4.12's rows and CSV lines from the benchmark's 64x64 model rows."""
    body, rows_csv = [], []
    for (dev, preset, mode), g in df.groupby(["device", "preset", "mode"], sort=True):
        by = {r["backbone"]: r for _, r in g.iterrows()}
        for key, lab, nd in SPEED_ROWS:
            val = (lambda r: bench_sd_s(r)) if key == "sd_s" else (lambda r, k=key: float(r[k]))
            body.append(
                [f"{lab}, ours {dev} {preset} {mode}"]
                + [_speed(val(by[b]), key, nd) if b in by else "not measured" for b in backbones]
            )
        rows_csv += [
            {"source": f"ours {dev} {preset} {mode}", **r.to_dict(), "sd_s": bench_sd_s(r)}
            for _, r in g.iterrows()
        ]
    return body, rows_csv


def speed_tables(rep: Report, out: Path, bench_csv: Path) -> None:
    caption = "Table 4.12: batch-1 inference time per backbone (64x64)"
    rep.heading(caption, 3)
    backbones = ("vgg16", "flownets", "lightflow")
    names = {"vgg16": "VGG16", "flownets": "FlowNet Simple", "lightflow": "Light Flow"}
    header = ["", *(names[b] for b in backbones)]
    body = []
    rows_csv = []
    if bench_csv.is_file():
        df = pd.read_csv(bench_csv)
        if "kind" in df:
            df = df[df["kind"] == "model"]
        df = df[df["input_size"] == 64]
        if "mode" in df:
            df = df[df["mode"] != "identity"]  # the framework without a network: no model row
        body, rows_csv = _bench_rows(df, backbones)
        src = f"benchmark CSV `{bench_csv}`"
    else:
        body.append(["ours"] + ["not measured"] * len(backbones))
        src = f"not measured: `{bench_csv}` absent (run benchmarks/bench_inference.py)"
    body += thesis_speed_rows(TV.TABLE_4_12, backbones, "thesis (GPU)")
    rows_csv += [{"source": "thesis", "backbone": b, **TV.TABLE_4_12[b]} for b in backbones]
    write_simple(out, "table_4_12", header, body, caption, pd.DataFrame(rows_csv))
    rep.table(header, body)
    rep.para(
        f"Source: {src}. CPU timings on a shared machine are not comparable with the thesis's "
        "GPU. The thesis prints Excel's variance of the per-image times with the unit s; "
        "its unit is s², so its square root is the row comparable with our sd."
    )
    caption = "Table 4.13: GDR-Net vs SwiftTrack (thesis, NVIDIA GeForce GTX 1080)"
    rep.heading(caption, 3)
    header = ["", "GDR-Net thesis", "SwiftTrack thesis", "GDR-Net ours"]
    body = [
        [*r, "not measured (no GDR-Net here)"]
        for r in thesis_speed_rows(TV.TABLE_4_13, ("GDR-Net", "SwiftTrack"))
    ]
    csv = pd.DataFrame([{"source": "thesis", "model": m, **v} for m, v in TV.TABLE_4_13.items()])
    write_simple(out, "table_4_13", header, body, caption, csv)
    rep.table(header, body)
    rep.para("Our SwiftTrack timings are in Table 4.12 (FlowNet Simple column).")


# --------------------------------------------------------------------------------------
# Figures from runs
# --------------------------------------------------------------------------------------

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
        rep.image(path, title + ": weighted train components w_i·L_i per epoch")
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


# --------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=None, help="default: outputs/reports")
    p.add_argument(
        "--tracking-uri", default=None, help="default: MLFLOW_TRACKING_URI or outputs/mlflow.db"
    )
    p.add_argument("--experiment", default="swifttrack")
    p.add_argument(
        "--seeds",
        type=int,
        default=None,
        help="seeds required per row (default: the sweep file's seed list)",
    )
    p.add_argument(
        "--data-root",
        type=Path,
        default=None,
        help="dataset for Tables 4.1/4.2, Figs. 4.2-4.4 (default: the runs' dataset_root)",
    )
    p.add_argument(
        "--split",
        default="test",
        help="split for Tables 4.1/4.2 and Figs. 4.2-4.4 (default: test, whose full-length"
        " videos have every gap; the synthetic train split renders only keyframes 0 and 10)",
    )
    p.add_argument(
        "--bench-csv", type=Path, default=None, help="default: outputs/bench_inference.csv"
    )
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = args.out or _outputs() / "reports"
    out.mkdir(parents=True, exist_ok=True)
    (out / "figures").mkdir(exist_ok=True)
    uri = args.tracking_uri or default_tracking_uri()
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    runs = _tables.load_runs(uri, args.experiment)
    rep = Report(out)
    rep.heading("SwiftTrack: thesis chapter 4 tables, regenerated", 1)
    rep.para(
        f"MLflow store `{uri}`, experiment `{args.experiment}`: {len(runs)} table run(s). "
        "Each row of Tables 4.3-4.11 is summarised over the FINISHED runs (one per seed) as "
        "'ours (mean ± sd, n=N)' with the sample sd when N >= 2, and as 'ours (n=1)', the "
        "value alone, when one seed finished; with the identity tracker (no-motion "
        "baseline on the same runs) and the thesis's published value (one run) beneath. "
        "A row with fewer finished seeds than required is shown as missing with the reason; "
        "failed runs are excluded and counted."
    )
    data_root = args.data_root
    if (
        data_root is None
        and "tags.dataset_root" in runs
        and runs["tags.dataset_root"].notna().any()
    ):
        data_root = Path(runs["tags.dataset_root"].dropna().mode().iloc[0])
    dataset_section(rep, out, data_root, args.split)
    rep.heading("Accuracy tables (Tables 4.3-4.11)")
    for table in ("4.3", "4.4", "4.5", "4.6", "4.7", "4.8", "4.10", "4.11"):
        src = SPECS[table].source
        n = args.seeds or _tables.expected_seeds(ROOT / "sweeps" / f"{SWEEP_FILES[src]}.yaml") or 3
        metric_table(rep, out, runs, table, n)
        if table == "4.8":
            n9 = args.seeds or _tables.expected_seeds(ROOT / "sweeps" / "table_4_10.yaml") or 3
            table_4_9(rep, out, runs, n9)
    rep.heading("Speed (Tables 4.12, 4.13)")
    speed_tables(rep, out, args.bench_csv or _outputs() / "bench_inference.csv")
    run_figures(rep, out, client, runs)
    curve_figures(rep, out, client, runs)
    path = rep.write()
    print(f"wrote {path} and {out / 'REPORT.html'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
