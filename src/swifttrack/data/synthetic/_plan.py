"""Scene planning: which objects, where, and their smooth trajectories (no pixels).

Every random draw of a scene comes from one generator seeded by ``(seed, split,
scene_id)``, in a fixed order (objects, camera, placements, lighting, background); the
order is part of the generator's output (GENERATOR_VERSION).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from swifttrack.data.synthetic._config import SPLITS, SyntheticConfig, camera_K
from swifttrack.data.synthetic._motion import handheld_camera, image_velocity
from swifttrack.data.synthetic._textures import BG_SIZE
from swifttrack.data.ycbv import YCBV_OBJECTS, YCBV_VIDEO_OBJECTS, ycbv_object

log = logging.getLogger(__name__)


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
        blur_px: (F, 2) motion blur of each frame, px (x, y; the camera's image motion
            during the exposure), or None for none (``smooth``).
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
    blur_px: np.ndarray | None = None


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
    n_obj = int(rng.integers(cfg.min_objects, cfg.max_objects + 1))
    followed = _followed_obj_id(scene_id) if split == "test" else None
    candidates = _candidates(cfg, rng, split, scene_id, n_obj, followed)
    if cfg.motion == "handheld":
        R_w2c, t_w2c = handheld_camera(rng, F, cfg.camera)
        object_speed = cfg.speed_scale * cfg.camera.object_scale
        blur = cfg.camera.blur * image_velocity(R_w2c, t_w2c, K)
    else:
        R_w2c, t_w2c = _camera_motion(rng, F, cfg.speed_scale)
        object_speed, blur = cfg.speed_scale, None
    where = f"{split}/{scene_id}"
    placed = _place_objects(cfg, rng, K, F, candidates, n_obj, followed, where, object_speed)
    P = np.stack(placed.centres, axis=1)  # (F, N, 3) world
    Rw = np.stack(placed.rots, axis=1)  # (F, N, 3, 3)
    R_m2c = np.einsum("fij,fnjk->fnik", R_w2c, Rw)
    t_m2c = np.einsum("fij,fnj->fni", R_w2c, P) + t_w2c[:, None]
    light, gain = _lighting(rng, F)
    origin, du, dv = _background_plane(rng)
    return ScenePlan(
        split=split,
        scene_id=scene_id,
        obj_ids=np.asarray(placed.obj_ids, np.int64),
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
        blur_px=blur,
    )


def _candidates(
    cfg: SyntheticConfig,
    rng: np.random.Generator,
    split: str,
    scene_id: int,
    n_obj: int,
    followed: int | None,
) -> list[int]:
    """obj_ids to place, in order: the followed object first (test), then a split-seeded
    permutation started at a scene-dependent offset (so scenes cover every object), then a
    scene-seeded one."""
    perm = np.random.default_rng([cfg.seed, SPLITS.index(split)]).permutation(21) + 1
    start = ((scene_id - 1) * n_obj) % 21
    candidates = list(np.roll(perm, -start))
    candidates += list(rng.permutation(21) + 1)
    if followed is not None:
        candidates.insert(0, followed)
    return candidates


def _camera_motion(
    rng: np.random.Generator, F: int, speed_scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Gentle hand-held-like camera motion about the world origin (world = mean camera).

    As in YCB-Video, the hand-held camera makes most of the motion; objects drift slowly.

    Returns:
        ``(R_w2c, t_w2c)``: (F, 3, 3) rotations and (F, 3) translations, mm, world to camera.
    """
    s = speed_scale
    cam_rot = _smooth(rng, F, 3, 0.035 * s, 250, 700)  # rad
    cam_rot += _smooth(rng, F, 3, 0.0015 * s, 12, 30)  # small shake
    R_w2c = Rotation.from_rotvec(cam_rot).as_matrix()
    t_w2c = _smooth(rng, F, 3, 40.0 * s, 250, 700)  # mm
    return R_w2c, t_w2c


@dataclass
class _Placed:
    """Objects placed so far, in gt order.

    Attributes:
        centres: Per object, (F, 3) world trajectory of its centre, mm.
        rots: Per object, (F, 3, 3) rotations, model to world.
        radii: Per object, half its diameter, mm.
    """

    obj_ids: list[int]
    centres: list[np.ndarray]
    rots: list[np.ndarray]
    radii: list[float]


def _place_objects(
    cfg: SyntheticConfig,
    rng: np.random.Generator,
    K: np.ndarray,
    F: int,
    candidates: list[int],
    n_obj: int,
    followed: int | None,
    where: str,
    speed: float,
) -> _Placed:
    """Places up to ``n_obj`` distinct candidates, each on a trajectory clear of those before
    it, with a smooth tumbling rotation; a candidate without room is skipped.

    Args:
        K: (3, 3) intrinsics, px.
        where: ``split/scene_id`` for the log.
        speed: Multiplies the objects' drift and tumble.
    """
    placed = _Placed([], [], [], [])
    for oid in candidates:
        if len(placed.obj_ids) == n_obj:
            break
        oid = int(oid)
        if oid in placed.obj_ids:
            continue
        r = ycbv_object(oid).diameter_mm / 2
        first_followed = followed is not None and not placed.obj_ids
        traj = _centre_trajectory(cfg, rng, K, F, r, placed, first_followed, followed, speed)
        if traj is None:
            log.debug("%s: could not place obj %d without overlap; skipped.", where, oid)
            continue
        R0 = Rotation.random(random_state=rng)
        omega = _smooth(rng, F, 3, 0.1 * speed, 150, 500)  # rad, axis-angle in world
        placed.obj_ids.append(oid)
        placed.centres.append(traj)
        placed.rots.append((Rotation.from_rotvec(omega) * R0).as_matrix())
        placed.radii.append(r)
    if len(placed.obj_ids) < n_obj:
        log.info("%s: placed %d of %d objects (no room).", where, len(placed.obj_ids), n_obj)
    return placed


def _centre_trajectory(
    cfg: SyntheticConfig,
    rng: np.random.Generator,
    K: np.ndarray,
    F: int,
    r: float,
    placed: _Placed,
    first_followed: bool,
    followed: int | None,
    speed: float,
) -> np.ndarray | None:
    """(F, 3) world trajectory, mm, of a new object's centre whose bounding sphere (radius
    ``r`` mm) stays 10 mm clear of every placed one; None after 60 tries.

    The followed object of a test video starts near the image centre and in front; every
    other object of a test video starts behind it.
    """
    W, H = cfg.width, cfg.height
    for _attempt in range(60):
        if first_followed:
            u, v = rng.uniform(0.38, 0.62) * W, rng.uniform(0.38, 0.62) * H
            z = rng.uniform(max(cfg.min_depth_mm, r + 350), max(cfg.min_depth_mm, r + 350) + 250)
        else:
            u, v = rng.uniform(0.08, 0.92) * W, rng.uniform(0.1, 0.9) * H
            z_lo = max(cfg.min_depth_mm, r + 300)
            if followed is not None:  # behind the followed object
                z_lo = max(z_lo, placed.centres[0][:, 2].max() + placed.radii[0] + r + 20)
            z = rng.uniform(z_lo, max(cfg.max_depth_mm, z_lo + 100))
        p0 = z * np.linalg.solve(K, np.array([u, v, 1.0]))
        traj = p0 + _smooth(rng, F, 3, 12.0 * speed, 200, 600) * np.array([1.0, 1.0, 1.5])
        if all(
            np.linalg.norm(traj - c, axis=1).min() > r + rc + 10.0
            for c, rc in zip(placed.centres, placed.radii, strict=True)
        ):
            return traj
    return None


def _lighting(rng: np.random.Generator, F: int) -> tuple[np.ndarray, np.ndarray]:
    """Lighting that changes over time.

    Returns:
        ``(light_c, gain)``: (F, 3) unit directions towards the light, camera frame, and
        (F,) global brightness.
    """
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
    return light, gain


def _background_plane(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Background plane ~1.9-2.4 m away, slightly tilted, 4.6 m x 3.45 m (3 mm a texture px).

    Returns:
        ``(origin_w, du_w, dv_w)``: (3,) world point of texture px (0, 0) and (3,) world
        steps per texture px along x and y, mm.
    """
    bz = float(rng.uniform(1900, 2400))
    tilt = Rotation.from_rotvec(rng.uniform(-0.25, 0.25, 3) * np.array([1, 1, 0.3])).as_matrix()
    du = tilt @ np.array([3.0, 0.0, 0.0])  # mm per background px
    dv = tilt @ np.array([0.0, 3.0, 0.0])
    origin = np.array([0.0, 0.0, bz]) - du * BG_SIZE[1] / 2 - dv * BG_SIZE[0] / 2
    return origin, du, dv
