"""The 21 YCB-Video objects (BOP ``ycbv``) and the two YCB-Video cameras.

Values come from the BOP ycbv ``models_info.json`` (diameters, model box sizes) and the
YCB-Video camera calibration. Lengths in millimetres, intrinsics in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "YCBV_CROP_STATS",
    "YCBV_HEIGHT",
    "YCBV_K",
    "YCBV_K_CAM2",
    "YCBV_OBJECTS",
    "YCBV_VIDEO_OBJECTS",
    "YCBV_WIDTH",
    "YcbvObject",
    "ycbv_object",
]


@dataclass(frozen=True)
class YcbvObject:
    """One YCB-Video object as listed in BOP ``ycbv``.

    Attributes:
        obj_id: BOP object id, 1..21.
        name: YCB name, e.g. ``"004_sugar_box"``.
        diameter_mm: Model diameter (largest distance between two model points), mm.
        size_mm: Axis-aligned model box size ``(size_x, size_y, size_z)``, mm.
        symmetric: True if BOP lists symmetries (discrete or continuous) for the model.
        adds_in_posecnn: True if PoseCNN's evaluation scores the object with ADD-S.
    """

    obj_id: int
    name: str
    diameter_mm: float
    size_mm: tuple[float, float, float]
    symmetric: bool
    adds_in_posecnn: bool


YCBV_OBJECTS: tuple[YcbvObject, ...] = (
    YcbvObject(1, "002_master_chef_can", 172.063, (102.289, 102.446, 140.144), True, False),
    YcbvObject(2, "003_cracker_box", 269.573, (71.73, 163.977, 213.486), False, False),
    YcbvObject(3, "004_sugar_box", 198.377, (49.544, 94.048, 176.015), False, False),
    YcbvObject(4, "005_tomato_soup_can", 120.543, (67.854, 67.75, 102.037), False, False),
    YcbvObject(5, "006_mustard_bottle", 196.463, (97.15, 66.62, 191.408), False, False),
    YcbvObject(6, "007_tuna_fish_can", 89.797, (85.51, 85.614, 33.511), False, False),
    YcbvObject(7, "008_pudding_box", 142.543, (137.848, 128.791, 38.828), False, False),
    YcbvObject(8, "009_gelatin_box", 114.053, (89.355, 101.109, 30.12), False, False),
    YcbvObject(9, "010_potted_meat_can", 129.54, (102.123, 60.322, 83.637), False, False),
    YcbvObject(10, "011_banana", 197.796, (108.888, 178.412, 36.67), False, False),
    YcbvObject(11, "019_pitcher_base", 259.534, (148.997, 144.769, 242.64), False, False),
    YcbvObject(12, "021_bleach_cleanser", 259.566, (102.406, 67.712, 250.64), False, False),
    YcbvObject(13, "024_bowl", 161.922, (161.444, 161.113, 54.97), True, True),
    YcbvObject(14, "025_mug", 124.99, (116.966, 93.075, 81.384), True, False),
    YcbvObject(15, "035_power_drill", 226.17, (184.241, 187.434, 57.317), False, False),
    YcbvObject(16, "036_wood_block", 237.299, (103.951, 103.548, 205.89), True, True),
    YcbvObject(17, "037_scissors", 203.973, (96.08, 201.544, 15.716), False, False),
    YcbvObject(18, "040_large_marker", 121.365, (21.039, 120.845, 18.877), True, False),
    YcbvObject(19, "051_large_clamp", 174.746, (119.956, 171.278, 39.15), True, True),
    YcbvObject(20, "052_extra_large_clamp", 217.094, (209.794, 164.36, 36.333), True, True),
    YcbvObject(21, "061_foam_brick", 102.903, (52.63, 77.842, 51.131), True, True),
)

#: Image size of both YCB-Video cameras, px.
YCBV_WIDTH: int = 640
YCBV_HEIGHT: int = 480

#: Primary YCB-Video camera (scenes 0-59 and the synthetic data), (3, 3) px.
YCBV_K: np.ndarray = np.array(
    [[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]], dtype=np.float64
)
YCBV_K.setflags(write=False)

#: Second YCB-Video camera (scenes 60-91), (3, 3) px.
YCBV_K_CAM2: np.ndarray = np.array(
    [[1077.836, 0.0, 323.7872], [0.0, 1078.189, 279.6921], [0.0, 0.0, 1.0]], dtype=np.float64
)
YCBV_K_CAM2.setflags(write=False)

#: Objects followed by the thesis's three propagation videos (video 1, 2, 3).
YCBV_VIDEO_OBJECTS: tuple[str, ...] = ("004_sugar_box", "021_bleach_cleanser", "035_power_drill")

_BY_NAME = {o.name: o for o in YCBV_OBJECTS}
_BY_ID = {o.obj_id: o for o in YCBV_OBJECTS}


def ycbv_object(key: int | str) -> YcbvObject:
    """Looks up a YCB-Video object by BOP obj_id or by name.

    Args:
        key: ``obj_id`` (1..21), full name (``"004_sugar_box"``) or name without the
            numeric prefix (``"sugar_box"``).

    Returns:
        The matching object.

    Raises:
        KeyError: If no object matches.
    """
    if isinstance(key, int | np.integer):
        if int(key) in _BY_ID:
            return _BY_ID[int(key)]
        raise KeyError(f"Unknown YCB-Video obj_id; expected 1..21, but got {key=}.")
    if key in _BY_NAME:
        return _BY_NAME[key]
    for obj in YCBV_OBJECTS:
        if obj.name.split("_", 1)[1] == key:
            return obj
    raise KeyError(f"Unknown YCB-Video object name; expected e.g. '004_sugar_box', got {key=}.")


#: YCB-Video's motion as the thesis measured it (Tables 4.1, 4.2): % of objects whose box at
#: t is found (fully inside), partially found (overlapping) or missed by the crop made from
#: its box ``gap`` frames before, enlarged by ``enlarge_pct`` %. Keys: (gap, enlarge_pct).
#: The target the ``handheld`` synthetic motion is fitted to.
YCBV_CROP_STATS: dict[tuple[int, int], dict[str, float]] = {
    (1, 10): {"found": 97.31, "partial": 2.62, "missed": 0.07},
    (10, 10): {"found": 48.95, "partial": 43.51, "missed": 7.54},
    (20, 10): {"found": 32.02, "partial": 52.17, "missed": 15.81},
    (10, 30): {"found": 66.44, "partial": 29.33, "missed": 4.23},
    (10, 50): {"found": 83.93, "partial": 15.15, "missed": 0.92},
}
