"""BOP dataset reader and writer (the layout documented by bop_toolkit).

Layout::

    DATASET/camera.json                      cx, cy, fx, fy, width, height, depth_scale
    DATASET/models/models_info.json          {"1": {"diameter", "min_x", ..., "size_z", ...}}
    DATASET/models/obj_000001.ply            vertices in mm (+ faces, optional colours)
    DATASET/models/models_names.json         optional {"1": "002_master_chef_can"} (SwiftTrack)
    DATASET/<split>/<scene_id:06d>/scene_camera.json   {"0": {"cam_K": [9], "depth_scale"}}
    DATASET/<split>/<scene_id:06d>/scene_gt.json       {"0": [{"obj_id", "cam_R_m2c", "cam_t_m2c"}]}
    DATASET/<split>/<scene_id:06d>/scene_gt_info.json  {"0": [{"bbox_obj", "bbox_visib", ...}]}
    DATASET/<split>/<scene_id:06d>/rgb/000000.png (or .jpg)

Everything read is validated early: a :class:`BopFormatError` names the file, the field
(e.g. ``scene_gt.json["12"][0]["cam_R_m2c"]``) and what was expected. Lengths are in mm,
image coordinates in px, boxes are BOP ``xywh`` (top-left corner, width, height).

Modules by concern: ``_json`` (JSON I/O, field checks), ``_ply`` (model meshes), ``_image``
(image header sniffing), ``_models`` (models_info), ``_scene`` (one scene), ``_dataset``
(a split) and ``_write`` (the writer). Import from the package.
"""

from swifttrack.data.bop._dataset import BopDataset, list_splits
from swifttrack.data.bop._json import BopFormatError, load_json, save_json
from swifttrack.data.bop._models import ObjectModel, load_models
from swifttrack.data.bop._ply import PlyMesh, read_ply, write_ply
from swifttrack.data.bop._scene import BopScene, load_scene
from swifttrack.data.bop._write import SceneWriter, write_camera, write_models

__all__ = [
    "BopDataset",
    "BopFormatError",
    "BopScene",
    "list_splits",
    "ObjectModel",
    "PlyMesh",
    "SceneWriter",
    "load_json",
    "load_models",
    "load_scene",
    "read_ply",
    "save_json",
    "write_camera",
    "write_models",
    "write_ply",
]
