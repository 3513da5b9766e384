"""The ``fixed`` balancer (see :mod:`swifttrack.losses.balancers`)."""

from __future__ import annotations

import logging
from collections.abc import Mapping

from torch import Tensor
from torchjd import scalarization

from swifttrack.losses.balancers._base import BALANCERS, _ScalarizerBalancer

log = logging.getLogger(__name__)


@BALANCERS.register("fixed")
class FixedBalancer(_ScalarizerBalancer):
    """``sum_i w_i L_i`` (``torchjd.scalarization.Sum``)."""

    name = "fixed"

    def _make_scalarizer(self) -> scalarization.Scalarizer:
        return scalarization.Sum()

    def total(self, losses: Mapping[str, Tensor]) -> Tensor:
        return (self._own(losses) * self._stack(losses)).sum()
