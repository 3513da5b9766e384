"""Regenerate the thesis's chapter-4 tables and figures from MLflow runs.

    python reports/make_tables.py [--out DIR] [--tracking-uri URI] [--experiment NAME]
                                  [--seeds N] [--data-root DIR] [--split train]
                                  [--bench-csv outputs/bench_inference.csv]
                                  [--optuna-storage URL] [--front-study accuracy_speed]
                                  [--bundle newest|none|DIR]

Reads the runs of the table sweeps (``python src/train.py -m sweeps=table_4_3`` ...,
tagged ``table`` / ``row``) with ``mlflow.search_runs`` and writes, under ``--out``
(default ``outputs/reports``): ``table_4_<n>.{md,csv,tex}`` for Tables 4.1-4.13,
``figures/*.png`` (Figs. 4.2-4.4, 4.7-4.11, 4.14; ``curve_table_4_<n>.png``, the error
against frames since the estimator update, with its ``curve_table_4_<n>.csv``;
``accuracy_speed_front.png``, the front of the study ``accuracy_speed`` read from the
Optuna storage, with ``accuracy_speed_{front,deploy}.{md,csv,tex}``) and
``REPORT.md`` / ``REPORT.html`` holding everything. The newest shipped reproduction
(``reports/bundles/``, :mod:`bundle`) is rendered beside the store's runs, labelled, its
table files under ``shipped/``. Every number comes from a run, from
the dataset's ground truth, from the benchmark CSV, from the model code (labelled) or from
:mod:`thesis_values` (labelled "thesis").

This module is the command line: it finds the store, the dataset and the seeds each table
needs, then calls one section module per concern, in the report's order: ``_dataset``
(Tables 4.1, 4.2), ``_run_tables`` (4.3-4.11), ``_speed`` (4.12, 4.13), ``_front`` (the
accuracy-speed study), ``_run_figures`` (figures from the runs); ``_report`` writes the
files. Its names stay importable from here.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

import pandas as pd

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import _tables  # noqa: E402
import bundle as _bundle  # noqa: E402
from _dataset import dataset_section  # noqa: E402
from _front import STUDY, front_section  # noqa: E402
from _report import REPORT_CSS, Report, markdown_to_html, write_simple  # noqa: E402
from _run_figures import CURVE_TABLES, LOSS_FIGS, STRIP_FIGS, curve_figures, run_figures  # noqa: E402
from _run_tables import metric_table, noise_text, seed_references, table_4_9  # noqa: E402
from _speed import SPEED_ROWS, bench_sd_s, speed_tables, thesis_speed_rows  # noqa: E402
from _tables import SPECS, SWEEP_FILES  # noqa: E402
from _verdicts import noise_of, verdict_section  # noqa: E402
from budget_ranks import report_section as budget_section  # noqa: E402

__all__ = [
    "CURVE_TABLES",
    "LOSS_FIGS",
    "REPORT_CSS",
    "SPEED_ROWS",
    "STRIP_FIGS",
    "Report",
    "bench_sd_s",
    "curve_figures",
    "dataset_section",
    "default_optuna_storage",
    "default_tracking_uri",
    "front_section",
    "main",
    "markdown_to_html",
    "metric_table",
    "noise_text",
    "run_figures",
    "speed_tables",
    "table_4_9",
    "thesis_speed_rows",
    "write_simple",
]

#: The accuracy tables, in the report's order; Table 4.9 (model size) follows 4.8.
ACCURACY_TABLES = ("4.3", "4.4", "4.5", "4.6", "4.7", "4.8", "4.10", "4.11")


def _outputs() -> Path:
    return Path(os.environ.get("SWIFTTRACK_OUTPUTS", ROOT / "outputs"))


def default_tracking_uri() -> str:
    """``MLFLOW_TRACKING_URI``, else the project's ``sqlite:///outputs/mlflow.db``."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{_outputs() / 'mlflow.db'}"


def default_optuna_storage() -> str:
    """The sweeper's default study storage, ``sqlite:///outputs/optuna.db``."""
    return f"sqlite:///{_outputs() / 'optuna.db'}"


def _parser() -> argparse.ArgumentParser:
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
    p.add_argument(
        "--optuna-storage", default=None, help="the studies' storage (default: outputs/optuna.db)"
    )
    p.add_argument(
        "--front-study", default=STUDY, help=f"the accuracy-speed study (default: {STUDY})"
    )
    p.add_argument(
        "--bundle",
        default="newest",
        help="a shipped reproduction rendered beside the store's runs: a bundle folder "
        "(reports/bundle.py), 'newest' (default: the newest under reports/bundles/) or 'none'",
    )
    return p


def runs_dataset_root(runs: pd.DataFrame) -> Path | None:
    """The dataset most of the runs trained on (their ``dataset_root`` tag), or None."""
    if "tags.dataset_root" in runs and runs["tags.dataset_root"].notna().any():
        return Path(runs["tags.dataset_root"].dropna().mode().iloc[0])
    return None


def required_seeds(sweep: str, seeds: int | None) -> int:
    """Seeds a row needs: ``--seeds``, else the seed list of ``sweeps/<sweep>.yaml``, else 3."""
    return seeds or _tables.expected_seeds(ROOT / "sweeps" / f"{sweep}.yaml") or 3


def _intro(rep: Report, uri: str, experiment: str, runs: pd.DataFrame) -> None:
    rep.heading("SwiftTrack: thesis chapter 4 tables, regenerated", 1)
    rep.para(
        f"MLflow store `{uri}`, experiment `{experiment}`: {len(runs)} table run(s). "
        "Each row of Tables 4.3-4.11 is summarised over the FINISHED runs (one per seed) as "
        "'ours (mean ± sd, n=N)' with the sample sd when N >= 2, and as 'ours (n=1)', the "
        "value alone, when one seed finished; with the identity tracker (no-motion "
        "baseline on the same runs) and the thesis's published value (one run) beneath. "
        "A row with fewer finished seeds than required is shown as missing with the reason; "
        "failed runs are excluded and counted."
    )


def accuracy_section(
    rep: Report, out: Path, runs: pd.DataFrame, seeds: int | None, label: str = "",
    borrowed: tuple[dict, dict] = ({}, {}),
) -> None:  # fmt: skip
    """Tables 4.3-4.11, each with the seeds its sweep file requires (or ``seeds``);
    ``label`` names the runs' source in the headings and captions; ``borrowed``: the seed
    sd per column of another store (:func:`_run_tables.seed_references`), where no row of
    ``runs`` has two seeds (the quick reproduction runs one seed a row)."""
    rep.heading("Accuracy tables (Tables 4.3-4.11)" + (f": {label}" if label else ""))
    reference: dict = {}  # column -> (seed sd, table): for tables run with one seed per row
    thesis_runs = _tables.thesis_regime_runs(runs) if _tables.has_thesis_regime(runs) else None
    thesis_reference: dict = {}
    for table in ACCURACY_TABLES:
        n = required_seeds(SWEEP_FILES[SPECS[table].source], seeds)
        metric_table(rep, out, runs, table, n, reference, label=label, borrowed=borrowed[0])
        if thesis_runs is not None and _tables.is_video_table(SPECS[table]):
            # The same runs, the tracker the thesis ran (chained, one pass, no fallback).
            metric_table(
                rep, out, thesis_runs, table, n, thesis_reference, True, label, borrowed[1]
            )
        if table == "4.8":
            table_4_9(rep, out, runs, required_seeds("table_4_10", seeds))


def shipped_bundle(choice: str) -> Path | None:
    """The bundle ``--bundle`` names (None for 'none' or when none ships)."""
    if choice == "none":
        return None
    if choice == "newest":
        return _bundle.newest()
    return Path(choice)


def bundle_label(path: Path, meta: dict, runs: pd.DataFrame) -> str:
    """How the report names a bundle, saying where its dataset or its crop (``data.enlarge``)
    is not the user's runs'.

    Same dataset: a shared fingerprint, or the same dataset folder name (a synthetic
    dataset's folder is its preset and config hash; the fingerprint also hashes the folder's
    path, so the same dataset generated in another checkout has another fingerprint)."""
    label = f"the shipped reproduction ({path.name})"

    def distinct(col: str, f=str) -> set[str]:
        return {f(v) for v in runs[col].dropna() if v} if col in runs else set()

    mine, theirs = distinct("tags.dataset_fingerprint"), set(meta.get("dataset_fingerprint") or [])
    folders = distinct("tags.dataset_root", lambda p: Path(str(p)).name)
    if mine and theirs and not mine & theirs and not folders & set(meta.get("dataset") or []):
        label += (
            f", on another dataset than your runs (its {', '.join(sorted(theirs))}; yours "
            f"{', '.join(sorted(mine))}): compare with care"
        )
    crop = {f"{float(v):g}" for v in distinct("params.data.enlarge")}
    crop_there = {f"{float(v):g}" for v in meta.get("enlarge") or []}
    if crop and crop != crop_there:
        there = ", ".join(sorted(crop_there)) or "not recorded"
        label += (
            f", with another crop than your runs (data.enlarge {there}; yours "
            f"{', '.join(sorted(crop))}): compare with care"
        )
    # model.reverse (time-reversal averaging): a run or bundle from before the key had it off.
    views = {str(v) == "True" for v in runs["params.model.reverse"]} if (
        "params.model.reverse" in runs) else {False}  # fmt: skip
    views_there = {str(v) == "True" for v in meta.get("reverse") or ["False"]}
    if len(runs) and views != views_there:
        said = {True: "with", False: "without"}
        label += (
            f", its videos tracked {' and '.join(said[v] for v in sorted(views_there))} the "
            f"time-reversal averaging, yours {' and '.join(said[v] for v in sorted(views))} "
            "(model.reverse): compare the video columns with care"
        )
    return label


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = args.out or _outputs() / "reports"
    out.mkdir(parents=True, exist_ok=True)
    (out / "figures").mkdir(exist_ok=True)
    uri = args.tracking_uri or default_tracking_uri()
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    runs = _tables.load_runs(uri, args.experiment)
    rep = Report(out)
    _intro(rep, uri, args.experiment, runs)
    required = {t: required_seeds(SWEEP_FILES[SPECS[t].source], args.seeds) for t in SPECS}
    shipped = shipped_bundle(args.bundle)
    if shipped is not None:
        b_runs, meta = _bundle.load(shipped)
        b_label = bundle_label(shipped, meta, runs)
        b_required = {t: required_seeds(SWEEP_FILES[SPECS[t].source], None) for t in SPECS}
        rep.para(f"Beside your runs: {b_label}, {_bundle.describe(meta)}. Its tables are "
                 f"files under `{out.name}/shipped/`.")  # fmt: skip
        # The reproduction at 3 seeds first: the verdicts it can give (headings name it
        # short; what differs from the user's runs is said once, above).
        name = f"the shipped reproduction ({shipped.name})"
        verdict_section(rep, b_runs, list(ACCURACY_TABLES), b_required, name)
        for path, c_runs, c_meta in budget_section(rep, b_runs, meta, name):  # their verdicts
            own = [t for t in ACCURACY_TABLES if SPECS[t].source in (c_meta.get("tables") or [])]
            verdict_section(rep, c_runs, own, b_required, f"the budget check ({path.name})")
        # Its seed sd stands in where the user's runs have one seed a row (make run).
        b_noise = (noise_of(b_runs, list(ACCURACY_TABLES)), name)
        b_refs = seed_references(b_runs, ACCURACY_TABLES, name)
    else:
        b_noise, b_refs = None, ({}, {})
    verdict_section(rep, runs, list(ACCURACY_TABLES), required, "your runs", b_noise)
    dataset_section(rep, out, args.data_root or runs_dataset_root(runs), args.split)
    label = "your runs" if shipped is not None else ""
    accuracy_section(rep, out, runs, args.seeds, label, b_refs)
    if shipped is not None:
        (out / "shipped").mkdir(exist_ok=True)
        accuracy_section(rep, out / "shipped", b_runs, None, name)
    rep.heading("Speed (Tables 4.12, 4.13)")
    speed_tables(rep, out, args.bench_csv or _outputs() / "bench_inference.csv")
    front_section(rep, out, args.optuna_storage or default_optuna_storage(), args.front_study)
    run_figures(rep, out, client, runs)
    curve_figures(rep, out, client, runs)
    path = rep.write()
    print(f"wrote {path} and {out / 'REPORT.html'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
