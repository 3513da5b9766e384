"""Does each of the thesis's findings hold here? One verdict per accuracy table (4.3-4.11).

The thesis's finding of a table is read from its own numbers: the row with the lowest
ADD on its headline measure (D-10F for the pair tables, the mean over the three videos for
the video tables) is its winner, against every other row. Ours are the seed-paired
differences ``ADD(other row) - ADD(winner)`` over the seeds both rows finished (runs of the
table's regime only: :func:`_tables.main_regime`), with a 95 % Student-t interval:

- **holds**: every other row is worse than the thesis's winner (every interval above 0);
- **reversed**: some row is better (an interval below 0);
- **not resolved at n seeds** otherwise, with about how many seeds the closest comparison
  would need for its interval to exclude 0 at the same mean and sd
  (``ceil((t * sd / mean)^2)``, t ~ 2), or "more than 1 seed" at n = 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import _tables
import numpy as np
import pandas as pd
import thesis_values as TV

#: The headline measure of each kind of table: lower is better.
PAIR_MEASURE = ("d10f/add",)
VIDEO_MEASURE = ("video1/add", "video2/add", "video3/add")
MEASURE_LABEL = {PAIR_MEASURE: "D-10F ADD", VIDEO_MEASURE: "mean video ADD"}
#: Above this many seeds needed, a verdict says there is no difference to resolve.
MAX_SEEDS = 100


@dataclass
class Verdict:
    """One table's verdict."""

    table: str
    claim: str  # the thesis's finding, with its figures
    ours: str  # our means of the same rows
    verdict: str  # holds | reversed | not resolved at n seeds (...)
    interval: str  # the deciding comparison's mean difference and 95 % interval
    n: int  # seeds of the deciding comparison


def _measure(spec: _tables.TableSpec) -> tuple[str, ...]:
    return VIDEO_MEASURE if _tables.is_video_table(spec) else PAIR_MEASURE


def _thesis_value(values: dict, measure: tuple[str, ...]) -> float:
    return float(np.mean([values[m] for m in measure]))


def _per_seed(row: _tables.RowResult, measure: tuple[str, ...]) -> dict[str, float]:
    """{seed: the measure} over the seeds where every part of it was logged."""
    seeds = set.intersection(*(set(row.per_seed.get(m, {})) for m in measure))
    return {s: float(np.mean([row.per_seed[m][s] for m in measure])) for s in seeds}


def _t95(dof: int) -> float:
    from scipy import stats

    return float(stats.t.ppf(0.975, dof))


def paired(a: dict[str, float], b: dict[str, float]) -> tuple[float, float, float, int]:
    """Mean, 95 % interval (lo, hi) and n of ``b[s] - a[s]`` over the shared seeds; the
    interval is NaN for fewer than 2 seeds."""
    seeds = sorted(set(a) & set(b))
    d = np.array([b[s] - a[s] for s in seeds])
    if len(d) == 0:
        return math.nan, math.nan, math.nan, 0
    if len(d) == 1:
        return float(d[0]), math.nan, math.nan, 1
    half = _t95(len(d) - 1) * float(np.std(d, ddof=1)) / math.sqrt(len(d))
    return float(d.mean()), float(d.mean() - half), float(d.mean() + half), len(d)


def _seeds_needed(
    a: dict[str, float], b: dict[str, float], seed_sd: float = math.nan,
    where: str = "the repeated row's",
) -> str:  # fmt: skip
    """About how many seeds would resolve the difference ``b - a`` at its mean: from its own
    sd, or at one seed from ``seed_sd`` (a row's seed sd elsewhere, named by ``where``, the
    difference of two rows then having sqrt(2) times it)."""
    seeds = sorted(set(a) & set(b))
    d = np.array([b[s] - a[s] for s in seeds])
    if len(d) == 0 or not d.mean():
        return "?"
    if len(d) < 2:
        if not math.isfinite(seed_sd):
            return "more than 1 seed"
        sd, how = math.sqrt(2.0) * seed_sd, f" at {where} seed sd"
    else:
        sd, how = float(np.std(d, ddof=1)), ""
    need = math.ceil((2.0 * sd / abs(float(d.mean()))) ** 2 - 1e-9)
    if need > MAX_SEEDS:  # a difference this small is no difference at this budget
        return f"more than {MAX_SEEDS} seeds{how}: no difference to resolve"
    return f"about {max(need, len(d) + 1)} seeds{how}"


def seed_sd(runs: pd.DataFrame, measure: tuple[str, ...], tables: list[str]) -> float:
    """The seed sd of ``measure`` of the first row of ``tables`` with two or more seeds
    (the quick reproduction repeats one row of Table 4.3), NaN if none."""
    for t in tables:
        spec = _tables.SPECS[t]
        if _measure(spec) != measure:
            continue
        ours, _ = _tables.aggregate(runs, spec, 1, identity=False)
        for r in ours:
            v = list(_per_seed(r, measure).values())
            if len(v) >= 2:
                return float(np.std(v, ddof=1))
    return math.nan


def table_verdict(
    runs: pd.DataFrame, table: str, n_seeds: int, noise: float = math.nan,
    where: str = "the repeated row's",
) -> Verdict | None:  # fmt: skip
    """The verdict of one accuracy table (None for a table without rows to compare);
    ``noise``: a seed sd of the table's measure for the seeds-needed estimate at 1 seed,
    ``where`` says whose."""
    spec = _tables.SPECS[table]
    thesis = TV.TABLES[table]
    measure = _measure(spec)
    label = MEASURE_LABEL[measure]
    rows = [r for r, _ in spec.rows if r in thesis]
    if len(rows) < 2:
        return None
    names = dict(spec.rows)
    th = {r: _thesis_value(thesis[r], measure) for r in rows}
    best = min(rows, key=th.get)
    others = [r for r in rows if r != best]
    nxt = min(th[o] for o in others)
    claim = f"{names[best]} best on {label} ({th[best]:.2f} mm; next {nxt:.2f})"
    ours, _ = _tables.aggregate(runs, spec, 1, identity=False)
    by_row = {r.row: r for r in ours}
    vals = {r: _per_seed(by_row[r], measure) for r in rows}
    means = {r: float(np.mean(list(v.values()))) for r, v in vals.items() if v}
    if best not in means:
        return Verdict(table, claim, "no runs of the thesis's best row", "no runs", "", 0)
    ours_text = ", ".join(f"{names[r]} {means[r]:.2f}" for r in rows if r in means)
    comps = []
    for o in others:
        if o in means:
            comps.append((o, *paired(vals[best], vals[o])))
    if not comps:
        return Verdict(table, claim, ours_text, "no runs of the other rows", "", 0)
    reversed_ = [c for c in comps if c[3] < 0]  # hi < 0: the other row is lower
    if reversed_:
        o, m, lo, hi, n = min(reversed_, key=lambda c: c[1])
        verdict, deciding = f"reversed ({names[o]} better)", (o, m, lo, hi, n)
    elif all(c[2] > 0 for c in comps):
        verdict, deciding = "holds", min(comps, key=lambda c: c[2])
    else:
        o, m, lo, hi, n = min(comps, key=lambda c: abs(c[1]))
        need = _seeds_needed(vals[best], vals[o], noise, where)
        verdict = f"not resolved at {n} seed(s) (vs {names[o]}: {need})"
        deciding = (o, m, lo, hi, n)
    o, m, lo, hi, n = deciding
    interval = f"{names[o]} - {names[best]}: {m:+.2f} mm"
    if not math.isnan(lo):
        interval += f" [{lo:+.2f}, {hi:+.2f}]"
    return Verdict(table, claim, ours_text, verdict, interval, n)


def noise_of(runs: pd.DataFrame, tables: list[str]) -> dict:
    """The seed sd :func:`table_verdict` falls back on at one seed: of the pair measure, the
    video measure and (key ``"thesis"``) the video measure in the thesis's regime; NaN where
    no row of ``runs`` has two seeds."""
    video = [t for t in tables if _tables.is_video_table(_tables.SPECS[t])]
    noise = {m: seed_sd(runs, m, tables) for m in (PAIR_MEASURE, VIDEO_MEASURE)}
    noise["thesis"] = (
        seed_sd(_tables.thesis_regime_runs(runs), VIDEO_MEASURE, video)
        if _tables.has_thesis_regime(runs) else math.nan
    )  # fmt: skip
    return noise


def _span(tables: list[str]) -> str:
    """The tables a verdict section covers, for its heading: "4.3-4.11" (``tables`` in
    order, each pair table's video table with it)."""
    return f"{tables[0]}-{tables[-1]}" if tables else "none"


def verdict_section(
    rep, runs: pd.DataFrame, tables: list[str], seeds: dict[str, int], label: str = "",
    borrowed: tuple[dict, str] | None = None,
) -> list:  # fmt: skip
    """The report's opening table of verdicts (``seeds``: each table's required seeds, for
    the caption; ``label``: the runs' source, in the heading). ``borrowed``: another
    store's :func:`noise_of` and its name (the shipped reproduction's, at 3 seeds a row),
    used where no row of ``runs`` has two seeds (the quick reproduction's one seed a row)."""
    own = noise_of(runs, tables)
    where = {k: "the repeated row's" for k in own}
    if borrowed is not None:
        for k, v in borrowed[0].items():
            if not math.isfinite(own[k]) and math.isfinite(v):
                own[k], where[k] = v, f"{borrowed[1]}'s"
    found = []
    for t in tables:
        m = _measure(_tables.SPECS[t])
        if v := table_verdict(runs, t, seeds.get(t, 1), own[m], where[m]):
            found.append(v)
            if _tables.is_video_table(_tables.SPECS[t]):
                v.table += " (ours)"
    if _tables.has_thesis_regime(runs):
        # The video tables again, on the tracker the thesis ran (where its drift was seen).
        view = _tables.thesis_regime_runs(runs)
        video = [t for t in tables if _tables.is_video_table(_tables.SPECS[t])]
        for t in video:
            if v := table_verdict(view, t, seeds.get(t, 1), own["thesis"], where["thesis"]):
                v.table += " (thesis's regime)"
                found.append(v)
    rep.heading(f"Does each finding of the thesis hold? (Tables {_span(tables)})"
                + (f": {label}" if label else ""))  # fmt: skip
    rep.para(
        "The thesis's finding per table is its lowest-ADD row on the table's headline measure "
        "(D-10F for the pair tables, the mean over the three videos for the video tables), "
        "against every other row. Ours: the seed-paired differences over the seeds both rows "
        "finished, in the table's regime, with a 95 % t interval; holds = every other row "
        "worse, reversed = some row better, otherwise not resolved at that many seeds (with "
        "about how many would resolve it). The video tables are judged twice on the same "
        "runs: with our default tracker (ours) and with the thesis's (chained propagation, "
        "one network pass, no fallback: the thesis's regime), where runs logged it."
    )
    header = ["Table", "thesis finding", "ours (mean mm)", "verdict", "deciding difference"]
    body = [[f"{v.table}", v.claim, v.ours, v.verdict, v.interval] for v in found]
    if body:
        rep.table(header, body)
    else:
        rep.para("No accuracy table has rows to compare.")
    return found
