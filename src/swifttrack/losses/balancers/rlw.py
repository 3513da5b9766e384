"""The ``rlw`` balancer (see :mod:`swifttrack.losses.balancers`)."""

from __future__ import annotations

import logging
from collections.abc import Mapping

from torch import Tensor
from torchjd import scalarization

from swifttrack.losses.balancers._base import BALANCERS, _ScalarizerBalancer

log = logging.getLogger(__name__)


@BALANCERS.register("rlw")
class RLWBalancer(_ScalarizerBalancer):
    """Random Loss Weighting: ``sum_i lambda_i w_i L_i``, ``lambda = softmax(N(0, I))``.

    :meth:`total` uses the expected weights ``E[lambda_i] = 1 / n`` (deterministic).
    """

    name = "rlw"

    def _make_scalarizer(self) -> scalarization.Scalarizer:
        return scalarization.Random()

    def total(self, losses: Mapping[str, Tensor]) -> Tensor:
        return (self._own(losses) * self._stack(losses)).sum() / self.n_tasks
