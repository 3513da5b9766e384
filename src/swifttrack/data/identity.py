"""Instance identity across frames: which annotated instance at t-k is which at t.

BOP ground truth has no track ids: ``scene_gt.json`` lists the instances of each image,
and an image may hold several copies of one object (T-LESS, IC-BIN, ITODD, ...). Pairing
by ``obj_id`` alone pairs every copy at t-k with one copy at t. The one rule here, used by
the training pairs (:func:`swifttrack.data.pairs.instance_pairs`), the oracle estimator,
the ground truth the tracker is scored against and the video protocol:

- per ``obj_id``, a one-to-one assignment between the instances at t-k and at t that
  minimises the summed translation distance (mm, ``scipy.optimize.linear_sum_assignment``);
- gt order (the i-th instance of that object at t-k is the i-th at t) is trusted only
  where it is itself a minimum of that cost (same count in both frames): it then breaks
  ties (copies at equal distance); where the assignment is cheaper, gt order is ignored;
- a match farther than ``GATE_DIAMETERS_PER_GAP * diameter_mm * gap`` is dropped, never
  paired: a copy that left and another that entered are different instances; an instance
  without a match is not paired.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np
from scipy.optimize import linear_sum_assignment

log = logging.getLogger(__name__)

GATE_DIAMETERS_PER_GAP = 1.0  # a match moves at most this many diameters per image-id step
_ORDER_TOL_MM = 1e-6  # gt order counts as optimal within this summed distance


def match_translations(
    t_prev: np.ndarray, t_cur: np.ndarray, gate_mm: float
) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one matches of one object's instances between two frames.

    Args:
        t_prev: (P, 3) translations at t-k, mm, in gt order.
        t_cur: (C, 3) translations at t, mm, in gt order.
        gate_mm: matches farther apart than this are dropped.

    Returns:
        ``(i, j)``: (M,) int64 positions into ``t_prev`` and ``t_cur``, M <= min(P, C),
        sorted by ``i``. Gt order (``i == j``) where P == C and it is a minimum-cost
        assignment, else the minimum-cost assignment.
    """
    t_prev = np.asarray(t_prev, np.float64).reshape(-1, 3)
    t_cur = np.asarray(t_cur, np.float64).reshape(-1, 3)
    cost = np.linalg.norm(t_prev[:, None] - t_cur[None], axis=-1)  # (P, C) mm
    i, j = linear_sum_assignment(cost)
    P, C = cost.shape
    if P == C and np.trace(cost) <= cost[i, j].sum() + _ORDER_TOL_MM:
        i = j = np.arange(P)
    keep = cost[i, j] <= gate_mm
    return i[keep].astype(np.int64), j[keep].astype(np.int64)


def frame_instances(scene) -> list[np.ndarray]:
    """Instance indices of each frame, in gt order: F arrays of int64.

    Args:
        scene: a :class:`swifttrack.data.bop.BopScene`.
    """
    order = np.lexsort((scene.inst_gt, scene.inst_im))
    bounds = np.searchsorted(scene.inst_im[order], np.arange(scene.num_frames + 1))
    return [order[bounds[f] : bounds[f + 1]] for f in range(scene.num_frames)]


def match_frames(
    scene,
    prev: np.ndarray,
    cur: np.ndarray,
    gap: int,
    models: Mapping,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Matches between the instances of two frames, per obj_id (the module's rule).

    Args:
        scene: a :class:`swifttrack.data.bop.BopScene`.
        prev, cur: instance indices of frames t-k and t (:func:`frame_instances`).
        gap: image-id difference k >= 1 (scales the gate).
        models: ``{obj_id: ObjectModel}`` (``diameter_mm`` sets the gate).

    Returns:
        ``(a, b, unmatched)``: (M,) instance indices at t-k and t, sorted by ``a``, and
        the number of instances at t-k that found no partner though their object is at t.
    """
    a, b, unmatched = [], [], 0
    for o in np.unique(scene.obj_id[prev]):
        p = prev[scene.obj_id[prev] == o]
        c = cur[scene.obj_id[cur] == o]
        if not len(c):
            continue
        gate = GATE_DIAMETERS_PER_GAP * float(models[int(o)].diameter_mm) * gap
        i, j = match_translations(scene.t_m2c[p], scene.t_m2c[c], gate)
        a.append(p[i])
        b.append(c[j])
        unmatched += len(p) - len(i)
    if not a:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), unmatched
    a_arr, b_arr = np.concatenate(a), np.concatenate(b)
    order = np.argsort(a_arr, kind="stable")
    return a_arr[order], b_arr[order], unmatched


def instance_matches(scene, gap: int, models: Mapping) -> tuple[np.ndarray, np.ndarray]:
    """Every match of a scene between images ``gap`` image ids apart.

    Args:
        scene: a :class:`swifttrack.data.bop.BopScene`.
        gap: image-id difference k >= 1.
        models: ``{obj_id: ObjectModel}``.

    Returns:
        ``(a, b)``: (M,) int64 instance indices at t-k and at t, in scene order. Instances
        whose object is at t but that have no partner within the gate are left out (the
        count is logged).
    """
    per_frame = frame_instances(scene)
    index_of = {int(v): i for i, v in enumerate(scene.im_ids)}
    a, b, dropped = [], [], 0
    for f, im_id in enumerate(scene.im_ids):
        f_cur = index_of.get(int(im_id) + gap)
        if f_cur is None or not len(per_frame[f]) or not len(per_frame[f_cur]):
            continue
        fa, fb, n = match_frames(scene, per_frame[f], per_frame[f_cur], gap, models)
        a.append(fa)
        b.append(fb)
        dropped += n
    if dropped:
        log.info(
            "scene %s gap %d: %d instances have a copy of their object at t but no match "
            "within %.1f diameters per image id (not paired)",
            scene.scene_id, gap, dropped, GATE_DIAMETERS_PER_GAP,
        )  # fmt: skip
    if not a:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(a), np.concatenate(b)


def instance_tracks(scene, models: Mapping) -> np.ndarray:
    """Identity chains over consecutive images: a track id per instance.

    Consecutive images (by index into ``im_ids``; the gate scales with their im_id
    difference) are matched with :func:`match_frames`; a matched instance continues its
    partner's track, an unmatched one starts a new track.

    Returns:
        (N,) int64 track id of each instance: the index of the track's first instance.
    """
    per_frame = frame_instances(scene)
    track = np.arange(scene.num_instances, dtype=np.int64)
    for f in range(1, scene.num_frames):
        gap = int(scene.im_ids[f]) - int(scene.im_ids[f - 1])
        if not len(per_frame[f - 1]) or not len(per_frame[f]):
            continue
        a, b, _ = match_frames(scene, per_frame[f - 1], per_frame[f], gap, models)
        track[b] = track[a]
    return track


def followed_instances(scene, models: Mapping) -> dict[int, np.ndarray]:
    """The one instance of each object a video follows, per frame.

    Each object follows the track (:func:`instance_tracks`) of its first instance in gt
    order in the first image where it appears; where that track ends, the instance of the
    object nearest (translation, mm) to the track's last pose takes over, and its track is
    followed from there. With one instance per image this is simply that instance.

    Returns:
        ``{obj_id: (F,) int64}`` instance index per frame, -1 where the object is absent.
    """
    per_frame = frame_instances(scene)
    track = instance_tracks(scene, models)
    res: dict[int, np.ndarray] = {}
    switches = 0
    for o in np.unique(scene.obj_id):
        chain = np.full(scene.num_frames, -1, np.int64)
        current, last_t = -1, None
        for f, inst in enumerate(per_frame):
            cand = inst[scene.obj_id[inst] == o]
            if not len(cand):
                continue
            mine = cand[track[cand] == current]
            if len(mine):
                n = int(mine[0])
            else:
                d = np.zeros(len(cand)) if last_t is None else (
                    np.linalg.norm(scene.t_m2c[cand] - last_t, axis=1)
                )  # fmt: skip
                n = int(cand[np.argmin(d)])
                switches += current >= 0 and len(cand) > 1
                current = int(track[n])
            chain[f] = n
            last_t = scene.t_m2c[n]
        res[int(o)] = chain
    if switches:
        log.info(
            "scene %s: %d followed tracks of repeated objects ended; the nearest copy is "
            "followed on", scene.scene_id, switches,
        )  # fmt: skip
    return res


_FOLLOWED_CACHE: list[tuple[object, object, dict[int, np.ndarray]]] = []
_FOLLOWED_CACHE_SIZE = 8


def followed_instances_cached(scene, models: Mapping) -> dict[int, np.ndarray]:
    """:func:`followed_instances`, remembered for the last few (scene, models) objects
    (the cache holds them, so an entry can never answer for another object)."""
    for s, m, value in _FOLLOWED_CACHE:
        if s is scene and m is models:
            return value
    value = followed_instances(scene, models)
    _FOLLOWED_CACHE.insert(0, (scene, models, value))
    del _FOLLOWED_CACHE[_FOLLOWED_CACHE_SIZE:]
    return value
