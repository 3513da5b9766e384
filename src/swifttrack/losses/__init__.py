"""Losses of SwiftTrack and multi-task balancers.

- :func:`encode_targets` / :func:`decode_prediction`: ground truth <-> head outputs
  (``docs/DESIGN.md``).
- :class:`MultifacetedLoss` (``multifaceted``, eq. 4.6) and :class:`EssentialLoss`
  (``essential``, eq. 4.8), built by :func:`create_loss` (the registry :data:`LOSSES`);
  each is called as ``loss(out, batch) -> dict[str, Tensor]`` of unweighted named
  components and has a ``weights`` property. The batch contract (keys, shapes, units) is
  documented in :mod:`swifttrack.losses._base` and listed in :data:`BATCH_KEYS`.
- Balancers (:func:`create_balancer`, the registry :data:`BALANCERS`): ``fixed``, ``rlw``,
  ``uncertainty``, ``dwa``, ``cagrad``, ``pcgrad``, ``mgda``, ``upgrad``, ``imtlg``,
  ``dualproj``, ``alignedmtl``, ``nashmtl``; see :mod:`swifttrack.losses.balancers`.
"""

from swifttrack.losses._base import (
    BATCH_KEYS,
    LOSSES,
    TARGET_KEYS,
    PairLoss,
    batch_targets,
    check_batch,
    create_loss,
    list_losses,
    register_loss,
)
from swifttrack.losses._decode import decode_prediction, encode_targets
from swifttrack.losses.balancers import (
    BALANCERS,
    Balancer,
    ScipyCAGradWeighting,
    create_balancer,
    list_balancers,
)
from swifttrack.losses.essential import EssentialLoss
from swifttrack.losses.multifaceted import MultifacetedLoss

__all__ = [
    "BALANCERS",
    "BATCH_KEYS",
    "LOSSES",
    "TARGET_KEYS",
    "Balancer",
    "EssentialLoss",
    "MultifacetedLoss",
    "PairLoss",
    "ScipyCAGradWeighting",
    "batch_targets",
    "check_batch",
    "create_balancer",
    "create_loss",
    "decode_prediction",
    "encode_targets",
    "list_balancers",
    "list_losses",
    "register_loss",
]
