"""Evaluation metrics (bop_toolkit names and semantics): ``add``, ``adi`` (= ADD-S),
``add_sym`` (ADD(-S)), ``iou``, ``accuracy_within`` (10 % of the diameter) and ``auc``."""

from swifttrack.metrics.pose_error import accuracy_within, add, add_sym, adi, auc, iou

__all__ = ["accuracy_within", "add", "add_sym", "adi", "auc", "iou"]
