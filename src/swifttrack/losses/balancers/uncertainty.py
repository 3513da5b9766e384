"""The ``uncertainty`` balancer (see :mod:`swifttrack.losses.balancers`)."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import torch
from torch import Tensor, nn
from torchjd import scalarization

from swifttrack.losses.balancers._base import BALANCERS, _ScalarizerBalancer

log = logging.getLogger(__name__)


@BALANCERS.register("uncertainty")
class UncertaintyBalancer(_ScalarizerBalancer):
    """Kendall et al.: ``sum_i 0.5 exp(-s_i) w_i L_i + 0.5 s_i`` (``torchjd.scalarization.UW``).

    ``log_var`` (n,) holds the learnable ``s_i``; add :meth:`parameters` to the optimizer.
    """

    name = "uncertainty"

    def _make_scalarizer(self) -> scalarization.Scalarizer:
        return scalarization.UW(self.n_tasks)

    @property
    def log_var(self) -> nn.Parameter:
        return self.scalarizer.log_var

    def backward(
        self,
        losses: Mapping[str, Tensor],
        shared_params: Sequence[Tensor] | None = None,
        task_params: Sequence[Tensor] | None = None,
        features: Tensor | Sequence[Tensor] | None = None,
    ) -> dict[str, float]:
        self.total(losses).backward()
        return self._record(losses, self._effective(losses))

    def _effective(self, losses: Mapping[str, Tensor]) -> Tensor:
        return (0.5 * torch.exp(-self.log_var.detach())) * self._own(losses)

    def total(self, losses: Mapping[str, Tensor]) -> Tensor:
        return self.scalarizer(self._own(losses) * self._stack(losses))
