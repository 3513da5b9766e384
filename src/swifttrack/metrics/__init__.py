"""Evaluation metrics (bop_toolkit names and semantics): ``add``, ``adi`` (= ADD-S),
``add_sym`` (ADD(-S)), ``add_min_over_symmetries`` and ``mssd`` (over an object's listed
symmetry transforms), ``iou``, ``accuracy_within`` (10 % of the diameter) and ``auc``."""

from swifttrack.metrics.pose_error import (
    accuracy_within,
    add,
    add_min_over_symmetries,
    add_sym,
    adi,
    auc,
    iou,
    mssd,
)

__all__ = [
    "accuracy_within",
    "add",
    "add_min_over_symmetries",
    "add_sym",
    "adi",
    "auc",
    "iou",
    "mssd",
]
