"""Does a smaller training budget rank a table's rows as the default budget does?

Compares two sets of table runs at two budgets (each a bundle folder written by
:mod:`bundle`, or an MLflow store): per table present in both, the row means at each budget
on each measure, whether the best row is the same, Kendall's tau between the two rankings,
and, for every pair of rows the smaller budget separates (a difference larger than twice
its seed sd of a difference), whether the larger budget orders them the same way.

    python reports/budget_ranks.py SMALL LARGE [--small-steps N] [--large-steps M]
        [--out docs/budget_ranks.md]

SMALL and LARGE are bundle folders (``reports/bundles/<date>_<steps>steps``, or a budget
check's folder) or ``sqlite:///...`` stores (their FINISHED table runs). Prints Markdown;
asserts nothing.

The report (``make_tables.py``) runs the same comparison between the shipped reproduction
and every budget check under ``reports/budget_checks/`` made on its dataset and crop
(:func:`report_section`), so that its small budget is shown, by measurement, to rank the
rows as the default budget does, or not.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
#: Where budget checks are kept: bundle folders of table runs at a larger budget.
CHECKS = HERE / "budget_checks"

import bundle as _bundle  # noqa: E402

#: (metric, label, higher is better): the pair tables' and the video tables' headlines.
MEASURES = (
    ("s10f/iou", "S-10F IoU %", True),
    ("d10f/add", "D-10F ADD mm", False),
    ("video/iou", "video IoU % (ours)", True),
    ("video/add", "video ADD mm (ours)", False),
    ("video/thesis_add", "video ADD mm (thesis's regime)", False),
)


def load(source: str, steps: int | None = None) -> pd.DataFrame:
    """FINISHED table runs of a bundle folder or a ``sqlite:///`` store (at ``steps``
    optimizer steps only, if given)."""
    runs = _bundle.table_runs(source) if "://" in source else _bundle.load(Path(source))[0]
    return _bundle.at_steps(runs, steps)


def budget_of(runs: pd.DataFrame) -> str:
    steps = sorted({str(s) for s in runs.get("tags.budget_steps", pd.Series(dtype=str))})
    return "/".join(steps) or "?"


def row_values(runs: pd.DataFrame, metric: str) -> dict[tuple[str, str], dict[str, float]]:
    """(table, row) -> {seed: value} of ``metrics.<metric>``."""
    col = f"metrics.{metric}"
    out: dict[tuple[str, str], dict[str, float]] = {}
    if col not in runs:
        return out
    for _, r in runs.iterrows():
        v = float(r[col]) if r[col] != "" else math.nan
        if math.isfinite(v):
            key = (str(r["tags.table"]), str(r["tags.row"]))
            out.setdefault(key, {})[str(r["tags.seed"])] = v
    return out


def table_order(table: str) -> tuple[int, ...]:
    """A table number's sort key: "4.5" before "4.10"."""
    return tuple(int(x) for x in table.split("."))


def compare(small: pd.DataFrame, large: pd.DataFrame) -> list[dict]:
    """Per (table, measure): the ranking at each budget and how far they agree."""
    from scipy import stats

    found = []
    for metric, label, higher in MEASURES:
        a, b = row_values(small, metric), row_values(large, metric)
        tables = sorted({t for t, _ in a} & {t for t, _ in b})
        for table in tables:
            rows = sorted(r for t, r in a if t == table and (t, r) in b)
            if len(rows) < 2:
                continue
            sign = -1.0 if higher else 1.0  # rank by "lower is better"
            ma = {r: float(np.mean(list(a[(table, r)].values()))) for r in rows}
            mb = {r: float(np.mean(list(b[(table, r)].values()))) for r in rows}
            order_a = sorted(rows, key=lambda r: sign * ma[r])
            order_b = sorted(rows, key=lambda r: sign * mb[r])
            tau = stats.kendalltau([ma[r] for r in rows], [mb[r] for r in rows]).statistic
            separated, kept = 0, 0
            for r1, r2 in itertools.combinations(rows, 2):
                seeds = sorted(set(a[(table, r1)]) & set(a[(table, r2)]))
                d = np.array([a[(table, r2)][s] - a[(table, r1)][s] for s in seeds])
                if len(d) < 2 or abs(d.mean()) <= 2 * np.std(d, ddof=1) / math.sqrt(len(d)):
                    continue
                separated += 1
                kept += int(np.sign(d.mean()) == np.sign(mb[r2] - mb[r1]))
            found.append(
                {
                    "table": table,
                    "measure": label,
                    "small": ", ".join(f"{r} {ma[r]:.2f}" for r in order_a),
                    "large": ", ".join(f"{r} {mb[r]:.2f}" for r in order_b),
                    "same_best": order_a[0] == order_b[0],
                    "tau": float(tau),
                    "separated": separated,
                    "kept": kept,
                    # (fewest, most) seeds of a row, at each budget
                    "seeds": tuple(
                        (min(n), max(n))
                        for n in ([len(x[(table, r)]) for r in rows] for x in (a, b))
                    ),
                }
            )
    return sorted(found, key=lambda f: table_order(f["table"]))


def _n(seeds: tuple[int, int]) -> str:
    """``n=3``, or ``n=1-2`` where the rows have different numbers of seeds."""
    lo, hi = seeds
    return f"n={lo}" if lo == hi else f"n={lo}-{hi}"


def markdown(found: list[dict], small: str, large: str) -> str:
    head = (
        f"| table | measure | {small} steps (best first) | {large} steps (best first) | "
        "same best | Kendall tau | separated pairs kept |\n|---|---|---|---|---|---|---|\n"
    )
    body = "".join(
        f"| {f['table']} | {f['measure']} | {f['small']} ({_n(f['seeds'][0])}) | "
        f"{f['large']} ({_n(f['seeds'][1])}) | {'yes' if f['same_best'] else 'no'} | "
        f"{f['tau']:+.2f} | {f['kept']} of {f['separated']} |\n"
        for f in found
    )
    same = sum(f["same_best"] for f in found)
    kept, sep = sum(f["kept"] for f in found), sum(f["separated"] for f in found)
    return (
        head + body + f"\nSame best row in {same} of {len(found)} (table, measure); of the row "
        f"pairs the {small}-step runs separate (|mean difference| > 2 standard errors of the "
        f"seed-paired differences), the {large}-step runs order {kept} of {sep} the same way.\n"
    )


def matching_checks(meta: dict, folder: Path = CHECKS) -> list[tuple[Path, pd.DataFrame, dict]]:
    """The budget checks (bundle folders under ``folder``) made on the dataset and crop of a
    bundle whose ``meta.json`` is ``meta``, at another budget: ``(folder, runs, meta)``, oldest
    first. A check whose dataset folder name or ``data.enlarge`` differs is left out."""
    found = []
    for path in sorted(folder.glob("*/meta.json")) if folder.is_dir() else []:
        runs, m = _bundle.load(path.parent)
        same_data = set(m.get("dataset") or []) == set(meta.get("dataset") or [])
        same_crop = set(m.get("enlarge") or []) == set(meta.get("enlarge") or [])
        other_budget = set(m.get("budget_steps") or []) != set(meta.get("budget_steps") or [])
        if same_data and same_crop and other_budget:
            found.append((path.parent, runs, m))
    return found


def report_section(rep, b_runs: pd.DataFrame, meta: dict, name: str,
                   folder: Path = CHECKS) -> list[tuple[Path, pd.DataFrame, dict]]:  # fmt: skip
    """The report's answer to "does the shipped reproduction's budget rank the rows as the
    default budget does?": :func:`compare` of ``b_runs`` with every matching budget check, one
    table, and the tables no check covers named.

    Returns:
        the checks compared (:func:`matching_checks`), for their own verdicts."""
    checks = matching_checks(meta, folder)
    small = "/".join(meta.get("budget_steps") or ["?"])
    rep.heading(f"Does its budget rank the rows as a larger one does? ({small} steps): {name}", 3)
    if not checks:
        where = folder.relative_to(HERE.parent) if folder.is_relative_to(HERE.parent) else folder
        rep.para(f"No budget check under `{where}` was made on its dataset and crop: its "
                 "budget's rankings are not checked.")  # fmt: skip
        return checks
    large = pd.concat([runs for _, runs, _ in checks], ignore_index=True)
    large = large.drop_duplicates(subset=["tags.table", "tags.row", "tags.seed"], keep="last")
    found = compare(b_runs, large)
    commits = sorted({c[:8] for _, _, m in checks for c in m.get("git_commit") or []})
    from omegaconf import OmegaConf

    default = str(OmegaConf.load(HERE.parent / "conf" / "trainer" / "default.yaml").max_steps)
    said = ", the config's default" if budget_of(large) == default else ""
    rep.para(
        f"Against {', '.join(f'`{p.name}`' for p, _, _ in checks)} ({budget_of(large)} steps"
        f"{said}; commit {', '.join(commits)}). Kendall tau compares the row "
        "means' orders; a pair of rows is separated when the small budget's seed-paired "
        "difference is larger than 2 standard errors."
    )
    if not found:
        rep.para("No table has two or more rows at both budgets.")
        return checks
    rep.md.append(markdown(found, small, budget_of(large)))
    turned = sorted({f["table"] for f in found if not f["same_best"]}, key=table_order)
    kept = sorted({f["table"] for f in found} - set(turned), key=table_order)
    if turned:
        rep.para(
            f"**Table(s) {', '.join(turned)}: the best row changes with the budget on some "
            f"measure**, so the verdicts above on them are findings at {small} steps, not at "
            f"{budget_of(large)}." + (f" Table(s) {', '.join(kept)}: the same best row on every "
                                       "measure." if kept else "")
        )  # fmt: skip
    missing = sorted(set(meta.get("tables") or []) - {f["table"] for f in found}, key=table_order)
    if missing:
        rep.para(f"Not checked at the larger budget: Table(s) {', '.join(missing)}.")
    return checks


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("small", help="bundle folder or sqlite:/// store at the smaller budget")
    p.add_argument("large", help="the same at the larger budget")
    p.add_argument("--small-steps", type=int, default=None, help="only SMALL's runs at this budget")
    p.add_argument("--large-steps", type=int, default=None, help="only LARGE's runs at this budget")
    p.add_argument("--out", type=Path, default=None, help="also write the Markdown here")
    args = p.parse_args(argv)
    small, large = load(args.small, args.small_steps), load(args.large, args.large_steps)
    found = compare(small, large)
    if not found:
        print("no table has two or more rows at both budgets", file=sys.stderr)
        return 1
    text = markdown(found, budget_of(small), budget_of(large))
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
