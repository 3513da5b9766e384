"""Tables 4.12 and 4.13: batch-1 inference time per backbone from the benchmark CSV,
beside the thesis's GPU timings (whose printed "variance" is in s²).
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import thesis_values as TV
from _report import Report, write_simple
from _tables import BB_ROWS
from _writers import fmt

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
    """Tables 4.12 (ours from ``bench_csv``'s 64x64 model rows, or "not measured", beside
    the thesis's GPU) and 4.13 (GDR-Net against SwiftTrack, the thesis's only); times in s."""
    caption = "Table 4.12: batch-1 inference time per backbone (64x64)"
    rep.heading(caption, 3)
    backbones = tuple(row.removeprefix("bb_") for row, _ in BB_ROWS)  # the thesis's order
    header = ["", *(title for _, title in BB_ROWS)]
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
        f"Source: {src}. Mode `default` is the default configuration's network call (its "
        "`model.mirror`: the pair and its mirror image in one call), `auto` one pass of the "
        "pair auto chose. CPU timings on a shared machine are not comparable with the thesis's "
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
