"""Object symmetries as BOP lists them, and the pose set they induce (bop_toolkit's
``misc.get_symmetry_transformations``).

A symmetry is a model-frame transform ``x -> R_s x + t_s`` that maps the model onto
itself: a pose ``(R, t)`` and ``(R R_s, R t_s + t)`` show the same image. Translations are
in mm.
"""

from __future__ import annotations

import math

import numpy as np


def axis_angle_to_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` (radians) about the unit ``axis`` (3,) (Rodrigues)."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def symmetry_transformations(
    discrete: np.ndarray,
    axes: np.ndarray,
    offsets_mm: np.ndarray,
    max_sym_disc_step: float = 0.01,
) -> tuple[np.ndarray, np.ndarray]:
    """Every symmetry transform of an object, continuous ones sampled.

    As bop_toolkit's ``get_symmetry_transformations``: the identity and each discrete
    symmetry, each composed with every sampled rotation about every continuous axis
    ``R_c x + (offset - R_c offset)``. A continuous symmetry is sampled in
    ``ceil(pi / max_sym_disc_step)`` equal steps, so the model point furthest from the
    axis moves at most ``max_sym_disc_step`` diameters between neighbours. Unlike
    bop_toolkit, the identity rotation is kept among the sampled ones (a ground-truth pose
    then has error exactly 0).

    Args:
        discrete: (S, 4, 4) row-major model-frame transforms, translation in mm.
        axes: (C, 3) unit axes of continuous symmetries, model frame.
        offsets_mm: (C, 3) a point on each axis, mm.
        max_sym_disc_step: sampling of continuous symmetries, fraction of the diameter.

    Returns:
        ``(R, t)``: (T, 3, 3) rotations and (T, 3) translations in mm, the identity first.
    """
    if not max_sym_disc_step > 0:
        raise ValueError(f"max_sym_disc_step must be > 0, got {max_sym_disc_step!r}")
    R_d = np.concatenate([np.eye(3)[None], np.asarray(discrete, np.float64)[:, :3, :3]])
    t_d = np.concatenate([np.zeros((1, 3)), np.asarray(discrete, np.float64)[:, :3, 3]])
    if not len(axes):
        return R_d, t_d
    steps = int(math.ceil(math.pi / max_sym_disc_step))
    R_c, t_c = [], []
    for axis, offset in zip(np.asarray(axes, np.float64), np.asarray(offsets_mm, np.float64)):
        for i in range(steps):
            R = axis_angle_to_matrix(axis, i * 2.0 * math.pi / steps)
            R_c.append(R)
            t_c.append(offset - R @ offset)
    R_c, t_c = np.stack(R_c), np.stack(t_c)  # (Tc, 3, 3), (Tc, 3)
    R = np.einsum("cij,djk->dcik", R_c, R_d).reshape(-1, 3, 3)  # R_c R_d
    t = (np.einsum("cij,dj->dci", R_c, t_d) + t_c[None]).reshape(-1, 3)  # R_c t_d + t_c
    return R, t
