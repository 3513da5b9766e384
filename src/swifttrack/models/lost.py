"""The lost-object detector: a small CNN on SwiftTrack's crop pair that says whether the
object has left the crop (issue 26).

A probe on the trained SwiftTrack's own features reached an average precision of only
0.73-0.79 on the lost set (docs/RESULTS.md): features trained for motion do not say that
the object is gone. So the detector is its own network, trained after SwiftTrack on the
lost set (:mod:`swifttrack.training.lost`), saved beside it in ``model.pt`` and run
beside whatever backend runs SwiftTrack (:func:`with_lost`).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

PredictFn = Callable[[torch.Tensor], dict[str, torch.Tensor]]


class LostDetector(nn.Module):
    """Four stride-2 3x3 convolutions (6 -> c -> 2c -> 4c -> 4c, ReLU), FC 64, one logit.

    Args:
        input_size: crop side S, px (a multiple of 16).
        width: channels of the first convolution, ``c``.

    Input (B, 6, S, S) float in [0, 1] (SwiftTrack's pair: t-k crop, then t); output
    (B, 1) logit that less than half of the object's t box is inside the crop.
    """

    def __init__(self, input_size: int, width: int = 8) -> None:
        super().__init__()
        if input_size % 16:
            raise ValueError(f"LostDetector needs an input size divisible by 16, got {input_size}")
        c = int(width)
        self.config = {"input_size": int(input_size), "width": c}
        self.net = nn.Sequential(
            nn.Conv2d(6, c, 3, 2, 1), nn.ReLU(inplace=True),
            nn.Conv2d(c, 2 * c, 3, 2, 1), nn.ReLU(inplace=True),
            nn.Conv2d(2 * c, 4 * c, 3, 2, 1), nn.ReLU(inplace=True),
            nn.Conv2d(4 * c, 4 * c, 3, 2, 1), nn.ReLU(inplace=True),
            nn.Flatten(1),
            nn.Linear(4 * c * (input_size // 16) ** 2, 64), nn.ReLU(inplace=True),
            nn.Linear(64, 1),
        )  # fmt: skip

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 6, S, S) in [0, 1] -> (B, 1) logit."""
        return self.net(x - 0.45)


def with_lost(predict: PredictFn, detector: LostDetector | None) -> PredictFn:
    """``predict`` with the detector's ``lost`` logit (B, 1) added to its outputs (the
    mean over the pair and its mirror image); ``predict`` itself where there is none."""
    if detector is None:
        return predict
    detector = detector.eval()

    def predict_with_lost(x: torch.Tensor) -> dict[str, torch.Tensor]:
        out = dict(predict(x))
        with torch.no_grad():
            xf = x.float()
            both = detector(torch.cat([xf, xf.flip(-1)]))  # the pair and its mirror, one call
            logit = 0.5 * (both[: len(x)] + both[len(x) :])
        out["lost"] = logit.to(out["centre"].dtype)
        return out

    return predict_with_lost
