"""BOP scenes: one ``<split>/<scene_id:06d>`` directory read, validated and held as a
struct of arrays over its instances.

Every file and field is checked as it is read (:class:`BopFormatError` names file, field
and expectation); the instances' arrays are built once all of them have been read.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from swifttrack.data.bop._image import _encoded_image_complete, _image_size, decode_strict
from swifttrack.data.bop._json import (
    _ORTHO_TOL,
    BopFormatError,
    _field,
    _is_int,
    _numbers,
    _read_bytes,
    _where,
    load_json,
)
from swifttrack.data.bop._models import ObjectModel

log = logging.getLogger(__name__)

_RGB_EXTS = (".png", ".jpg", ".jpeg")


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
        data = _read_bytes(path, f"image missing (im_id {int(self.im_ids[i])})", "image")
        bgr, warned = decode_strict(data)
        if bgr is None or not _encoded_image_complete(data):
            raise BopFormatError(
                f"{path}: unreadable image (im_id {int(self.im_ids[i])}): corrupt or "
                "truncated; expected a complete PNG/JPEG."
            )
        if warned:
            raise BopFormatError(
                f"{path}: corrupt image (im_id {int(self.im_ids[i])}): the decoder says "
                f"{warned!r}; expected a clean PNG/JPEG (re-encode or replace the file)."
            )
        if bgr.shape[:2] != (self.height, self.width):
            raise BopFormatError(
                f"{path}: image is {bgr.shape[1]} x {bgr.shape[0]} px (im_id "
                f"{int(self.im_ids[i])}), but the scene's images are {self.width} x "
                f"{self.height} (camera.json width/height or the first image)."
            )
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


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
    files = _read_scene_files(Path(scene_dir))
    K, depth_scale = _read_cameras(files)
    rgb_paths = _find_images(files.scene_dir, files.im_ids)
    if image_size is None:
        image_size = _image_size(rgb_paths[0])
    width, height = int(image_size[0]), int(image_size[1])
    instances = _read_instances(files, models)
    return BopScene(
        scene_dir=files.scene_dir,
        scene_id=files.scene_id,
        im_ids=files.im_ids,
        K=K,
        depth_scale=depth_scale,
        rgb_paths=rgb_paths,
        width=width,
        height=height,
        **_instance_arrays(instances, files, models, K, (width, height)),
    )


@dataclass
class _SceneFiles:
    """The three JSON files of a scene directory, each an object keyed by im_id.

    Attributes:
        im_ids: (F,) int64 image ids listed in scene_camera.json, sorted.
        info: scene_gt_info.json's content, None where the file is absent.
    """

    scene_dir: Path
    scene_id: int
    cam_path: Path
    gt_path: Path
    info_path: Path
    cam: dict
    gt: dict
    info: dict | None
    im_ids: np.ndarray


def _read_scene_files(scene_dir: Path) -> _SceneFiles:
    """Reads scene_camera, scene_gt and (if present) scene_gt_info.json of a scene.

    Raises:
        BopFormatError: If the directory is missing or not named by an int, a file is not
            an object keyed by int im_ids, no image is listed, or scene_gt lists an im_id
            scene_camera does not.
    """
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
    info = load_json(info_path) if info_path.is_file() else None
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
    return _SceneFiles(scene_dir, scene_id, cam_path, gt_path, info_path, cam, gt, info, im_ids)


def _read_cameras(files: _SceneFiles) -> tuple[np.ndarray, np.ndarray]:
    """(F, 3, 3) float64 intrinsics (px) and (F,) depth scales (1 where absent) per image."""
    F = len(files.im_ids)
    K = np.empty((F, 3, 3), dtype=np.float64)
    depth_scale = np.ones(F, dtype=np.float64)
    cam, cam_path = files.cam, files.cam_path
    for i, im_id in enumerate(files.im_ids.tolist()):
        e = _field(cam, str(im_id), cam_path, "", "an im_id entry")
        w = _where(str(im_id))
        K[i] = _numbers(
            _field(e, "cam_K", cam_path, w, "9 numbers"), 9, cam_path, w + '["cam_K"]'
        ).reshape(3, 3)
        if "depth_scale" in e:
            depth_scale[i] = _numbers([e["depth_scale"]], 1, cam_path, w + '["depth_scale"]')[0]
    return K, depth_scale


def _find_images(scene_dir: Path, im_ids: np.ndarray) -> list[Path]:
    """``rgb/{im_id:06d}`` with the first extension of ``_RGB_EXTS`` present, per image.

    Raises:
        BopFormatError: If an image is missing.
    """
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
    return rgb_paths


@dataclass
class _Instances:
    """A scene's instances as read, one list entry per instance (see :class:`BopScene`).

    The box, visible-fraction and pixel-count lists stay empty without scene_gt_info.
    """

    inst_im: list[int] = field(default_factory=list)
    inst_gt: list[int] = field(default_factory=list)
    obj_id: list[int] = field(default_factory=list)
    R_m2c: list[np.ndarray] = field(default_factory=list)
    t_m2c: list[np.ndarray] = field(default_factory=list)
    bbox_obj: list[np.ndarray] = field(default_factory=list)
    bbox_visib: list[np.ndarray] = field(default_factory=list)
    visib_fract: list[float] = field(default_factory=list)
    px_count_all: list[int] = field(default_factory=list)
    px_count_visib: list[int] = field(default_factory=list)


def _read_instances(files: _SceneFiles, models: dict[int, ObjectModel]) -> _Instances:
    """Reads every image's scene_gt list and, if present, the aligned scene_gt_info list."""
    out = _Instances()
    no_gt = 0
    for i, im_id in enumerate(files.im_ids.tolist()):
        key = str(im_id)
        if key not in files.gt:
            no_gt += 1
            continue
        gts = files.gt[key]
        if not isinstance(gts, list):
            raise BopFormatError(
                f"{files.gt_path.name}{_where(key)}: expected a list of instances "
                f"({files.gt_path})."
            )
        infos = _aligned_infos(files, key, len(gts))
        for j, g in enumerate(gts):
            _read_pose(out, files.gt_path, _where(key, j), g, models)
            out.inst_im.append(i)
            out.inst_gt.append(j)
            if infos is not None:
                _read_info(out, files.info_path, _where(key, j), infos[j])
    if no_gt:
        log.info(
            "%s: %d of %d images have no scene_gt entry (no instances).",
            files.scene_dir,
            no_gt,
            len(files.im_ids),
        )
    return out


def _aligned_infos(files: _SceneFiles, key: str, n: int) -> list | None:
    """scene_gt_info's list of image ``key`` (None without the file), checked to hold ``n``
    entries, one per scene_gt instance."""
    if files.info is None:
        return None
    path = files.info_path
    infos = _field(files.info, key, path, "", "an im_id entry aligned with scene_gt.json")
    if not isinstance(infos, list) or len(infos) != n:
        got = len(infos) if isinstance(infos, list) else type(infos).__name__
        raise BopFormatError(
            f"{path.name}{_where(key)}: expected a list of {n} entries aligned "
            f"with scene_gt.json{_where(key)}, got {got} ({files.scene_dir})."
        )
    return infos


def _read_pose(
    out: _Instances, path: Path, where: str, g: Any, models: dict[int, ObjectModel]
) -> None:
    """Appends one scene_gt entry's obj_id, ``cam_R_m2c`` (9 numbers) and ``cam_t_m2c`` (mm)."""
    oid = _field(g, "obj_id", path, where, "an int obj_id")
    if not isinstance(oid, int) or oid not in models:
        raise BopFormatError(
            f'{path.name}{where}["obj_id"]: obj_id {oid!r} not in models_info.json '
            f"(known: {sorted(models)}) ({path})."
        )
    R = _numbers(_field(g, "cam_R_m2c", path, where, "9 numbers"), 9, path, where + '["cam_R_m2c"]')
    t = _numbers(
        _field(g, "cam_t_m2c", path, where, "3 numbers (mm)"), 3, path, where + '["cam_t_m2c"]'
    )
    out.obj_id.append(oid)
    out.R_m2c.append(R)
    out.t_m2c.append(t)


def _read_info(out: _Instances, path: Path, where: str, e: Any) -> None:
    """Appends one scene_gt_info entry: boxes (xywh px), visib_fract, pixel counts (-1 if
    absent)."""
    boxes = []
    for name in ("bbox_obj", "bbox_visib"):
        value = _field(e, name, path, where, "[x, y, w, h]")
        boxes.append(_numbers(value, 4, path, where + _where(name)))
    for box, name in zip(boxes, ("bbox_obj", "bbox_visib"), strict=True):
        _check_box(box, path, where + _where(name))
    vf = _field(e, "visib_fract", path, where, "a number in [0, 1]")
    out.visib_fract.append(_numbers([vf], 1, path, where + '["visib_fract"]')[0])
    out.bbox_obj.append(boxes[0])
    out.bbox_visib.append(boxes[1])
    for counts, key in ((out.px_count_all, "px_count_all"), (out.px_count_visib, "px_count_visib")):
        n_px = _numbers([e.get(key, -1)], 1, path, where + _where(key))[0]
        counts.append(int(n_px))


def _instance_arrays(
    inst: _Instances,
    files: _SceneFiles,
    models: dict[int, ObjectModel],
    K: np.ndarray,
    image_size: tuple[int, int],
) -> dict[str, np.ndarray]:
    """:class:`BopScene`'s instance arrays; rotations checked, boxes projected from the
    model box where scene_gt_info is absent.

    Args:
        K: (F, 3, 3) intrinsics per image, px.
        image_size: ``(width, height)`` px.
    """
    N = len(inst.obj_id)
    R = np.array(inst.R_m2c, dtype=np.float64).reshape(N, 3, 3)
    _check_rotations(R, files.gt_path, [files.im_ids[i] for i in inst.inst_im], inst.inst_gt)
    arrays = {
        "inst_im": np.array(inst.inst_im, dtype=np.int64),
        "inst_gt": np.array(inst.inst_gt, dtype=np.int64),
        "obj_id": np.array(inst.obj_id, dtype=np.int64),
        "R_m2c": R,
        "t_m2c": np.array(inst.t_m2c, dtype=np.float64).reshape(N, 3),
    }
    if files.info is None:
        log.warning(
            "%s: scene_gt_info.json absent; bbox_obj from projected model box corners, "
            "bbox_visib = bbox_obj clipped to the image, visib_fract = 1 for %d instances.",
            files.scene_dir,
            N,
        )
        return {**arrays, **_projected_info(arrays, models, K, image_size)}
    return {
        **arrays,
        "bbox_obj": np.array(inst.bbox_obj, dtype=np.float64).reshape(N, 4),
        "bbox_visib": np.array(inst.bbox_visib, dtype=np.float64).reshape(N, 4),
        "visib_fract": np.array(inst.visib_fract, dtype=np.float64),
        "px_count_all": np.array(inst.px_count_all, dtype=np.int64),
        "px_count_visib": np.array(inst.px_count_visib, dtype=np.int64),
    }


def _projected_info(
    arrays: dict[str, np.ndarray],
    models: dict[int, ObjectModel],
    K: np.ndarray,
    image_size: tuple[int, int],
) -> dict[str, np.ndarray]:
    """What scene_gt_info would hold, from the model box: ``bbox_obj`` the box of its
    projected corners, ``bbox_visib`` that box clipped to the image, ``visib_fract`` 1 and
    unknown (-1) pixel counts.

    Args:
        arrays: ``inst_im``, ``obj_id``, ``R_m2c`` (N, 3, 3) and ``t_m2c`` (N, 3) mm.
        K: (F, 3, 3) intrinsics per image, px.
        image_size: ``(width, height)`` px.
    """
    width, height = image_size
    R_arr, t_arr, inst_im = arrays["R_m2c"], arrays["t_m2c"], arrays["inst_im"]
    N = len(R_arr)
    bo_arr = np.zeros((N, 4))
    for n in range(N):
        X = models[int(arrays["obj_id"][n])].corners_mm.astype(np.float64) @ R_arr[n].T + t_arr[n]
        x = X @ K[inst_im[n]].T
        uv = x[:, :2] / np.maximum(x[:, 2:], 1e-6)
        bo_arr[n] = _bbox_from_points(uv)
    x0 = np.clip(bo_arr[:, 0], 0, width - 1)
    y0 = np.clip(bo_arr[:, 1], 0, height - 1)
    x1 = np.clip(bo_arr[:, 0] + bo_arr[:, 2], 0, width - 1)
    y1 = np.clip(bo_arr[:, 1] + bo_arr[:, 3], 0, height - 1)
    return {
        "bbox_obj": bo_arr,
        "bbox_visib": np.stack([x0, y0, x1 - x0, y1 - y0], axis=1),
        "visib_fract": np.ones(N),
        "px_count_all": np.full(N, -1, dtype=np.int64),
        "px_count_visib": np.full(N, -1, dtype=np.int64),
    }
