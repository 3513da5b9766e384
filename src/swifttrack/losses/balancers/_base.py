"""The balancer interface (:class:`Balancer`), its two families (loss-space scalarizers,
gradient-space torchjd aggregators) and the ``balancer`` registry; each balancer lives in a
file of its own beside this one (see the package's docstring)."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from typing import ClassVar

import torch
from torch import Tensor, nn
from torchjd import aggregation, scalarization
from torchjd.autojac import backward as jd_backward
from torchjd.autojac import jac_to_grad, mtl_backward

from swifttrack.registry import Registry

log = logging.getLogger(__name__)

BALANCERS: Registry[type[Balancer]] = Registry("balancer")
"""The ``balancer`` group: ``conf/balancer/<name>.yaml`` <-> ``balancer=<name>``."""


class Balancer(nn.Module):
    """Base class of all balancers; see the package docstring for the interface.

    Args:
        n_tasks: number of loss components it will receive.
        weights: the loss's own weights per component (``loss.weights``), in the loss's
            order; ``None`` means all ones. When given, the components passed to
            :meth:`backward` must have exactly these keys.
    """

    name: ClassVar[str] = ""
    is_gradient_method: ClassVar[bool] = False

    def __init__(self, n_tasks: int, weights: Mapping[str, float] | None = None) -> None:
        super().__init__()
        if not isinstance(n_tasks, int) or n_tasks < 1:
            raise ValueError(f"balancer.n_tasks must be an int >= 1, got {n_tasks!r}")
        if weights is not None:
            if len(weights) != n_tasks:
                raise ValueError(
                    f"balancer.weights must have n_tasks={n_tasks} entries, got {dict(weights)}"
                )
            for k, w in weights.items():
                if not math.isfinite(float(w)) or float(w) < 0:
                    raise ValueError(f"balancer.weights[{k!r}] must be >= 0, got {w}")
        self.n_tasks = n_tasks
        self.own_weights: dict[str, float] | None = (
            None if weights is None else {k: float(w) for k, w in weights.items()}
        )
        self.last_weights: dict[str, float] = {}

    # helpers -----------------------------------------------------------------------------
    def _own(self, losses: Mapping[str, Tensor]) -> Tensor:
        """(n,) own weights aligned with ``losses``' order; checks the keys."""
        if len(losses) != self.n_tasks:
            raise ValueError(
                f"{self.name} balancer built for n_tasks={self.n_tasks}, "
                f"got {len(losses)} components {list(losses)}"
            )
        ref = next(iter(losses.values()))
        if self.own_weights is None:
            return torch.ones(self.n_tasks, dtype=ref.dtype, device=ref.device)
        if set(losses) != set(self.own_weights):
            raise KeyError(
                f"{self.name} balancer has weights for {list(self.own_weights)}, "
                f"got components {list(losses)}"
            )
        w = [self.own_weights[k] for k in losses]
        return torch.tensor(w, dtype=ref.dtype, device=ref.device)

    @staticmethod
    def _stack(losses: Mapping[str, Tensor]) -> Tensor:
        for k, v in losses.items():
            if v.dim() != 0:
                raise ValueError(f"loss component {k!r} must be a scalar, got shape {v.shape}")
        return torch.stack(list(losses.values()))  # (n,)

    def _record(self, losses: Mapping[str, Tensor], weights: Tensor) -> dict[str, float]:
        self.last_weights = {k: float(w) for k, w in zip(losses, weights.tolist(), strict=True)}
        return dict(self.last_weights)

    # interface ---------------------------------------------------------------------------
    def total(self, losses: Mapping[str, Tensor]) -> Tensor:
        """Scalar for logging, without side effects (no sampling, no state update)."""
        raise NotImplementedError

    def backward(
        self,
        losses: Mapping[str, Tensor],
        shared_params: Sequence[Tensor] | None = None,
        task_params: Sequence[Tensor] | None = None,
        features: Tensor | Sequence[Tensor] | None = None,
    ) -> dict[str, float]:
        """Backpropagate the components; accumulates into ``.grad``.

        Args:
            losses: named scalar components (a loss's output), in the loss's order.
            shared_params: backbone + shared FC parameters (required by gradient methods;
                ignored by loss-space methods, whose ``total.backward()`` reaches every leaf).
            task_params: head parameters (gradient methods only; see module docstring).
            features: the last shared representation (gradient methods only; when given,
                ``torchjd.autojac.mtl_backward`` is used).

        Returns:
            the effective weight on each raw component ``L_i`` this step.
        """
        raise NotImplementedError

    def epoch_end(self) -> None:
        """Hook for the training loop, once per training epoch (only ``dwa`` uses it)."""


class _ScalarizerBalancer(Balancer):
    """Loss-space balancer: ``scalarizer(w * L).backward()``."""

    def _make_scalarizer(self) -> scalarization.Scalarizer:
        raise NotImplementedError

    def __init__(self, n_tasks: int, weights: Mapping[str, float] | None = None) -> None:
        super().__init__(n_tasks, weights)
        self.scalarizer = self._make_scalarizer()

    def backward(
        self,
        losses: Mapping[str, Tensor],
        shared_params: Sequence[Tensor] | None = None,
        task_params: Sequence[Tensor] | None = None,
        features: Tensor | Sequence[Tensor] | None = None,
    ) -> dict[str, float]:
        own = self._own(losses)
        values = self._stack(losses)  # (n,)
        raw = values.detach().requires_grad_(True)
        # One scalarizer call on a detached copy reveals the weights it used (sampled for
        # rlw, epoch-based for dwa) as d objective / d L_i; these scalarizers are linear in
        # the values, so replaying them on the real graph gives the same gradient.
        objective = self.scalarizer(own * raw)
        (weights,) = torch.autograd.grad(objective, raw)  # (n,) effective weights on L_i
        (weights * values).sum().backward()
        return self._record(losses, weights)


class _AggregatorBalancer(Balancer):
    """Gradient-space balancer: torchjd Jacobian + aggregator over the shared parameters."""

    is_gradient_method = True

    def __init__(self, n_tasks: int, weights: Mapping[str, float] | None = None) -> None:
        super().__init__(n_tasks, weights)
        self.aggregator = self._make_aggregator()

    def _make_aggregator(self) -> aggregation.Aggregator:
        raise NotImplementedError

    def total(self, losses: Mapping[str, Tensor]) -> Tensor:
        """``sum_i w_i L_i`` (gradient methods have no scalar objective of their own)."""
        return (self._own(losses) * self._stack(losses)).sum()

    def backward(
        self,
        losses: Mapping[str, Tensor],
        shared_params: Sequence[Tensor] | None = None,
        task_params: Sequence[Tensor] | None = None,
        features: Tensor | Sequence[Tensor] | None = None,
    ) -> dict[str, float]:
        if not shared_params:
            raise ValueError(f"{self.name} balancer needs shared_params, got {shared_params!r}")
        shared = list(shared_params)
        own = self._own(losses)
        self._stack(losses)  # shape check
        tasks = [w * v for w, v in zip(own, losses.values(), strict=True)]  # n scalars
        if features is not None:
            mtl_backward(tasks, features, shared_params=shared)
        else:
            if task_params:
                torch.autograd.backward(
                    torch.stack(tasks).sum(), inputs=list(task_params), retain_graph=True
                )
            jd_backward(tasks, inputs=shared)
        # Aggregate in the parameters' precision: under bf16 autocast (the training step's)
        # the Gramian's matmul would run in bf16, which the solvers and pinv refuse.
        with torch.autocast(shared[0].device.type, enabled=False):
            agg_w = jac_to_grad(shared, self.aggregator)
        # an aggregator without a weighting has no per-task weights to report: NaN
        eff = torch.full_like(own, math.nan) if agg_w is None else agg_w.detach().to(own) * own
        return self._record(losses, eff)


def register_torchjd(name: str, factory: Callable[[int], aggregation.Aggregator]) -> type[Balancer]:
    """Register ``name``: a gradient-space balancer of the torchjd aggregator ``factory(n)``
    with no setting of its own."""
    cls = type(
        f"{name.capitalize()}Balancer",
        (_AggregatorBalancer,),
        {
            "name": name,
            "_make_aggregator": lambda self: factory(self.n_tasks),
            "__doc__": f"Gradient-space balancer backed by torchjd ({name}).",
        },
    )
    return BALANCERS.register(name)(cls)
