"""Tables built from the runs' metrics: the accuracy tables 4.3-4.8, 4.10, 4.11 (mean and
sd over seeds beside the identity tracker and the thesis, with a seed-noise sentence) and
Table 4.9, the model size, beside the counts computed from the model code.
"""

from __future__ import annotations

import math
from pathlib import Path

import _tables
import _writers
import pandas as pd
import thesis_values as TV
from _report import Report, write_simple
from _tables import SPECS
from _writers import fmt, markdown_table

#: What a table's rows do differently from the thesis's, said under the table.
DEVIATIONS = {
    "4.3": "Deviation: the Multifaceted rows use the thesis's weights as numbers (beta 4.75, "
    "gamma 1495, delta 1200) on this project's normalised targets (centre and x/y "
    "translation in crop sizes, size and depth as log ratios, rotation as matrix entries), "
    "not converted: the thesis set them for its own units, so the same numbers weight the "
    "four terms differently here.",
    "4.10": "Deviation: every backbone here starts from the project's motion-pretrained trunk "
    "(backbone.init=motion); in the thesis only FlowNet Simple started from pretrained "
    "weights. The thesis's setting for VGG16 and Light Flow is one override away: "
    "`backbone.init=scratch` on their rows.",
}
DEVIATIONS["4.4"], DEVIATIONS["4.11"] = DEVIATIONS["4.3"], DEVIATIONS["4.10"]


def metric_table(
    rep: Report,
    out: Path,
    runs: pd.DataFrame,
    table: str,
    n_seeds: int,
    reference: dict[str, tuple[float, str]] | None = None,
    thesis_regime: bool = False,
    label: str = "",
    borrowed: dict[str, tuple[float, str]] | None = None,
) -> dict:
    """Accuracy table ``table`` (IoU in %, ADD in mm) over ``n_seeds`` seeds per row: its
    files, its section and the seed-noise sentence; returns the row results by row id.
    ``thesis_regime``: a video table of :func:`_tables.thesis_regime_runs` (files
    ``table_<id>_thesis_regime.*``, the caption says so); ``label``: the runs' source, said
    in the caption (the user's runs, a shipped bundle).

    ``reference`` (column -> (seed sd, table)) fills in the seed sd of columns where this
    table has no row with two or more seeds; :func:`seed_sds` gives one, and gains this
    table's own sds. ``borrowed`` (the same, of another store: :func:`seed_references`)
    fills in what neither has."""
    spec = SPECS[table]
    thesis = TV.TABLES[table]
    ours, ident = _tables.aggregate(runs, spec, n_seeds)
    name = "table_" + table.replace(".", "_") + ("_thesis_regime" if thesis_regime else "")
    summ = _tables.noise_summary(spec, ours, thesis)
    reference_or_borrowed = {**(borrowed or {}), **(reference or {})}
    sd = {c: v for c, (v, _) in {**reference_or_borrowed, **seed_sds(spec, summ)}.items()}
    header, body = _writers.table_body(
        spec, ours, ident, thesis, _writers.noise_marks(spec, ours, sd)
    )
    which = ""
    if _tables.is_video_table(spec):
        which = ", the thesis's regime" if thesis_regime else ", our default regime"
    caption = (
        f"Table {table}{which}: {spec.title} (runs tagged table={spec.source}; IoU in %, "
        f"ADD in mm; {n_seeds} seed(s) required per row"
    )
    if _tables.is_video_table(spec):
        caption += f"; {_tables.propagation_text(spec, ours)}"
    caption += f"; {_tables.regime_text(ours)})"
    if label:
        caption = f"[{label}] {caption}"
    (out / f"{name}.md").write_text(f"{caption}\n\n{markdown_table(header, body)}\n")
    _writers.long_frame(spec, ours, ident, thesis).to_csv(out / f"{name}.csv", index=False)
    (out / f"{name}.tex").write_text(_writers.latex_table(spec, ours, ident, thesis))
    rep.heading(caption, 3)
    rep.table(header, body)
    rep.para("Bold: the best of our rows in a column; (≈): within two seed sd of it.")
    rep.para(noise_text(spec, ours, thesis, ident, reference_or_borrowed, summ))
    if table in DEVIATIONS:
        rep.para(DEVIATIONS[table])
    if reference is not None:
        for col, (sd, source) in seed_sds(spec, summ).items():
            reference.setdefault(col, (sd, source))
    return {r.row: r for r in ours}


def seed_sds(spec, summ: list[dict]) -> dict[str, tuple[float, str]]:
    """Column -> (pooled seed sd, ``Table <id>``) of the columns of a table's noise summary
    (:func:`_tables.noise_summary`) where a row has >= 2 seeds."""
    return {
        s["column"]: (s["pooled_sd"], f"the repeated row of Table {spec.table}")
        for s in summ
        if math.isfinite(s["pooled_sd"])
    }


def seed_references(
    runs: pd.DataFrame, tables, name: str
) -> tuple[dict[str, tuple[float, str]], dict[str, tuple[float, str]]]:  # fmt: skip
    """The seed sd per column of another store's runs (a shipped bundle, ``name``) for
    :func:`metric_table`'s ``borrowed``: of our default regime, and of the thesis's regime
    (its video tables on :func:`_tables.thesis_regime_runs`). A column's sd is the pooled
    one of the first table (in ``tables``' order) whose rows have two or more seeds."""
    views = [(runs, False)]
    if _tables.has_thesis_regime(runs):
        views.append((_tables.thesis_regime_runs(runs), True))
    found: list[dict[str, tuple[float, str]]] = [{}, {}]
    for k, (view, thesis_regime) in enumerate(views):
        for table in tables:
            spec = SPECS[table]
            if thesis_regime and not _tables.is_video_table(spec):
                continue
            ours, _ = _tables.aggregate(view, spec, 1, identity=False)
            for col, (sd, _) in seed_sds(spec, _tables.noise_summary(spec, ours, {})).items():
                found[k].setdefault(col, (sd, f"the rows of Table {table} in {name}"))
    return found[0], found[1]


def lead_text(spec, ours, ident, sds: dict[str, float]) -> str:
    """The smallest lead of a row over the identity tracker per column, in seed sd."""
    parts = []
    for col in spec.columns:
        better = 1.0 if col.endswith("iou") else -1.0  # IoU: higher is better; ADD: lower
        leads = [
            better * (r.mean[col] - i.mean[col])
            for r, i in zip(ours, ident)
            if not r.missing and math.isfinite(r.mean.get(col, math.nan))
            and math.isfinite(i.mean.get(col, math.nan))
        ]  # fmt: skip
        if not leads:
            continue
        sd = sds.get(col, math.nan)
        in_sd = f" ({min(leads) / sd:.1f} sd)" if math.isfinite(sd) and sd > 0 else ""
        parts.append(f"{col} {min(leads):+.2f}{in_sd}")
    if not parts:
        return ""
    base = "holding the estimate" if _tables.is_video_table(spec) else "the identity tracker"
    return (
        f" Smallest lead of a row over {base} (positive: every row is better): "
        + "; ".join(parts)
        + "."
    )


def noise_text(spec, ours, thesis, ident=(), reference=None, summ=None) -> str:
    """Are the row differences, and each row's lead over the identity tracker, larger than
    the seed spread? Where no row of this table has two seeds, the seed sd of ``reference``
    (column -> (sd, table)) stands in, and the sentence names its table."""
    done = [r for r in ours if not r.missing]
    if len(done) < 2:
        return "Seed noise vs row differences: fewer than two complete rows, not assessed."
    if summ is None:
        summ = _tables.noise_summary(spec, ours, thesis)
    have = [s for s in summ if math.isfinite(s["ratio"])]
    if not have and reference:
        # Copies: the caller's summary keeps this table's own (missing) sds.
        borrowed = [
            dict(s) for s in summ if s["column"] in reference and math.isfinite(s["ours_range"])
        ]
        for s in borrowed:
            s["pooled_sd"], s["source"] = reference[s["column"]]
            s["ratio"] = s["ours_range"] / s["pooled_sd"] if s["pooled_sd"] else math.nan
        have = [s for s in borrowed if math.isfinite(s["ratio"])]
    sds = {s["column"]: s["pooled_sd"] for s in have}
    lead = lead_text(spec, ours, ident, sds) if ident else ""
    if not have:
        return "Seed noise vs row differences: one seed per row, no spread to compare with." + lead
    sources = sorted({s["source"] for s in have if "source" in s})
    borrowed_from = (
        f" One seed per row here: the seed sd is that of {', '.join(sources)}." if sources else ""
    )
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
        f"{borrowed_from}{lead}"
    )


def table_4_9(rep: Report, out: Path, runs: pd.DataFrame, n_seeds: int) -> None:
    """Table 4.9, parameters (M) and parameter size (MB) per backbone: the runs'
    ``model/parameters`` and ``model/bytes``, the full-width counts from the model code and
    the thesis's, with a note on why FlowNet Simple differs."""
    from swifttrack.models import BACKBONES, SwiftTrack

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
    # The backbone whose published network is bigger than its trunk (FlowNetS's decoder).
    whole_of = {
        r: BACKBONES.trait(r.removeprefix("bb_"), "full_parameter_count") for r, _ in spec.rows
    }
    ((whole_row_id, count_whole),) = ((r, f) for r, f in whole_of.items() if f is not None)
    whole = count_whole()
    head = full[whole_row_id][1]
    whole_row = ["Parameters (M), whole FlowNetS incl. flow decoder + our head (computed)"]
    whole_row += [fmt((whole + head) / 1e6, 3) if r == whole_row_id else "" for r, _ in spec.rows]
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
        f"{full[whole_row_id][0] / 1e6:.1f} M with the head at full width. The runs' own counts "
        f"follow their model preset (model=compact by default is narrower). "
        + ("Row status: " + "; ".join(notes) if notes else "")
    )
