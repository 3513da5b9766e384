"""Multi-task balancers: how the named loss components become one update (thesis 4.4.3).

Every balancer has the same interface, made for a manual-optimisation training loop::

    balancer = create_balancer("rlw", n_tasks=2, weights=loss.weights)
    optimizer = Adam([*model.parameters(), *balancer.parameters()])  # uncertainty: learnable
    components = loss(out, batch)                                    # dict[str, Tensor]
    optimizer.zero_grad()
    used = balancer.backward(components, shared_params, task_params, features)
    optimizer.step()                                                  # log ``used``

``backward`` fills the ``.grad`` of the parameters and returns the EFFECTIVE weight put on
each raw component ``L_i`` (for the weight plots, thesis Figs. 4.7 / 4.8). ``total`` gives a
scalar for logging, without side effects. The loss's own weights ``w_i`` (``loss.weights``)
are always folded in: a balancer works on the pre-weighted components ``w_i L_i``, so the
hand-tuned scales (pixels vs. mm) stay sensible and ``fixed`` is the thesis' eq. 4.6 / 4.8.

Loss-space balancers (``is_gradient_method = False``; one ``total.backward()``), backed by
``torchjd.scalarization``:

- ``fixed``: ``sum_i w_i L_i`` (``torchjd.scalarization.Sum``).
- ``rlw``: Random Loss Weighting (Lin et al., 2022, Algorithm 2; as LibMTL): each step draws
  ``lambda = softmax(z)``, ``z ~ N(0, I_n)``, so the ``lambda_i`` are positive and SUM TO 1
  (no factor n); objective ``sum_i lambda_i w_i L_i`` (``torchjd.scalarization.Random``).
- ``uncertainty``: homoscedastic uncertainty weighting (Kendall et al., 2018) as in
  ``torchjd.scalarization.UW``: ``sum_i 0.5 exp(-s_i) w_i L_i + 0.5 s_i`` with learnable
  log-variances ``s_i`` (initialised to 0). This is half of the LibMTL form
  ``sum_i exp(-s_i) w_i L_i + s_i``: same optimum, same relative weights. The ``s_i`` are
  ``nn.Parameter``s: add ``balancer.parameters()`` to the optimizer.
- ``dwa``: Dynamic Weight Average (Liu et al., 2019, ``torchjd.scalarization.DWA``): call
  :meth:`Balancer.epoch_end` once per training epoch; weights sum to n, uniform for the
  first two epochs.

Gradient-space balancers (``is_gradient_method = True``): the Jacobian of the tasks
``w_i L_i`` with respect to ``shared_params`` is computed by ``torchjd.autojac`` (with
``mtl_backward`` when ``features`` is given, otherwise ``backward``) and aggregated into
``.grad`` by ``torchjd.autojac.jac_to_grad`` with a torchjd aggregator. Task-specific
parameters get the plain gradient of ``sum_i w_i L_i`` (each head only sees its own loss).

- ``cagrad``: ``torchjd.aggregation.CAGrad(c)`` (Liu et al., 2021) when its optional
  dependencies (cvxpy, clarabel) are installed; otherwise :class:`ScipyCAGradWeighting`,
  the same weighting solved with ``scipy.optimize`` (SLSQP), wrapped in a
  ``torchjd.aggregation.GramianWeightedAggregator``. ``c >= 0`` (``conf/balancer/cagrad.yaml``).
- ``pcgrad`` (``PCGrad``), ``mgda`` (``MGDA``), ``imtlg`` (``IMTLG``), ``alignedmtl``
  (``AlignedMTL``).
- ``upgrad`` (``UPGrad``), ``dualproj`` (``DualProj``): torchjd's quadprog projector
  (the ``torchjd[quadprog-projector]`` dependency: qpsolvers and quadprog, about 3 MB).
- ``nashmtl`` (``NashMTL``): needs cvxpy; creating it without cvxpy raises ImportError.
"""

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

from swifttrack.losses._cagrad_scipy import ScipyCAGradWeighting, has_cvxpy
from swifttrack.registry import Registry, SettingError, check_number, check_positive

log = logging.getLogger(__name__)


class Balancer(nn.Module):
    """Base class of all balancers; see the module docstring for the interface.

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


class FixedBalancer(_ScalarizerBalancer):
    """``sum_i w_i L_i`` (``torchjd.scalarization.Sum``)."""

    name = "fixed"

    def _make_scalarizer(self) -> scalarization.Scalarizer:
        return scalarization.Sum()

    def total(self, losses: Mapping[str, Tensor]) -> Tensor:
        return (self._own(losses) * self._stack(losses)).sum()


class RLWBalancer(_ScalarizerBalancer):
    """Random Loss Weighting: ``sum_i lambda_i w_i L_i``, ``lambda = softmax(N(0, I))``.

    :meth:`total` uses the expected weights ``E[lambda_i] = 1 / n`` (deterministic).
    """

    name = "rlw"

    def _make_scalarizer(self) -> scalarization.Scalarizer:
        return scalarization.Random()

    def total(self, losses: Mapping[str, Tensor]) -> Tensor:
        return (self._own(losses) * self._stack(losses)).sum() / self.n_tasks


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
        total = self.scalarizer(self._own(losses) * self._stack(losses))
        total.backward()
        return self._record(losses, self._effective(losses))

    def _effective(self, losses: Mapping[str, Tensor]) -> Tensor:
        return (0.5 * torch.exp(-self.log_var.detach())) * self._own(losses)

    def total(self, losses: Mapping[str, Tensor]) -> Tensor:
        return self.scalarizer(self._own(losses) * self._stack(losses))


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


CAGRAD_BACKENDS = ("auto", "cvxpy", "scipy")
"""``cagrad``'s solvers: ``auto`` is torchjd's (cvxpy) when installed, else scipy's."""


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


def _simple(name: str, factory: Callable[[int], aggregation.Aggregator]) -> type[Balancer]:
    cls = type(
        f"{name.capitalize()}Balancer",
        (_AggregatorBalancer,),
        {
            "name": name,
            "_make_aggregator": lambda self: factory(self.n_tasks),
            "__doc__": f"Gradient-space balancer backed by torchjd ({name}).",
        },
    )
    return cls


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


BALANCERS: Registry[type[Balancer]] = Registry("balancer")
"""The ``balancer`` group: ``conf/balancer/<name>.yaml`` <-> ``balancer=<name>``."""

for _cls in (
    FixedBalancer,
    RLWBalancer,
    UncertaintyBalancer,
    DWABalancer,
    CAGradBalancer,
    MGDABalancer,
    NashMTLBalancer,
    _simple("pcgrad", lambda n: aggregation.PCGrad()),
    _simple("upgrad", lambda n: aggregation.UPGrad()),
    _simple("imtlg", lambda n: aggregation.IMTLG()),
    _simple("dualproj", lambda n: aggregation.DualProj()),
    _simple("alignedmtl", lambda n: aggregation.AlignedMTL()),
):
    BALANCERS.register(_cls.name)(_cls)


def list_balancers() -> list[str]:
    """Names accepted by :func:`create_balancer` (``nashmtl`` needs cvxpy)."""
    return BALANCERS.names()


def create_balancer(
    name: str, n_tasks: int, weights: Mapping[str, float] | None = None, **params: float | str
) -> Balancer:
    """Build a balancer by name (``conf/balancer/<name>.yaml`` <-> ``balancer=<name>``).

    Args:
        name: one of :func:`list_balancers`.
        n_tasks: number of loss components (4 for multifaceted, 2 for essential).
        weights: the loss's own weights (``loss.weights``); ``None``: all ones.
        **params: the balancer's own settings (``c`` for cagrad, ``temperature`` for dwa...).

    Raises:
        ValueError: unknown name or invalid setting (named ``balancer.<key>``).
    """
    return BALANCERS.build(name, n_tasks, weights, **params)
