"""A BOP dataset split: its models and its scenes, opened and validated together."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from swifttrack.data.bop._json import BopFormatError, _numbers, load_json
from swifttrack.data.bop._models import ObjectModel, load_models
from swifttrack.data.bop._scene import BopScene, load_scene

log = logging.getLogger(__name__)


def list_splits(root: Path) -> list[str]:
    """Split folders of a BOP root (sorted): those holding a ``<scene_id:06d>/scene_gt.json``."""
    return sorted(
        p.name
        for p in Path(root).iterdir()
        if p.is_dir() and any((d / "scene_gt.json").is_file() for d in p.glob("[0-9]" * 6))
    )


@dataclass
class BopDataset:
    """A BOP dataset split: models plus scenes.

    Attributes:
        root: Dataset root.
        split: Split name, e.g. ``"train"``, ``"test"``, ``"train_real"``.
        models: Models keyed by obj_id.
        scenes: Scenes sorted by scene_id.
    """

    root: Path
    split: str
    models: dict[int, ObjectModel]
    scenes: list[BopScene]

    @classmethod
    def open(
        cls,
        root: Path,
        split: str,
        scene_ids: list[int] | None = None,
        load_points: bool = True,
        max_scenes: int | None = None,
    ) -> BopDataset:
        """Opens and validates a split.

        Args:
            root: Dataset root (contains ``models/`` and ``<split>/``).
            split: Split directory name.
            scene_ids: Scenes to load; all numeric scene directories if None.
            load_points: Read model PLY vertices (see :func:`load_models`).
            max_scenes: Load at most this many scenes (the first by id; None = all).

        Returns:
            The dataset.

        Raises:
            BopFormatError: If the split or a requested scene is missing, the split has no
                scenes, or any scene is malformed.
        """
        root = Path(root)
        split_dir = root / split
        if not split_dir.is_dir():
            raise BopFormatError(f"{split_dir}: split directory not found (split={split!r}).")
        models = load_models(root, load_points=load_points)
        image_size = _camera_image_size(root / "camera.json")
        dirs = _scene_dirs(split_dir, split, scene_ids)[:max_scenes]
        if not dirs:
            raise BopFormatError(f"{split_dir}: no scene directories (expected <scene_id:06d>/).")
        scenes = [load_scene(d, models, image_size) for d in dirs]
        log.debug(
            "Opened %s/%s: %d scenes, %d images, %d instances.",
            root,
            split,
            len(scenes),
            sum(s.num_frames for s in scenes),
            sum(s.num_instances for s in scenes),
        )
        return cls(root, split, models, scenes)

    def scene(self, scene_id: int) -> BopScene:
        """The scene with the given id.

        Raises:
            KeyError: If the split has no such scene.
        """
        for s in self.scenes:
            if s.scene_id == scene_id:
                return s
        raise KeyError(f"No scene {scene_id=} in {self.root / self.split}.")


def _camera_image_size(cam_path: Path) -> tuple[int, int] | None:
    """``(width, height)`` px from a dataset's camera.json, None without the file or keys."""
    if not cam_path.is_file():
        return None
    cam = load_json(cam_path)
    if isinstance(cam, dict) and "width" in cam and "height" in cam:
        wh = _numbers([cam["width"], cam["height"]], 2, cam_path, '["width|height"]')
        return (int(wh[0]), int(wh[1]))
    return None


def _scene_dirs(split_dir: Path, split: str, scene_ids: list[int] | None) -> list[Path]:
    """The split's numeric scene directories by id, or those of ``scene_ids`` in order.

    Raises:
        BopFormatError: If a requested scene directory is missing.
    """
    if scene_ids is None:
        return sorted(
            (p for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit()),
            key=lambda p: int(p.name),
        )
    dirs = [split_dir / f"{int(s):06d}" for s in scene_ids]
    for d in dirs:
        if not d.is_dir():
            raise BopFormatError(f"{d}: scene directory not found (split={split!r}).")
    return dirs
