"""Generation: scenes rendered and written as BOP, the whole dataset written atomically and
self-checked, and the per-config cache other processes share.
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import logging
import os
import shutil
import time
import uuid
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.distance import pdist
from tqdm import tqdm

from swifttrack.data._check import check_dataset
from swifttrack.data._pool import run_jobs
from swifttrack.data.bop import SceneWriter, save_json, write_camera, write_models
from swifttrack.data.synthetic import _render
from swifttrack.data.synthetic._assets import _parts_for, build_asset
from swifttrack.data.synthetic._config import (
    GENERATOR_VERSION,
    SPLITS,
    SyntheticConfig,
    camera_K,
    config_hash,
)
from swifttrack.data.synthetic._motion import blur_kernel
from swifttrack.data.synthetic._plan import ScenePlan, _followed_obj_id, plan_scene
from swifttrack.data.synthetic._textures import background_texture
from swifttrack.data.ycbv import YCBV_OBJECTS, ycbv_object

log = logging.getLogger(__name__)


def render_scene(
    plan: ScenePlan, scene_dir: Path, cfg: SyntheticConfig, frames: list[int] | None = None
) -> int:
    """Renders and writes one planned scene as a BOP scene directory.

    Args:
        plan: The scene plan.
        scene_dir: ``ROOT/<split>/<scene_id:06d>`` (created).
        cfg: Generator settings (image format).
        frames: Frame indices to render (the scene's im_ids); every frame if None.

    Returns:
        Number of frames written.
    """
    assets = [build_asset(int(o)) for o in plan.obj_ids]
    bg_tex = background_texture(plan.bg_seed)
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
        rgb = out.rgb
        kernel = None if plan.blur_px is None else blur_kernel(plan.blur_px[f])
        if kernel is not None:  # the camera's motion during the exposure
            rgb = cv2.filter2D(rgb, -1, kernel, borderType=cv2.BORDER_REPLICATE)
        rgb = cv2.GaussianBlur(rgb, (3, 3), 0.6)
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
    """Plans, renders and writes one scene (a worker's job): ``(root, cfg, split, scene_id)``
    -> ``(split, scene_id, frames written)``."""
    root, cfg, split, scene_id = args
    cv2.setNumThreads(1)
    plan = plan_scene(cfg, split, scene_id)
    n = render_scene(plan, Path(root) / split / f"{scene_id:06d}", cfg, cfg.rendered_frames(split))
    return split, scene_id, n


def _models_info(obj_id: int, mesh_v: np.ndarray) -> dict[str, Any]:
    """models_info entry of an object from its (V, 3) mesh vertices, mm: diameter, model
    box and the symmetry of its primitive (continuous for a lone cylinder)."""
    obj = ycbv_object(obj_id)
    hull = mesh_v[ConvexHull(mesh_v).vertices].astype(np.float64)
    lo, hi = mesh_v.min(0).astype(np.float64), mesh_v.max(0).astype(np.float64)
    info: dict[str, Any] = {"diameter": round(float(pdist(hull).max()), 6)}
    for i, a in enumerate("xyz"):
        info[f"min_{a}"] = round(float(lo[i]), 6)
        info[f"size_{a}"] = round(float(hi[i] - lo[i]), 6)
    if obj.symmetric:
        parts = _parts_for(obj)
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
        _write_models_and_camera(tmp, cfg)
        total = _render_scenes(tmp, cfg, progress, out_dir)
        _write_dataset_info(tmp, cfg)
        check_dataset(tmp).raise_if_failed()  # ground truth vs the written PLYs
        _move_into_place(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("Generated %s (%d frames) in %.1f s.", out_dir, total, time.perf_counter() - t0)
    return out_dir


def _write_models_and_camera(root: Path, cfg: SyntheticConfig) -> None:
    """Writes the 21 models (info, PLYs, names), camera.json and videos.json."""
    meshes = {o.obj_id: build_asset(o.obj_id).mesh for o in YCBV_OBJECTS}
    write_models(
        root,
        {i: _models_info(i, m.vertices_mm) for i, m in meshes.items()},
        meshes,
        names={o.obj_id: o.name for o in YCBV_OBJECTS},
    )
    write_camera(root, camera_K(cfg), cfg.width, cfg.height)
    save_json(
        root / "videos.json",
        {
            v: {"obj_id": _followed_obj_id(v), "name": ycbv_object(_followed_obj_id(v)).name}
            for v in range(1, cfg.test_videos + 1)
        },
    )


def _render_scenes(root: Path, cfg: SyntheticConfig, progress: bool, dataset: Path) -> int:
    """Renders every scene of every split into ``root``, longest first, in one process or
    ``cfg.workers`` (0: one per core, at most 8); returns the number of frames.

    Args:
        dataset: The dataset the scenes are for, named in a dead worker's message.
    """
    jobs = [
        (str(root), cfg, split, sid)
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
                describe=lambda j: f"{j[2]} scene {j[3]} of {dataset}",
            )
    return total


def _write_dataset_info(root: Path, cfg: SyntheticConfig) -> None:
    """Writes dataset_info.json: generator version, config and its hash."""
    info = {
        "generator_version": GENERATOR_VERSION,
        "config": dataclasses.asdict(cfg),
        "config_hash": config_hash(cfg),
    }
    (root / "dataset_info.json").write_text(json.dumps(info, indent=2, sort_keys=True))


def _move_into_place(tmp: Path, out_dir: Path) -> None:
    """Renames the finished ``tmp`` to ``out_dir``, replacing an existing one."""
    if out_dir.exists():
        trash = out_dir.parent / f".{out_dir.name}.old-{uuid.uuid4().hex[:8]}"
        os.rename(out_dir, trash)
        os.rename(tmp, out_dir)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.rename(tmp, out_dir)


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
    """True if process ``pid`` (a decimal string) runs on this machine."""
    try:
        os.kill(int(pid), 0)
    except (ValueError, ProcessLookupError):
        return False
    except PermissionError:  # another user's process
        return True
    return True
