"""Self-check of a BOP dataset's ground truth against its own model meshes.

Reads what was written (through :mod:`swifttrack.data.bop`, which already rejects malformed
files, non-rotations and unknown obj_ids) and verifies, per object model:

- ``model``: every object an instance shows has a PLY with points (ADD, ADD-S and the box
  checks need them); the message names the missing file;
- ``models_info``: models_info's diameter, min and size agree with the PLY (within 3 % of
  the diameter), since the metrics' thresholds read them;

and per instance:

- ``image``: the frame's RGB file exists;
- ``depth``: the whole model lies in front of the camera (positive depth);
- ``px_count``: 0 <= ``px_count_visib`` <= ``px_count_all`` (where both are stored);
- ``visib_fract``: in [0, 1] and equal to ``px_count_visib / px_count_all`` (0 when
  nothing is counted), within :data:`VISIB_FRACT_TOL`;
- ``bbox_obj``: within ``bbox_tol_px`` of the box of the model PLY projected with the
  stored pose and ``cam_K``, unclipped (as the writer and bop_toolkit's ``calc_gt_info``
  store it: the full silhouette, which may extend past the image); each side is compared,
  ``x``, ``y``, ``x + w``, ``y + h``;
- ``bbox_visib``: ``[-1, -1, -1, -1]`` where no pixel is visible, else inside both
  ``bbox_obj`` and the image.

The ``px_count``, ``visib_fract`` and box checks compare stored values: a scene without
``scene_gt_info.json`` has none (the reader projects its boxes), so there only the model,
image and depth checks apply, and the report counts those instances apart.

Boxes follow BOP's ``calc_2d_bbox`` over pixel indices (``w = x_max - x_min``), and
pixel centres sit at integer coordinates, so a raster box is within about one pixel of
the continuous projection. Reusable on any BOP dataset root; the synthetic generator
runs it on what it wrote.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from swifttrack.data.bop import BopDataset, BopScene, ObjectModel, list_splits, load_models
from swifttrack.data.bop._models import info_mesh_mismatches

__all__ = [
    "BBOX_OBJ_TOL_PX",
    "CHECKS",
    "STORED_CHECKS",
    "VISIB_FRACT_TOL",
    "CheckReport",
    "DatasetCheckError",
    "Violation",
    "check_dataset",
    "projected_boxes",
]

log = logging.getLogger(__name__)

#: The checks, in report order (one list: the report, the errors and the tests use it).
CHECKS = ("model", "models_info", "image", "depth", "px_count", "visib_fract", "bbox_obj",
          "bbox_visib")  # fmt: skip
#: The checks that compare the values of ``scene_gt_info.json``.
STORED_CHECKS = ("px_count", "visib_fract", "bbox_obj", "bbox_visib")
#: Default tolerance between bbox_obj and the projected PLY box, px per side: a raster
#: box lies within half a pixel (plus the 1/16 px fixed-point rounding) of the projection.
BBOX_OBJ_TOL_PX = 1.0
#: Tolerance between visib_fract and px_count_visib / px_count_all (writers round it).
VISIB_FRACT_TOL = 1e-5
_MIN_DEPTH_MM = 1e-3


class DatasetCheckError(ValueError):
    """A dataset's ground truth failed :func:`check_dataset`; the message lists examples."""


@dataclass(frozen=True)
class Violation:
    """One failed check of one instance.

    Attributes:
        check: One of :data:`CHECKS`.
        file: The file whose value failed: the scene's ``scene_gt_info.json`` (stored
            counts and boxes) or ``scene_gt.json`` (poses, images), or a model's PLY or
            ``models_info.json`` (then ``im_id`` and ``gt_idx`` are -1).
        im_id: Image id.
        gt_idx: Position of the instance in the image's scene_gt list.
        obj_id: Object id.
        message: The stored values and what was expected.
    """

    check: str
    file: Path
    im_id: int
    gt_idx: int
    obj_id: int
    message: str

    def __str__(self) -> str:
        if self.im_id < 0:  # a model's
            return f"{self.file} (obj_id {self.obj_id}): {self.message}"
        return f'{self.file}["{self.im_id}"][{self.gt_idx}] (obj_id {self.obj_id}): {self.message}'


@dataclass
class CheckReport:
    """Result of :func:`check_dataset`.

    Attributes:
        root: Dataset root.
        instances: Instances checked, per split.
        counts: Violations per check (keys :data:`CHECKS`).
        examples: The first ``max_examples`` violations of each check.
        bbox_unchecked: Instances whose model has no PLY (bbox_obj not compared).
        projected: Instances of scenes without ``scene_gt_info.json`` (only the model,
            image and depth checks apply to them).
        bbox_tol_px: Tolerance used for bbox_obj, px.
        seconds: Wall time of the check, s.
    """

    root: Path
    instances: dict[str, int] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(CHECKS, 0))
    examples: list[Violation] = field(default_factory=list)
    bbox_unchecked: int = 0
    projected: int = 0
    bbox_tol_px: float = BBOX_OBJ_TOL_PX
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        """True if no check failed."""
        return not any(self.counts.values())

    def summary(self) -> str:
        """Multi-line text: totals per check, then the examples (file, im_id, gt, values)."""
        n = sum(self.instances.values())
        per_split = ", ".join(f"{s} {k}" for s, k in self.instances.items())
        head = (
            f"dataset check of {self.root}: {n} instances ({per_split}) in {self.seconds:.1f} s, "
            f"bbox_obj tolerance {self.bbox_tol_px:g} px: "
            + ("ok" if self.ok else f"{sum(self.counts.values())} violations")
        )
        lines = [head, "  " + ", ".join(f"{c}: {self.counts[c]}" for c in CHECKS)]
        if self.bbox_unchecked:
            lines.append(f"  bbox_obj not compared for {self.bbox_unchecked} instances (no PLY)")
        if self.projected:
            lines.append(
                f"  {self.projected} instances in scenes without scene_gt_info.json: boxes "
                "projected from the PLY, only the model, image and depth checks apply"
            )
        lines += [f"  {v.check}: {v}" for v in self.examples]
        return "\n".join(lines)

    def raise_if_failed(self) -> None:
        """Raises :class:`DatasetCheckError` with :meth:`summary` if any check failed."""
        if not self.ok:
            raise DatasetCheckError(self.summary())


def _hull_points(model: ObjectModel) -> np.ndarray | None:
    """(h, 3) float64 convex-hull vertices of the PLY points, mm (None without a PLY).

    A perspective projection of points in front of the camera attains its image box at
    hull vertices, so projecting them gives the box of the whole mesh.
    """
    if model.points_mm is None or not len(model.points_mm):
        return None
    p = model.points_mm.astype(np.float64)
    try:
        return p[ConvexHull(p).vertices]
    except (QhullError, ValueError):  # flat or tiny point sets: project them all
        return p


def projected_boxes(
    points_mm: np.ndarray, R_m2c: np.ndarray, t_m2c: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Image boxes of a point set under N poses.

    Args:
        points_mm: (P, 3) model points, mm.
        R_m2c: (N, 3, 3) rotations, model to camera.
        t_m2c: (N, 3) translations, mm.
        K: (N, 3, 3) intrinsics, px.

    Returns:
        ``(lo_hi, min_depth)``: (N, 4) ``x_min, y_min, x_max, y_max`` px, and (N,) the
        nearest point's depth, mm (the box is meaningless where it is not positive).
    """
    X = np.einsum("nij,pj->npi", R_m2c, points_mm) + t_m2c[:, None]  # (N, P, 3) camera, mm
    x = np.einsum("nij,npj->npi", K, X)  # (N, P, 3)
    z = np.maximum(x[..., 2:], _MIN_DEPTH_MM)
    uv = x[..., :2] / z  # (N, P, 2) px
    return np.concatenate([uv.min(1), uv.max(1)], axis=1), X[..., 2].min(1)


def _count_checks(s: BopScene) -> dict[str, tuple[np.ndarray, list[str]]]:
    """px_count and visib_fract violations: (bad instance indices, messages)."""
    pa, pv, vf = s.px_count_all, s.px_count_visib, s.visib_fract
    known = (pa != -1) & (pv != -1)
    bad_px = np.flatnonzero(known & ((pv < 0) | (pv > pa)))
    ratio = np.where(pa > 0, pv / np.maximum(pa, 1), 0.0)
    bad_vf = np.flatnonzero(
        (vf < 0) | (vf > 1) | (known & (np.abs(vf - ratio) > VISIB_FRACT_TOL)) | ~np.isfinite(vf)
    )
    return {
        "px_count": (
            bad_px,
            [
                f"px_count_visib {pv[n]} and px_count_all {pa[n]}: expected "
                "0 <= px_count_visib <= px_count_all"
                for n in bad_px
            ],
        ),
        "visib_fract": (
            bad_vf,
            [
                f"visib_fract {vf[n]:.6g}: expected in [0, 1] and px_count_visib / "
                f"px_count_all = {pv[n]} / {pa[n]}" + (f" = {ratio[n]:.6g}" if known[n] else "")
                for n in bad_vf
            ],
        ),
    }


def _bbox_visib_checks(s: BopScene) -> tuple[np.ndarray, list[str]]:
    """bbox_visib violations: -1s iff invisible, else inside bbox_obj and the image."""
    bo, bv = s.bbox_obj, s.bbox_visib
    invisible = (s.px_count_visib == 0) | (s.visib_fract == 0)
    none = np.all(bv == -1, axis=1)
    lo_o, hi_o = bo[:, :2], bo[:, :2] + bo[:, 2:]
    lo_v, hi_v = bv[:, :2], bv[:, :2] + bv[:, 2:]
    size = np.array([s.width - 1, s.height - 1])
    inside = np.all((lo_v >= lo_o) & (hi_v <= hi_o) & (lo_v >= 0) & (hi_v <= size), axis=1)
    bad = np.flatnonzero(np.where(invisible, ~none, none | ~inside | np.any(bv[:, 2:] < 0, 1)))
    msgs = [
        f"bbox_visib {bv[n].astype(int).tolist()} with bbox_obj {bo[n].astype(int).tolist()}, "
        f"px_count_visib {s.px_count_visib[n]}: expected "
        + (
            "[-1, -1, -1, -1] (nothing visible)"
            if invisible[n]
            else f"a box inside bbox_obj and the {s.width} x {s.height} image"
        )
        for n in bad
    ]
    return bad, msgs


def _bbox_obj_checks(
    s: BopScene, hulls: dict[int, np.ndarray | None], tol_px: float
) -> tuple[np.ndarray, list[str], int]:
    """bbox_obj violations against the projected PLY box; also the unchecked count."""
    bad_all: list[int] = []
    msgs: dict[int, str] = {}
    unchecked = 0
    for oid in np.unique(s.obj_id).tolist():
        idx = np.flatnonzero(s.obj_id == oid)
        hull = hulls.get(oid)
        if hull is None:
            unchecked += len(idx)
            continue
        box, zmin = projected_boxes(hull, s.R_m2c[idx], s.t_m2c[idx], s.K[s.inst_im[idx]])
        stored = np.concatenate([s.bbox_obj[idx, :2], s.bbox_obj[idx, :2] + s.bbox_obj[idx, 2:]], 1)
        err = np.abs(stored - box).max(1)
        for j in np.flatnonzero((err > tol_px) | (zmin <= 0) | ~np.isfinite(err)):
            n = int(idx[j])
            bad_all.append(n)
            xywh = np.concatenate([box[j, :2], box[j, 2:] - box[j, :2]])
            msgs[n] = (
                f"bbox_obj {s.bbox_obj[n].astype(int).tolist()}, projected PLY box "
                f"{np.round(xywh, 1).tolist()} ({err[j]:.1f} px apart; expected <= {tol_px:g} px"
                + (f"; the model reaches {zmin[j]:.1f} mm depth)" if zmin[j] <= 0 else ")")
            )
    order = sorted(bad_all)
    return np.asarray(order, np.int64), [msgs[n] for n in order], unchecked


def check_dataset(
    root: Path,
    splits: list[str] | None = None,
    bbox_tol_px: float = BBOX_OBJ_TOL_PX,
    max_examples: int = 5,
) -> CheckReport:
    """Checks every instance's stored ground truth (see the module docstring).

    Args:
        root: BOP dataset root (``models/`` with PLYs, ``<split>/<scene_id>/``).
        splits: Split folders to check; every folder holding scenes if None.
        bbox_tol_px: Largest allowed distance per side between bbox_obj and the
            projected PLY box, px.
        max_examples: Violations kept per check as examples.

    Returns:
        The report (it does not raise; see :meth:`CheckReport.raise_if_failed`).

    Raises:
        BopFormatError: If a file is missing or malformed (from the reader).
    """
    t0 = time.perf_counter()
    root = Path(root)
    report = CheckReport(root=root, bbox_tol_px=bbox_tol_px)
    models = load_models(root)
    hulls = {oid: _hull_points(m) for oid, m in models.items()}
    kept = dict.fromkeys(CHECKS, 0)
    shown: set[int] = set()  # objects of the instances

    def add(check: str, v: Violation) -> None:
        report.counts[check] += 1
        if kept[check] < max_examples:
            report.examples.append(v)
            kept[check] += 1

    for split in list_splits(root) if splits is None else splits:
        ds = BopDataset.open(root, split, load_points=False)
        report.instances[split] = 0
        for s in ds.scenes:
            report.instances[split] += s.num_instances
            shown.update(int(o) for o in np.unique(s.obj_id))
            found = {"image": _image_checks(s), "depth": _depth_checks(s, hulls)}
            if (s.scene_dir / "scene_gt_info.json").is_file():
                found.update(_count_checks(s))
                bad, msgs, unchecked = _bbox_obj_checks(s, hulls, bbox_tol_px)
                found["bbox_obj"] = (bad, msgs)
                found["bbox_visib"] = _bbox_visib_checks(s)
                report.bbox_unchecked += unchecked
            else:
                report.projected += s.num_instances
            for check, (bad, msgs) in found.items():
                for n, msg in zip(bad, msgs, strict=True):
                    add(check, _violation(check, s, int(n), msg))
    for oid in sorted(shown):
        m, ply = models[oid], root / "models" / f"obj_{oid:06d}.ply"
        if hulls.get(oid) is None:
            add("model", Violation("model", ply, -1, -1, oid, "missing or without vertices: "
                                   "expected the object's mesh (ADD / ADD-S need it)"))  # fmt: skip
            continue
        for msg in info_mesh_mismatches(oid, ply, m.points_mm, m.diameter_mm, m.min_mm, m.size_mm):
            add("models_info", Violation("models_info", root / "models" / "models_info.json",
                                         -1, -1, oid, msg))  # fmt: skip
    report.examples.sort(key=lambda v: CHECKS.index(v.check))
    report.seconds = time.perf_counter() - t0
    log.info("%s", report.summary().split("\n", 1)[0])
    return report


def _image_checks(s: BopScene) -> tuple[np.ndarray, list[str]]:
    """Instances whose frame's RGB file is missing."""
    missing = {i for i, p in enumerate(s.rgb_paths) if not Path(p).is_file()}
    bad = np.flatnonzero(np.isin(s.inst_im, sorted(missing)))
    return bad, [f"image {s.rgb_paths[s.inst_im[n]]} missing" for n in bad]


def _depth_checks(s: BopScene, hulls: dict[int, np.ndarray | None]) -> tuple[np.ndarray, list]:
    """Instances whose model reaches zero or negative depth (behind the camera)."""
    bad: list[int] = []
    msgs: dict[int, str] = {}
    for oid in np.unique(s.obj_id).tolist():
        idx = np.flatnonzero(s.obj_id == oid)
        hull = hulls.get(oid)
        pts = hull if hull is not None else np.zeros((1, 3))  # no PLY: the model origin
        _, zmin = projected_boxes(pts, s.R_m2c[idx], s.t_m2c[idx], s.K[s.inst_im[idx]])
        for j in np.flatnonzero(~(zmin > 0)):
            bad.append(int(idx[j]))
            msgs[int(idx[j])] = (
                f"cam_t_m2c {np.round(s.t_m2c[idx[j]], 1).tolist()} mm puts the model at "
                f"{zmin[j]:.1f} mm depth: expected it in front of the camera (depth > 0)"
            )
    order = sorted(bad)
    return np.asarray(order, np.int64), [msgs[n] for n in order]


def _violation(check: str, s: BopScene, n: int, msg: str) -> Violation:
    stored = "scene_gt_info.json" if check in STORED_CHECKS else "scene_gt.json"
    return Violation(
        check=check,
        file=s.scene_dir / stored,
        im_id=int(s.im_ids[s.inst_im[n]]),
        gt_idx=int(s.inst_gt[n]),
        obj_id=int(s.obj_id[n]),
        message=msg,
    )
