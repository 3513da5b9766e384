"""Backbone registry (timm-like), backbones, and the SwiftTrack network.

Registries (:mod:`swifttrack.registry`): :data:`BACKBONES` (the ``backbone`` group) and
:data:`MODELS` (the ``model`` group). Registered backbones: ``flownets`` (FlowNetSimple
conv1..conv6_1), ``lightflow`` (Light Flow encoder), ``vgg16`` (VGG16's 13 convs). See
``_registry`` for the feature contract (``num_chs``, ``reduction``, ``min_input_size``,
``out_spatial``).
"""

from swifttrack.models._registry import (
    BACKBONES,
    create_backbone,
    list_backbones,
    register_backbone,
    scale_channels,
)
from swifttrack.models.flownets import (
    FlowNetSEncoder,
    FlowNetSFull,
    flownets_full_parameter_count,
    load_flownets_checkpoint,
)
from swifttrack.models.lightflow import LightFlowEncoder
from swifttrack.models.lost import LostDetector, with_lost
from swifttrack.models.swifttrack import (
    HEAD_SLICES,
    HEADS,
    MODELS,
    SwiftTrack,
    count_macs,
    model_preset,
    model_summary,
)
from swifttrack.models.vgg16 import VGG16Features

__all__ = [
    "BACKBONES",
    "HEAD_SLICES",
    "HEADS",
    "MODELS",
    "FlowNetSEncoder",
    "FlowNetSFull",
    "LightFlowEncoder",
    "LostDetector",
    "SwiftTrack",
    "VGG16Features",
    "count_macs",
    "create_backbone",
    "flownets_full_parameter_count",
    "list_backbones",
    "with_lost",
    "load_flownets_checkpoint",
    "model_preset",
    "model_summary",
    "register_backbone",
    "scale_channels",
]
