"""The thesis's published numbers (chapter 4, Tables 4.1-4.13), transcribed from
/work/shared/thesis.txt. One seed per row in the thesis; YCB-Video, FlowNetS-based
SwiftTrack at full width, 64x64 input.

Keys match what our runs log to MLflow, so a cell is compared with the same name:
``<set>/<metric>`` (set in ssf, dsf, s10f, d10f) and ``video<k>/<metric>`` (k = 1, 2, 3),
metric ``iou`` in % and ``add`` in mm. Row ids are the overlay names in ``sweeps/rows/``.

Transcription notes (what the thesis itself shows):

- Table 4.5 "No" repeats Table 4.3's Essential theta = 0.5 row, Table 4.5 "Yes" repeats
  Table 4.7's "No Balance" row, Table 4.10's FlowNet Simple row repeats Table 4.7's RLW
  row (same for the video tables 4.6 / 4.8 / 4.11): the studies build on each other.
- Table 4.11's VGG16 Video 3 (87.41 %, 41.14 mm) equals Table 4.6 "Yes" Video 3 exactly,
  probably a copy slip in the thesis; transcribed as printed.
- Table 4.9's FlowNet Simple 39.5 M counts the whole FlowNetS (with its flow decoder, 38.7 M)
  plus the ~0.8 M head; the tracker uses only the 10 encoder convs (see make_tables).
"""

from __future__ import annotations

from swifttrack.data.ycbv import YCBV_CROP_STATS

SETS = ("ssf", "dsf", "s10f", "d10f")
VIDEOS = ("video1", "video2", "video3")


def _sets(*values: float) -> dict[str, float]:
    """IoU, ADD pairs for SSF, DSF, S-10F, D-10F in that order."""
    assert len(values) == 8, values
    out = {}
    for i, s in enumerate(SETS):
        out[f"{s}/iou"], out[f"{s}/add"] = values[2 * i], values[2 * i + 1]
    return out


def _videos(*values: float) -> dict[str, float]:
    """IoU, ADD pairs for videos 1, 2, 3 in that order."""
    assert len(values) == 6, values
    out = {}
    for i, v in enumerate(VIDEOS):
        out[f"{v}/iou"], out[f"{v}/add"] = values[2 * i], values[2 * i + 1]
    return out


#: Table 4.1: % of objects found / partially found / missed, box enlarged by 10 %, at
#: frame gaps 1, 10, 20. Keys: (gap, enlarge_pct) -> {found, partial, missed}.
#: Table 4.2: the same at gap 10 for enlargements 10, 30, 50 %.
CROP_STATS = YCBV_CROP_STATS  # one home: the handheld motion's fit reads them there

#: Figs. 4.2-4.4 (centre shifts, px): the thesis states the shape only.
SHIFT_NOTES = {
    1: "over half of the pairs shift by less than 2 px",
    10: "the most common shift is 6 px",
    20: "larger shifts more frequent, fewer pairs under 2 px",
}

#: Tables 4.3 (validation sets) and 4.4 (videos): loss and weights.
TABLE_4_3 = {
    "mul_1_1_1_1": _sets(95.54, 22.52, 92.89, 24.57, 86.73, 39.63, 85.52, 41.09),
    "mul_1_4.75_1495_1200": _sets(94.27, 4.10, 92.06, 11.27, 86.22, 8.83, 84.86, 14.02),
    "mul_1_1.6_900_460": _sets(94.68, 4.12, 92.45, 10.33, 86.30, 9.31, 85.14, 13.70),
    "ess_0.5": _sets(94.91, 3.72, 92.67, 10.08, 86.50, 8.77, 84.46, 13.26),
    "ess_0.17": _sets(94.62, 3.62, 92.44, 10.05, 85.92, 8.63, 84.88, 13.20),
    "ess_0.3": _sets(94.78, 3.76, 92.54, 10.13, 86.31, 8.76, 85.12, 13.23),
}
TABLE_4_4 = {
    "mul_1_1_1_1": _videos(78.50, 333.63, 85.80, 265.12, 82.69, 250.85),
    "mul_1_4.75_1495_1200": _videos(77.56, 30.27, 81.72, 27.04, 77.42, 42.63),
    "mul_1_1.6_900_460": _videos(78.90, 35.97, 84.45, 31.94, 81.84, 41.13),
    "ess_0.5": _videos(82.39, 29.97, 78.19, 26.75, 73.22, 49.24),
    "ess_0.17": _videos(78.90, 25.70, 85.38, 23.24, 73.85, 41.56),
    "ess_0.3": _videos(80.82, 31.59, 82.78, 24.61, 80.56, 39.64),
}

#: Tables 4.5 / 4.6: data augmentation no / yes.
TABLE_4_5 = {
    "aug_no": _sets(94.91, 3.72, 92.67, 10.08, 86.50, 8.77, 84.46, 13.26),
    "aug_yes": _sets(94.05, 3.84, 92.41, 10.12, 86.11, 9.30, 85.25, 13.70),
}
TABLE_4_6 = {
    "aug_no": _videos(82.39, 29.97, 78.19, 26.75, 73.22, 49.24),
    "aug_yes": _videos(87.50, 26.21, 87.12, 25.79, 87.41, 41.14),
}

#: Tables 4.7 / 4.8: multi-task balancers.
TABLE_4_7 = {
    "bal_fixed": _sets(94.05, 3.84, 92.41, 10.12, 86.11, 9.30, 85.25, 13.70),
    "bal_rlw": _sets(94.76, 3.55, 92.73, 9.98, 86.48, 9.12, 85.48, 13.49),
    "bal_uncertainty": _sets(94.87, 3.64, 92.76, 10.05, 86.77, 9.48, 85.67, 13.88),
    "bal_cagrad": _sets(94.53, 5.19, 92.70, 10.78, 86.04, 11.66, 85.17, 15.33),
}
TABLE_4_8 = {
    "bal_fixed": _videos(87.50, 26.21, 87.12, 25.79, 87.41, 41.14),
    "bal_rlw": _videos(86.00, 22.16, 86.78, 23.18, 88.00, 47.12),
    "bal_uncertainty": _videos(80.07, 34.17, 87.09, 49.15, 85.85, 46.99),
    "bal_cagrad": _videos(89.20, 34.54, 88.46, 43.93, 86.11, 52.93),
}

#: Table 4.9: parameters (millions) and parameter size (MB) per backbone.
TABLE_4_9 = {
    "bb_vgg16": {"params_M": 42.0, "size_MB": 168.007},
    "bb_flownets": {"params_M": 39.5, "size_MB": 157.872},
    "bb_lightflow": {"params_M": 3.3, "size_MB": 13.344},
}

#: Tables 4.10 / 4.11: backbones.
TABLE_4_10 = {
    "bb_vgg16": _sets(94.07, 3.30, 92.04, 10.51, 85.32, 9.34, 84.47, 13.86),
    "bb_flownets": _sets(94.76, 3.55, 92.73, 9.98, 86.48, 9.12, 85.48, 13.49),
    "bb_lightflow": _sets(95.17, 3.14, 92.80, 10.00, 86.19, 9.35, 85.07, 13.96),
}
TABLE_4_11 = {
    "bb_vgg16": _videos(87.28, 20.93, 87.23, 24.10, 87.41, 41.14),
    "bb_flownets": _videos(86.00, 22.16, 86.78, 23.18, 88.00, 47.12),
    "bb_lightflow": _videos(81.45, 17.58, 85.44, 23.88, 86.25, 27.80),
}

#: Table 4.12: batch-1 inference time on a GPU (GTX 1080, as Table 4.13 says). ``var_s2``
#: is the row the thesis prints as "Inference Variance (s)": Excel's variance of the
#: per-image times (thesis 3.3: "the average and variance"), so its unit is s², not s;
#: the report compares its square root with our standard deviation.
TABLE_4_12 = {
    "flownets": {"mean_s": 0.00391, "var_s2": 0.00040, "fps": 256},
    "lightflow": {"mean_s": 0.00498, "var_s2": 0.00022, "fps": 201},
    "vgg16": {"mean_s": 0.00519, "var_s2": 0.00039, "fps": 193},
}

#: Table 4.13: GDR-Net vs SwiftTrack (FlowNetS), NVIDIA GeForce GTX 1080.
TABLE_4_13 = {
    "GDR-Net": {"mean_s": 0.01447, "var_s2": 0.00019, "fps": 70},
    "SwiftTrack": {"mean_s": 0.00391, "var_s2": 0.00040, "fps": 256},
}

#: Everything keyed by table id, for the report.
TABLES: dict[str, dict] = {
    "4.3": TABLE_4_3,
    "4.4": TABLE_4_4,
    "4.5": TABLE_4_5,
    "4.6": TABLE_4_6,
    "4.7": TABLE_4_7,
    "4.8": TABLE_4_8,
    "4.9": TABLE_4_9,
    "4.10": TABLE_4_10,
    "4.11": TABLE_4_11,
    "4.12": TABLE_4_12,
    "4.13": TABLE_4_13,
}
