"""Pose-estimator plug-ins: what feeds the tracker a box and a pose every N frames
(thesis 2.1, Figure 2.1: GDR-Net at a low rate, SwiftTrack in between).

- ``oracle``: the ground truth, optionally with noise (stands in for GDR-Net);
- ``bop_csv``: estimates read from a BOP results CSV (GDR-Net's and other BOP methods'
  output); the 2D box is the projection of the model at the estimated pose.

Each estimator answers :meth:`PoseEstimator.estimate` for one frame of one scene, one
estimate per obj_id. Where a scene holds several copies of one object, the estimate is of
the instance the video follows: the oracle's is the identity chain of
:func:`swifttrack.data.identity.followed_instances`; a CSV's is the row nearest to the
tracked pose (``prior``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from swifttrack import geometry as G
from swifttrack.data.bop import BopScene, ObjectModel
from swifttrack.data.identity import followed_instances_cached
from swifttrack.registry import Registry, SettingError, check_number
from swifttrack.tracking.io import ResultsFormatError, read_bop_results


@dataclass
class Estimate:
    """Estimates of the objects of one frame (one per obj_id).

    Attributes:
        obj_id: (N,) int64.
        box_xywh: (N, 4) float64 2D box, top-left x, y, width, height, px.
        R_m2c: (N, 3, 3) float64 rotation, model to camera.
        t_m2c: (N, 3) float64 translation, model to camera, mm.
        score: (N,) float64 confidence.
    """

    obj_id: np.ndarray
    box_xywh: np.ndarray
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    score: np.ndarray

    def __len__(self) -> int:
        return len(self.obj_id)

    @classmethod
    def empty(cls) -> Estimate:
        """No object."""
        return cls(
            np.zeros(0, np.int64),
            np.zeros((0, 4)),
            np.zeros((0, 3, 3)),
            np.zeros((0, 3)),
            np.zeros(0),
        )

    def select(self, keep: np.ndarray) -> Estimate:
        """The estimates where ``keep`` (bool (N,) or indices) holds."""
        return Estimate(
            self.obj_id[keep], self.box_xywh[keep], self.R_m2c[keep], self.t_m2c[keep],
            self.score[keep],
        )  # fmt: skip


class PoseEstimator(Protocol):
    """A pose-estimation method the tracker calls every ``period`` frames."""

    name: str

    def estimate(
        self, scene: BopScene, frame: int, prior: dict[int, np.ndarray] | None = None
    ) -> Estimate:
        """Estimates for frame index ``frame`` (into ``scene.im_ids``) of ``scene``.

        Args:
            prior: ``{obj_id: (3,) t_m2c mm}``, the poses being tracked (None = none yet):
                where an estimator has several candidates of one object it returns the
                one that continues the track.
        """
        ...


def projected_box_xywh(
    model: ObjectModel, R_m2c: np.ndarray, t_m2c: np.ndarray, K: np.ndarray
) -> np.ndarray:
    """2D box of the projected model (its points if loaded, else its box corners), xywh px:
    BOP's ``bbox_obj`` for that pose.

    Args:
        R_m2c: (3, 3); t_m2c: (3,) mm; K: (3, 3).
    """
    pts = model.points_mm if model.points_mm is not None and len(model.points_mm) else None
    uv = G.project_points(
        torch.as_tensor(model.corners_mm if pts is None else pts, dtype=torch.float64),
        torch.as_tensor(R_m2c, dtype=torch.float64)[None],
        torch.as_tensor(t_m2c, dtype=torch.float64)[None],
        torch.as_tensor(K, dtype=torch.float64)[None],
    )  # (1, 8, 2)
    return G.xyxy_to_xywh(G.box_from_points(uv))[0].numpy()


class OracleEstimator:
    """The ground truth (``bbox_obj`` and ``cam_R_m2c``/``cam_t_m2c``), optionally noisy.

    One instance per object: the one the video follows
    (:func:`~swifttrack.data.identity.followed_instances`, the identity chain from the
    first image where the object appears), the instance the errors are measured against.
    ``prior`` is not needed: the ground truth knows the identity.

    Noise is uniform: translation per axis in ``[-noise_t_mm, noise_t_mm]`` mm; rotation
    by an angle in ``[0, noise_r_deg]`` degrees about a random axis (applied on the left,
    camera frame); box centre per axis and width/height in ``[-noise_box_px, noise_box_px]``
    px. The draw for (scene, frame) is reproducible from ``seed``.

    Args:
        models: ``{obj_id: ObjectModel}`` of the dataset (diameters gate the identity).
        noise_t_mm, noise_r_deg, noise_box_px: noise bounds (0 = exact ground truth).
        seed: noise seed.
        min_visib: objects whose followed instance has ``visib_fract`` below this are not
            reported.
        obj_ids: report only these objects (None = all).
    """

    name = "oracle"

    def __init__(
        self,
        models: dict[int, ObjectModel],
        noise_t_mm: float = 0.0,
        noise_r_deg: float = 0.0,
        noise_box_px: float = 0.0,
        seed: int = 0,
        min_visib: float = 0.0,
        obj_ids: Sequence[int] | None = None,
    ) -> None:
        self.models = models
        self.noise_t_mm = check_number("estimator.noise_t_mm", noise_t_mm)
        self.noise_r_deg = check_number("estimator.noise_r_deg", noise_r_deg)
        self.noise_box_px = check_number("estimator.noise_box_px", noise_box_px)
        self.seed = int(seed)
        self.min_visib = float(min_visib)
        self.obj_ids = None if obj_ids is None else {int(o) for o in obj_ids}

    def estimate(
        self, scene: BopScene, frame: int, prior: dict[int, np.ndarray] | None = None
    ) -> Estimate:
        followed = followed_instances_cached(scene, self.models)
        idx = np.array(
            [int(c[frame]) for o, c in followed.items()
             if c[frame] >= 0 and (self.obj_ids is None or o in self.obj_ids)],
            np.int64,
        )  # fmt: skip
        idx = np.sort(idx[scene.visib_fract[idx] >= self.min_visib])
        est = Estimate(
            scene.obj_id[idx].astype(np.int64),
            scene.bbox_obj[idx].astype(np.float64).copy(),
            scene.R_m2c[idx].astype(np.float64).copy(),
            scene.t_m2c[idx].astype(np.float64).copy(),
            np.ones(len(idx)),
        )
        if len(idx) and (self.noise_t_mm or self.noise_r_deg or self.noise_box_px):
            rng = np.random.default_rng([self.seed, int(scene.scene_id), int(frame)])
            n = len(idx)
            est.t_m2c += rng.uniform(-1, 1, (n, 3)) * self.noise_t_mm
            if self.noise_r_deg:
                axis = rng.normal(size=(n, 3))
                axis /= np.linalg.norm(axis, axis=1, keepdims=True)
                angle = rng.uniform(0, math.radians(self.noise_r_deg), (n, 1))
                dR = G.axis_angle_to_rotation(torch.from_numpy(axis * angle)).numpy()
                est.R_m2c = dR @ est.R_m2c
            cxcywh = G.xywh_to_cxcywh(torch.from_numpy(est.box_xywh)).numpy()
            cxcywh += rng.uniform(-1, 1, (n, 4)) * self.noise_box_px
            cxcywh[:, 2:] = np.maximum(cxcywh[:, 2:], 1.0)
            est.box_xywh = G.cxcywh_to_xywh(torch.from_numpy(cxcywh)).numpy()
        return est


class BopCsvEstimator:
    """Estimates from a BOP results CSV, validated against the scene it will serve.

    For each (im_id, obj_id) one row is used (rows below ``min_score`` are dropped): where
    the CSV lists several (copies of one object), the one nearest (translation, mm) to the
    tracked pose ``prior`` of that object, else (no prior) the highest score. Rows of
    other scenes are ignored. The 2D box is the projection of the model at the estimated
    pose (BOP results carry no box).

    Args:
        path: the CSV.
        scene: the tracked scene: every row of this scene must name one of its im_ids.
        models: the dataset's models: every row must name one of their obj_ids.
        min_score: drop estimates with a lower score.
        obj_ids: report only these objects (None = all).

    Raises:
        ResultsFormatError: a malformed row, an im_id not in the scene or an unknown
            obj_id (the message names the file and the line).
    """

    name = "bop_csv"

    def __init__(
        self,
        path: Path | str,
        scene: BopScene,
        models: dict[int, ObjectModel],
        min_score: float = -math.inf,
        obj_ids: Sequence[int] | None = None,
    ) -> None:
        self.path = Path(path)
        self.models = models
        self.scene_id = int(scene.scene_id)
        frame_of = {int(im): i for i, im in enumerate(scene.im_ids)}
        keep = None if obj_ids is None else {int(o) for o in obj_ids}
        rows: dict[tuple[int, int], list[Any]] = {}
        for r in read_bop_results(self.path):
            if r.obj_id not in models:
                raise ResultsFormatError(
                    f"{self.path}:{r.line}: unknown obj_id={r.obj_id}; the dataset's objects "
                    f"are {sorted(models)}."
                )
            if r.scene_id != self.scene_id:
                continue
            if r.im_id not in frame_of:
                raise ResultsFormatError(
                    f"{self.path}:{r.line}: im_id={r.im_id} is not an image of scene "
                    f"{self.scene_id} ({scene.scene_dir}; im_ids {int(scene.im_ids[0])}.."
                    f"{int(scene.im_ids[-1])})."
                )
            if r.score < min_score or (keep is not None and r.obj_id not in keep):
                continue
            rows.setdefault((frame_of[r.im_id], r.obj_id), []).append(r)
        # frame -> [candidates of one obj_id, best score first], obj_ids ascending
        self._by_frame: dict[int, list[list[Any]]] = {}
        for (frame, _), cand in sorted(rows.items()):
            cand.sort(key=lambda r: -r.score)
            self._by_frame.setdefault(frame, []).append(cand)
        self._K = scene.K

    def frames(self) -> list[int]:
        """Frame indices that have at least one estimate."""
        return sorted(self._by_frame)

    def estimate(
        self, scene: BopScene, frame: int, prior: dict[int, np.ndarray] | None = None
    ) -> Estimate:
        if int(scene.scene_id) != self.scene_id:
            raise ValueError(
                f"{self.path} was validated for scene {self.scene_id}, but got "
                f"scene {scene.scene_id}."
            )
        rows = [_nearest(c, prior) for c in self._by_frame.get(int(frame), [])]
        if not rows:
            return Estimate.empty()
        K = scene.K[frame]
        return Estimate(
            np.array([r.obj_id for r in rows], np.int64),
            np.stack(
                [projected_box_xywh(self.models[r.obj_id], r.R_m2c, r.t_m2c, K) for r in rows]
            ),
            np.stack([r.R_m2c for r in rows]),
            np.stack([r.t_m2c for r in rows]),
            np.array([r.score for r in rows], np.float64),
        )


def _nearest(candidates: list[Any], prior: dict[int, np.ndarray] | None) -> Any:
    """The candidate (rows of one obj_id, best score first) nearest to the prior's pose of
    that object, or the best-scored one without a prior."""
    t = None if prior is None else prior.get(int(candidates[0].obj_id))
    if t is None or len(candidates) == 1:
        return candidates[0]
    d = [float(np.linalg.norm(np.asarray(r.t_m2c) - np.asarray(t))) for r in candidates]
    return candidates[int(np.argmin(d))]


ESTIMATORS: Registry[Callable[..., PoseEstimator]] = Registry("estimator")
"""The ``estimator`` group: ``conf/estimator/<name>.yaml`` <-> ``estimator=<name>``; each
entry is called as ``fn(scene, models, obj_ids, **settings)``."""


@ESTIMATORS.register("oracle")
def _oracle(
    scene: BopScene,
    models: dict[int, ObjectModel],
    obj_ids: Sequence[int] | None,
    *,
    noise_t_mm: float,
    noise_r_deg: float,
    noise_box_px: float,
    seed: int,
    min_visib: float,
) -> PoseEstimator:
    return OracleEstimator(
        models, noise_t_mm, noise_r_deg, noise_box_px, int(seed), float(min_visib), obj_ids
    )


@ESTIMATORS.register("bop_csv")
def _bop_csv(
    scene: BopScene,
    models: dict[int, ObjectModel],
    obj_ids: Sequence[int] | None,
    *,
    path: str,
    min_score: float | None,
) -> PoseEstimator:
    if path in (None, "", "???"):
        raise SettingError("estimator.path", "the path of a BOP results CSV", path, "")
    low = -math.inf if min_score is None else float(min_score)
    return BopCsvEstimator(path, scene, models, low, obj_ids)


def create_estimator(
    cfg: Mapping[str, Any],
    scene: BopScene,
    models: dict[int, ObjectModel],
    obj_ids: Sequence[int] | None = None,
) -> PoseEstimator:
    """An estimator from its config group (``conf/estimator/<name>.yaml``).

    Args:
        cfg: mapping with ``name`` (``oracle`` or ``bop_csv``) and its settings.
        scene, models: what the estimator serves.
        obj_ids: restrict to these objects (None = all).

    Raises:
        ValueError: unknown name (the message lists the estimators), a missing or unknown
            setting, or an impossible one (naming its ``estimator.<key>``).
    """
    return ESTIMATORS.from_config(cfg, scene, models, obj_ids)
