"""Estimator plug-ins, the batched tracker and the video propagation protocol
(thesis 2.1, Figure 2.1; 4.2; 4.4.5).

An estimator (``oracle`` ground truth or a ``bop_csv`` results file, standing in for
GDR-Net) resets boxes and poses every ``period`` frames; SwiftTrack propagates them in
between, all objects of a frame in one forward pass.
"""

from swifttrack.tracking.calibration_crops import calibration_crops, split_calibration
from swifttrack.tracking.crops import crop_pairs, crop_window
from swifttrack.tracking.errors import frame_errors, track_errors
from swifttrack.tracking.estimators import (
    ESTIMATORS,
    BopCsvEstimator,
    Estimate,
    OracleEstimator,
    PoseEstimator,
    create_estimator,
)
from swifttrack.tracking.io import (
    PoseResult,
    ResultsFormatError,
    load_checkpoint,
    read_bop_results,
    resolve_checkpoint,
    write_bop_results,
)
from swifttrack.tracking.tracker import (
    Tracker,
    TrackState,
    VideoTrack,
    box_lost,
    no_motion,
    track_video,
)

__all__ = [
    "ESTIMATORS",
    "BopCsvEstimator",
    "Estimate",
    "OracleEstimator",
    "PoseEstimator",
    "PoseResult",
    "ResultsFormatError",
    "TrackState",
    "Tracker",
    "VideoTrack",
    "box_lost",
    "calibration_crops",
    "create_estimator",
    "crop_pairs",
    "crop_window",
    "frame_errors",
    "load_checkpoint",
    "no_motion",
    "read_bop_results",
    "resolve_checkpoint",
    "split_calibration",
    "track_errors",
    "track_video",
    "write_bop_results",
]
