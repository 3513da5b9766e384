"""Pure batch-first torch geometry: rotations (Cayley), DeepIM translation, boxes."""

from swifttrack.geometry._boxes import (
    box_corners_3d,
    box_from_points,
    crop_box_from_box,
    cxcywh_to_xywh,
    cxcywh_to_xyxy,
    decode_box,
    encode_box,
    project_points,
    transform_points,
    xywh_to_cxcywh,
    xywh_to_xyxy,
    xyxy_to_xywh,
)
from swifttrack.geometry._rotation import (
    axis_angle_to_rotation,
    cayley,
    cayley_skew,
    random_rotation_small,
    raw_from_rotation,
    relative_rotation,
    rotation_angle,
    rotation_from_raw,
    skew,
)
from swifttrack.geometry._translation import decode_translation, encode_translation

__all__ = [
    "axis_angle_to_rotation",
    "box_corners_3d",
    "box_from_points",
    "cayley",
    "cayley_skew",
    "crop_box_from_box",
    "cxcywh_to_xywh",
    "cxcywh_to_xyxy",
    "decode_box",
    "decode_translation",
    "encode_box",
    "encode_translation",
    "project_points",
    "random_rotation_small",
    "raw_from_rotation",
    "relative_rotation",
    "rotation_angle",
    "rotation_from_raw",
    "skew",
    "transform_points",
    "xywh_to_cxcywh",
    "xywh_to_xyxy",
    "xyxy_to_xywh",
]
