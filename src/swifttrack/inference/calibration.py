"""Calibration crops: the crop pairs ``w8a8`` observes its activation ranges on, and the
crops ``auto`` checks every candidate against eager on.

The crops come from the caller as a callable (``calibration=``), called only when a
setting needs them: tracking passes the training split's ground-truth crops
(:func:`swifttrack.tracking.calibration_crops.split_calibration`, cut the way the tracker cuts
them), the benchmark uniform random ones. This module says what such crops must be.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

#: Returns ``(N, C, S, S)`` float32 crop pairs in [0, 1].
CalibrationSource = Callable[[], torch.Tensor]

CALIBRATION_PAIRS = 128  # crop pairs the activation ranges are observed on
CALIBRATION_SCENES = 4  # ... shared out over the first scenes of the training split
CALIBRATION_BATCH = 16  # rows per calibration forward pass (w8a8)


def check_calibration(
    calibration: torch.Tensor | None, in_chs: int, input_size: int, name: str
) -> torch.Tensor:
    """The crops as contiguous float32 on the CPU.

    Args:
        calibration: ``(N >= 1, in_chs, S, S)`` crop pairs, or None.
        in_chs, input_size: the network's input channels and crop side S, px.
        name: the network, for messages (``'flownets'@64``).

    Raises:
        ValueError: missing, or of the wrong shape (the message gives the expected one).
    """
    C, S = in_chs, input_size
    if calibration is None:
        raise ValueError(f"weights='w8a8' needs calibration crops (N, {C}, {S}, {S}) for {name}.")
    if calibration.dim() != 4 or tuple(calibration.shape[1:]) != (C, S, S) or not len(calibration):
        raise ValueError(
            f"calibration for {name} must be (N >= 1, {C}, {S}, {S}), "
            f"but got shape {tuple(calibration.shape)}."
        )
    return calibration.detach().float().cpu().contiguous()
