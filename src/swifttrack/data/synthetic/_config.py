"""The synthetic dataset's settings, presets and cache hash."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from swifttrack.data.synthetic._motion import HandheldMotion
from swifttrack.data.ycbv import YCBV_HEIGHT, YCBV_K, YCBV_WIDTH

#: Bump whenever the generator's output changes for a given config (invalidates caches).
GENERATOR_VERSION = 6
SPLITS = ("train", "val", "test")
#: How a scene's camera and objects move (``SyntheticConfig.motion``).
MOTIONS = ("smooth", "handheld")


@dataclass(frozen=True)
class SyntheticConfig:
    """Settings of the synthetic dataset (all but ``workers`` enter the cache hash).

    Attributes:
        name: Preset name, used in cache directory names.
        seed: Master seed; same seed -> byte-identical JSON and identical images.
        train_scenes: Number of train scenes.
        train_frames: Frames per train scene.
        val_scenes: Number of val scenes.
        val_frames: Frames per val scene.
        test_videos: Number of test videos (propagation videos).
        test_frames: Frames per test video (the thesis uses 1000).
        min_objects: Minimum objects per scene (>= 1).
        max_objects: Maximum objects per scene (<= 21).
        width: Image width, px.
        height: Image height, px.
        image_ext: ``"jpg"`` or ``"png"``.
        jpg_quality: JPEG quality.
        motion: ``smooth`` (camera and objects on sums of slow sinusoids) or ``handheld``
            (a hand-held camera's holds, tremor and sweeps, objects almost still:
            :func:`~swifttrack.data.synthetic._motion.handheld_camera`, fitted to the
            thesis's crop statistics of YCB-Video).
        camera: The ``handheld`` camera's parameters (unused by ``smooth``).
        speed_scale: Multiplies all motion speeds of ``smooth`` and the objects' drift.
        min_depth_mm: Nearest object-centre depth sampled, mm.
        max_depth_mm: Farthest object-centre depth sampled, mm.
        workers: Processes (0 = one per CPU core, at most 8); not part of the hash.
    """

    name: str = "smooth"
    seed: int = 0
    # Many independent scenes rather than few long ones: a network trained on 16 (or 64)
    # long scenes memorised each scene's motion and lost to the identity tracker on
    # held-out scenes. So train and val scenes are short trajectories of which only the
    # keyframes the pairs need are rendered (sparse im_ids are valid BOP). The train
    # keyframes are a ruler whose differences cover every gap 1..10 (pairs of any gap mix,
    # data.train_gap) with 6 of the 11 frames rendered.
    train_scenes: int = 1200
    train_frames: int = 11
    val_scenes: int = 160
    val_frames: int = 11
    train_keyframes: tuple[int, ...] = (0, 1, 3, 6, 8, 10)
    val_keyframes: tuple[int, ...] = (0, 1, 10)
    test_videos: int = 3
    test_frames: int = 300
    min_objects: int = 3
    max_objects: int = 9
    width: int = YCBV_WIDTH
    height: int = YCBV_HEIGHT
    image_ext: str = "jpg"
    jpg_quality: int = 90
    motion: str = "smooth"
    camera: HandheldMotion = HandheldMotion()
    speed_scale: float = 1.0
    min_depth_mm: float = 650.0
    max_depth_mm: float = 1500.0
    workers: int = 0

    def __post_init__(self) -> None:
        if self.motion not in MOTIONS:
            raise ValueError(f"synthetic motion must be one of {MOTIONS}, got {self.motion!r}")

    @classmethod
    def tiny(cls, **overrides: Any) -> SyntheticConfig:
        """Test preset: 2 train x 24, 1 val x 24, 1 test video x 40 frames, 3-4 objects."""
        base = dict(
            name="tiny",
            **split_sizes(train=(2, 24), val=(1, 24), test=(1, 40)),
            train_keyframes=(),
            val_keyframes=(),
            min_objects=3,
            max_objects=4,
            workers=1,
        )
        return cls(**{**base, **overrides})

    @classmethod
    def smooth(cls, **overrides: Any) -> SyntheticConfig:
        """The default until 2026-12-20: 1200 train and 160 val keyframe scenes, 3 test
        videos x 300 frames, camera and objects on slow sinusoids (no motion tail)."""
        return cls(**overrides)

    @classmethod
    def handheld(cls, **overrides: Any) -> SyntheticConfig:
        """The default preset (:data:`DEFAULT_PRESET`): the ``smooth`` preset's scenes
        moved by a hand-held camera like YCB-Video's (``motion="handheld"``: holds, tremor
        and sweeps, objects leaving the view), its test videos of the thesis's length,
        1000 frames."""
        base = {"name": "handheld", "motion": "handheld", "test_frames": 1000}
        return cls(**{**base, **overrides})

    def scenes(self, split: str) -> tuple[int, int]:
        """(number of scenes, frames per scene trajectory) of a split."""
        return {
            "train": (self.train_scenes, self.train_frames),
            "val": (self.val_scenes, self.val_frames),
            "test": (self.test_videos, self.test_frames),
        }[split]

    def rendered_frames(self, split: str) -> list[int]:
        """Frame indices rendered per scene of a split (keyframes, or every frame)."""
        F = self.scenes(split)[1]
        keys = {"train": self.train_keyframes, "val": self.val_keyframes}.get(split, ())
        if not keys:
            return list(range(F))
        bad = [k for k in keys if not 0 <= k < F]
        if bad:
            raise ValueError(f"synthetic {split}_keyframes must lie in [0, {F}), got {bad}")
        return sorted(set(int(k) for k in keys))


def split_sizes(
    train: tuple[int, int], val: tuple[int, int], test: tuple[int, int]
) -> dict[str, int]:
    """The :class:`SyntheticConfig` fields of each split's ``(scenes, frames per scene)``,
    the inverse of :meth:`SyntheticConfig.scenes`.

    Example: ``SyntheticConfig.tiny(**split_sizes((1, 2), (1, 2), (1, 3)))`` is the tiny
    preset with one scene per split, of 2, 2 and 3 frames.
    """
    return {
        "train_scenes": train[0],
        "train_frames": train[1],
        "val_scenes": val[0],
        "val_frames": val[1],
        "test_videos": test[0],
        "test_frames": test[1],
    }


PRESETS = {
    "tiny": SyntheticConfig.tiny,
    "smooth": SyntheticConfig.smooth,
    "handheld": SyntheticConfig.handheld,
}
#: The preset of ``conf/data/synthetic.yaml`` and of the generator's command line.
DEFAULT_PRESET = "handheld"


def config_hash(cfg: SyntheticConfig) -> str:
    """Short (10 hex) hash of the output-relevant config fields and GENERATOR_VERSION."""
    d = dataclasses.asdict(cfg)
    d.pop("workers")
    if cfg.motion == "smooth":  # the fields smooth motion does not read: its hash unchanged
        d.pop("motion")
        d.pop("camera")
    d["generator_version"] = GENERATOR_VERSION
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:10]


def camera_K(cfg: SyntheticConfig) -> np.ndarray:
    """(3, 3) intrinsics used for every frame of ``cfg`` (YCB-Video, scaled to the size)."""
    K = YCBV_K.copy()
    K[0] *= cfg.width / YCBV_WIDTH
    K[1] *= cfg.height / YCBV_HEIGHT
    return K
