"""DeepIM's disentangled translation (thesis eq. 2.5).

``vx = fx (x_cur / z_cur - x_prev / z_prev)``, ``vy = fy (...)`` in pixels and
``vz = log(z_prev / z_cur)`` (unitless). Translations in millimetres.
"""

from __future__ import annotations

import torch

from swifttrack.geometry._boxes import MAX_LOG_SCALE


def encode_translation(t_prev: torch.Tensor, t_cur: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Disentangled translation change from t-k to t.

    Args:
        t_prev: (B, 3) translation model to camera at t-k, mm.
        t_cur: (B, 3) translation model to camera at t, mm.
        K: (B, 3, 3) intrinsics (fx = K[0, 0], fy = K[1, 1]).

    Returns:
        (B, 3) ``(vx px, vy px, vz)``.
    """
    fx, fy = K[:, 0, 0], K[:, 1, 1]
    vx = fx * (t_cur[:, 0] / t_cur[:, 2] - t_prev[:, 0] / t_prev[:, 2])
    vy = fy * (t_cur[:, 1] / t_cur[:, 2] - t_prev[:, 1] / t_prev[:, 2])
    vz = torch.log(t_prev[:, 2] / t_cur[:, 2])
    return torch.stack([vx, vy, vz], dim=-1)


def decode_translation(t_prev: torch.Tensor, v: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Apply a disentangled translation change; inverse of :func:`encode_translation`,
    exact for depth ratios below e^``MAX_LOG_SCALE`` (``vz`` is clamped, so no output of
    an untrained network sends the object to infinity or behind the camera). A zero change
    returns ``t_prev`` exactly (no rounding).

    Args:
        t_prev: (B, 3) translation at t-k, mm.
        v: (B, 3) ``(vx px, vy px, vz)``.
        K: (B, 3, 3) intrinsics.

    Returns:
        (B, 3) translation at t, mm.
    """
    fx, fy = K[:, 0, 0], K[:, 1, 1]
    z_cur = t_prev[:, 2] * torch.exp(-v[:, 2].clamp(-MAX_LOG_SCALE, MAX_LOG_SCALE))
    # x_cur = (vx / fx + x_prev / z_prev) * z_cur, ordered so that a zero change returns
    # t_prev bit for bit (z_cur / z_prev == 1): holding a pose through many frames must
    # not drift by rounding.
    scale = z_cur / t_prev[:, 2]
    x_cur = t_prev[:, 0] * scale + v[:, 0] / fx * z_cur
    y_cur = t_prev[:, 1] * scale + v[:, 1] / fy * z_cur
    return torch.stack([x_cur, y_cur, z_cur], dim=-1)
