"""The error curve between estimator updates: exact bucket means on synthetic error rows,
the figure file, and the source / period check."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from swifttrack.tracking.curve import (
    AT_FRAMES,
    at_frames,
    curve_series,
    error_vs_frames,
    frames_since_update,
    plot_error_curves,
    write_error_curve,
)

PERIOD = 4


def _rows(tracker: str, frames: int, iou, add, lost=lambda f: 0) -> list[dict]:
    """Error rows of one object over ``frames`` frames, estimator every PERIOD frames."""
    return [
        {"tracker": tracker, "frame": f, "im_id": f, "obj_id": 1,
         "source": "estimator" if f % PERIOD == 0 else "tracker",
         "lost": lost(f), "iou": float(iou(f)), "add": float(add(f)), "adds": float(add(f)) / 2}
        for f in range(frames)
    ]  # fmt: skip


def test_frames_since_update_counts_from_the_last_update():
    assert [frames_since_update(f, 4) for f in range(9)] == [0, 1, 2, 3, 0, 1, 2, 3, 0]
    assert frames_since_update(7, 5, start=2) == 0
    with pytest.raises(ValueError, match="period must be >= 1"):
        frames_since_update(3, 0)
    with pytest.raises(ValueError, match="precedes the first update"):
        frames_since_update(1, 4, start=2)


def test_bucket_means_are_exact_and_frame_0_is_the_estimate():
    # Two videos pooled. SwiftTrack: 100 - 2k % IoU, k mm ADD (plus the video's offset at
    # propagated frames); hold: 100 - 10k %, 3k mm. Video b is 6 frames: k = 0, 1 twice.
    est_add = {"a": 0.5, "b": 1.5}  # the estimator's own error on the update frames
    rows = []
    for v, frames, off in (("a", 12, 0.0), ("b", 6, 4.0)):
        e = est_add[v]
        rows += _rows("swifttrack", frames, lambda f: 100 - 2 * (f % PERIOD),
                      lambda f, e=e, off=off: e if f % PERIOD == 0 else f % PERIOD + off,
                      lost=lambda f: int(f % PERIOD == 3))  # fmt: skip
        rows += _rows("estimator", frames, lambda f: 100 - 10 * (f % PERIOD),
                      lambda f, e=e: e if f % PERIOD == 0 else 3 * (f % PERIOD))  # fmt: skip
    curve = error_vs_frames(rows, PERIOD)
    assert list(curve.columns) == ["tracker", "frames_since_update", "n", "iou", "add", "adds",
                                   "lost"]  # fmt: skip
    sw = curve[curve.tracker == "swifttrack"].set_index("frames_since_update")
    hold = curve[curve.tracker == "estimator"].set_index("frames_since_update")
    # Video a updates at 0, 4, 8 (k=0: 3 rows), b at 0, 4 (2 rows); b has k=1 at 1 and 5.
    assert sw.n.tolist() == [5, 5, 4, 4] and hold.n.tolist() == [5, 5, 4, 4]
    # Frame 0 is the estimator's error for both: (3 x 0.5 + 2 x 1.5) / 5.
    assert sw.at[0, "add"] == hold.at[0, "add"] == pytest.approx(4.5 / 5)
    assert sw.at[0, "iou"] == hold.at[0, "iou"] == 100.0
    # k=1: a gives 3 x 1 mm, b 2 x (1 + 4) mm; k=2: 3 x 2 + 1 x 6; k=3: 3 x 3 + 1 x 7.
    assert sw["add"].tolist() == pytest.approx([0.9, 13 / 5, 12 / 4, 16 / 4])
    assert sw.iou.tolist() == pytest.approx([100.0, 98.0, 96.0, 94.0])
    assert sw.lost.tolist() == pytest.approx([0.0, 0.0, 0.0, 1.0])
    assert sw.adds.tolist() == pytest.approx((sw["add"] / 2).tolist())
    assert hold["add"].tolist() == pytest.approx([0.9, 3.0, 6.0, 9.0])
    assert hold.iou.tolist() == pytest.approx([100.0, 90.0, 80.0, 70.0])


def test_empty_buckets_are_nan_and_a_wrong_period_fails():
    rows = _rows("swifttrack", 2, lambda f: 50.0, lambda f: 2.0)  # shorter than the period
    curve = error_vs_frames(rows, PERIOD)
    assert curve.n.tolist() == [1, 1, 0, 0]
    assert math.isnan(curve["add"].iloc[2]) and math.isnan(curve.iou.iloc[3])
    with pytest.raises(ValueError, match="frame 3 has source='tracker'.*period=3"):
        error_vs_frames(_rows("swifttrack", 8, lambda f: 1.0, lambda f: 1.0), 3)


def test_points_and_figure(tmp_path):
    rows = _rows("swifttrack", 60, lambda f: 90.0 - f % 30, lambda f: f % 30) + _rows(
        "estimator", 60, lambda f: 80.0, lambda f: 2.0 * (f % 30)
    )
    for r in rows:
        r["source"] = "estimator" if r["frame"] % 30 == 0 else "tracker"
    curve, csv_path, png_path = write_error_curve(rows, 30, tmp_path / "propagation", "t")
    pts = at_frames(curve, {"swifttrack": "", "estimator": "estimator_"})
    assert pts == {
        **{f"video/add_at_{k}": float(k) for k in AT_FRAMES},
        **{f"video/iou_at_{k}": 90.0 - k for k in AT_FRAMES},
        **{f"video/estimator_add_at_{k}": 2.0 * k for k in AT_FRAMES},
        **{f"video/estimator_iou_at_{k}": 80.0 for k in AT_FRAMES},
    }
    back = pd.read_csv(csv_path)
    assert back.shape == (60, 7)
    assert np.allclose(back["add"], curve["add"])
    assert png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [label for label, _ in curve_series(curve)] == ["SwiftTrack", "hold (estimator only)"]
    # A series of empty buckets only draws nothing and still writes the figure.
    empty = curve.assign(n=0)
    assert plot_error_curves(curve_series(empty), tmp_path / "e.png", "none").is_file()
