"""Synthetic YCB-like videos: the project's embedded default dataset, written as BOP.

The 21 YCB-Video objects are stood in for by textured primitives of the real model box
sizes (see :mod:`swifttrack.data._render`). Each scene shows 3-9 of them in front of a
textured background plane, objects and camera moving along smooth trajectories (sums
of low-frequency sinusoids) at YCB-Video-like image speeds, with time-varying lighting
and mutual occlusion. Ground truth (poses, boxes, visible fractions) comes from the
renderer itself. YCB-Video intrinsics, 640 x 480.

Generated layout (a valid BOP dataset)::

    ROOT/camera.json
    ROOT/models/models_info.json, obj_000001.ply .. obj_000021.ply
    ROOT/models/models_names.json        {"1": "002_master_chef_can", ...} (SwiftTrack)
    ROOT/{train,val,test}/<scene_id:06d>/{scene_camera,scene_gt,scene_gt_info}.json
    ROOT/{train,val,test}/<scene_id:06d>/rgb/000000.jpg ...
    ROOT/videos.json                     test scene -> followed obj_id and name
    ROOT/dataset_info.json               generator version, config, config hash

Scene ids start at 1 in every split; test scene ``i`` is propagation video ``i``
(1: 004_sugar_box, 2: 021_bleach_cleanser, 3: 035_power_drill, then cycling through the
other objects). Image ids start at 0. The followed object is the nearest object of its
video, kept near the image centre, so it is never occluded (it may touch the border).

Command line::

    python -m swifttrack.data.synthetic --out DIR [--preset tiny|default] [--seed N]
        [--video-frames N] [--stats] [--check]

Every generation ends with a self-check of the written ground truth against the model
PLYs (:func:`~swifttrack.data._check.check_dataset`); ``--check`` prints its report, and
on an existing ``--out`` (without ``--overwrite``) checks that dataset instead.
"""

from __future__ import annotations

import argparse
import dataclasses
import fcntl
import hashlib
import json
import logging
import os
import shutil
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from swifttrack.data import _render
from swifttrack.data._check import check_dataset
from swifttrack.data._pool import run_jobs
from swifttrack.data.bop import (
    BopDataset,
    SceneWriter,
    list_splits,
    save_json,
    write_camera,
    write_models,
)
from swifttrack.data.ycbv import (
    YCBV_HEIGHT,
    YCBV_K,
    YCBV_OBJECTS,
    YCBV_VIDEO_OBJECTS,
    YCBV_WIDTH,
    ycbv_object,
)

__all__ = [
    "GENERATOR_VERSION",
    "PRESETS",
    "SPLITS",
    "ScenePlan",
    "SyntheticConfig",
    "camera_K",
    "centre_shifts",
    "config_hash",
    "dataset_stats",
    "ensure_dataset",
    "generate",
    "plan_scene",
    "render_scene",
]

log = logging.getLogger(__name__)

#: Bump whenever the generator's output changes for a given config (invalidates caches).
GENERATOR_VERSION = 6
SPLITS = ("train", "val", "test")
_BG_SIZE = (1152, 1536)  # background texture (h, w), px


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
        speed_scale: Multiplies all motion speeds (1 = YCB-Video-like).
        min_depth_mm: Nearest object-centre depth sampled, mm.
        max_depth_mm: Farthest object-centre depth sampled, mm.
        workers: Processes (0 = one per CPU core, at most 8); not part of the hash.
    """

    name: str = "default"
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
    speed_scale: float = 1.0
    min_depth_mm: float = 650.0
    max_depth_mm: float = 1500.0
    workers: int = 0

    @classmethod
    def tiny(cls, **overrides: Any) -> SyntheticConfig:
        """Test preset: 2 train x 24, 1 val x 24, 1 test video x 40 frames, 3-4 objects."""
        base = dict(
            name="tiny",
            train_scenes=2,
            train_frames=24,
            val_scenes=1,
            val_frames=24,
            test_videos=1,
            test_frames=40,
            train_keyframes=(),
            val_keyframes=(),
            min_objects=3,
            max_objects=4,
            workers=1,
        )
        return cls(**{**base, **overrides})

    @classmethod
    def default(cls, **overrides: Any) -> SyntheticConfig:
        """Default preset: 1200 train and 160 val keyframe scenes, 3 test videos x 300 frames."""
        return cls(**overrides)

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


PRESETS = {"tiny": SyntheticConfig.tiny, "default": SyntheticConfig.default}


def config_hash(cfg: SyntheticConfig) -> str:
    """Short (10 hex) hash of the output-relevant config fields and GENERATOR_VERSION."""
    d = dataclasses.asdict(cfg)
    d.pop("workers")
    d["generator_version"] = GENERATOR_VERSION
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:10]


# --------------------------------------------------------------------------------------
# Scene planning (pure math: trajectories, no pixels)
# --------------------------------------------------------------------------------------


@dataclass
class ScenePlan:
    """Everything about one scene except its pixels.

    Attributes:
        split: Split name.
        scene_id: Scene id (from 1).
        obj_ids: (N,) int64 objects in the scene, gt order.
        followed_obj_id: Object followed by a test video, else None.
        K: (3, 3) intrinsics, px.
        R_m2c: (F, N, 3, 3) rotations, model to camera.
        t_m2c: (F, N, 3) translations, mm.
        R_w2c: (F, 3, 3) camera rotation, world to camera.
        t_w2c: (F, 3) camera translation, mm.
        light_c: (F, 3) unit direction towards the light, camera frame.
        gain: (F,) global brightness.
        bg_origin_w: (3,) world point of background texture px (0, 0), mm.
        bg_du_w: (3,) world step per background px along x, mm.
        bg_dv_w: (3,) world step per background px along y, mm.
        bg_seed: Seed of the background texture.
    """

    split: str
    scene_id: int
    obj_ids: np.ndarray
    followed_obj_id: int | None
    K: np.ndarray
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    R_w2c: np.ndarray
    t_w2c: np.ndarray
    light_c: np.ndarray
    gain: np.ndarray
    bg_origin_w: np.ndarray
    bg_du_w: np.ndarray
    bg_dv_w: np.ndarray
    bg_seed: int


def _smooth(rng: np.random.Generator, F: int, dims: int, amp: float, p_lo: float, p_hi: float):
    """(F, dims) sum of 3 sinusoids per dim, periods in [p_lo, p_hi] frames, ~amp amplitude."""
    t = np.arange(F, dtype=np.float64)[:, None, None]
    periods = rng.uniform(p_lo, p_hi, size=(1, dims, 3))
    phases = rng.uniform(0, 2 * np.pi, size=(1, dims, 3))
    weights = rng.dirichlet(np.ones(3), size=dims)[None] * amp
    return (weights * np.sin(2 * np.pi * t / periods + phases)).sum(-1)


def _followed_obj_id(video: int) -> int:
    """Object followed by test video ``video`` (1-based)."""
    if video <= len(YCBV_VIDEO_OBJECTS):
        return ycbv_object(YCBV_VIDEO_OBJECTS[video - 1]).obj_id
    others = [o.obj_id for o in YCBV_OBJECTS if o.name not in YCBV_VIDEO_OBJECTS]
    return others[(video - len(YCBV_VIDEO_OBJECTS) - 1) % len(others)]


def plan_scene(cfg: SyntheticConfig, split: str, scene_id: int) -> ScenePlan:
    """Plans one scene: object choice, placement and smooth object / camera trajectories.

    Deterministic from ``(cfg.seed, split, scene_id)``. Objects never intersect: their
    bounding spheres stay apart over the whole trajectory.

    Args:
        cfg: Generator settings.
        split: ``"train"``, ``"val"`` or ``"test"``.
        scene_id: Scene id (from 1).

    Returns:
        The plan.
    """
    F = cfg.scenes(split)[1]
    ss = np.random.SeedSequence([cfg.seed, SPLITS.index(split), scene_id])
    rng = np.random.default_rng(ss)
    K = camera_K(cfg)
    W, H = cfg.width, cfg.height
    s = cfg.speed_scale

    # Object choice: a scene-seeded permutation; the followed object first for test.
    n_obj = int(rng.integers(cfg.min_objects, cfg.max_objects + 1))
    followed = _followed_obj_id(scene_id) if split == "test" else None
    # Cover all objects across scenes: start the choice at a scene-dependent offset.
    perm = np.random.default_rng([cfg.seed, SPLITS.index(split)]).permutation(21) + 1
    start = ((scene_id - 1) * n_obj) % 21
    candidates = list(np.roll(perm, -start))
    candidates += list(rng.permutation(21) + 1)
    if followed is not None:
        candidates.insert(0, followed)

    # Camera: gentle hand-held-like motion about the world origin (world = mean camera).
    # As in YCB-Video, the hand-held camera makes most of the motion; objects drift slowly.
    cam_rot = _smooth(rng, F, 3, 0.035 * s, 250, 700)  # rad
    cam_rot += _smooth(rng, F, 3, 0.0015 * s, 12, 30)  # small shake
    R_w2c = Rotation.from_rotvec(cam_rot).as_matrix()
    t_w2c = _smooth(rng, F, 3, 40.0 * s, 250, 700)  # mm

    chosen: list[int] = []
    centres: list[np.ndarray] = []  # (F, 3) world trajectories
    rots: list[np.ndarray] = []  # (F, 3, 3) model to world
    radii: list[float] = []
    for oid in candidates:
        if len(chosen) == n_obj:
            break
        oid = int(oid)
        if oid in chosen:
            continue
        obj = ycbv_object(oid)
        r = obj.diameter_mm / 2
        first_followed = followed is not None and not chosen
        for _attempt in range(60):
            if first_followed:
                u, v = rng.uniform(0.38, 0.62) * W, rng.uniform(0.38, 0.62) * H
                z = rng.uniform(
                    max(cfg.min_depth_mm, r + 350), max(cfg.min_depth_mm, r + 350) + 250
                )
            else:
                u, v = rng.uniform(0.08, 0.92) * W, rng.uniform(0.1, 0.9) * H
                z_lo = max(cfg.min_depth_mm, r + 300)
                if followed is not None:  # behind the followed object
                    z_lo = max(z_lo, centres[0][:, 2].max() + radii[0] + r + 20)
                z = rng.uniform(z_lo, max(cfg.max_depth_mm, z_lo + 100))
            p0 = z * np.linalg.solve(K, np.array([u, v, 1.0]))
            traj = p0 + _smooth(rng, F, 3, 12.0 * s, 200, 600) * np.array([1.0, 1.0, 1.5])
            ok = all(
                np.linalg.norm(traj - c, axis=1).min() > r + rc + 10.0
                for c, rc in zip(centres, radii, strict=True)
            )
            if ok:
                break
        else:
            log.debug(
                "%s/%d: could not place obj %d without overlap; skipped.", split, scene_id, oid
            )
            continue
        R0 = Rotation.random(random_state=rng)
        omega = _smooth(rng, F, 3, 0.1 * s, 150, 500)  # rad, axis-angle in world
        R_traj = (Rotation.from_rotvec(omega) * R0).as_matrix()
        chosen.append(oid)
        centres.append(traj)
        rots.append(R_traj)
        radii.append(r)
    if len(chosen) < n_obj:
        log.info("%s/%d: placed %d of %d objects (no room).", split, scene_id, len(chosen), n_obj)

    P = np.stack(centres, axis=1)  # (F, N, 3) world
    Rw = np.stack(rots, axis=1)  # (F, N, 3, 3)
    R_m2c = np.einsum("fij,fnjk->fnik", R_w2c, Rw)
    t_m2c = np.einsum("fij,fnj->fni", R_w2c, P) + t_w2c[:, None]

    # Lighting that changes over time: direction towards the light, camera frame.
    tt = np.arange(F)
    ph = rng.uniform(0, 2 * np.pi, 3)
    per = rng.uniform(150, 400, 3)
    light = np.stack(
        [
            0.6 * np.sin(2 * np.pi * tt / per[0] + ph[0]),
            -0.5 + 0.35 * np.sin(2 * np.pi * tt / per[1] + ph[1]),
            -np.ones(F),
        ],
        axis=1,
    )
    light /= np.linalg.norm(light, axis=1, keepdims=True)
    gain = 1.0 + 0.12 * np.sin(2 * np.pi * tt / per[2] + ph[2])

    # Background plane ~1.9-2.4 m away, slightly tilted, 4.6 m x 3.45 m.
    bz = float(rng.uniform(1900, 2400))
    tilt = Rotation.from_rotvec(rng.uniform(-0.25, 0.25, 3) * np.array([1, 1, 0.3])).as_matrix()
    du = tilt @ np.array([3.0, 0.0, 0.0])  # mm per background px
    dv = tilt @ np.array([0.0, 3.0, 0.0])
    origin = np.array([0.0, 0.0, bz]) - du * _BG_SIZE[1] / 2 - dv * _BG_SIZE[0] / 2
    return ScenePlan(
        split=split,
        scene_id=scene_id,
        obj_ids=np.asarray(chosen, np.int64),
        followed_obj_id=followed,
        K=K,
        R_m2c=R_m2c,
        t_m2c=t_m2c,
        R_w2c=R_w2c,
        t_w2c=t_w2c,
        light_c=light,
        gain=gain,
        bg_origin_w=origin,
        bg_du_w=du,
        bg_dv_w=dv,
        bg_seed=int(rng.integers(2**31)),
    )


# --------------------------------------------------------------------------------------
# Rendering and writing
# --------------------------------------------------------------------------------------


def _background_texture(seed: int) -> np.ndarray:
    """(h, w, 3) uint8 procedural background (table / clutter-like), deterministic."""
    rng = np.random.default_rng(seed)
    h, w = _BG_SIZE
    small = _render.make_texture(rng, h // 3, w // 3, _render._palette(rng, 6))
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    detail = _render.make_texture(rng, h // 2, w // 2, _render._palette(rng, 4))
    detail = cv2.resize(detail, (w, h), interpolation=cv2.INTER_LINEAR)
    return cv2.addWeighted(img, 0.7, detail, 0.3, 0.0)


def render_scene(
    plan: ScenePlan, scene_dir: Path, cfg: SyntheticConfig, frames: list[int] | None = None
) -> int:
    """Renders and writes one planned scene as a BOP scene directory.

    Args:
        plan: The scene plan.
        scene_dir: ``ROOT/<split>/<scene_id:06d>`` (created).
        cfg: Generator settings (image format).

    Returns:
        Number of frames written.
    """
    assets = [_render.build_asset(int(o)) for o in plan.obj_ids]
    bg_tex = _background_texture(plan.bg_seed)
    writer = SceneWriter(scene_dir, image_ext=f".{cfg.image_ext}", jpg_quality=cfg.jpg_quality)
    frames = list(range(plan.R_m2c.shape[0])) if frames is None else frames
    W, H = cfg.width, cfg.height
    for f in frames:
        Hbg = _render.background_homography(
            plan.R_w2c[f], plan.t_w2c[f], plan.K, plan.bg_origin_w, plan.bg_du_w, plan.bg_dv_w
        )
        bg = cv2.warpPerspective(
            bg_tex, Hbg, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
        )
        bg_shade = plan.gain[f] * (0.55 + 0.45 * max(0.0, -plan.light_c[f, 2]))
        bg = cv2.convertScaleAbs(bg, alpha=float(bg_shade))
        out = _render.render_frame(
            bg, assets, plan.R_m2c[f], plan.t_m2c[f], plan.K, plan.light_c[f], plan.gain[f]
        )
        rgb = cv2.GaussianBlur(out.rgb, (3, 3), 0.6)
        writer.add_frame(
            im_id=f,
            rgb=rgb,
            K=plan.K,
            obj_ids=plan.obj_ids,
            R_m2c=plan.R_m2c[f],
            t_m2c=plan.t_m2c[f],
            bbox_obj=out.bbox_obj,
            bbox_visib=out.bbox_visib,
            px_count_all=out.px_count_all,
            px_count_visib=out.px_count_visib,
        )
    writer.close()
    return len(frames)


def _scene_job(args: tuple[str, SyntheticConfig, str, int]) -> tuple[str, int, int]:
    root, cfg, split, scene_id = args
    cv2.setNumThreads(1)
    plan = plan_scene(cfg, split, scene_id)
    n = render_scene(plan, Path(root) / split / f"{scene_id:06d}", cfg, cfg.rendered_frames(split))
    return split, scene_id, n


def _models_info(obj_id: int, mesh_v: np.ndarray) -> dict[str, Any]:
    obj = ycbv_object(obj_id)
    hull = mesh_v[ConvexHull(mesh_v).vertices].astype(np.float64)
    lo, hi = mesh_v.min(0).astype(np.float64), mesh_v.max(0).astype(np.float64)
    info: dict[str, Any] = {"diameter": round(float(pdist(hull).max()), 6)}
    for i, a in enumerate("xyz"):
        info[f"min_{a}"] = round(float(lo[i]), 6)
        info[f"size_{a}"] = round(float(hi[i] - lo[i]), 6)
    if obj.symmetric:
        parts = _render._parts_for(obj)
        if len(parts) == 1 and parts[0][0] == "cyl":
            axis = [0, 0, 0]
            axis[parts[0][1]] = 1
            info["symmetries_continuous"] = [{"axis": axis, "offset": [0, 0, 0]}]
        else:  # 180 deg about z (approximate; BOP lists per-object transforms)
            info["symmetries_discrete"] = [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]
    return info


def generate(
    out_dir: Path, cfg: SyntheticConfig, progress: bool = True, overwrite: bool = False
) -> Path:
    """Generates the synthetic dataset as a BOP dataset.

    Writes into a temporary sibling directory and renames it to ``out_dir`` at the end, so
    an interrupted generation never leaves a complete-looking dataset. Scenes are rendered
    by ``cfg.workers`` fresh processes (:func:`swifttrack.data._pool.run_jobs`), which
    inherit nothing the caller installed (a training run's SIGTERM handler included).
    Before the rename, :func:`~swifttrack.data._check.check_dataset` reads back what was
    written and checks every instance's counts, visible fraction and boxes against the
    model PLYs.

    Args:
        out_dir: Dataset root to create.
        cfg: Generator settings.
        progress: Show a tqdm bar (frames).
        overwrite: Replace an existing ``out_dir``; else raise FileExistsError.

    Returns:
        ``out_dir``.

    Raises:
        FileExistsError: ``out_dir`` exists and ``overwrite`` is False.
        WorkerDied: a worker process died (killed, out of memory); the message names its
            scene. The temporary directory is removed, as on any error.
        DatasetCheckError: the self-check failed (nothing is left behind).
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise FileExistsError(f"{out_dir} exists; pass overwrite=True to replace it.")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_dir.parent / f".{out_dir.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    t0 = time.perf_counter()
    try:
        meshes = {o.obj_id: _render.build_asset(o.obj_id).mesh for o in YCBV_OBJECTS}
        write_models(
            tmp,
            {i: _models_info(i, m.vertices_mm) for i, m in meshes.items()},
            meshes,
            names={o.obj_id: o.name for o in YCBV_OBJECTS},
        )
        write_camera(tmp, camera_K(cfg), cfg.width, cfg.height)
        save_json(
            tmp / "videos.json",
            {
                v: {"obj_id": _followed_obj_id(v), "name": ycbv_object(_followed_obj_id(v)).name}
                for v in range(1, cfg.test_videos + 1)
            },
        )
        jobs = [
            (str(tmp), cfg, split, sid)
            for split in SPLITS
            for sid in range(1, cfg.scenes(split)[0] + 1)
        ]
        jobs.sort(key=lambda j: -len(cfg.rendered_frames(j[2])))  # longest first: balance
        total = sum(len(cfg.rendered_frames(j[2])) for j in jobs)
        workers = cfg.workers or min(os.cpu_count() or 1, 8)
        workers = max(1, min(workers, len(jobs)))
        with tqdm(total=total, unit="frame", disable=not progress, desc="synthetic") as bar:
            if workers == 1:
                for job in jobs:
                    bar.update(_scene_job(job)[2])
            else:
                run_jobs(
                    _scene_job,
                    jobs,
                    workers,
                    on_result=lambda r: bar.update(r[2]),
                    describe=lambda j: f"{j[2]} scene {j[3]} of {out_dir}",
                )
        info = {
            "generator_version": GENERATOR_VERSION,
            "config": dataclasses.asdict(cfg),
            "config_hash": config_hash(cfg),
        }
        (tmp / "dataset_info.json").write_text(json.dumps(info, indent=2, sort_keys=True))
        check_dataset(tmp).raise_if_failed()  # ground truth vs the written PLYs
        if out_dir.exists():
            trash = out_dir.parent / f".{out_dir.name}.old-{uuid.uuid4().hex[:8]}"
            os.rename(out_dir, trash)
            os.rename(tmp, out_dir)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.rename(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("Generated %s (%d frames) in %.1f s.", out_dir, total, time.perf_counter() - t0)
    return out_dir


def camera_K(cfg: SyntheticConfig) -> np.ndarray:
    """(3, 3) intrinsics used for every frame of ``cfg`` (YCB-Video, scaled to the size)."""
    K = YCBV_K.copy()
    K[0] *= cfg.width / YCBV_WIDTH
    K[1] *= cfg.height / YCBV_HEIGHT
    return K


def ensure_dataset(cache_root: Path, cfg: SyntheticConfig, progress: bool = True) -> Path:
    """Returns the cached dataset for ``cfg``, generating it on first use.

    The directory name ``synthetic_{cfg.name}_{config_hash(cfg)}`` covers every
    output-relevant setting and GENERATOR_VERSION, so a changed setting makes a new
    cache. Concurrent callers serialise on an ``fcntl`` lock file; the loser waits and
    reuses the winner's dataset. The kernel drops the lock of a killed winner; the next
    holder then removes its temporary folder and generates the dataset itself.

    Args:
        cache_root: Directory holding cached datasets (created).
        cfg: Generator settings.
        progress: Show a progress bar when generating.

    Returns:
        The dataset root.
    """
    cache_root = Path(cache_root)
    cache_root.mkdir(parents=True, exist_ok=True)
    root = cache_root / f"synthetic_{cfg.name}_{config_hash(cfg)}"
    if (root / "dataset_info.json").is_file():
        return root
    lock_path = cache_root / f".{root.name}.lock"
    with open(lock_path, "w") as lock:
        _lock(lock, lock_path)
        try:
            if not (root / "dataset_info.json").is_file():
                _remove_stale(root)
                log.info("Synthetic cache miss: generating %s.", root)
                generate(root, cfg, progress=progress, overwrite=root.exists())
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return root  # the lock file stays: unlinking it would let a third caller lock a new inode


def _lock(lock: Any, lock_path: Path) -> None:
    """Takes the exclusive ``fcntl`` lock, saying so when another process holds it.

    The kernel releases the lock when its holder dies (generation workers never hold a
    copy: they are not forked from the holder).
    """
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        log.info("Waiting for another process that generates the same dataset (%s).", lock_path)
        fcntl.flock(lock, fcntl.LOCK_EX)


def _remove_stale(root: Path) -> None:
    """Removes what a killed generation of ``root`` left: its temporary and trash folders.

    Called under the dataset's lock; a folder whose process (the pid in its name) still
    runs on this machine is left alone (a direct :func:`generate` of the same path).
    """
    for p in root.parent.glob(f".{root.name}.*-*"):
        kind, _, rest = p.name[len(root.name) + 2 :].partition("-")
        if kind not in ("tmp", "old") or not p.is_dir():
            continue
        if kind == "tmp" and _pid_alive(rest.split("-")[0]):
            continue
        log.info("Removing %s, left by an interrupted generation.", p)
        shutil.rmtree(p, ignore_errors=True)


def _pid_alive(pid: str) -> bool:
    try:
        os.kill(int(pid), 0)
    except (ValueError, ProcessLookupError):
        return False
    except PermissionError:  # another user's process
        return True
    return True


# --------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------


def centre_shifts(scene: Any, gap: int, models: dict) -> np.ndarray:
    """Box-centre shifts between frames ``gap`` apart, per object track.

    Args:
        scene: A :class:`~swifttrack.data.bop.BopScene`.
        gap: Frame gap (im_id difference).
        models: ``{obj_id: ObjectModel}`` (the identity gate, :func:`instance_pairs`).

    Returns:
        (M,) float64 shifts of the bbox_obj centre, px, over instance pairs whose both
        instances are at least partly visible.
    """
    from swifttrack.data.pairs import instance_pairs

    a, b = instance_pairs(scene, gap, models)
    keep = (scene.visib_fract[a] > 0) & (scene.visib_fract[b] > 0)
    a, b = a[keep], b[keep]
    c = scene.bbox_obj[:, :2] + scene.bbox_obj[:, 2:] / 2
    return np.linalg.norm(c[b] - c[a], axis=1).astype(np.float64)


def dataset_stats(root: Path) -> dict[str, Any]:
    """Statistics of a BOP dataset (synthetic or real) for reports and the CLI.

    Args:
        root: Dataset root.

    Returns:
        ``{"root", "disk_mb", "splits": {split: {"scenes", "frames", "instances",
        "visib_fract_mean", "occluded_fract" (visib < 0.95), "shift_gap1_mean_px",
        "shift_gap1_median_px", "shift_gap10_mean_px", "shift_gap10_median_px"}}}``.
    """
    root = Path(root)
    disk = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    stats: dict[str, Any] = {"root": str(root), "disk_mb": round(disk / 2**20, 2), "splits": {}}
    for split in list_splits(root):
        ds = BopDataset.open(root, split, load_points=False)
        s1 = np.concatenate([centre_shifts(s, 1, ds.models) for s in ds.scenes])
        s10 = np.concatenate([centre_shifts(s, 10, ds.models) for s in ds.scenes])
        vf = np.concatenate([s.visib_fract for s in ds.scenes])

        def _m(x: np.ndarray, fn: Any) -> float:
            return round(float(fn(x)), 3) if len(x) else float("nan")

        stats["splits"][split] = {
            "scenes": len(ds.scenes),
            "frames": sum(s.num_frames for s in ds.scenes),
            "instances": int(len(vf)),
            "visib_fract_mean": _m(vf, np.mean),
            "occluded_fract": _m(vf < 0.95, np.mean),
            "shift_gap1_mean_px": _m(s1, np.mean),
            "shift_gap1_median_px": _m(s1, np.median),
            "shift_gap10_mean_px": _m(s10, np.mean),
            "shift_gap10_median_px": _m(s10, np.median),
        }
    return stats


def main(argv: list[str] | None = None) -> int:
    """Command-line entry: generate a dataset and optionally print its statistics."""
    ap = argparse.ArgumentParser(
        prog="python -m swifttrack.data.synthetic", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--out", type=Path, required=True, help="dataset root to create")
    ap.add_argument("--preset", choices=sorted(PRESETS), default="default")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--video-frames", type=int, default=None, help="frames per test video")
    ap.add_argument("--workers", type=int, default=None, help="processes (0 = all cores)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    ap.add_argument("--stats", action="store_true", help="print dataset statistics")
    ap.add_argument(
        "--check",
        action="store_true",
        help="print the ground-truth self-check's report (an existing --out without "
        "--overwrite is checked, not generated; exit status 1 if it fails)",
    )
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.check and args.out.exists() and not args.overwrite:
        return _print_check(args.out)
    overrides: dict[str, Any] = {}
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.video_frames is not None:
        overrides["test_frames"] = args.video_frames
    if args.workers is not None:
        overrides["workers"] = args.workers
    cfg = PRESETS[args.preset](**overrides)
    t0 = time.perf_counter()
    generate(args.out, cfg, progress=True, overwrite=args.overwrite)
    dt = time.perf_counter() - t0
    n = sum(cfg.scenes(s)[0] * len(cfg.rendered_frames(s)) for s in SPLITS)
    print(f"generated {args.out} ({n} frames) in {dt:.1f} s = {n / dt:.1f} frames/s")
    if args.stats:
        print(json.dumps(dataset_stats(args.out), indent=2))
    return _print_check(args.out) if args.check else 0


def _print_check(root: Path) -> int:
    """Prints :func:`check_dataset`'s report on ``root``; 0 if it passed, else 1."""
    report = check_dataset(root)
    print(report.summary())
    return 0 if report.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
