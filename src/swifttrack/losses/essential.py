"""Essential loss (thesis eq. 4.8): a 2D box term and a 3D pose term on decoded outputs."""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F

from swifttrack.geometry import cxcywh_to_xyxy, transform_points
from swifttrack.losses._base import BATCH_KEYS, PairLoss, check_batch, register_loss
from swifttrack.losses._decode import decode_prediction
from swifttrack.registry import check_number


@register_loss("essential")
class EssentialLoss(PairLoss):
    """``L_ess = theta L_bbox + (1 - theta) L_pose`` (thesis eq. 4.8).

    The outputs are first decoded (:func:`swifttrack.losses.decode_prediction`) into a box
    and a pose at t, then:

    - ``bbox`` (px): mean absolute error over the xyxy corners of the decoded box vs. the
      ground-truth box at t (eq. 2.10, 2.11; ``F.l1_loss`` mean over batch and 4 entries);
    - ``pose`` (mm): mean over the 8 model box corners ``x_i`` (and over the batch) of
      ``||(R_est x_i + t_est) - (R_gt x_i + t_gt)||_2`` (eq. 2.12; the ADD of eq. 4.4 on the
      box corners).

    The forward pass returns the two UNWEIGHTED components; :attr:`weights` gives
    ``(theta, 1 - theta)``.

    Args:
        theta: weight of the box term, in [0, 1]; no default here: ``conf/loss/essential.yaml``
            holds it (0.17, the thesis's best, Tables 4.3 / 4.4).

    Raises:
        ValueError: ``theta`` outside [0, 1] (``loss.theta must be in [0, 1]``).
    """

    components = ("bbox", "pose")

    def __init__(self, theta: float) -> None:
        super().__init__()
        self.theta = check_number("loss.theta", theta, 0.0, 1.0)

    @property
    def weights(self) -> dict[str, float]:
        return {"bbox": self.theta, "pose": 1.0 - self.theta}

    def forward(
        self, out: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor | dict]
    ) -> dict[str, torch.Tensor]:
        """Args: see the batch contract in :mod:`swifttrack.losses` (``targets`` unused).

        Returns:
            ``{'bbox': px, 'pose': mm}``: scalar tensors.
        """
        check_batch(batch, BATCH_KEYS)
        est = decode_prediction(
            out, batch["box_prev"], batch["R_prev"], batch["t_prev"], batch["K"], batch["crop"]
        )
        bbox = F.l1_loss(cxcywh_to_xyxy(est["box_cxcywh"]), cxcywh_to_xyxy(batch["box_cur"]))
        pts_est = transform_points(batch["corners"], est["R"], est["t"])  # (B, 8, 3) mm
        pts_gt = transform_points(batch["corners"], batch["R_cur"], batch["t_cur"])  # (B, 8, 3)
        pose = (pts_est - pts_gt).norm(dim=-1).mean()
        return {"bbox": bbox, "pose": pose}

    def extra_repr(self) -> str:
        return f"theta={self.theta}"
