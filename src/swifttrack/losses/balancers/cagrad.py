"""The ``cagrad`` balancer (see :mod:`swifttrack.losses.balancers`)."""

from __future__ import annotations

import logging
from collections.abc import Mapping

from torchjd import aggregation

from swifttrack.losses._cagrad_scipy import ScipyCAGradWeighting, has_cvxpy
from swifttrack.losses.balancers._base import BALANCERS, _AggregatorBalancer
from swifttrack.registry import SettingError, check_number

log = logging.getLogger(__name__)


CAGRAD_BACKENDS = ("auto", "cvxpy", "scipy")
"""``cagrad``'s solvers: ``auto`` is torchjd's (cvxpy) when installed, else scipy's."""


@BALANCERS.register("cagrad")
class CAGradBalancer(_AggregatorBalancer):
    """Conflict-Averse Gradient descent (``torchjd.aggregation.CAGrad`` or the scipy twin).

    Args:
        c: ball radius scale, >= 0 (``conf/balancer/cagrad.yaml`` holds the default, the
            paper's 0.4).
        backend: ``auto`` (torchjd's cvxpy solver when installed, else scipy), ``cvxpy`` or
            ``scipy``.
    """

    name = "cagrad"

    def __init__(
        self,
        n_tasks: int,
        weights: Mapping[str, float] | None = None,
        *,
        c: float,
        backend: str = "auto",
    ) -> None:
        self.c = check_number("balancer.c", c)
        if backend not in CAGRAD_BACKENDS:
            raise SettingError("balancer.backend", f"one of {CAGRAD_BACKENDS}", backend, "")
        self.backend = backend
        super().__init__(n_tasks, weights)

    def _make_aggregator(self) -> aggregation.Aggregator:
        use_cvxpy = self.backend == "cvxpy" or (self.backend == "auto" and has_cvxpy())
        if use_cvxpy:
            return aggregation.CAGrad(c=self.c)
        log.info("cagrad: cvxpy/clarabel not installed, solving CAGrad with scipy")
        return aggregation.GramianWeightedAggregator(ScipyCAGradWeighting(c=self.c))
