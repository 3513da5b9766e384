"""The ``nashmtl`` balancer (see :mod:`swifttrack.losses.balancers`)."""

from __future__ import annotations

import logging
from collections.abc import Mapping

from torchjd import aggregation

from swifttrack.losses._cagrad_scipy import has_cvxpy
from swifttrack.losses.balancers._base import BALANCERS, _AggregatorBalancer

log = logging.getLogger(__name__)


@BALANCERS.register("nashmtl")
class NashMTLBalancer(_AggregatorBalancer):
    """Nash-MTL (``torchjd.aggregation.NashMTL``); needs cvxpy.

    Args:
        max_norm, update_weights_every, optim_niter: as in torchjd's ``NashMTL``
            (``conf/balancer/nashmtl.yaml`` holds ``max_norm``).
    """

    name = "nashmtl"

    def __init__(
        self,
        n_tasks: int,
        weights: Mapping[str, float] | None = None,
        *,
        max_norm: float,
        update_weights_every: int = 1,
        optim_niter: int = 20,
    ) -> None:
        if not has_cvxpy():
            raise ImportError("balancer nashmtl needs cvxpy: pip install 'torchjd[nash_mtl]'")
        self._kw = {
            "max_norm": max_norm,
            "update_weights_every": update_weights_every,
            "optim_niter": optim_niter,
        }
        super().__init__(n_tasks, weights)

    def _make_aggregator(self) -> aggregation.Aggregator:
        return aggregation.NashMTL(n_tasks=self.n_tasks, **self._kw)
