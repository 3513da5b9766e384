"""BOP writer: ``camera.json``, the models (models_info + PLYs) and scenes frame by frame,
in bop_toolkit's JSON layout (every file written atomically)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from swifttrack.data.bop._json import save_json
from swifttrack.data.bop._ply import PlyMesh, write_ply


def _r(x: np.ndarray, nd: int) -> list[float]:
    """Flattened list of floats rounded to ``nd`` decimals (negative zero removed)."""
    return [float(v) + 0.0 for v in np.round(np.asarray(x, dtype=np.float64).ravel(), nd)]


def write_camera(
    root: Path, K: np.ndarray, width: int, height: int, depth_scale: float = 1.0
) -> None:
    """Writes ``DATASET/camera.json`` (cx, cy, fx, fy, width, height, depth_scale).

    Args:
        root: Dataset root.
        K: (3, 3) intrinsics, px.
        width: Image width, px.
        height: Image height, px.
        depth_scale: Depth scale (mm per depth unit).
    """
    K = np.asarray(K, dtype=np.float64)
    save_json(
        Path(root) / "camera.json",
        {
            "cx": float(K[0, 2]),
            "cy": float(K[1, 2]),
            "depth_scale": float(depth_scale),
            "fx": float(K[0, 0]),
            "fy": float(K[1, 1]),
            "height": int(height),
            "width": int(width),
        },
    )


def write_models(
    root: Path,
    models_info: dict[int, dict[str, Any]],
    meshes: dict[int, PlyMesh],
    names: dict[int, str] | None = None,
) -> None:
    """Writes ``models/models_info.json``, ``models/obj_{id:06d}.ply`` and optional names.

    Args:
        root: Dataset root.
        models_info: Per obj_id: ``diameter``, ``min_x..z``, ``size_x..z`` (mm) and
            optionally ``symmetries_discrete`` / ``symmetries_continuous``.
        meshes: Per obj_id mesh (vertices in mm, model frame).
        names: Optional per obj_id names, written to ``models/models_names.json`` (a
            SwiftTrack extension; bop_toolkit ignores it).
    """
    mdir = Path(root) / "models"
    mdir.mkdir(parents=True, exist_ok=True)
    save_json(mdir / "models_info.json", {int(k): v for k, v in models_info.items()})
    for obj_id, mesh in meshes.items():
        write_ply(mdir / f"obj_{int(obj_id):06d}.ply", mesh)
    if names is not None:
        save_json(mdir / "models_names.json", {int(k): v for k, v in names.items()})


class SceneWriter:
    """Writes one BOP scene directory frame by frame.

    Images are written as they are added; the three JSON files on :meth:`close`.

    Args:
        scene_dir: ``DATASET/<split>/<scene_id:06d>`` (created).
        image_ext: ``".jpg"`` or ``".png"``.
        jpg_quality: JPEG quality 0..100.
    """

    def __init__(self, scene_dir: Path, image_ext: str = ".jpg", jpg_quality: int = 90) -> None:
        self.scene_dir = Path(scene_dir)
        self.image_ext = image_ext if image_ext.startswith(".") else f".{image_ext}"
        self.jpg_quality = int(jpg_quality)
        (self.scene_dir / "rgb").mkdir(parents=True, exist_ok=True)
        self._cam: dict[int, dict] = {}
        self._gt: dict[int, list] = {}
        self._info: dict[int, list] = {}

    def add_frame(
        self,
        im_id: int,
        rgb: np.ndarray,
        K: np.ndarray,
        obj_ids: np.ndarray,
        R_m2c: np.ndarray,
        t_m2c: np.ndarray,
        bbox_obj: np.ndarray,
        bbox_visib: np.ndarray,
        px_count_all: np.ndarray,
        px_count_visib: np.ndarray,
        depth_scale: float = 1.0,
    ) -> None:
        """Adds one frame (image written now).

        Args:
            im_id: Image id.
            rgb: (H, W, 3) uint8 RGB image.
            K: (3, 3) intrinsics, px.
            obj_ids: (N,) object ids.
            R_m2c: (N, 3, 3) rotations, model to camera.
            t_m2c: (N, 3) translations, mm.
            bbox_obj: (N, 4) xywh px, full silhouette box (unclipped).
            bbox_visib: (N, 4) xywh px, visible box (-1s if invisible).
            px_count_all: (N,) silhouette pixels.
            px_count_visib: (N,) visible pixels.
            depth_scale: Depth scale written to scene_camera.
        """
        path = self.scene_dir / "rgb" / f"{int(im_id):06d}{self.image_ext}"
        params = (
            [cv2.IMWRITE_JPEG_QUALITY, self.jpg_quality]
            if self.image_ext in (".jpg", ".jpeg")
            else []
        )
        if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params):
            raise OSError(f"{path}: cv2.imwrite failed.")
        self._cam[int(im_id)] = {"cam_K": _r(K, 6), "depth_scale": float(depth_scale)}
        gts, infos = [], []
        for n in range(len(obj_ids)):
            gts.append(
                {
                    "cam_R_m2c": _r(R_m2c[n], 9),
                    "cam_t_m2c": _r(t_m2c[n], 6),
                    "obj_id": int(obj_ids[n]),
                }
            )
            pa, pv = int(px_count_all[n]), int(px_count_visib[n])
            infos.append(
                {
                    "bbox_obj": [int(v) for v in bbox_obj[n]],
                    "bbox_visib": [int(v) for v in bbox_visib[n]],
                    "px_count_all": pa,
                    "px_count_valid": pa,
                    "px_count_visib": pv,
                    "visib_fract": round(pv / pa, 6) if pa > 0 else 0.0,
                }
            )
        self._gt[int(im_id)] = gts
        self._info[int(im_id)] = infos

    def close(self) -> None:
        """Writes scene_camera.json, scene_gt.json and scene_gt_info.json."""
        save_json(self.scene_dir / "scene_camera.json", self._cam)
        save_json(self.scene_dir / "scene_gt.json", self._gt)
        save_json(self.scene_dir / "scene_gt_info.json", self._info)
