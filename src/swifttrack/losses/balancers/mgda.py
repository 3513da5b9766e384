"""The ``mgda`` balancer (see :mod:`swifttrack.losses.balancers`)."""

from __future__ import annotations

import logging
from collections.abc import Mapping

from torchjd import aggregation

from swifttrack.losses.balancers._base import BALANCERS, _AggregatorBalancer
from swifttrack.registry import check_number, check_positive

log = logging.getLogger(__name__)


@BALANCERS.register("mgda")
class MGDABalancer(_AggregatorBalancer):
    """MGDA (``torchjd.aggregation.MGDA``). Args: epsilon > 0 (``conf/balancer/mgda.yaml``
    holds it), max_iters >= 1."""

    name = "mgda"

    def __init__(
        self,
        n_tasks: int,
        weights: Mapping[str, float] | None = None,
        *,
        epsilon: float,
        max_iters: int = 100,
    ) -> None:
        self.epsilon = check_positive("balancer.epsilon", epsilon)
        self.max_iters = int(check_number("balancer.max_iters", max_iters, 1))
        super().__init__(n_tasks, weights)

    def _make_aggregator(self) -> aggregation.Aggregator:
        return aggregation.MGDA(epsilon=self.epsilon, max_iters=self.max_iters)
