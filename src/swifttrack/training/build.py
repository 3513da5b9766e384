"""One way from a training config to its objects: each built by its group's registry.

``cfg.model`` -> :data:`swifttrack.models.MODELS` (with ``backbone.name`` and
``input_size``), ``cfg.loss`` -> :data:`swifttrack.losses.LOSSES`, ``cfg.balancer`` ->
:data:`swifttrack.losses.BALANCERS` (with the loss's own weights). A constructor checks
its settings and :meth:`swifttrack.registry.Registry.from_config` names the config key of
an impossible one, so :func:`validate` checks a training config by building its objects
(the network on the meta device: no memory, no time) after
:func:`swifttrack.config.validate` has checked the groups that build none.
"""

from __future__ import annotations

import logging

import torch
from omegaconf import DictConfig

from swifttrack import config
from swifttrack.losses import BALANCERS, LOSSES, Balancer, PairLoss
from swifttrack.models import MODELS, SwiftTrack
from swifttrack.models._registry import backbone_settings

log = logging.getLogger(__name__)


def build_model(cfg: DictConfig) -> SwiftTrack:
    """The network of ``model=<name>`` on ``backbone=<name>`` for ``input_size`` crops.

    Raises:
        ValueError: ``model.width`` not > 0, or an input size the backbone cannot take.
    """
    return MODELS.from_config(
        cfg.model, str(cfg.backbone.name), int(cfg.input_size), **backbone_settings(cfg.backbone)
    )


def build_loss(cfg: DictConfig) -> PairLoss:
    """The loss of ``loss=<name>`` with its settings (``loss.theta``, ...).

    Raises:
        ValueError: naming the ``loss.<key>`` that is missing, unknown or impossible.
    """
    return LOSSES.from_config(cfg.loss)


def build_balancer(cfg: DictConfig, loss: PairLoss) -> Balancer:
    """The balancer of ``balancer=<name>``, over ``loss``'s components and own weights.

    Raises:
        ValueError: naming the ``balancer.<key>`` that is missing, unknown or impossible.
        ImportError: an optional dependency is missing (``nashmtl``: cvxpy).
    """
    return BALANCERS.from_config(cfg.balancer, len(loss.weights), loss.weights)


def validate(cfg: DictConfig) -> None:
    """Fail on the first impossible value of a training config, naming its key, before
    anything is generated or trained (``hydra.callbacks.validate`` and :func:`train` run it).

    Raises:
        ValueError: an impossible value.
    """
    config.validate(cfg)
    with torch.device("meta"):
        build_model(cfg)
    loss = build_loss(cfg)
    try:
        build_balancer(cfg, loss)
    except ImportError as err:  # a missing package, not a value: train() raises it, before a run
        log.debug("balancer %s not built: %s", cfg.balancer.name, err)
