"""Evaluation metrics (bop_toolkit names and semantics): ``add``, ``adi`` (= ADD-S),
``add_parts`` (the ADD of an estimate's rotation, x/y and depth each alone), ``add_sym``
(ADD(-S)), ``add_min_over_symmetries`` and ``mssd`` (over an object's listed symmetry
transforms), ``iou``, ``accuracy_within`` (10 % of the diameter) and ``auc``; ``lost_detection``
(precision and recall of the tracker's lost-object call)."""

from swifttrack.metrics.lost import lost_detection
from swifttrack.metrics.pose_error import (
    ADD_PARTS,
    accuracy_within,
    add,
    add_min_over_symmetries,
    add_parts,
    add_sym,
    adi,
    auc,
    iou,
    mssd,
)

__all__ = [
    "ADD_PARTS",
    "accuracy_within",
    "add",
    "add_parts",
    "add_min_over_symmetries",
    "add_sym",
    "adi",
    "auc",
    "iou",
    "lost_detection",
    "mssd",
]
