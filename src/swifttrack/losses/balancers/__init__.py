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

from collections.abc import Mapping

from swifttrack.losses._cagrad_scipy import ScipyCAGradWeighting
from swifttrack.losses.balancers._base import BALANCERS, Balancer, register_torchjd
from swifttrack.losses.balancers.cagrad import CAGRAD_BACKENDS, CAGradBalancer
from swifttrack.losses.balancers.dwa import DWABalancer
from swifttrack.losses.balancers.fixed import FixedBalancer
from swifttrack.losses.balancers.mgda import MGDABalancer
from swifttrack.losses.balancers.nashmtl import NashMTLBalancer
from swifttrack.losses.balancers.rlw import RLWBalancer
from swifttrack.losses.balancers.torchjd_plain import (
    AlignedmtlBalancer,
    DualprojBalancer,
    ImtlgBalancer,
    PCGradBalancer,
    UpgradBalancer,
)
from swifttrack.losses.balancers.uncertainty import UncertaintyBalancer

__all__ = [
    "BALANCERS",
    "CAGRAD_BACKENDS",
    "AlignedmtlBalancer",
    "Balancer",
    "CAGradBalancer",
    "DWABalancer",
    "DualprojBalancer",
    "FixedBalancer",
    "ImtlgBalancer",
    "MGDABalancer",
    "NashMTLBalancer",
    "PCGradBalancer",
    "RLWBalancer",
    "ScipyCAGradWeighting",
    "UncertaintyBalancer",
    "UpgradBalancer",
    "create_balancer",
    "list_balancers",
    "register_torchjd",
]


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
