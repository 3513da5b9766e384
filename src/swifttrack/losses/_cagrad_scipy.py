"""CAGrad's weighting solved with scipy, for when cvxpy is not installed.

torchjd's ``CAGradWeighting`` needs the ``torchjd[cagrad]`` extra: cvxpy and its solvers,
about 230 MB (docs/RESULTS.md, "Balancers"). The weighting below is the same problem solved
with ``scipy.optimize`` (SLSQP), which the project depends on anyway.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.optimize import minimize
from torch import Tensor
from torchjd import aggregation


class ScipyCAGradWeighting(aggregation.Weighting):
    """CAGrad's weighting (Liu et al., 2021, Algorithm 1), solved with ``scipy.optimize``.

    Same mathematics as ``torchjd.aggregation.CAGradWeighting`` (which needs cvxpy): with the
    Gramian ``G`` normalised by its trace, find ``w`` on the simplex minimising
    ``w^T G 1/m + sqrt_phi sqrt(w^T G w)``, ``sqrt_phi = c ||g_0||``, ``g_0`` the mean
    gradient; the weights are ``1/m + (sqrt_phi / ||g_w||) w`` (zeros on the Pareto front).

    Args:
        c: radius scale of the ball around the mean gradient, >= 0 (``c = 0``: mean).
        norm_eps: threshold below which the gradients count as zero.
    """

    def __init__(self, c: float, norm_eps: float = 1e-4) -> None:
        super().__init__()
        self.c = c
        self.norm_eps = norm_eps

    def forward(self, gramian: Tensor, /) -> Tensor:
        m = gramian.shape[0]
        G = gramian.detach().cpu().double().numpy()
        trace = float(np.trace(G))
        if trace < self.norm_eps:
            return torch.zeros(m, dtype=gramian.dtype, device=gramian.device)
        G = G / trace
        ones = np.full(m, 1.0 / m)
        Gg0 = G @ ones  # (m,)
        sqrt_phi = self.c * math.sqrt(max(float(ones @ Gg0), 0.0))

        def cost(w: np.ndarray) -> float:
            return float(w @ Gg0 + sqrt_phi * math.sqrt(max(float(w @ G @ w), 0.0) + 1e-12))

        res = minimize(
            cost,
            ones,
            method="SLSQP",
            bounds=[(0.0, 1.0)] * m,
            constraints=({"type": "eq", "fun": lambda w: np.sum(w) - 1.0},),
        )
        w = np.clip(res.x, 0.0, None)
        g_w_norm = math.sqrt(max(float(w @ G @ w), 0.0))
        # on the Pareto front (g_w ~ 0) there is no descent direction: zero weights
        out = ones + (sqrt_phi / g_w_norm) * w if g_w_norm >= self.norm_eps else np.zeros(m)
        return torch.from_numpy(out).to(device=gramian.device, dtype=gramian.dtype)


def has_cvxpy() -> bool:
    """cvxpy and clarabel are installed (torchjd's own CAGrad and NashMTL solvers)."""
    try:
        import clarabel  # noqa: F401
        import cvxpy  # noqa: F401
    except ImportError:
        return False
    return True
