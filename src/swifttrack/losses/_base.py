"""The batch contract shared by every loss, the loss base class and the ``loss`` registry.

Batch contract
--------------
Every loss is called as ``loss(out, batch) -> dict[str, Tensor]``. ``out`` is the network's
output dict: ``centre`` (B, 2), ``size`` (B, 2), ``trans`` (B, 3), ``rot_raw`` (B, 9) and
``R_delta`` (B, 3, 3). ``batch`` is the dict produced by the data pipeline, with these keys
(``prev`` = the t-k estimate the network is conditioned on, possibly jittered; ``cur`` = the
ground truth at t):

=============  =============  ==========================================================
key            shape          meaning
=============  =============  ==========================================================
``box_prev``   (B, 4)         box at t-k the crop was built from, cxcywh, px
``box_cur``    (B, 4)         ground-truth box at t, cxcywh, px
``R_prev``     (B, 3, 3)      rotation model to camera at t-k (estimate)
``t_prev``     (B, 3)         translation model to camera at t-k (estimate), mm
``R_cur``      (B, 3, 3)      ground-truth rotation model to camera at t
``t_cur``      (B, 3)         ground-truth translation model to camera at t, mm
``K``          (B, 3, 3)      camera intrinsics, px
``crop``       (B, 4)         crop region, cxcywh, px (``geometry.crop_box_from_box``)
``corners``    (B, 8, 3)      the 8 corners of the model's 3D box, model frame, mm
``targets``    dict           ``encode_targets(box_prev, box_cur, R_prev, R_cur, t_prev,
                              t_cur, K, crop)``: ``centre``, ``size``, ``trans``,
                              ``R_delta`` (and ``rot_raw``); optional: computed when absent
=============  =============  ==========================================================

Each loss returns a dict of NAMED scalar components (unweighted), so a balancer can weight
them and a logger can record them; ``loss.weights`` gives the loss's own weights per
component, in the same order.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

from swifttrack.losses._decode import encode_targets
from swifttrack.registry import Registry

BATCH_KEYS: tuple[str, ...] = (
    "box_prev",
    "box_cur",
    "R_prev",
    "t_prev",
    "R_cur",
    "t_cur",
    "K",
    "crop",
    "corners",
)
"""Keys every loss batch must carry (``targets`` is optional)."""

TARGET_KEYS: tuple[str, ...] = ("centre", "size", "trans", "R_delta")


def check_batch(batch: Mapping[str, object], keys: tuple[str, ...] = BATCH_KEYS) -> None:
    """Fail early, naming the missing keys, when a batch breaks the contract.

    Raises:
        KeyError: a required key is missing.
    """
    missing = [k for k in keys if k not in batch]
    if missing:
        raise KeyError(
            f"loss batch is missing keys {missing}; expected {list(keys)}, got {sorted(batch)}"
        )


def batch_targets(batch: Mapping[str, torch.Tensor | dict]) -> dict[str, torch.Tensor]:
    """The encoded targets of a batch: ``batch['targets']`` or, when absent, encoded now."""
    targets = batch.get("targets")
    if targets is None:
        return encode_targets(
            batch["box_prev"],
            batch["box_cur"],
            batch["R_prev"],
            batch["R_cur"],
            batch["t_prev"],
            batch["t_cur"],
            batch["K"],
            batch["crop"],
        )
    missing = [k for k in TARGET_KEYS if k not in targets]
    if missing:
        raise KeyError(f"batch['targets'] is missing keys {missing}; expected {list(TARGET_KEYS)}")
    return targets


class PairLoss(nn.Module):
    """Base class: ``forward(out, batch) -> dict[str, Tensor]`` of unweighted components."""

    components: tuple[str, ...] = ()

    @property
    def weights(self) -> dict[str, float]:
        """The loss's own weight per component (same keys and order as ``forward``'s dict)."""
        raise NotImplementedError

    def forward(
        self, out: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor | dict]
    ) -> dict[str, torch.Tensor]:  # pragma: no cover - abstract
        raise NotImplementedError

    def weighted_sum(self, components: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """``sum_i w_i L_i`` with the loss's own weights (the thesis' eq. 4.6 / 4.8 total)."""
        return sum(w * components[k] for k, w in self.weights.items())


LOSSES: Registry[type[PairLoss]] = Registry("loss")
"""The ``loss`` group: ``conf/loss/<name>.yaml`` <-> ``loss=<name>`` <-> ``LOSSES[name]``."""

register_loss = LOSSES.register
list_losses = LOSSES.names


def create_loss(name: str, **params: float) -> PairLoss:
    """Build a registered loss by name (``conf/loss/<name>.yaml`` <-> ``loss=<name>``).

    Args:
        name: ``multifaceted`` or ``essential``.
        **params: the loss's coefficients (``alpha``, ``beta``, ... or ``theta``).

    Raises:
        ValueError: unknown name, a missing or unknown coefficient, or an invalid value.
    """
    return LOSSES.build(name, **params)
