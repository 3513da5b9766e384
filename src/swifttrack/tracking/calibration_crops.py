"""Calibration crops cut the way the tracker cuts them: what ``w8a8`` observes its
activation ranges on and ``auto`` checks its candidates on
(:mod:`swifttrack.inference.calibration` says what they must be; this module, which reads
the tracker and the oracle, makes them).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from swifttrack.data.bop import BopDataset, BopFormatError, BopScene
from swifttrack.inference import CALIBRATION_PAIRS, CALIBRATION_SCENES
from swifttrack.tracking.estimators import OracleEstimator, PoseEstimator
from swifttrack.tracking.tracker import Tracker, update_frames


def calibration_crops(
    scene: BopScene,
    estimator: PoseEstimator,
    input_size: int,
    enlarge: float = 0.5,
    period: int = 30,
    max_pairs: int = CALIBRATION_PAIRS,
    min_box_px: float = 4.0,
) -> torch.Tensor:
    """Crop pairs to calibrate a quantised network on (``inference.weights: w8a8``) and to
    check ``auto``'s candidates on.

    At the estimator frames ``0, period, ...`` of ``scene``, the estimator's boxes cut the
    pair (f, f + 1) as :meth:`Tracker.step` does on the first frame after an update, under
    every strategy (both through :meth:`Tracker.crops` and :func:`crop_pairs`).
    No network and no ground truth are used (only what tracking reads anyway), and only the
    input statistics matter: the quantiser observes activation ranges.

    Returns:
        ``(N, 6, S, S)`` float32 in [0, 1], ``N <= max_pairs`` (0 where no estimate is in
        the image).
    """
    if max_pairs < 1:
        raise ValueError(f"max_pairs must be >= 1, but got {max_pairs=}.")
    probe = Tracker(None, input_size, enlarge, min_box_px, name="calibration")
    frames = torch.zeros(2, scene.height, scene.width, 3, dtype=torch.uint8)
    out: list[torch.Tensor] = []
    n = 0
    for f in sorted(update_frames(scene.num_frames - 1, period)):
        state = probe.reset(estimator.estimate(scene, f), scene.width, scene.height)
        active = torch.nonzero(~state.lost).flatten()[: max_pairs - n]
        if not len(active):
            continue
        for slot, g in enumerate((f, f + 1)):
            frames[slot].copy_(torch.from_numpy(np.ascontiguousarray(scene.load_rgb(g))))
        out.append(probe.inputs(frames, 0, active)[1])
        n += len(active)
        if n >= max_pairs:
            break
    return torch.cat(out) if out else torch.zeros(0, 6, input_size, input_size)


def split_calibration(
    root: Path, split: str, input_size: int, enlarge: float = 0.5
) -> torch.Tensor:
    """The calibration crops of ``w8a8`` and ``auto``: :func:`calibration_crops` with the
    ground truth (oracle) of the first ``CALIBRATION_SCENES`` scenes of ``split`` (the
    training split in ``track.py`` and the video protocol), ``CALIBRATION_PAIRS`` in all.

    The same dataset gives the same crops, so the packages compiled for a checkpoint serve
    every video tracked with it, and no tracked video's frames are used.

    Returns:
        ``(N, 6, S, S)`` float32.

    Raises:
        BopFormatError: the split is missing or malformed (the message names the path).
    """
    try:
        ds = BopDataset.open(root, split, load_points=False, max_scenes=CALIBRATION_SCENES)
    except BopFormatError as err:
        raise BopFormatError(
            f"{err} w8a8 and auto calibrate on the ground truth of this split (data.train_split)."
        ) from err
    share = -(-CALIBRATION_PAIRS // max(len(ds.scenes), 1))
    crops = [calibration_crops(sc, OracleEstimator(ds.models), input_size, enlarge, max_pairs=share)
             for sc in ds.scenes]  # fmt: skip
    return torch.cat(crops)[:CALIBRATION_PAIRS]
