"""Pose and box error metrics, one pure function each (bop_toolkit names and semantics).

Batch-first torch; numpy arrays are accepted too (converted with ``torch.as_tensor``).
Lengths in millimetres, boxes in pixels. Thesis section 4.2 (eq. 4.3 - 4.5).
"""

from __future__ import annotations

import math

import numpy as np
import torch

ArrayLike = torch.Tensor | np.ndarray

_CDIST_CHUNK = 1 << 24  # max elements of one (b, P, P) distance block in adi


def _t(x: ArrayLike | float, dtype: torch.dtype | None = None) -> torch.Tensor:
    t = torch.as_tensor(x)
    if dtype is not None:
        t = t.to(dtype)
    elif not t.is_floating_point():
        t = t.to(torch.get_default_dtype())
    return t


def _batch_pose(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, bool]:
    """Promote to (B, 3, 3), (B, 3), (B, P, 3); flags an unbatched call."""
    R_est, t_est, R_gt, t_gt, pts = (_t(a) for a in (R_est, t_est, R_gt, t_gt, pts))
    dtype = torch.promote_types(R_est.dtype, pts.dtype)
    R_est, t_est, R_gt, t_gt, pts = (a.to(dtype) for a in (R_est, t_est, R_gt, t_gt, pts))
    single = R_est.dim() == 2
    if single:
        R_est, R_gt = R_est[None], R_gt[None]
        t_est, t_gt = t_est.reshape(1, 3), t_gt.reshape(1, 3)
    t_est, t_gt = t_est.reshape(-1, 3), t_gt.reshape(-1, 3)
    B = R_est.shape[0]
    if R_est.shape[-2:] != (3, 3) or R_gt.shape != R_est.shape:
        raise ValueError(
            f"R_est and R_gt must both be (B, 3, 3), got {tuple(R_est.shape)} and "
            f"{tuple(R_gt.shape)}"
        )
    if t_est.shape[0] != B or t_gt.shape[0] != B:
        raise ValueError(
            f"t_est and t_gt must be (B, 3) with B={B}, got {t_est.shape}, {t_gt.shape}"
        )
    if pts.dim() == 2:
        pts = pts[None].expand(B, -1, -1)
    if pts.dim() != 3 or pts.shape[-1] != 3 or pts.shape[0] != B:
        raise ValueError(f"pts must be (P, 3) or (B={B}, P, 3), got {tuple(pts.shape)}")
    return R_est, t_est, R_gt, t_gt, pts, single


def _transform(pts: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    return pts @ R.transpose(-1, -2) + t[:, None, :]  # (B, P, 3)


def add(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike
) -> torch.Tensor:
    """Average Distance of model points, ADD (Hinterstoisser et al.; thesis eq. 4.4).

    ``mean_i ||(R_est x_i + t_est) - (R_gt x_i + t_gt)||_2`` (bop_toolkit ``add``).

    Args:
        R_est, R_gt: (B, 3, 3) rotations model to camera (or (3, 3)).
        t_est, t_gt: (B, 3) translations model to camera, mm (or (3,) / (3, 1)).
        pts: (P, 3) model points shared by the batch or (B, P, 3), mm.

    Returns:
        (B,) errors, mm (a 0-dim tensor for an unbatched call).
    """
    R_est, t_est, R_gt, t_gt, pts, single = _batch_pose(R_est, t_est, R_gt, t_gt, pts)
    e = (_transform(pts, R_est, t_est) - _transform(pts, R_gt, t_gt)).norm(dim=-1).mean(-1)
    return e[0] if single else e


def adi(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike
) -> torch.Tensor:
    """Average Distance of model points for objects with Indistinguishable views, ADD-S.

    ``mean_{x1} min_{x2} ||(R_est x2 + t_est) - (R_gt x1 + t_gt)||_2`` (bop_toolkit ``adi``:
    for every ground-truth point, the distance to the nearest estimated point; thesis
    eq. 4.5). Exact pairwise distances (``torch.cdist`` without the matmul shortcut),
    computed in batch chunks to bound memory.

    Args:
        as :func:`add`.

    Returns:
        (B,) errors, mm; always ``<= add``.
    """
    R_est, t_est, R_gt, t_gt, pts, single = _batch_pose(R_est, t_est, R_gt, t_gt, pts)
    p_est = _transform(pts, R_est, t_est)  # (B, P, 3)
    p_gt = _transform(pts, R_gt, t_gt)  # (B, P, 3)
    P = pts.shape[1]
    step = max(1, _CDIST_CHUNK // max(1, P * P))
    out = []
    for s in range(0, p_est.shape[0], step):
        d = torch.cdist(
            p_gt[s : s + step], p_est[s : s + step], compute_mode="donot_use_mm_for_euclid_dist"
        )  # (b, P_gt, P_est)
        out.append(d.amin(dim=-1).mean(dim=-1))
    e = torch.cat(out)
    return e[0] if single else e


#: The parts of a pose estimate :func:`add_parts` scores alone.
ADD_PARTS = ("rot", "xy", "z")


def add_parts(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike
) -> dict[str, torch.Tensor]:
    """ADD of each part of an estimate alone, the other parts set to the truth: where an
    estimate's error comes from.

    Args:
        as :func:`add`.

    Returns:
        per :data:`ADD_PARTS` name, (B,) mm: ``rot`` (R_est with t_gt), ``xy`` (R_gt, t_est's
        x and y with t_gt's depth, camera frame), ``z`` (R_gt, t_gt's x and y with t_est's
        depth).
    """
    R_est, t_est, R_gt, t_gt, pts, single = _batch_pose(R_est, t_est, R_gt, t_gt, pts)
    xy = torch.cat([t_est[:, :2], t_gt[:, 2:]], dim=1)
    z = torch.cat([t_gt[:, :2], t_est[:, 2:]], dim=1)
    out = {
        "rot": add(R_est, t_gt, R_gt, t_gt, pts),
        "xy": add(R_gt, xy, R_gt, t_gt, pts),
        "z": add(R_gt, z, R_gt, t_gt, pts),
    }
    return {k: v[0] for k, v in out.items()} if single else out


def add_sym(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts: ArrayLike,
    symmetric: ArrayLike,
) -> torch.Tensor:
    """ADD(-S): ADD for non-symmetric objects, ADD-S (:func:`adi`) for symmetric ones.

    Args:
        as :func:`add`, plus ``symmetric``: (B,) bool, True where the object is symmetric.

    Returns:
        (B,) errors, mm.
    """
    sym = _t(symmetric, torch.bool).reshape(-1)
    e_add = add(R_est, t_est, R_gt, t_gt, pts).reshape(-1)
    if sym.shape != e_add.shape:
        raise ValueError(f"symmetric must be (B={e_add.shape[0]},), got {tuple(sym.shape)}")
    if not bool(sym.any()):
        return e_add
    e_adi = adi(R_est, t_est, R_gt, t_gt, pts).reshape(-1)
    return torch.where(sym.to(e_add.device), e_adi, e_add)


def _symmetry_reduced(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts: ArrayLike,
    sym_R: ArrayLike,
    sym_t: ArrayLike,
    over_points: str,
) -> torch.Tensor:
    """``min_s reduce_i ||(R_est x_i + t_est) - (R_gt (R_s x_i + t_s) + t_gt)||_2`` with
    ``reduce`` the mean or max over points (shapes as :func:`add_min_over_symmetries`)."""
    R_est, t_est, R_gt, t_gt, pts, single = _batch_pose(R_est, t_est, R_gt, t_gt, pts)
    B, P = pts.shape[:2]
    sR, st = _t(sym_R, pts.dtype), _t(sym_t, pts.dtype)
    if sR.dim() == 3:
        sR, st = sR[None].expand(B, -1, -1, -1), st[None].expand(B, -1, -1)
    if sR.dim() != 4 or sR.shape[0] != B or sR.shape[2:] != (3, 3) or st.shape != sR.shape[:3]:
        raise ValueError(
            f"sym_R, sym_t must be (T, 3, 3), (T, 3) or (B={B}, T, 3, 3), (B, T, 3), got "
            f"{tuple(sR.shape)} and {tuple(st.shape)}"
        )
    p_est = _transform(pts, R_est, t_est)  # (B, P, 3)
    step = max(1, _CDIST_CHUNK // max(1, sR.shape[1] * P * 3))
    out = []
    for s in range(0, B, step):
        b = slice(s, s + step)
        p_sym = pts[b, None] @ sR[b].transpose(-1, -2) + st[b, :, None]  # (b, T, P, 3)
        p_gt = p_sym @ R_gt[b, None].transpose(-1, -2) + t_gt[b, None, None]  # (b, T, P, 3)
        d = (p_gt - p_est[b, None]).norm(dim=-1)  # (b, T, P)
        d = d.mean(dim=-1) if over_points == "mean" else d.amax(dim=-1)  # (b, T)
        out.append(d.amin(dim=-1))
    e = torch.cat(out)
    return e[0] if single else e


def add_min_over_symmetries(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts: ArrayLike,
    sym_R: ArrayLike,
    sym_t: ArrayLike,
) -> torch.Tensor:
    """ADD to the closest symmetric equivalent of the ground truth.

    ``min_s mean_i ||(R_est x_i + t_est) - (R_gt (R_s x_i + t_s) + t_gt)||_2`` over the
    object's symmetry transforms (``ObjectModel.symmetry_transformations``, identity
    included). Unlike ADD-S (:func:`adi`), which matches each point to its nearest
    neighbour whatever the object, this keeps point correspondences and forgives only the
    listed symmetries; it is zero for a pose rotated by one of them. With only the
    identity it is :func:`add`.

    Args:
        as :func:`add`, plus
        sym_R: (T, 3, 3) symmetry rotations shared by the batch, or (B, T, 3, 3) (pad
            with identities for objects with fewer transforms).
        sym_t: (T, 3) or (B, T, 3) symmetry translations, mm.

    Returns:
        (B,) errors, mm (0-dim for an unbatched call).
    """
    return _symmetry_reduced(R_est, t_est, R_gt, t_gt, pts, sym_R, sym_t, "mean")


def mssd(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts: ArrayLike,
    sym_R: ArrayLike,
    sym_t: ArrayLike,
) -> torch.Tensor:
    """Maximum Symmetry-aware Surface Distance (BOP; bop_toolkit ``mssd``).

    ``min_s max_i ||(R_est x_i + t_est) - (R_gt (R_s x_i + t_s) + t_gt)||_2``.

    Args:
        as :func:`add_min_over_symmetries`.

    Returns:
        (B,) errors, mm.
    """
    return _symmetry_reduced(R_est, t_est, R_gt, t_gt, pts, sym_R, sym_t, "max")


def iou(box_a_xyxy: ArrayLike, box_b_xyxy: ArrayLike) -> torch.Tensor:
    """Intersection over Union of axis-aligned boxes (thesis eq. 4.3).

    Args:
        box_a_xyxy, box_b_xyxy: (B, 4) or (4,) boxes ``(left, top, right, bottom)``, px.

    Returns:
        (B,) IoU in [0, 1] (0 where the union is empty); 0-dim for unbatched boxes.
    """
    a, b = _t(box_a_xyxy), _t(box_b_xyxy)
    if a.shape[-1] != 4 or b.shape[-1] != 4:
        raise ValueError(f"boxes must be (..., 4) xyxy, got {tuple(a.shape)} and {tuple(b.shape)}")
    wh = (torch.minimum(a[..., 2:], b[..., 2:]) - torch.maximum(a[..., :2], b[..., :2])).clamp(
        min=0
    )
    inter = wh[..., 0] * wh[..., 1]
    area_a = (a[..., 2:] - a[..., :2]).clamp(min=0).prod(-1)
    area_b = (b[..., 2:] - b[..., :2]).clamp(min=0).prod(-1)
    union = area_a + area_b - inter
    return torch.where(union > 0, inter / union.clamp(min=torch.finfo(union.dtype).tiny), 0.0)


def accuracy_within(
    errors_mm: ArrayLike, diameters_mm: ArrayLike | float, frac: float = 0.1
) -> float:
    """Fraction of poses whose ADD(-S) error is below ``frac`` of the object diameter.

    The usual "ADD(-S) < 0.1 d" accuracy (Hinterstoisser et al.; BOP's ``add``/``adi``
    correctness with ``th = 0.1``), strict inequality.

    Args:
        errors_mm: (N,) errors, mm.
        diameters_mm: (N,) or scalar object diameters, mm.
        frac: threshold as a fraction of the diameter, > 0.

    Returns:
        accuracy in [0, 1] (NaN for no errors).
    """
    if not frac > 0:
        raise ValueError(f"frac must be > 0, got {frac}")
    e = _t(errors_mm).reshape(-1)
    d = _t(diameters_mm, e.dtype)
    if e.numel() == 0:
        return math.nan
    return float((e < frac * d).to(torch.float64).mean())


def auc(errors_mm: ArrayLike, max_threshold_mm: float = 100.0, n_steps: int | None = None) -> float:
    """Area under the accuracy-threshold curve from 0 to ``max_threshold_mm``, in [0, 1].

    The PoseCNN / YCB-Video "AUC of ADD(-S)" (thresholds up to 10 cm).

    With ``n_steps=None`` (default) this is PoseCNN's ``VOCap`` verbatim
    (``YCB_Video_toolbox/evaluate_poses_keyframe.m``, here in mm): with the errors
    ``d_1 <= ... <= d_k <= max`` sorted (larger or non-finite errors are failures) and
    ``n`` errors in all, the accuracy ``i / n`` is held over ``(d_{i-1}, d_i]`` and ``k / n``
    over ``(d_k, max]``, integrated and divided by ``max``. (VOCap takes the accuracy at the
    right end of each interval, so it exceeds the exact area of the empirical curve by at
    most ``1 / n``.) With an integer ``n_steps`` the curve ``acc(tau) = mean(e <= tau)`` is
    instead sampled at ``tau_j = j max / n_steps, j = 1..n_steps`` and averaged (a right
    Riemann sum, as several Python re-implementations do).

    Args:
        errors_mm: (N,) errors, mm.
        max_threshold_mm: upper threshold, mm (> 0).
        n_steps: ``None`` for PoseCNN's VOCap, else the number of sampled thresholds.

    Returns:
        AUC in [0, 1]: 1 when every error is 0, 0 when every error exceeds the threshold
        (NaN for no errors).
    """
    if not max_threshold_mm > 0:
        raise ValueError(f"max_threshold_mm must be > 0, got {max_threshold_mm}")
    if n_steps is not None and n_steps < 1:
        raise ValueError(f"n_steps must be >= 1 or None, got {n_steps}")
    e = _t(errors_mm, torch.float64).reshape(-1)
    n = e.numel()
    if n == 0:
        return math.nan
    e = torch.where(torch.isnan(e), torch.inf, e)
    if n_steps is not None:
        taus = torch.arange(1, n_steps + 1, dtype=torch.float64) * (max_threshold_mm / n_steps)
        acc = (e[None, :] <= taus[:, None]).to(torch.float64).mean(dim=1)
        return float(acc.mean())
    d = torch.sort(e[e <= max_threshold_mm]).values  # (k,)
    k = d.numel()
    edges = torch.cat([d.new_zeros(1), d, d.new_full((1,), max_threshold_mm)])  # (k + 2,)
    widths = edges[1:] - edges[:-1]  # (k + 1,)
    heights = torch.cat([torch.arange(1, k + 1, dtype=torch.float64), d.new_full((1,), k)]) / n
    return float((widths * heights).sum() / max_threshold_mm)
