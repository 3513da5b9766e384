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
"""

from __future__ import annotations

import json
import logging
import os
import struct
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from plyfile import PlyData, PlyElement
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import pdist

from swifttrack.data._symmetry import symmetry_transformations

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

log = logging.getLogger(__name__)

_RGB_EXTS = (".png", ".jpg", ".jpeg")
_ORTHO_TOL = 1e-3


class BopFormatError(ValueError):
    """A BOP file is missing or malformed; the message names file, field and expectation."""


# --------------------------------------------------------------------------------------
# JSON helpers
# --------------------------------------------------------------------------------------


def load_json(path: Path) -> Any:
    """Reads a JSON file.

    Args:
        path: File to read.

    Returns:
        The parsed content.

    Raises:
        BopFormatError: If the file is missing or not valid JSON (with line and column).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise BopFormatError(f"{path}: file not found (expected a JSON file).") from None
    except OSError as e:
        raise BopFormatError(f"{path}: cannot read file ({e}).") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise BopFormatError(
            f"{path}: malformed JSON at line {e.lineno}, column {e.colno}: {e.msg}."
        ) from None


def _fmt_value(v: Any) -> str:
    """Formats one JSON value like bop_toolkit's ``json.dumps(v, sort_keys=True)``."""
    return json.dumps(v, sort_keys=True)


def save_json(path: Path, content: dict | list) -> None:
    """Writes JSON the way bop_toolkit's ``inout.save_json`` does, atomically.

    Dicts are written one key per line (keys sorted, numerically when they are ints);
    lists one element per line. The file is written to a temporary sibling and moved
    into place with ``os.replace``, so readers never see a half-written file.

    Args:
        path: Destination file.
        content: Dict (keys are converted to strings) or list.
    """
    path = Path(path)
    if isinstance(content, dict):
        items = sorted(content.items(), key=lambda kv: (not _is_int(kv[0]), _sort_key(kv[0])))
        lines = [f'  "{k}": {_fmt_value(v)}' for k, v in items]
        text = "{\n" + ",\n".join(lines) + ("\n" if lines else "") + "}"
    elif isinstance(content, list):
        lines = [f"  {_fmt_value(v)}" for v in content]
        text = "[\n" + ",\n".join(lines) + ("\n" if lines else "") + "]"
    else:
        text = _fmt_value(content)
    _atomic_write_text(path, text)


def _is_int(k: Any) -> bool:
    try:
        int(k)
        return True
    except (TypeError, ValueError):
        return False


def _sort_key(k: Any) -> Any:
    return int(k) if _is_int(k) else str(k)


def _atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _field(container: Any, key: str | int, file: Path, where: str, expected: str) -> Any:
    """Returns ``container[key]`` or raises a BopFormatError naming file and field."""
    if isinstance(container, dict) and str(key) in container:
        return container[str(key)]
    if isinstance(container, list) and isinstance(key, int) and 0 <= key < len(container):
        return container[key]
    raise BopFormatError(
        f"{file.name}{where}: missing field {key!r} (expected {expected}) in {file}."
    )


def _numbers(value: Any, n: int, file: Path, where: str) -> np.ndarray:
    """Converts a JSON list of ``n`` finite numbers to float64, else raises a BopFormatError.

    Python's ``json`` reads ``NaN`` and ``Infinity``; they are rejected here, so no
    non-finite pose, intrinsic or box reaches training.
    """
    if isinstance(value, list) and len(value) == n:
        try:
            arr = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            arr = None
        if arr is not None and arr.shape == (n,) and np.isfinite(arr).all():
            return arr
        if arr is not None and arr.shape == (n,):
            raise BopFormatError(
                f"{file.name}{where}: expected finite numbers, got {value!r} ({file})."
            )
        got = f"non-numeric values {value!r}"
    elif isinstance(value, list):
        got = f"{len(value)} values"
    else:
        got = type(value).__name__
    raise BopFormatError(f"{file.name}{where}: expected a list of {n} numbers, got {got} ({file}).")


def _where(*keys: str | int) -> str:
    return "".join(f'["{k}"]' if isinstance(k, str) else f"[{k}]" for k in keys)


# --------------------------------------------------------------------------------------
# PLY
# --------------------------------------------------------------------------------------


@dataclass
class PlyMesh:
    """A triangle mesh as stored in a BOP model PLY.

    Attributes:
        vertices_mm: (V, 3) float32 vertex positions, mm, model frame.
        faces: (T, 3) int32 vertex indices, or None.
        colors: (V, 3) uint8 RGB vertex colours, or None.
    """

    vertices_mm: np.ndarray
    faces: np.ndarray | None = None
    colors: np.ndarray | None = None


def write_ply(path: Path, mesh: PlyMesh, binary: bool = True) -> None:
    """Writes a PLY mesh (binary little-endian or ascii) with plyfile.

    Args:
        path: Destination ``.ply``.
        mesh: Vertices in mm, optional triangle faces and RGB vertex colours.
        binary: Binary little-endian if True, else ascii.
    """
    v = np.asarray(mesh.vertices_mm, dtype=np.float32)
    fields = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    if mesh.colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vert = np.empty(len(v), dtype=fields)
    vert["x"], vert["y"], vert["z"] = v[:, 0], v[:, 1], v[:, 2]
    if mesh.colors is not None:
        c = np.asarray(mesh.colors, dtype=np.uint8)
        vert["red"], vert["green"], vert["blue"] = c[:, 0], c[:, 1], c[:, 2]
    elements = [PlyElement.describe(vert, "vertex")]
    if mesh.faces is not None:
        f = np.asarray(mesh.faces, dtype=np.int32)
        face = np.empty(len(f), dtype=[("vertex_indices", "i4", (3,))])
        face["vertex_indices"] = f
        elements.append(PlyElement.describe(face, "face"))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        PlyData(elements, text=not binary).write(str(tmp))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def read_ply(path: Path) -> PlyMesh:
    """Reads a PLY mesh (ascii or binary).

    Args:
        path: A ``.ply`` file with a ``vertex`` element (x, y, z in mm).

    Returns:
        The mesh; faces and colours are None where the file has none.

    Raises:
        BopFormatError: If the file is missing, unreadable or lacks x/y/z vertices.
    """
    path = Path(path)
    if not path.is_file():
        raise BopFormatError(f"{path}: model PLY not found.")
    try:
        ply = PlyData.read(str(path))
        vert = ply["vertex"].data
        xyz = np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float32)
    except Exception as e:  # plyfile raises several types
        raise BopFormatError(f"{path}: cannot read PLY vertices x, y, z ({e}).") from None
    names = vert.dtype.names or ()
    colors = None
    if {"red", "green", "blue"} <= set(names):
        colors = np.stack([vert["red"], vert["green"], vert["blue"]], axis=1).astype(np.uint8)
    faces = None
    if "face" in ply:
        fd = ply["face"].data
        key = "vertex_indices" if "vertex_indices" in fd.dtype.names else fd.dtype.names[0]
        try:
            faces = np.stack(list(fd[key])).astype(np.int32)
        except ValueError:  # mixed polygon sizes: keep triangles only
            faces = np.stack([f for f in fd[key] if len(f) == 3]).astype(np.int32)
    return PlyMesh(xyz, faces, colors)


# --------------------------------------------------------------------------------------
# Models
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ObjectModel:
    """One object model from ``models/models_info.json`` (+ its PLY).

    Attributes:
        obj_id: BOP object id.
        name: From a ``"name"`` key of models_info, else ``models_names.json``, else
            ``obj_{obj_id:06d}``.
        diameter_mm: Model diameter, mm.
        min_mm: (3,) float64 minimum corner of the model box, mm.
        size_mm: (3,) float64 model box size, mm.
        points_mm: (P, 3) float32 PLY vertices, mm, or None if not loaded / no PLY.
        symmetries_discrete: (S, 4, 4) float64 model-frame transforms from models_info's
            ``symmetries_discrete`` (row-major 4x4; rotation, translation in mm); S = 0
            where none are listed.
        symmetry_axes: (C, 3) float64 unit axes of ``symmetries_continuous``, model frame.
        symmetry_offsets_mm: (C, 3) float64 a point on each of those axes, mm.
    """

    obj_id: int
    name: str
    diameter_mm: float
    min_mm: np.ndarray
    size_mm: np.ndarray
    points_mm: np.ndarray | None = field(default=None, repr=False, compare=False)
    symmetries_discrete: np.ndarray = field(
        default_factory=lambda: np.zeros((0, 4, 4)), repr=False, compare=False
    )
    symmetry_axes: np.ndarray = field(
        default_factory=lambda: np.zeros((0, 3)), repr=False, compare=False
    )
    symmetry_offsets_mm: np.ndarray = field(
        default_factory=lambda: np.zeros((0, 3)), repr=False, compare=False
    )

    @property
    def symmetric(self) -> bool:
        """True if models_info lists a discrete or continuous symmetry."""
        return bool(len(self.symmetries_discrete) or len(self.symmetry_axes))

    def symmetry_transformations(
        self, max_sym_disc_step: float = 0.01
    ) -> tuple[np.ndarray, np.ndarray]:
        """Every symmetry transform, continuous ones sampled (bop_toolkit's
        ``get_symmetry_transformations``, see :func:`symmetry_transformations`).

        Returns:
            ``(R, t)``: (T, 3, 3) rotations and (T, 3) translations in mm, identity first;
            ``(R_gt R_s, R_gt t_s + t_gt)`` is a pose indistinguishable from ``(R_gt, t_gt)``.
        """
        return symmetry_transformations(
            self.symmetries_discrete,
            self.symmetry_axes,
            self.symmetry_offsets_mm,
            max_sym_disc_step,
        )

    @property
    def corners_mm(self) -> np.ndarray:
        """(8, 3) float32 model box corners, mm; index bits (x, y, z) = (i & 1, i & 2, i & 4)."""
        bits = np.array([[(i >> 0) & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)])
        return (self.min_mm[None] + bits * self.size_mm[None]).astype(np.float32)


def load_models(dataset_root: Path, load_points: bool = True) -> dict[int, ObjectModel]:
    """Loads ``DATASET/models/models_info.json`` and optionally the model PLYs.

    Args:
        dataset_root: The dataset root (contains ``models/``).
        load_points: Also read ``models/obj_{id:06d}.ply`` vertices into ``points_mm``
            (None, with a logged warning, where a PLY is absent).

    Returns:
        Models keyed by obj_id.

    Raises:
        BopFormatError: If models_info is missing/malformed or lacks a field.
    """
    mdir = Path(dataset_root) / "models"
    info_path = mdir / "models_info.json"
    info = load_json(info_path)
    if not isinstance(info, dict) or not info:
        raise BopFormatError(f"{info_path}: expected a non-empty object keyed by obj_id.")
    names_path = mdir / "models_names.json"
    names = load_json(names_path) if names_path.is_file() else {}
    models: dict[int, ObjectModel] = {}
    missing_ply = []
    for key, entry in info.items():
        if not _is_int(key):
            raise BopFormatError(f'{info_path.name}["{key}"]: expected an integer obj_id key.')
        obj_id = int(key)
        w = _where(key)
        exp = "a number"
        diameter = float(
            _numbers([_field(entry, "diameter", info_path, w, exp)], 1, info_path, w)[0]
        )
        mins = [_field(entry, f"min_{a}", info_path, w, exp) for a in "xyz"]
        sizes = [_field(entry, f"size_{a}", info_path, w, exp) for a in "xyz"]
        min_mm = _numbers(mins, 3, info_path, w + '["min_x|y|z"]')
        size_mm = _numbers(sizes, 3, info_path, w + '["size_x|y|z"]')
        discrete, axes, offsets = _symmetries(entry, info_path, w)
        name = entry.get("name") or names.get(key) or f"obj_{obj_id:06d}"
        points = None
        if load_points:
            ply_path = mdir / f"obj_{obj_id:06d}.ply"
            if ply_path.is_file():
                points = read_ply(ply_path).vertices_mm
                _check_info_against_mesh(obj_id, ply_path, points, diameter, min_mm, size_mm)
            else:
                missing_ply.append(obj_id)
        models[obj_id] = ObjectModel(
            obj_id,
            str(name),
            diameter,
            min_mm,
            size_mm,
            points,
            symmetries_discrete=discrete,
            symmetry_axes=axes,
            symmetry_offsets_mm=offsets,
        )
    if missing_ply:
        log.warning(
            "%s: %d model PLY(s) missing, points_mm=None: %s", mdir, len(missing_ply), missing_ply
        )
    return dict(sorted(models.items()))


def _symmetries(entry: dict, path: Path, where: str) -> tuple[np.ndarray, ...]:
    """A models_info entry's symmetries: (S, 4, 4) discrete transforms (mm), (C, 3) unit
    continuous axes and (C, 3) offsets (mm; 0 where ``offset`` is absent).

    Raises:
        BopFormatError: A symmetry that is not a list of 16 numbers forming a rigid
            transform, or a continuous one without a non-zero 3-number ``axis``.
    """
    disc_list = entry.get("symmetries_discrete") or []
    cont_list = entry.get("symmetries_continuous") or []
    for key, value in (("symmetries_discrete", disc_list), ("symmetries_continuous", cont_list)):
        if not isinstance(value, list):
            raise BopFormatError(f"{path.name}{where}[{key!r}]: expected a list ({path}).")
    discrete = np.zeros((len(disc_list), 4, 4))
    for k, m in enumerate(disc_list):
        wk = where + _where("symmetries_discrete", k)
        discrete[k] = _numbers(m, 16, path, wk).reshape(4, 4)
        R = discrete[k, :3, :3]
        rigid = np.abs(R @ R.T - np.eye(3)).max() <= _ORTHO_TOL
        if not rigid or abs(np.linalg.det(R) - 1) > _ORTHO_TOL or (discrete[k, 3] != _ROW4).any():
            raise BopFormatError(
                f"{path.name}{wk}: expected a row-major 4x4 rigid transform (rotation, "
                f"translation in mm, last row 0 0 0 1), got {m!r} ({path})."
            )
    axes, offsets = np.zeros((len(cont_list), 3)), np.zeros((len(cont_list), 3))
    for k, c in enumerate(cont_list):
        wk = where + _where("symmetries_continuous", k)
        axis = _numbers(_field(c, "axis", path, wk, "3 numbers"), 3, path, wk + '["axis"]')
        if not np.linalg.norm(axis) > 0:
            raise BopFormatError(f'{path.name}{wk}["axis"]: expected a non-zero axis ({path}).')
        axes[k] = axis / np.linalg.norm(axis)
        if isinstance(c, dict) and "offset" in c:
            offsets[k] = _numbers(c["offset"], 3, path, wk + '["offset"]')
    return discrete, axes, offsets


_ROW4 = np.array([0.0, 0.0, 0.0, 1.0])

_INFO_TOL = 0.03
"""Largest models_info / PLY disagreement accepted silently, a fraction of the diameter."""


def _points_diameter_mm(points: np.ndarray) -> float:
    """Largest distance between two of (P, 3) points, mm (over the convex hull)."""
    pts = np.asarray(points, dtype=np.float64)
    try:
        pts = pts[ConvexHull(pts).vertices]
    except (QhullError, ValueError):  # flat or tiny point sets: all pairs
        pts = pts[:2000]
    return float(pdist(pts).max()) if len(pts) > 1 else 0.0


def _check_info_against_mesh(
    obj_id: int,
    ply_path: Path,
    points: np.ndarray,
    diameter_mm: float,
    min_mm: np.ndarray,
    size_mm: np.ndarray,
) -> None:
    """Logs a warning where models_info's diameter, min or size disagree with the PLY.

    Metrics (ADD < 0.1 d) and boxes read models_info while points come from the PLY; a
    mismatch (a wrong or shared PLY, a rescaled model) silently skews both.

    Args:
        points: (P, 3) PLY vertices, mm.
        diameter_mm, min_mm, size_mm: the listed values, mm ((3,) for min and size).
    """
    if not len(points):
        return
    lo = points.min(0).astype(np.float64)
    ply = {
        "diameter": np.array([_points_diameter_mm(points)]),
        "min_x|y|z": lo,
        "size_x|y|z": points.max(0).astype(np.float64) - lo,
    }
    listed = {"diameter": np.array([diameter_mm]), "min_x|y|z": min_mm, "size_x|y|z": size_mm}
    tol = _INFO_TOL * max(diameter_mm, float(ply["diameter"][0]))
    for name, want in listed.items():
        if np.abs(ply[name] - want).max() > tol:
            log.warning(
                "models_info.json obj_id %d: %s = %s mm, but %s gives %s mm (more than %.0f %% "
                "of the diameter apart); check the model file and its models_info entry.",
                obj_id,
                name,
                np.round(want, 3).tolist(),
                ply_path,
                np.round(ply[name], 3).tolist(),
                100 * _INFO_TOL,
            )


# --------------------------------------------------------------------------------------
# Scenes
# --------------------------------------------------------------------------------------


@dataclass
class BopScene:
    """One BOP scene, instances as a struct of arrays.

    Attributes:
        scene_dir: ``DATASET/<split>/<scene_id:06d>``.
        scene_id: Scene id.
        im_ids: (F,) int64 image ids, sorted.
        K: (F, 3, 3) float64 intrinsics, px.
        depth_scale: (F,) float64 depth scale (depth_mm = depth_png * depth_scale).
        rgb_paths: F image paths (``rgb/{im_id:06d}.png`` or ``.jpg``).
        width: Image width, px.
        height: Image height, px.
        inst_im: (N,) int64 index into ``im_ids`` of each instance.
        inst_gt: (N,) int64 position of the instance in its image's scene_gt list.
        obj_id: (N,) int64 object ids.
        R_m2c: (N, 3, 3) float64 rotation, model to camera.
        t_m2c: (N, 3) float64 translation, model to camera, mm.
        bbox_obj: (N, 4) float64 box of the full model projection, xywh px (may extend
            outside the image; -1s if the instance has no pixels). Widths and heights are
            >= 0 except in that ``[-1, -1, -1, -1]`` box (checked at load).
        bbox_visib: (N, 4) float64 box of the visible part, xywh px (-1s if invisible).
        visib_fract: (N,) float64 visible fraction of the model silhouette, [0, 1].
        px_count_all: (N,) int64 silhouette pixels (-1 if unknown).
        px_count_visib: (N,) int64 visible pixels (-1 if unknown).
    """

    scene_dir: Path
    scene_id: int
    im_ids: np.ndarray
    K: np.ndarray
    depth_scale: np.ndarray
    rgb_paths: list[Path]
    width: int
    height: int
    inst_im: np.ndarray
    inst_gt: np.ndarray
    obj_id: np.ndarray
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    bbox_obj: np.ndarray
    bbox_visib: np.ndarray
    visib_fract: np.ndarray
    px_count_all: np.ndarray
    px_count_visib: np.ndarray

    @property
    def num_frames(self) -> int:
        """Number of images F."""
        return len(self.im_ids)

    @property
    def num_instances(self) -> int:
        """Number of annotated instances N."""
        return len(self.obj_id)

    def instances_of(self, obj_id: int) -> np.ndarray:
        """Instance indices (into the SoA arrays) of one object, ordered by image, (M,) int64."""
        return np.flatnonzero(self.obj_id == obj_id)

    def load_rgb(self, i: int) -> np.ndarray:
        """Loads image ``i`` (index into ``im_ids``, not the im_id itself).

        Args:
            i: Frame index, 0..F-1.

        Returns:
            (H, W, 3) uint8 RGB image.

        Raises:
            BopFormatError: If the file is missing, cannot be decoded, is truncated, or its
                size is not the scene's ``width`` x ``height``.
        """
        path = self.rgb_paths[i]
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise BopFormatError(f"{path}: image missing (im_id {int(self.im_ids[i])}).") from None
        except OSError as e:
            raise BopFormatError(f"{path}: cannot read image ({e}).") from None
        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None or not _encoded_image_complete(data):
            raise BopFormatError(
                f"{path}: unreadable image (im_id {int(self.im_ids[i])}): corrupt or "
                "truncated; expected a complete PNG/JPEG."
            )
        if bgr.shape[:2] != (self.height, self.width):
            raise BopFormatError(
                f"{path}: image is {bgr.shape[1]} x {bgr.shape[0]} px (im_id "
                f"{int(self.im_ids[i])}), but the scene's images are {self.width} x "
                f"{self.height} (camera.json width/height or the first image)."
            )
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _encoded_image_complete(data: bytes) -> bool:
    """False for a JPEG cut short: no end-of-image marker after its last scan.

    OpenCV decodes a truncated JPEG with a warning and grey fill instead of failing
    (a truncated PNG fails to decode). Entropy-coded data byte-stuffs 0xFF, so an
    ``FF D9`` after the last ``FF DA`` (start of scan) is the real end of the image.
    """
    if data[:2] != b"\xff\xd8":
        return True
    return data.rfind(b"\xff\xd9") > data.rfind(b"\xff\xda") >= 0


def _image_size_from_header(path: Path) -> tuple[int, int] | None:
    """(width, height) read from a PNG or JPEG header, or None if not recognised."""
    try:
        with open(path, "rb") as f:
            head = f.read(26)
            if head[:8] == b"\x89PNG\r\n\x1a\n" and len(head) >= 24:
                w, h = struct.unpack(">II", head[16:24])
                return int(w), int(h)
            if head[:2] != b"\xff\xd8":
                return None
            f.seek(2)
            while True:
                marker = f.read(2)
                if len(marker) < 2 or marker[0] != 0xFF:
                    return None
                m = marker[1]
                if m in (0xD8, 0x01) or 0xD0 <= m <= 0xD7:
                    continue
                seg_len = struct.unpack(">H", f.read(2))[0]
                if m in (
                    0xC0,
                    0xC1,
                    0xC2,
                    0xC3,
                    0xC5,
                    0xC6,
                    0xC7,
                    0xC9,
                    0xCA,
                    0xCB,
                    0xCD,
                    0xCE,
                    0xCF,
                ):
                    data = f.read(5)
                    h, w = struct.unpack(">HH", data[1:5])
                    return int(w), int(h)
                f.seek(seg_len - 2, 1)
    except (OSError, struct.error):
        return None


def _bbox_from_points(uv: np.ndarray) -> np.ndarray:
    """xywh box of (P, 2) pixel points."""
    lo, hi = uv.min(0), uv.max(0)
    return np.array([lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]], dtype=np.float64)


_NO_BOX = (-1.0, -1.0, -1.0, -1.0)
"""BOP's box of an instance without pixels (``bbox_visib`` of a fully occluded one)."""


def _check_box(box: np.ndarray, path: Path, where: str) -> None:
    """Raises a BopFormatError if an xywh px box has a negative width or height.

    ``[-1, -1, -1, -1]`` is BOP's box of an instance without (visible) pixels and is
    accepted; ``visib_fract`` = 0 then keeps it out of the pairs.
    """
    if box[2] >= 0 and box[3] >= 0 or tuple(box) == _NO_BOX:
        return
    raise BopFormatError(
        f"{path.name}{where}: expected [x, y, w, h] px with w >= 0 and h >= 0 (or BOP's "
        f"[-1, -1, -1, -1] for an instance without pixels), got {box.tolist()} ({path})."
    )


def _check_rotations(R: np.ndarray, path: Path, im_ids: list, gt_idx: list) -> None:
    """Raises a BopFormatError for the first (N, 3, 3) ``R`` that is not a rotation."""
    if not len(R):
        return
    ortho = np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((ortho > _ORTHO_TOL) | (np.abs(det - 1.0) > _ORTHO_TOL))
    if len(bad):
        n = int(bad[0])
        raise BopFormatError(
            f'{path.name}{_where(str(im_ids[n]), int(gt_idx[n]))}["cam_R_m2c"]: expected a '
            f"rotation (|R R^T - I| <= {_ORTHO_TOL}, det = 1), got |R R^T - I| = "
            f"{ortho[n]:.3g}, det = {det[n]:.4g} ({len(bad)} such instances in {path})."
        )


def load_scene(
    scene_dir: Path,
    models: dict[int, ObjectModel],
    image_size: tuple[int, int] | None = None,
) -> BopScene:
    """Loads and validates one BOP scene directory.

    Args:
        scene_dir: ``DATASET/<split>/<scene_id:06d>``.
        models: Models keyed by obj_id (every scene_gt obj_id must be present).
        image_size: ``(width, height)`` px; if None, read from the first image header
            (falling back to decoding it).

    Returns:
        The scene. Images listed in scene_camera without a scene_gt entry have no
        instances (counted in the log).

    Raises:
        BopFormatError: On any missing/malformed file or field, wrong lengths,
            non-orthonormal rotation, unknown obj_id, empty scene, missing image, or
            scene_gt / scene_gt_info lists of different lengths.
    """
    scene_dir = Path(scene_dir)
    if not scene_dir.is_dir():
        raise BopFormatError(f"{scene_dir}: scene directory not found.")
    try:
        scene_id = int(scene_dir.name)
    except ValueError:
        raise BopFormatError(
            f"{scene_dir}: expected a scene directory named by an int id."
        ) from None
    cam_path = scene_dir / "scene_camera.json"
    gt_path = scene_dir / "scene_gt.json"
    info_path = scene_dir / "scene_gt_info.json"
    cam = load_json(cam_path)
    gt = load_json(gt_path)
    has_info = info_path.is_file()
    info = load_json(info_path) if has_info else None
    for path, content in ((cam_path, cam), (gt_path, gt), (info_path, info)):
        if content is not None and not isinstance(content, dict):
            raise BopFormatError(
                f"{path}: expected an object keyed by im_id, got {type(content).__name__}."
            )
    if not cam:
        raise BopFormatError(f"{cam_path}: empty scene (no images listed); expected >= 1 im_id.")
    for key in list(cam) + list(gt):
        if not _is_int(key):
            raise BopFormatError(f'{scene_dir}: im_id key "{key}" is not an integer.')
    im_ids = np.array(sorted(int(k) for k in cam), dtype=np.int64)
    unknown = sorted(set(int(k) for k in gt) - set(im_ids.tolist()))
    if unknown:
        raise BopFormatError(
            f'{gt_path.name}["{unknown[0]}"]: im_id not listed in scene_camera.json '
            f"({len(unknown)} such im_ids) in {scene_dir}."
        )

    # Cameras.
    F = len(im_ids)
    K = np.empty((F, 3, 3), dtype=np.float64)
    depth_scale = np.ones(F, dtype=np.float64)
    for i, im_id in enumerate(im_ids.tolist()):
        e = _field(cam, str(im_id), cam_path, "", "an im_id entry")
        w = _where(str(im_id))
        K[i] = _numbers(
            _field(e, "cam_K", cam_path, w, "9 numbers"), 9, cam_path, w + '["cam_K"]'
        ).reshape(3, 3)
        if "depth_scale" in e:
            depth_scale[i] = _numbers([e["depth_scale"]], 1, cam_path, w + '["depth_scale"]')[0]

    # Images.
    rgb_dir = scene_dir / "rgb"
    present = {p.name for p in rgb_dir.iterdir()} if rgb_dir.is_dir() else set()
    rgb_paths: list[Path] = []
    for im_id in im_ids.tolist():
        for ext in _RGB_EXTS:
            if f"{im_id:06d}{ext}" in present:
                rgb_paths.append(rgb_dir / f"{im_id:06d}{ext}")
                break
        else:
            raise BopFormatError(
                f"{rgb_dir / f'{im_id:06d}.png'}: image missing for im_id {im_id} "
                f"(expected rgb/{im_id:06d}.png or .jpg)."
            )
    if image_size is None:
        image_size = _image_size_from_header(rgb_paths[0])
        if image_size is None:
            img = cv2.imread(str(rgb_paths[0]), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise BopFormatError(f"{rgb_paths[0]}: unreadable image; expected a PNG/JPEG.")
            image_size = (img.shape[1], img.shape[0])
    width, height = int(image_size[0]), int(image_size[1])

    # Ground truth.
    inst_im, inst_gt, obj_ids, Rs, ts = [], [], [], [], []
    bbox_obj, bbox_visib, visib, pxa, pxv = [], [], [], [], []
    no_gt = 0
    for i, im_id in enumerate(im_ids.tolist()):
        key = str(im_id)
        if key not in gt:
            no_gt += 1
            continue
        gts = gt[key]
        if not isinstance(gts, list):
            raise BopFormatError(
                f"{gt_path.name}{_where(key)}: expected a list of instances ({gt_path})."
            )
        infos = None
        if info is not None:
            infos = _field(info, key, info_path, "", "an im_id entry aligned with scene_gt.json")
            if not isinstance(infos, list) or len(infos) != len(gts):
                n = len(infos) if isinstance(infos, list) else type(infos).__name__
                raise BopFormatError(
                    f"{info_path.name}{_where(key)}: expected a list of {len(gts)} entries aligned "
                    f"with scene_gt.json{_where(key)}, got {n} ({scene_dir})."
                )
        for j, g in enumerate(gts):
            w = _where(key, j)
            oid = _field(g, "obj_id", gt_path, w, "an int obj_id")
            if not isinstance(oid, int) or oid not in models:
                raise BopFormatError(
                    f'{gt_path.name}{w}["obj_id"]: obj_id {oid!r} not in models_info.json '
                    f"(known: {sorted(models)}) ({gt_path})."
                )
            R = _numbers(
                _field(g, "cam_R_m2c", gt_path, w, "9 numbers"), 9, gt_path, w + '["cam_R_m2c"]'
            )
            t = _numbers(
                _field(g, "cam_t_m2c", gt_path, w, "3 numbers (mm)"),
                3,
                gt_path,
                w + '["cam_t_m2c"]',
            )
            inst_im.append(i)
            inst_gt.append(j)
            obj_ids.append(oid)
            Rs.append(R)
            ts.append(t)
            if infos is not None:
                wi = _where(key, j)
                e = infos[j]
                bo = _numbers(
                    _field(e, "bbox_obj", info_path, wi, "[x, y, w, h]"),
                    4,
                    info_path,
                    wi + '["bbox_obj"]',
                )
                bv = _numbers(
                    _field(e, "bbox_visib", info_path, wi, "[x, y, w, h]"),
                    4,
                    info_path,
                    wi + '["bbox_visib"]',
                )
                _check_box(bo, info_path, wi + '["bbox_obj"]')
                _check_box(bv, info_path, wi + '["bbox_visib"]')
                vf = _numbers(
                    [_field(e, "visib_fract", info_path, wi, "a number in [0, 1]")],
                    1,
                    info_path,
                    wi + '["visib_fract"]',
                )[0]
                bbox_obj.append(bo)
                bbox_visib.append(bv)
                visib.append(vf)
                for counts, key in ((pxa, "px_count_all"), (pxv, "px_count_visib")):
                    n_px = _numbers([e.get(key, -1)], 1, info_path, wi + _where(key))[0]
                    counts.append(int(n_px))
    if no_gt:
        log.info("%s: %d of %d images have no scene_gt entry (no instances).", scene_dir, no_gt, F)

    N = len(obj_ids)
    R_arr = np.array(Rs, dtype=np.float64).reshape(N, 3, 3)
    _check_rotations(R_arr, gt_path, [im_ids[i] for i in inst_im], inst_gt)
    t_arr = np.array(ts, dtype=np.float64).reshape(N, 3)
    inst_im_arr = np.array(inst_im, dtype=np.int64)
    if info is None:
        log.warning(
            "%s: scene_gt_info.json absent; bbox_obj from projected model box corners, "
            "bbox_visib = bbox_obj clipped to the image, visib_fract = 1 for %d instances.",
            scene_dir,
            N,
        )
        bo_arr = np.zeros((N, 4))
        for n in range(N):
            X = models[obj_ids[n]].corners_mm.astype(np.float64) @ R_arr[n].T + t_arr[n]
            x = X @ K[inst_im_arr[n]].T
            uv = x[:, :2] / np.maximum(x[:, 2:], 1e-6)
            bo_arr[n] = _bbox_from_points(uv)
        x0 = np.clip(bo_arr[:, 0], 0, width - 1)
        y0 = np.clip(bo_arr[:, 1], 0, height - 1)
        x1 = np.clip(bo_arr[:, 0] + bo_arr[:, 2], 0, width - 1)
        y1 = np.clip(bo_arr[:, 1] + bo_arr[:, 3], 0, height - 1)
        bv_arr = np.stack([x0, y0, x1 - x0, y1 - y0], axis=1)
        vf_arr = np.ones(N)
        pxa_arr = np.full(N, -1, dtype=np.int64)
        pxv_arr = np.full(N, -1, dtype=np.int64)
    else:
        bo_arr = np.array(bbox_obj, dtype=np.float64).reshape(N, 4)
        bv_arr = np.array(bbox_visib, dtype=np.float64).reshape(N, 4)
        vf_arr = np.array(visib, dtype=np.float64)
        pxa_arr = np.array(pxa, dtype=np.int64)
        pxv_arr = np.array(pxv, dtype=np.int64)
    return BopScene(
        scene_dir=scene_dir,
        scene_id=scene_id,
        im_ids=im_ids,
        K=K,
        depth_scale=depth_scale,
        rgb_paths=rgb_paths,
        width=width,
        height=height,
        inst_im=inst_im_arr,
        inst_gt=np.array(inst_gt, dtype=np.int64),
        obj_id=np.array(obj_ids, dtype=np.int64),
        R_m2c=R_arr,
        t_m2c=t_arr,
        bbox_obj=bo_arr,
        bbox_visib=bv_arr,
        visib_fract=vf_arr,
        px_count_all=pxa_arr,
        px_count_visib=pxv_arr,
    )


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
        image_size = None
        cam_path = root / "camera.json"
        if cam_path.is_file():
            cam = load_json(cam_path)
            if isinstance(cam, dict) and "width" in cam and "height" in cam:
                wh = _numbers([cam["width"], cam["height"]], 2, cam_path, '["width|height"]')
                image_size = (int(wh[0]), int(wh[1]))
        if scene_ids is None:
            dirs = sorted(
                (p for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit()),
                key=lambda p: int(p.name),
            )
        else:
            dirs = [split_dir / f"{int(s):06d}" for s in scene_ids]
            for d in dirs:
                if not d.is_dir():
                    raise BopFormatError(f"{d}: scene directory not found (split={split!r}).")
        dirs = dirs[:max_scenes]
        if not dirs:
            raise BopFormatError(f"{split_dir}: no scene directories (expected <scene_id:06d>/).")
        scenes = [load_scene(d, models, image_size) for d in dirs]
        log.info(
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


# --------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------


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
