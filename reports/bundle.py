"""A reproduction's runs as a dated bundle that ships with the project, and reading one back.

    python reports/bundle.py --tracking-uri sqlite:///outputs/full/mlflow.db \\
        --out reports/bundles/<date>_<steps>steps [--note "..."] [--steps N] [--add BUNDLE ...]

writes ``runs.csv`` (every FINISHED table run: its tags, the params the report reads and
every metric, one line per run) and ``meta.json`` (when, the commits, the dataset's
folder and fingerprint, the budgets, seeds per row, the CPU with its ``lscpu`` flags,
torch's and Python's versions, the command). ``reports/make_tables.py`` renders the newest
bundle under ``reports/bundles/`` beside the user's own runs (``--bundle``), labelled, and
says where its dataset differs from the user's. A reproduction made in parts (on several
machines: ``reproduce.py --full --parts``) is joined with ``--add``: the earlier parts'
runs beside the store's, each part's date and CPU in ``meta.json``. A bundle is data:
nothing in it is typed in.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import sys
import time
from pathlib import Path

import pandas as pd

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import _tables  # noqa: E402

#: Where the shipped bundles live; the newest (by folder name, dated first) is the default.
BUNDLES = HERE / "bundles"
RUNS, META = "runs.csv", "meta.json"
#: Params the report reads (the rest are in each run's config, not needed to render).
PARAMS = ("params.evaluation.max_frames", "params.trainer.max_steps", "params.input_size",
          "params.data.enlarge", "params.model.reverse")  # fmt: skip
#: Tags that would name the machine's folders: kept as the folder name only.
PATH_TAGS = ("tags.dataset_root", "tags.output_dir")


def _cpu() -> dict[str, str]:
    """The CPU's model name, core count and SIMD flags (what decides its speed)."""
    from swifttrack.inference.cpu import cpu_info

    info = cpu_info()
    keep = sorted(f for f in info.flags if re.match(r"(avx|amx|fma|f16c|sse4)", f))
    return {"model": info.model, "cores": str(os.cpu_count() or ""), "flags": " ".join(keep)}


def at_steps(runs: pd.DataFrame, steps: int | None) -> pd.DataFrame:
    """The runs at ``steps`` optimizer steps (``tags.budget_steps``; a run without the tag is
    at no budget); all when None."""
    if steps is None:
        return runs
    if "tags.budget_steps" not in runs:
        return runs.iloc[0:0]
    return runs[runs["tags.budget_steps"].astype(str) == str(steps)]


def table_runs(
    tracking_uri: str, experiment: str = "swifttrack", steps: int | None = None
) -> pd.DataFrame:  # fmt: skip
    """The FINISHED table runs of a store with the columns a bundle keeps (only those at
    ``steps`` optimizer steps, ``tags.budget_steps``, if given), less those the safety cap
    stopped before their budget (:func:`_tables.time_capped`; counted on stderr)."""
    runs = _tables.load_runs(tracking_uri, experiment)
    runs = runs[runs["status"] == "FINISHED"]
    capped = _tables.time_capped(runs)
    if capped.any():
        print(f"bundle: {int(capped.sum())} run(s) stopped by the time cap left out "
              "(tags.budget_exhausted=time)", file=sys.stderr)  # fmt: skip
    runs = at_steps(runs[~capped], steps).copy()
    keep = ["run_id", "status", "start_time", "end_time"]
    keep += sorted(c for c in runs.columns if c.startswith(("tags.", "metrics.")))
    keep += [c for c in PARAMS if c in runs]
    runs = runs[[c for c in keep if c in runs]]
    for col in PATH_TAGS:
        if col in runs:
            runs[col] = runs[col].map(lambda p: Path(p).name if isinstance(p, str) and p else p)
    for col in ("tags.mlflow.source.name", "tags.mlflow.user"):
        runs = runs.drop(columns=col, errors="ignore")
    return runs.sort_values(["tags.table", "tags.row", "tags.seed", "start_time"])


def meta_of(runs: pd.DataFrame, note: str = "") -> dict:
    """What a bundle says about itself, read from its runs and this machine."""
    import torch

    def distinct(col: str) -> list[str]:
        return sorted({str(v) for v in runs[col].dropna()}) if col in runs else []

    per_row = runs.groupby(["tags.table", "tags.row"])["tags.seed"].nunique()
    return {
        "created": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "runs": len(runs),
        "tables": distinct("tags.table"),
        "seeds_per_row": {f"{t} {r}": int(n) for (t, r), n in per_row.items()},
        "budget_steps": distinct("tags.budget_steps"),
        "video_frames": distinct("params.evaluation.max_frames"),
        "enlarge": distinct("params.data.enlarge"),
        "reverse": distinct("params.model.reverse"),
        "dataset": distinct("tags.dataset_root"),
        "dataset_fingerprint": distinct("tags.dataset_fingerprint"),
        "git_commit": distinct("tags.git_commit"),
        "propagation": distinct("tags.propagation"),
        "cpu": _cpu(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "command": " ".join(sys.argv),
        "note": note,
    }


def joined(runs: pd.DataFrame, parts: list[pd.DataFrame], steps: int | None) -> pd.DataFrame:
    """``runs`` and the runs of earlier bundles ``parts`` (only those at ``steps``, if given),
    one line per run id, sorted as :func:`table_runs` sorts."""
    if not parts:
        return runs
    frames = [runs.assign(start_time=runs["start_time"].astype(str))] if len(runs) else []
    for part in parts:
        done = part[(part["status"] == "FINISHED") & ~_tables.time_capped(part)]
        frames.append(at_steps(done, steps))
    both = pd.concat(frames, ignore_index=True).drop_duplicates("run_id", keep="first")
    return both.sort_values(["tags.table", "tags.row", "tags.seed", "start_time"])


def write(runs: pd.DataFrame, out: Path, note: str = "", extra: dict | None = None) -> Path:
    """Write ``runs`` and their meta (with ``extra`` entries) into the folder ``out``
    (created); returns it."""
    if runs.empty:
        raise ValueError("no FINISHED table run to bundle (is the tracking URI the right one?)")
    out.mkdir(parents=True, exist_ok=True)
    runs.to_csv(out / RUNS, index=False, float_format="%.6g")
    (out / META).write_text(json.dumps({**meta_of(runs, note), **(extra or {})}, indent=1) + "\n")
    return out


def load(path: Path) -> tuple[pd.DataFrame, dict]:
    """A bundle's runs (as :func:`_tables.load_runs` gives them: tags and params as text,
    metrics as floats) and its meta.

    Raises:
        FileNotFoundError: ``path`` lacks ``runs.csv`` or ``meta.json`` (named).
        ValueError: ``runs.csv`` lacks a column the report needs (named).
    """
    path = Path(path)
    for name in (RUNS, META):
        if not (path / name).is_file():
            raise FileNotFoundError(f"bundle {path}: {name} is missing")
    runs = pd.read_csv(path / RUNS, dtype=str, keep_default_na=False)
    missing = [c for c in ("run_id", "status", "start_time", "tags.table", "tags.row",
                           "tags.seed") if c not in runs]  # fmt: skip
    if missing:
        raise ValueError(f"bundle {path / RUNS}: missing column(s) {missing}")
    for col in [c for c in runs.columns if c.startswith("metrics.")]:
        try:
            runs[col] = runs[col].replace("", "nan").astype(float)
        except ValueError as err:
            raise ValueError(f"bundle {path / RUNS}: column {col} is not numbers ({err})") from err
    return runs, json.loads((path / META).read_text())


def newest(folder: Path = BUNDLES) -> Path | None:
    """The newest bundle under ``folder`` (folder names start with their date), or None."""
    found = sorted(p for p in Path(folder).glob("*") if (p / RUNS).is_file())
    return found[-1] if found else None


def describe(meta: dict) -> str:
    """One sentence on a bundle: date, runs, budget, videos, seeds, commit, CPU."""
    seeds = sorted(set(meta.get("seeds_per_row", {}).values()))
    frames = "/".join(meta.get("video_frames") or []) or "?"
    frames = "whole videos" if frames in ("None", "") else f"{frames} frames of each video"
    return (
        f"made {meta.get('created', '?')}: {meta.get('runs', '?')} runs, "
        f"{'/'.join(meta.get('budget_steps') or ['?'])} optimizer steps a run, "
        f"{'/'.join(map(str, seeds)) or '?'} seed(s) per row, {frames}, on "
        f"{', '.join(meta.get('dataset') or ['?'])}; commit "
        f"{', '.join(c[:8] for c in meta.get('git_commit') or ['?'])}; CPU "
        f"{meta.get('cpu', {}).get('model', '?')} ({meta.get('cpu', {}).get('flags', '')}), "
        f"torch {meta.get('torch', '?')}"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tracking-uri", required=True, help="the reproduction's MLflow store")
    p.add_argument("--experiment", default="swifttrack")
    p.add_argument("--out", type=Path, required=True, help="the bundle's folder")
    p.add_argument("--note", default="", help="a sentence kept in meta.json")
    p.add_argument("--steps", type=int, default=None, help="only the runs at this budget")
    p.add_argument(
        "--add",
        nargs="+",
        type=Path,
        default=[],
        metavar="BUNDLE",
        help="earlier bundles (parts made elsewhere: reproduce.py --full --parts) whose runs"
        " join the store's (the same --steps kept)",
    )
    args = p.parse_args(argv)
    runs = table_runs(args.tracking_uri, args.experiment, args.steps)
    parts = [load(d) for d in args.add]
    runs = joined(runs, [r for r, _ in parts], args.steps)
    meta = {"parts": [{"folder": d.name, "created": m.get("created"), "cpu": m.get("cpu")}
                      for d, (_, m) in zip(args.add, parts)]} if parts else {}  # fmt: skip
    out = write(runs, args.out, args.note, meta)
    print(f"wrote {out / RUNS} and {out / META}: {describe(load(out)[1])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
