"""Markdown / CSV / LaTeX writers of the tables :mod:`_tables` aggregates."""

from __future__ import annotations

import math

import pandas as pd
from _tables import METRIC_LABELS, RowResult, TableSpec, is_video_table, propagation_text


def fmt(x: float, nd: int = 2) -> str:
    """A number or an em dash for NaN."""
    return "—" if x is None or not math.isfinite(x) else f"{x:.{nd}f}"


def cell(r: RowResult, col: str) -> str:
    """``mean ± sd`` (``mean`` alone for one seed), empty text for a missing row."""
    if r.missing:
        return "missing"
    m, s = r.mean.get(col, math.nan), r.sd.get(col, math.nan)
    if not math.isfinite(m):
        return "not logged"
    return f"{m:.2f} ± {s:.2f}" if math.isfinite(s) else f"{m:.2f}"


def source_label(source: str, r: RowResult) -> str:
    """The "source" cell of a row: ``ours (mean ± sd, n=3)``, ``ours (n=1)`` (one seed: the
    cells show the value alone, no ±) or ``ours (missing: ...)``; a note is appended."""
    if r.missing:
        return f"{source} ({r.note})"
    label = f"{source} (mean ± sd, n={r.n})" if r.n >= 2 else f"{source} (n={r.n})"
    return f"{label}; {r.note}" if r.note else label


def long_frame(
    spec: TableSpec, ours: list[RowResult], ident: list[RowResult], thesis: dict
) -> pd.DataFrame:
    """The CSV: one line per (row, source) with ``<col>_mean`` / ``<col>_sd`` columns."""
    lines = []
    for kind, rows in (("ours", ours), ("identity", ident)):
        for r in rows:
            d = {
                "table": spec.table,
                "row": r.row,
                "label": r.label,
                "source": kind,
                "n": r.n,
                "n_failed": r.n_failed,
                "seeds": " ".join(r.seeds),
                "status": "missing" if r.missing else "ok",
                "note": r.note,
            }
            if is_video_table(spec):
                d["propagation"] = "+".join(r.propagation)
            for col in spec.columns:
                d[f"{col}_mean"] = math.nan if r.missing else r.mean.get(col, math.nan)
                d[f"{col}_sd"] = math.nan if r.missing else r.sd.get(col, math.nan)
            lines.append(d)
    for r, lab in spec.rows:
        d = {
            "table": spec.table,
            "row": r,
            "label": lab,
            "source": "thesis",
            "n": 1,
            "n_failed": 0,
            "seeds": "",
            "status": "ok" if r in thesis else "missing",
            "note": "published value (one seed)",
        }
        if is_video_table(spec):
            d["propagation"] = "chained"  # the thesis's tracker
        for col in spec.columns:
            d[f"{col}_mean"] = thesis.get(r, {}).get(col, math.nan)
            d[f"{col}_sd"] = math.nan
        lines.append(d)
    order = {r: i for i, (r, _) in enumerate(spec.rows)}
    src_order = {"ours": 0, "identity": 1, "thesis": 2}
    df = pd.DataFrame(lines)
    df = df.sort_values(
        ["row", "source"],
        key=lambda s: s.map(order) if s.name == "row" else s.map(src_order),
        kind="stable",
    )
    return df.reset_index(drop=True)


def markdown_table(header: list[str], body: list[list[str]]) -> str:
    """A GitHub-flavoured Markdown table (no third-party formatter)."""
    esc = lambda s: str(s).replace("|", "\\|")  # noqa: E731
    lines = ["| " + " | ".join(esc(h) for h in header) + " |"]
    lines.append("|" + "|".join("---" for _ in header) + "|")
    lines += ["| " + " | ".join(esc(c) for c in row) + " |" for row in body]
    return "\n".join(lines)


def noise_marks(
    spec: TableSpec, ours: list[RowResult], sd: dict[str, float]
) -> dict[tuple[str, str], str]:
    """Which of our cells are the best of their column (``best``: highest IoU, lowest ADD)
    and which are within two seed sd of it (``noise``), given a seed sd per column."""
    marks: dict[tuple[str, str], str] = {}
    for col in spec.columns:
        vals = {r.row: r.mean.get(col, math.nan) for r in ours if not r.missing}
        vals = {k: v for k, v in vals.items() if math.isfinite(v)}
        if len(vals) < 2:
            continue
        best = max(vals, key=vals.get) if col.endswith("/iou") else min(vals, key=vals.get)
        marks[(best, col)] = "best"
        s = sd.get(col, math.nan)
        if math.isfinite(s) and s > 0:
            for k, v in vals.items():
                if k != best and abs(v - vals[best]) <= 2 * s:
                    marks[(k, col)] = "noise"
    return marks


def _marked(text: str, mark: str | None) -> str:
    return f"**{text}**" if mark == "best" else f"{text} (≈)" if mark == "noise" else text


def table_body(
    spec: TableSpec,
    ours: list[RowResult],
    ident: list[RowResult],
    thesis: dict,
    marks: dict[tuple[str, str], str] | None = None,
) -> tuple[list[str], list[list[str]]]:
    """Header and rows for Markdown / HTML: per row, ours, identity and thesis sub-rows;
    ``marks`` (:func:`noise_marks`) bolds the best of our cells and marks those within
    noise of it."""
    marks = marks or {}
    header = [spec.row_header, "source"] + [
        f"{spec.groups[c.split('/')[0]]} {METRIC_LABELS[c.split('/')[1]]}" for c in spec.columns
    ]
    body = []
    by_row = {r.row: r for r in ident}
    for r in ours:
        cells = [_marked(cell(r, c), marks.get((r.row, c))) for c in spec.columns]
        body.append([r.label, source_label("ours", r), *cells])
        if r.row in by_row and not r.missing:
            body.append(
                ["", source_label("identity tracker (same runs)", by_row[r.row])]
                + [cell(by_row[r.row], c) for c in spec.columns]
            )
        th = thesis.get(r.row, {})
        body.append(["", "thesis (1 run)"] + [fmt(th.get(c, math.nan)) for c in spec.columns])
    return header, body


_TEX = {
    "%": r"\%",
    "±": r"$\pm$",
    "_": r"\_",
    "α": r"$\alpha$",
    "β": r"$\beta$",
    "γ": r"$\gamma$",
    "δ": r"$\delta$",
    "θ": r"$\theta$",
    "—": "--",
    "&": r"\&",
}


def tex(s: object) -> str:
    """Escape text for a LaTeX table cell (%, _, &, Greek letters, ±, em dash)."""
    return "".join(_TEX.get(ch, ch) for ch in str(s))


def latex_table(
    spec: TableSpec, ours: list[RowResult], ident: list[RowResult], thesis: dict
) -> str:
    """LaTeX tabular in the thesis layout: column groups over IoU / ADD pairs."""
    ng = len(spec.groups)
    nm = len(spec.metrics)
    lines = [r"\begin{tabular}{ll" + "r" * (ng * nm) + "}", r"\toprule"]
    lines.append(
        " & & "
        + " & ".join(rf"\multicolumn{{{nm}}}{{c}}{{{g}}}" for g in spec.groups.values())
        + r" \\"
    )
    lines.append(
        tex(spec.row_header)
        + " & source & "
        + " & ".join(tex(METRIC_LABELS[m]) for _ in spec.groups for m in spec.metrics)
        + r" \\"
    )
    lines.append(r"\midrule")
    _, body = table_body(spec, ours, ident, thesis)
    for row in body:
        lines.append(" & ".join(tex(c) for c in row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    what = f" ({propagation_text(spec, ours)})" if is_video_table(spec) else ""
    return (
        f"% Table {spec.table}: {spec.title}{what}. Generated by reports/make_tables.py.\n"
        + "\n".join(lines)
        + "\n"
    )


def simple_latex(header: list[str], body: list[list[str]], caption: str) -> str:
    """A plain LaTeX tabular for the non-metric tables (4.1, 4.2, 4.9, 4.12, 4.13)."""
    lines = [
        f"% {caption}. Generated by reports/make_tables.py.",
        r"\begin{tabular}{l" + "r" * (len(header) - 1) + "}",
        r"\toprule",
        " & ".join(tex(h) for h in header) + r" \\",
        r"\midrule",
    ]
    lines += [" & ".join(tex(c) for c in row) + r" \\" for row in body]
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"
