"""Tables 4.1, 4.2 and Figs. 4.2-4.4: crop outcomes and box-centre shifts, from the
dataset's ground truth (no runs needed).
"""

from __future__ import annotations

from pathlib import Path

import _figures
import pandas as pd
import thesis_values as TV
from _report import Report, write_simple
from _writers import fmt

#: The crop tables: (name, caption, (gap in frames, enlargement in %) per column, column
#: label).
CROP_TABLES = (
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
)
#: Crop outcome (a key of ``_figures.crop_stats``) and its row label.
CROP_LABELS = {
    "found": "Objects found (%)",
    "partial": "Objects partially found (%)",
    "missed": "Missed objects (%)",
}


def dataset_section(rep: Report, out: Path, root: Path | None, split: str) -> None:
    """Tables 4.1, 4.2 (found / partially found / missed objects, %) and Figs. 4.2-4.4
    (box-centre shifts, px) from the ground truth of ``root/split``; without that split,
    the section and both tables say why they are not computed."""
    rep.heading("Dataset statistics (Tables 4.1, 4.2; Figs. 4.2-4.4)")
    if root is None or not (Path(root) / split).is_dir():
        why = "no dataset root (pass --data-root)" if root is None else f"{root}/{split} absent"
        rep.para(f"Not computed: {why}.")
        for name, *_ in CROP_TABLES:
            (out / f"{name}.md").write_text(f"not computed: {why}\n")
        return
    rep.para(
        f"Computed from the ground truth of `{root}` (split `{split}`, bbox_obj boxes, both "
        "instances at least partly visible). *Found*: the object's box at t lies fully "
        "inside the crop made from its box at t-k enlarged by p% (same centre, width and "
        "height times 1+p); *partially found*: the two overlap; *missed*: no overlap."
    )
    preset = _preset(Path(root))
    if preset:
        rep.para(preset)
    st = _figures.crop_stats(root, split)
    for name, caption, keys, colname in CROP_TABLES:
        crop_table(rep, out, st, name, caption, keys, colname)
    cell, worst = max(
        (((k, q), abs(st[k][q] - TV.CROP_STATS[k][q])) for k in TV.CROP_STATS for q in CROP_LABELS),
        key=lambda kv: kv[1],
    )
    (gap, pct), q = cell
    rep.para(
        f"Largest difference from the thesis over the {len(TV.CROP_STATS) * len(CROP_LABELS)} "
        f"cells: {worst:.2f} points ({CROP_LABELS[q].split(' (')[0].lower()}, gap {gap}, "
        f"+{pct} %)."
    )
    shift_figures(rep, out, root, split)


def _preset(root: Path) -> str:
    """A sentence naming the synthetic preset and its motion (empty for other datasets)."""
    import json

    try:
        cfg = json.loads((root / "dataset_info.json").read_text())["config"]
    except (OSError, ValueError, KeyError, TypeError):
        return ""
    motion = cfg.get("motion", "smooth")
    how = {
        "smooth": "camera and objects on slow sinusoids (the earlier default)",
        "handheld": "a hand-held camera's holds, tremor, drifts and jerks, fitted to these tables "
        "(`python -m swifttrack.data.synthetic.fit_motion`)",
    }.get(motion, motion)
    return f"Synthetic preset `{cfg.get('name', '?')}`, motion `{motion}`: {how}."


def crop_table(rep: Report, out: Path, st: dict, name: str, caption: str, keys, colname) -> None:
    """One crop table: per ``(gap, enlarge_pct)`` of ``keys``, the % of objects found,
    partially found and missed in ``st`` (``_figures.crop_stats``) beside the thesis's."""
    header = [""] + [f"{colname(k)} ours" for k in keys] + [f"{colname(k)} thesis" for k in keys]
    body = [
        [lab] + [fmt(st[k][q]) for k in keys] + [fmt(TV.CROP_STATS[k][q]) for k in keys]
        for q, lab in CROP_LABELS.items()
    ]
    body.append(["pairs (ours)"] + [str(st[k]["pairs"]) for k in keys] + [""] * len(keys))
    csv = pd.DataFrame(
        [{"gap": k[0], "enlarge_pct": k[1], "source": "ours", **st[k]} for k in keys]
        + [{"gap": k[0], "enlarge_pct": k[1], "source": "thesis", **TV.CROP_STATS[k]} for k in keys]
    )
    write_simple(out, name, header, body, caption, csv)
    rep.heading(caption, 3)
    rep.table(header, body)


def shift_figures(rep: Report, out: Path, root: Path, split: str) -> None:
    """Figs. 4.2-4.4: histograms of the box-centre shift (px) at gaps 1, 10, 20 frames."""
    hist = _figures.shift_histograms(root, split, out / "figures")
    for fig_no, (gap, h) in zip((2, 3, 4), hist.items(), strict=False):
        rep.image(
            h["path"],
            f"Fig. 4.{fig_no}: box-centre shift between frames t and t+{gap}: {h['pairs']} "
            f"pairs, median {fmt(h['median_px'])} px, mode bin {fmt(h['mode_px'], 1)} px, "
            f"{fmt(h['below_2px_pct'], 1)}% under 2 px (thesis: {TV.SHIFT_NOTES[gap]}).",
        )
