"""Rotations: the Cayley transform used by SwiftTrack's rotation head, and small
random rotations for jitter augmentation; Rodrigues and the rotation angle come from
RoMa (``roma``).

All functions are batch-first torch functions; angles are in radians.
"""

from __future__ import annotations

import roma
import torch


def skew(v: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric (cross-product) matrices of vectors.

    Args:
        v: (..., 3) vectors.

    Returns:
        (..., 3, 3) matrices ``[v]_x`` with ``[v]_x @ u == cross(v, u)``.
    """
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*v.shape[:-1], 3, 3)


def cayley(A: torch.Tensor) -> torch.Tensor:
    """Cayley transform ``A^C = (I - A)(I + A)^-1`` (thesis eq. 2.6).

    The transform is its own inverse; it maps skew-symmetric matrices to rotations
    (excluding rotations by pi) and rotations back to skew-symmetric matrices.

    Args:
        A: (..., 3, 3) matrices with ``I + A`` invertible.

    Returns:
        (..., 3, 3) transformed matrices.
    """
    eye = torch.eye(3, dtype=A.dtype, device=A.device).expand_as(A)
    # (I - A)(I + A)^-1: I - A and (I + A)^-1 commute, so solve (I + A) X = (I - A).
    return torch.linalg.solve(eye + A, eye - A)


def cayley_skew(a: torch.Tensor) -> torch.Tensor:
    """Cayley transform of the skew-symmetric matrix ``[a]_x``, in closed form.

    ``(I - A)(I + A)^-1 = ((1 - |a|^2) I - 2 A + 2 a a^T) / (1 + |a|^2)`` for ``A = [a]_x``
    (from ``(I + A)^-1 = (I - A + a a^T) / (1 + |a|^2)`` and ``A a = 0``): the same values as
    :func:`cayley` without a linear solve, so it compiles into one fused kernel.

    Args:
        a: (..., 3) vectors.

    Returns:
        (..., 3, 3) rotations with det +1 (angle ``2 atan |a|``).
    """
    n2 = (a * a).sum(-1)[..., None, None]  # (..., 1, 1)
    eye = torch.eye(3, dtype=a.dtype, device=a.device)
    outer = a[..., :, None] * a[..., None, :]  # (..., 3, 3)
    return ((1.0 - n2) * eye - 2.0 * skew(a) + 2.0 * outer) / (1.0 + n2)


def rotation_from_raw(raw: torch.Tensor) -> torch.Tensor:
    """The rotation head's 9 raw outputs as a proper rotation (thesis 2.2.3).

    The 9 values are read row-major as a 3x3 matrix ``M``; its skew-symmetric part
    ``A = (M - M^T) / 2`` is mapped to a rotation by the Cayley transform
    ``R = (I - A)(I + A)^-1``. ``I + A`` is always invertible for skew-symmetric ``A``
    (its eigenvalues are ``1`` and ``1 +- i|a|``), so every output of the head is a
    rotation, differentiable everywhere, with ``raw = 0`` giving the identity.

    Args:
        raw: (B, 9) raw head outputs.

    Returns:
        (B, 3, 3) rotations with det +1.
    """
    M = raw.reshape(-1, 3, 3)
    # A = (M - M^T) / 2 = [a]_x with a = (A_21, A_02, A_10).
    a = 0.5 * torch.stack(
        [M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]], -1
    )
    return cayley_skew(a)  # (B, 3, 3), = cayley(A)


def raw_from_rotation(R: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`rotation_from_raw` for rotations with angle below pi.

    Args:
        R: (B, 3, 3) rotations.

    Returns:
        (B, 9) skew-symmetric matrices ``cayley(R)`` flattened row-major; feeding them
        to :func:`rotation_from_raw` returns ``R``.
    """
    return cayley(R).reshape(-1, 9)


def axis_angle_to_rotation(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula (``roma.rotvec_to_rotmat``; first order below 1e-6 rad).

    Args:
        axis_angle: (..., 3) rotation vectors, angle in radians as the norm.

    Returns:
        (..., 3, 3) rotations.
    """
    return roma.rotvec_to_rotmat(axis_angle)


def rotation_angle(R: torch.Tensor) -> torch.Tensor:
    """Rotation angle of rotation matrices: the geodesic distance to the identity
    (``roma.rotmat_geodesic_distance``, ``2 asin(||R - I||_F / (2 sqrt 2))``, which keeps
    small angles exact where ``arccos((tr R - 1) / 2)`` loses them to rounding).

    Args:
        R: (..., 3, 3) rotations.

    Returns:
        (...,) angles in radians, in [0, pi].
    """
    eye = torch.eye(3, dtype=R.dtype, device=R.device).expand_as(R)
    return roma.rotmat_geodesic_distance(R, eye)


def random_rotation_small(
    n: int, max_angle_rad: float, generator: torch.Generator | None = None, dtype=torch.float64
) -> torch.Tensor:
    """Random rotations about uniformly random axes with angle ``U(0, max_angle_rad)``.

    This is the jitter of thesis eq. 4.12 done as a proper rotation (not noise added to
    matrix entries).

    Args:
        n: number of rotations B.
        max_angle_rad: largest angle, radians.
        generator: torch RNG for reproducibility.

    Returns:
        (B, 3, 3) rotations.
    """
    axis = torch.randn(n, 3, generator=generator, dtype=dtype)
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    angle = torch.rand(n, 1, generator=generator, dtype=dtype) * max_angle_rad
    return axis_angle_to_rotation(axis * angle)


def relative_rotation(R_prev: torch.Tensor, R_cur: torch.Tensor) -> torch.Tensor:
    """``R_delta = R_cur R_prev^T`` so that ``R_cur = R_delta R_prev`` (thesis eq. 2.2).

    Args:
        R_prev: (B, 3, 3) rotation model to camera at t-k.
        R_cur: (B, 3, 3) rotation model to camera at t.

    Returns:
        (B, 3, 3) relative rotation in camera-parallel axes.
    """
    return R_cur @ R_prev.transpose(-1, -2)
