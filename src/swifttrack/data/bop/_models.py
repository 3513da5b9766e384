"""BOP object models: ``models/models_info.json`` (diameter, model box, symmetries) and the
model PLYs, checked against each other."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import pdist

from swifttrack.data._symmetry import symmetry_transformations
from swifttrack.data.bop._json import (
    _ORTHO_TOL,
    BopFormatError,
    _field,
    _is_int,
    _numbers,
    _where,
    load_json,
)
from swifttrack.data.bop._ply import read_ply

log = logging.getLogger(__name__)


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
    for key, entry in info.items():
        if not _is_int(key):
            raise BopFormatError(f'{info_path.name}["{key}"]: expected an integer obj_id key.')
        models[int(key)] = _read_model(info_path, key, entry, names, load_points)
    missing_ply = [i for i, m in models.items() if load_points and m.points_mm is None]
    if missing_ply:
        log.warning(
            "%s: %d model PLY(s) missing, points_mm=None: %s", mdir, len(missing_ply), missing_ply
        )
    return dict(sorted(models.items()))


def _read_model(
    info_path: Path, key: str, entry: dict, names: dict, load_points: bool
) -> ObjectModel:
    """One models_info entry (and, with ``load_points``, its PLY beside models_info).

    The name is the entry's ``"name"``, else ``names[key]`` (models_names.json), else
    ``obj_{obj_id:06d}``.

    Raises:
        BopFormatError: If the entry lacks a number or its symmetries are malformed.
    """
    obj_id = int(key)
    w = _where(key)
    exp = "a number"
    diameter = float(_numbers([_field(entry, "diameter", info_path, w, exp)], 1, info_path, w)[0])
    mins = [_field(entry, f"min_{a}", info_path, w, exp) for a in "xyz"]
    sizes = [_field(entry, f"size_{a}", info_path, w, exp) for a in "xyz"]
    min_mm = _numbers(mins, 3, info_path, w + '["min_x|y|z"]')
    size_mm = _numbers(sizes, 3, info_path, w + '["size_x|y|z"]')
    discrete, axes, offsets = _symmetries(entry, info_path, w)
    name = entry.get("name") or names.get(key) or f"obj_{obj_id:06d}"
    points = None
    ply_path = info_path.parent / f"obj_{obj_id:06d}.ply"
    if load_points and ply_path.is_file():
        points = read_ply(ply_path).vertices_mm
        # A mismatch is a warning here; the dataset check (--check) fails on it.
        for msg in info_mesh_mismatches(obj_id, ply_path, points, diameter, min_mm, size_mm):
            log.warning("%s; check the model file and its models_info entry.", msg)
    return ObjectModel(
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


def info_mesh_mismatches(
    obj_id: int,
    ply_path: Path,
    points: np.ndarray,
    diameter_mm: float,
    min_mm: np.ndarray,
    size_mm: np.ndarray,
) -> list[str]:
    """Where models_info's diameter, min or size disagree with the PLY by more than
    :data:`_INFO_TOL` of the diameter: one message each.

    Metrics (ADD < 0.1 d) and boxes read models_info while points come from the PLY; a
    mismatch (a wrong or shared PLY, a rescaled model) silently skews both.

    Args:
        points: (P, 3) PLY vertices, mm.
        diameter_mm, min_mm, size_mm: the listed values, mm ((3,) for min and size).
    """
    if not len(points):
        return []
    lo = points.min(0).astype(np.float64)
    ply = {
        "diameter": np.array([_points_diameter_mm(points)]),
        "min_x|y|z": lo,
        "size_x|y|z": points.max(0).astype(np.float64) - lo,
    }
    listed = {"diameter": np.array([diameter_mm]), "min_x|y|z": min_mm, "size_x|y|z": size_mm}
    tol = _INFO_TOL * max(diameter_mm, float(ply["diameter"][0]))
    return [
        f"models_info.json obj_id {obj_id}: {name} = {np.round(want, 3).tolist()} mm, but "
        f"{ply_path} gives {np.round(ply[name], 3).tolist()} mm (more than "
        f"{100 * _INFO_TOL:.0f} % of the diameter apart)"
        for name, want in listed.items()
        if np.abs(ply[name] - want).max() > tol
    ]
