"""The ``dwa`` balancer (see :mod:`swifttrack.losses.balancers`)."""

from __future__ import annotations

import logging
from collections.abc import Mapping

import torch
from torch import Tensor
from torchjd import scalarization

from swifttrack.losses.balancers._base import BALANCERS, _ScalarizerBalancer
from swifttrack.registry import check_positive

log = logging.getLogger(__name__)


@BALANCERS.register("dwa")
class DWABalancer(_ScalarizerBalancer):
    """Dynamic Weight Average (``torchjd.scalarization.DWA``); call :meth:`epoch_end`.

    Args:
        temperature: DWA's T > 0 (``conf/balancer/dwa.yaml`` holds the default).

    :meth:`total` uses the weights of the last :meth:`backward` (uniform ones before).
    """

    name = "dwa"

    def __init__(
        self, n_tasks: int, weights: Mapping[str, float] | None = None, *, temperature: float
    ) -> None:
        self.temperature = check_positive("balancer.temperature", temperature)
        super().__init__(n_tasks, weights)

    def _make_scalarizer(self) -> scalarization.Scalarizer:
        return scalarization.DWA(temperature=self.temperature)

    def epoch_end(self) -> None:
        self.scalarizer.step()

    def total(self, losses: Mapping[str, Tensor]) -> Tensor:
        values = self._stack(losses)
        if self.last_weights:
            w = torch.tensor([self.last_weights[k] for k in losses], dtype=values.dtype)
            return (w.to(values.device) * values).sum()
        return (self._own(losses) * values).sum()
