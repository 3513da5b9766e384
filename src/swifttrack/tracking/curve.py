"""Per-frame error against the frames since the last estimator update (issue 14).

Between two updates SwiftTrack propagates its own output, so its error grows with the
frames since the estimator; holding the estimate (the estimator-only baseline) grows too,
as the object moves away from the held pose. The curve says at which distance from the
update SwiftTrack is better than holding, which the video means of
:mod:`swifttrack.tracking.video_evaluation` average away.

:func:`error_vs_frames` buckets the per-frame error rows of
:func:`~swifttrack.tracking.errors.track_errors` by ``frames since the update`` (0 = the
update frame itself, where every tracker holds the estimate, up to ``period - 1``);
:func:`plot_error_curves` draws IoU (%) and ADD (mm) against it, one line per series.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

log = logging.getLogger(__name__)

#: Columns of :func:`error_vs_frames`'s table (and of ``error_vs_frames.csv``).
CURVE_COLUMNS = ("tracker", "frames_since_update", "n", "iou", "add", "adds", "lost")
CURVE_METRICS = ("iou", "add", "adds", "lost")
#: Tracker names of the video protocol and the labels the figures give them.
CURVE_LABELS = {
    "swifttrack": "SwiftTrack",
    "thesis": "SwiftTrack, the thesis's regime (chained, one pass)",
    "estimator": "hold (estimator only)",
    "identity": "identity (no motion)",
}
#: Frames since the update logged as ``video/<prefix>{iou,add}_at_<k>`` (those < period).
AT_FRAMES = (1, 10, 29)


def frames_since_update(frame: int, period: int, start: int = 0) -> int:
    """Frames since the last estimator update of ``frame`` when the estimator runs on
    ``start, start + period, ...`` (:func:`~swifttrack.tracking.tracker.update_frames`).

    Raises:
        ValueError: ``period < 1`` or ``frame < start``.
    """
    if period < 1:
        raise ValueError(f"period must be >= 1 frame, but got {period=}.")
    if frame < start:
        raise ValueError(f"frame {frame} precedes the first update frame {start=}.")
    return (int(frame) - int(start)) % int(period)


def error_vs_frames(rows: Sequence[Mapping], period: int, start: int = 0) -> pd.DataFrame:
    """Mean errors per tracker and frames since the last estimator update.

    Args:
        rows: per-frame, per-object error rows of one or several videos
            (:func:`~swifttrack.tracking.errors.track_errors`, or read back from
            ``video<k>_errors.csv``): ``tracker``, ``frame`` (index into the video),
            ``source`` (``estimator`` / ``tracker``), ``iou`` (%), ``add``, ``adds`` (mm)
            and ``lost`` (0 / 1). Every row counts once: videos are pooled.
        period: estimator period, frames.
        start: the first update frame (0 in the video protocol).

    Returns:
        one row per tracker (in order of first appearance) and ``frames_since_update``
        ``0 .. period - 1``: ``n`` (rows averaged), mean ``iou`` (%), ``add``, ``adds`` (mm)
        and ``lost`` (fraction); NaN where ``n`` is 0 (a video shorter than the period).

    Raises:
        ValueError: a row whose ``source`` disagrees with its frame (an ``estimator`` row
            away from an update frame or a propagated row on one): the period is not the
            one the rows were tracked with.
    """
    trackers = list(dict.fromkeys(str(r["tracker"]) for r in rows))
    sums = {t: np.zeros((period, len(CURVE_METRICS))) for t in trackers}
    counts = {t: np.zeros(period, dtype=int) for t in trackers}
    for r in rows:
        k = frames_since_update(int(r["frame"]), period, start)
        if (k == 0) != (str(r["source"]) == "estimator"):
            raise ValueError(
                f"error row of tracker {r['tracker']!r} at frame {r['frame']} has "
                f"source={r['source']!r}, but with {period=} and {start=} it is {k} frame(s) "
                "after an update: the rows were not tracked with this period."
            )
        sums[str(r["tracker"])][k] += [float(r[m]) for m in CURVE_METRICS]
        counts[str(r["tracker"])][k] += 1
    out = []
    for t in trackers:
        n = counts[t]
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = sums[t] / n[:, None]  # (period, 4); NaN where n == 0
        for k in range(period):
            out.append({"tracker": t, "frames_since_update": k, "n": int(n[k]),
                        **dict(zip(CURVE_METRICS, mean[k].tolist(), strict=True))})  # fmt: skip
    return pd.DataFrame(out, columns=list(CURVE_COLUMNS))


def at_frames(curve: pd.DataFrame, prefixes: Mapping[str, str]) -> dict[str, float]:
    """``video/<prefix>{iou,add}_at_<k>`` for ``k`` in :data:`AT_FRAMES` that the curve has
    rows for (``n > 0``); ``prefixes`` maps tracker name to metric prefix (``""`` for
    SwiftTrack, ``"estimator_"`` for hold)."""
    res = {}
    for name, prefix in prefixes.items():
        sel = curve[(curve.tracker == name) & (curve.n > 0)].set_index("frames_since_update")
        for k in AT_FRAMES:
            if k in sel.index:
                for m in ("iou", "add"):
                    res[f"video/{prefix}{m}_at_{k}"] = float(sel.at[k, m])
    return res


def curve_series(
    curve: pd.DataFrame, trackers: Sequence[str] = ("swifttrack", "thesis", "estimator")
):
    """``[(label, rows of one tracker)]`` of a curve table, for :func:`plot_error_curves`
    (trackers the table lacks are left out)."""
    return [
        (CURVE_LABELS.get(t, t), curve[curve.tracker == t])
        for t in trackers
        if (curve.tracker == t).any()
    ]


def plot_error_curves(series: Sequence[tuple[str, pd.DataFrame]], path: Path, title: str) -> Path:
    """Two panels, IoU (%) and ADD (mm) against frames since the estimator update.

    Args:
        series: ``(label, table)`` per line, each table with ``frames_since_update``,
            ``n``, ``iou`` and ``add`` columns (rows of :func:`error_vs_frames`; buckets with
            ``n == 0`` are not drawn).
        path: the PNG to write (its folder is created).
        title: the figure's title.

    The series labelled as hold (``CURVE_LABELS["estimator"]``) is drawn dashed, black.

    Returns:
        ``path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), dpi=110)
    for label, df in series:
        df = df[df.n > 0].sort_values("frames_since_update")
        hold = label == CURVE_LABELS["estimator"]
        style = {"color": "black", "ls": "--"} if hold else {}
        for ax, m in zip(axes, ("iou", "add"), strict=True):
            ax.plot(df.frames_since_update, df[m], marker="o", ms=2.5, lw=1.4, label=label, **style)
    axes[0].set_ylabel("IoU (%)")
    axes[1].set_ylabel("ADD (mm, 8 box corners)")
    for ax in axes:
        ax.set_xlabel("frames since the estimator update")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:  # under the panels, clear of the lines however many rows a report draws
        fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0),
                   ncol=min(len(labels), 2), fontsize=8, frameon=False)  # fmt: skip
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def write_error_curve(
    rows: Sequence[Mapping], period: int, folder: Path, title: str
) -> tuple[pd.DataFrame, Path, Path]:
    """:func:`error_vs_frames` of ``rows`` as ``folder/error_vs_frames.csv`` and its figure
    (SwiftTrack, in both regimes where both ran, against hold) as
    ``folder/error_vs_frames.png``.

    Returns:
        ``(table, csv path, png path)``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    curve = error_vs_frames(rows, period)
    csv_path = folder / "error_vs_frames.csv"
    curve.to_csv(csv_path, index=False, float_format="%.6f")
    png_path = plot_error_curves(curve_series(curve), folder / "error_vs_frames.png", title)
    return curve, csv_path, png_path
