"""Backbone registry keyed by name (timm-like), and the feature contract.

Every registered backbone is an ``nn.Module`` built by ``fn(in_chs=..., width=..., **kw)``
that maps ``(B, in_chs, S, S)`` images to ``(B, num_chs, S / reduction, S / reduction)``
features and exposes the feature contract:

- ``num_chs``: output channels;
- ``reduction``: total stride (input size / feature size);
- ``min_input_size``: smallest accepted input side, px (equal to ``reduction``);
- ``out_spatial(input_size) -> int``: feature side for an input side, raising
  ``ValueError`` (naming the backbone and the accepted sizes) for sizes it rejects.

The registry key, the config file name (``conf/backbone/<name>.yaml``) and the
command-line value (``backbone=<name>``) are one word.
"""

from __future__ import annotations

from collections.abc import Callable

from torch import nn

from swifttrack.registry import Registry, check_positive

BACKBONES: Registry[Callable[..., nn.Module]] = Registry("backbone")
"""The ``backbone`` group: ``conf/backbone/<name>.yaml`` <-> ``backbone=<name>``."""

register_backbone = BACKBONES.register
list_backbones = BACKBONES.names


#: Keys of a ``backbone`` config node that say how the trunk starts, not how it is built.
TRUNK_START_KEYS = ("init", "checkpoint", "pretrain_lr", "pretrain_steps")


def backbone_settings(node: object) -> dict[str, object]:
    """The constructor settings of a ``backbone`` config node: everything but ``name`` and
    :data:`TRUNK_START_KEYS` (flownets' ``batchnorm``; none for the others)."""
    from swifttrack.registry import _plain

    return {k: v for k, v in _plain(node).items() if k not in ("name", *TRUNK_START_KEYS)}


def create_backbone(name: str, in_chs: int = 6, width: float = 1.0, **kw: object) -> nn.Module:
    """Build a registered backbone.

    Args:
        name: registry key, one of :func:`list_backbones`.
        in_chs: input channels (6: previous and current RGB crops, previous first).
        width: channel multiplier applied to every conv (rounded to a multiple of 8, min 8);
            the config's ``model.width``.
        **kw: backbone-specific options (e.g. ``batchnorm`` for ``flownets``).

    Returns:
        The backbone module, with ``num_chs``, ``reduction``, ``min_input_size`` and
        ``out_spatial``.

    Raises:
        ValueError: unknown ``name`` (the message lists the registered names) or a
            non-positive ``width`` (``model.width must be > 0``).
    """
    width = check_positive("model.width", width)
    return BACKBONES.from_config({"name": name, **kw}, in_chs=in_chs, width=width)


def scale_channels(chs: int, width: float, divisor: int = 8) -> int:
    """Channels scaled by a width multiplier, rounded to a multiple of ``divisor``.

    Args:
        chs: channels at width 1.0.
        width: multiplier.
        divisor: rounding multiple and minimum.

    Returns:
        ``max(divisor, round(chs * width / divisor) * divisor)``; ``chs`` unchanged at 1.0.
    """
    if width == 1.0:
        return chs
    return max(divisor, int(round(chs * width / divisor)) * divisor)


class FeatureContractMixin:
    """``out_spatial`` / ``min_input_size`` for backbones whose only constraint is that
    the input side is a positive multiple of ``reduction``.

    Subclasses set ``backbone_name``, ``num_chs`` and ``reduction``.
    """

    backbone_name: str
    num_chs: int
    reduction: int

    @property
    def min_input_size(self) -> int:
        """Smallest accepted input side, px."""
        return self.reduction

    def out_spatial(self, input_size: int) -> int:
        """Feature-map side for a square input side.

        Args:
            input_size: input side S, px.

        Returns:
            ``S // reduction``.

        Raises:
            ValueError: ``S`` is not a positive multiple of ``reduction``.
        """
        r = self.reduction
        if input_size < r or input_size % r != 0:
            raise ValueError(
                f"Backbone {self.backbone_name!r} (total stride {r}) accepts input sizes that "
                f"are positive multiples of {r} ({r}, {2 * r}, {3 * r}, ...), "
                f"but got {input_size=}."
            )
        return input_size // r
