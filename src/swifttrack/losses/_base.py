"""The batch contract shared by every loss, the loss base class and the loss registry.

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

import math
from collections.abc import Callable, Mapping

import torch
from torch import nn

from swifttrack.losses._decode import encode_targets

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


def check_weight(key: str, value: float, low: float = 0.0, high: float = math.inf) -> float:
    """Validate a loss coefficient ``loss.<key>``; returns it as a float.

    Raises:
        ValueError: naming ``loss.<key>``, the range and the bad value.
    """
    value = float(value)
    if not math.isfinite(value) or value < low or value > high:
        if math.isinf(high):
            raise ValueError(f"loss.{key} must be >= {low:g}, got {value:g}")
        raise ValueError(f"loss.{key} must be in [{low:g}, {high:g}], got {value:g}")
    return value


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


_LOSSES: dict[str, type[PairLoss]] = {}


def register_loss(name: str) -> Callable[[type[PairLoss]], type[PairLoss]]:
    """Class decorator adding a loss to the registry under ``name``."""

    def deco(cls: type[PairLoss]) -> type[PairLoss]:
        if name in _LOSSES:
            raise ValueError(f"loss {name!r} is already registered")
        _LOSSES[name] = cls
        return cls

    return deco


def check_params(group: str, name: str, cls: type, params: Mapping[str, object]) -> None:
    """The settings ``params`` of ``<group>=<name>`` are the ones ``cls`` takes, none missing.

    The defaults live in ``conf/<group>/<name>.yaml`` only, so a constructor's settings are
    required arguments; this names what is missing or unknown instead of a ``TypeError``.

    Raises:
        ValueError: naming the group, the missing or unknown keys and the config file.
    """
    import inspect

    sig = inspect.signature(cls.__init__)
    skip = {"self", "n_tasks", "weights"}
    known = [p for p in sig.parameters.values() if p.name not in skip]
    required = [p.name for p in known if p.default is inspect.Parameter.empty]
    missing = [k for k in required if k not in params]
    unknown = sorted(set(params) - {p.name for p in known})
    if missing or unknown:
        raise ValueError(
            f"{group} {name!r}: missing settings {missing}, unknown settings {unknown} "
            f"(takes {[p.name for p in known]}; conf/{group}/{name}.yaml holds the defaults)"
        )


def list_losses() -> list[str]:
    """Names accepted by :func:`create_loss`."""
    return sorted(_LOSSES)


def create_loss(name: str, **params: float) -> PairLoss:
    """Build a registered loss by name (``conf/loss/<name>.yaml`` <-> ``loss=<name>``).

    Args:
        name: ``multifaceted`` or ``essential``.
        **params: the loss's coefficients (``alpha``, ``beta``, ... or ``theta``).

    Raises:
        ValueError: unknown name, a missing or unknown coefficient, or an invalid value.
    """
    if name not in _LOSSES:
        raise ValueError(f"loss name must be one of {list_losses()}, got {name!r}")
    check_params("loss", name, _LOSSES[name], params)
    return _LOSSES[name](**params)
