"""Multifaceted loss (thesis eq. 4.6 / 4.7): one L1 term per network head."""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F

from swifttrack.losses._base import PairLoss, batch_targets, register_loss
from swifttrack.registry import check_number


@register_loss("multifaceted")
class MultifacetedLoss(PairLoss):
    """``L_mul = alpha L_C + beta L_WH + gamma L_T + delta L_R`` (thesis eq. 4.6).

    Each component is the mean absolute error (eq. 4.7, ``F.l1_loss`` with mean reduction,
    i.e. averaged over the batch and over the entries) between a head's output and its
    encoded target (see :func:`swifttrack.losses.encode_targets`):

    - ``centre``: (B, 2) centre shift / crop size (unitless);
    - ``size``: (B, 2) log size ratio;
    - ``trans``: (B, 3) ``(vx / crop_w, vy / crop_h, vz)``;
    - ``rot``: the 9 entries of ``R_delta`` (B, 3, 3), predicted (Cayley of ``rot_raw``)
      vs. ``R_cur R_prev^T``.

    The forward pass returns the four UNWEIGHTED components; the weights are in
    :attr:`weights` and applied by a balancer (``fixed`` gives eq. 4.6).

    Args:
        alpha, beta, gamma, delta: non-negative coefficients of the centre, size,
            translation and rotation terms; no defaults here: ``conf/loss/multifaceted.yaml``
            holds them (the table sweeps set the thesis's rows, Table 4.3).

    Raises:
        ValueError: a negative or non-finite coefficient, e.g. ``loss.beta must be >= 0``.
    """

    components = ("centre", "size", "trans", "rot")

    def __init__(self, alpha: float, beta: float, gamma: float, delta: float) -> None:
        super().__init__()
        self.alpha = check_number("loss.alpha", alpha)
        self.beta = check_number("loss.beta", beta)
        self.gamma = check_number("loss.gamma", gamma)
        self.delta = check_number("loss.delta", delta)

    @property
    def weights(self) -> dict[str, float]:
        return {"centre": self.alpha, "size": self.beta, "trans": self.gamma, "rot": self.delta}

    def forward(
        self, out: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor | dict]
    ) -> dict[str, torch.Tensor]:
        """Args: see the batch contract in :mod:`swifttrack.losses`.

        Only ``out['centre' | 'size' | 'trans' | 'R_delta']`` and the targets are used; the
        targets are taken from ``batch['targets']`` or encoded from the batch when absent.

        Returns:
            ``{'centre', 'size', 'trans', 'rot'}``: scalar tensors.
        """
        tg = batch_targets(batch)
        return {
            "centre": F.l1_loss(out["centre"], tg["centre"]),
            "size": F.l1_loss(out["size"], tg["size"]),
            "trans": F.l1_loss(out["trans"], tg["trans"]),
            "rot": F.l1_loss(out["R_delta"], tg["R_delta"]),
        }

    def extra_repr(self) -> str:
        return f"alpha={self.alpha}, beta={self.beta}, gamma={self.gamma}, delta={self.delta}"
