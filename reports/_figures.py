"""Dataset statistics (Tables 4.1, 4.2; Figs. 4.2-4.4) and run figures (Figs. 4.7-4.11,
and the error curve between estimator updates).

Everything is computed from the dataset's ground truth (through the project's BOP reader)
or read from MLflow runs; matplotlib draws with the Agg backend.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pandas as pd

from swifttrack.training.mlflow_store import quiet_downloads

log = logging.getLogger(__name__)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def crop_stats(root: Path, split: str) -> dict:
    """Tables 4.1 / 4.2 from ground truth (:func:`swifttrack.data.synthetic.crop_stats`):
    ``{(gap, enlarge_pct): {"found", "partial", "missed", "pairs"}}`` (percentages) for the
    thesis's cells."""
    from swifttrack.data.synthetic import crop_stats as stats
    from swifttrack.data.ycbv import YCBV_CROP_STATS

    return stats(Path(root), split, list(YCBV_CROP_STATS))


def _shift_bins(sh: np.ndarray) -> np.ndarray:
    """Histogram edges (px) for centre shifts ``sh`` (N,) px: from 0 to their 99th percentile,
    0.25 px wide when that is under 5 px (a 1-frame gap moves a box about 1 px), else 1 px."""
    top = max(2.0, float(np.percentile(sh, 99))) if len(sh) else 2.0
    width = 0.25 if top < 5.0 else 1.0
    return np.arange(0.0, top + width, width)


def shift_histograms(root: Path, split: str, out_dir: Path, gaps=(1, 10, 20)) -> dict:
    """Figs. 4.2-4.4: histograms of box-centre shifts (px) at each gap; PNG per gap.

    Returns:
        ``{gap: {"path", "pairs", "median_px", "mode_px", "below_2px_pct"}}``.
    """
    from swifttrack.data.bop import BopDataset
    from swifttrack.data.synthetic import centre_shifts

    plt = _plt()
    ds = BopDataset.open(Path(root), split, load_points=False)
    res = {}
    for fig_no, gap in zip((2, 3, 4), gaps, strict=False):
        sh = np.concatenate([centre_shifts(s, gap, ds.models) for s in ds.scenes] or [np.zeros(0)])
        path = out_dir / f"fig_4_{fig_no}_shift_gap{gap}.png"
        fig, ax = plt.subplots(figsize=(5, 3.2), dpi=110)
        bins = _shift_bins(sh)
        counts = np.histogram(sh, bins=bins)[0]
        if len(sh):
            # white bar edges only while bars are wide enough to keep them apart: with a
            # heavy tail (hundreds of 1-px bins) they would paint over the bars
            edge = {"edgecolor": "white"} if len(bins) <= 80 else {"linewidth": 0}
            ax.hist(sh, bins=bins, color="tab:blue", **edge)
        ax.set_xlabel("centre shift (px)")
        ax.set_ylabel("pairs")
        ax.set_title(f"Fig. 4.{fig_no}: frames t and t+{gap} ({split}, {len(sh)} pairs)")
        fig.tight_layout()
        fig.savefig(path)
        plt.close(fig)
        res[gap] = {
            "path": path,
            "pairs": int(len(sh)),
            "median_px": float(np.median(sh)) if len(sh) else math.nan,
            "mode_px": float(bins[np.argmax(counts)] + bins[1] / 2) if len(sh) else math.nan,
            "below_2px_pct": 100.0 * float(np.mean(sh < 2)) if len(sh) else math.nan,
        }
    return res


def loss_curves(client, run_id: str, path: Path, title: str) -> list[str]:
    """Figs. 4.7 / 4.8: weighted loss components ``w_i * L_i`` of one run per validation.

    Reads ``train/<component>`` and ``train/weight_<component>`` with
    ``MlflowClient.get_metric_history`` (the weight is the balancer's mean weight over the
    steps since the previous validation, the loss's own weights for ``fixed``). Returns the
    components drawn.
    """
    plt = _plt()
    keys = [m for m in client.get_run(run_id).data.metrics if m.startswith("train/")]
    comps = sorted(k.split("/")[1] for k in keys if "weight_" not in k and k != "train/total")
    fig, ax = plt.subplots(figsize=(6.8, 3.4), dpi=110)
    for c in comps:
        hist = sorted(client.get_metric_history(run_id, f"train/{c}"), key=lambda m: m.step)
        w = {m.step: m.value for m in client.get_metric_history(run_id, f"train/weight_{c}")}
        steps = [m.step for m in hist]
        vals = [m.value * w.get(m.step, 1.0) for m in hist]
        ax.plot(steps, vals, marker="o", ms=3, label=f"w·L_{c}")
    ax.set_yscale("log")
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("w·L (train mean)")
    ax.set_title(title, fontsize=9)
    # Off the data, right of the axes: the curves fill the plot.
    if comps:
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return comps


def download_strip(client, run_id: str, video: int, dst: Path) -> tuple[Path | None, int | None]:
    """Download ``strips/video<video>_strip.png`` (or the first strip the run has).

    Returns:
        ``(local path, video number used)``, ``(None, None)`` when the run has no strips.
    """
    import shutil
    import tempfile

    names = sorted(a.path for a in client.list_artifacts(run_id, "strips"))
    want = f"strips/video{video}_strip.png"
    pick = want if want in names else (names[0] if names else None)
    if pick is None:
        return None, None
    dst.parent.mkdir(parents=True, exist_ok=True)
    with quiet_downloads(), tempfile.TemporaryDirectory() as tmp:
        shutil.copyfile(client.download_artifacts(run_id, pick, tmp), dst)
    used = int(Path(pick).stem.removeprefix("video").removesuffix("_strip"))
    return dst, used


CURVE_ARTIFACT = "propagation/error_vs_frames.csv"


def load_curve(client, run_id: str) -> pd.DataFrame | None:
    """A run's error curve (``propagation/error_vs_frames.csv``, written by the video
    evaluation; :func:`swifttrack.tracking.curve.error_vs_frames`), None if it has none."""
    import tempfile

    names = {a.path for a in client.list_artifacts(run_id, "propagation")}
    if CURVE_ARTIFACT not in names:
        return None
    with quiet_downloads(), tempfile.TemporaryDirectory() as tmp:
        return pd.read_csv(client.download_artifacts(run_id, CURVE_ARTIFACT, tmp))


def propagated_mean(curve: pd.DataFrame, tracker: str, metric: str) -> float:
    """Mean ``metric`` of ``tracker`` over the propagated frames (1 frame or more since the
    update), each bucket weighted by its row count ``n`` (NaN if there are none)."""
    sel = curve[(curve.tracker == tracker) & (curve.frames_since_update > 0) & (curve.n > 0)]
    n = sel.n.sum()
    return float((sel[metric] * sel.n).sum() / n) if n else math.nan


def error_curve_figure(
    curves: list[tuple[str, pd.DataFrame]], path: Path, title: str
) -> pd.DataFrame:
    """One figure of several runs' error curves: SwiftTrack of each ``(label, curve)`` and
    hold (the estimator only) of the first, which depends on the videos only.

    Returns:
        the curves drawn, long: ``row`` (the label; ``hold`` for hold) plus the curve's
        columns (the figure's data, for the report's CSV).
    """
    from swifttrack.tracking.curve import CURVE_LABELS, plot_error_curves

    sw = [(f"SwiftTrack, {label}", c[c.tracker == "swifttrack"]) for label, c in curves]
    hold = curves[0][1][curves[0][1].tracker == "estimator"]
    plot_error_curves([*sw, (CURVE_LABELS["estimator"], hold)], path, title)
    parts = [c[c.tracker == "swifttrack"].assign(row=label) for label, c in curves]
    data = pd.concat([*parts, hold.assign(row="hold")], ignore_index=True)
    return data[["row", *[c for c in data.columns if c != "row"]]]


def same_hold(curves: list[tuple[str, pd.DataFrame]]) -> bool:
    """Whether every curve's hold (estimator-only) rows equal the first's: the runs tracked
    the same videos and frames, so the one hold drawn stands for all."""

    def hold(c: pd.DataFrame) -> pd.DataFrame:
        return c[c.tracker == "estimator"][["frames_since_update", "n", "iou", "add"]]

    first = hold(curves[0][1]).to_numpy(dtype=float)
    return all(
        hold(c).shape == first.shape
        and np.allclose(hold(c).to_numpy(dtype=float), first, atol=1e-4, equal_nan=True)
        for _, c in curves[1:]
    )
