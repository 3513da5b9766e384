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


def _scene_matches(
    scene, f_next: np.ndarray, gap: np.ndarray, models: Mapping
) -> tuple[np.ndarray, np.ndarray, int]:
    """Matches (the module's rule) from each frame f to frame ``f_next[f]``.

    An object with one instance in both frames (the common case) is matched in one
    vectorised step (gate only); an object with copies on either side by
    :func:`match_translations` on its instances.

    Args:
        scene: a :class:`swifttrack.data.bop.BopScene`.
        f_next: (F,) int64 frame index each frame is matched to, -1 for none.
        gap: (F,) image-id difference to that frame (scales the gate).
        models: ``{obj_id: ObjectModel}`` (``diameter_mm`` sets the gate).

    Returns:
        ``(a, b, dropped)``: (M,) int64 instance indices in frame f and in ``f_next[f]``,
        sorted by ``a``, and the number of instances whose object is in ``f_next[f]`` but
        that found no partner.
    """
    none = np.zeros(0, np.int64)
    if not scene.num_instances:
        return none, none, 0
    n_obj = int(scene.obj_id.max()) + 1
    diameter = np.zeros(n_obj)
    for o in np.unique(scene.obj_id):
        diameter[o] = float(models[int(o)].diameter_mm)
    key = scene.inst_im * n_obj + scene.obj_id  # (N,) one key per (frame, object)
    uniq, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    order = np.lexsort((scene.inst_gt, key))  # by (frame, object), gt order inside
    first = np.searchsorted(key[order], uniq)  # members of uniq[u]: order[first[u]:][:counts[u]]
    nxt = f_next[scene.inst_im]
    key_next = nxt * n_obj + scene.obj_id
    u_next = np.minimum(np.searchsorted(uniq, key_next), len(uniq) - 1)
    present = (nxt >= 0) & (uniq[u_next] == key_next)
    gate = GATE_DIAMETERS_PER_GAP * diameter[scene.obj_id] * gap[scene.inst_im]  # (N,) mm
    single = present & (counts[inv] == 1) & (counts[u_next] == 1)
    a = np.flatnonzero(single)
    b = order[first[u_next[a]]]
    keep = np.linalg.norm(scene.t_m2c[a] - scene.t_m2c[b], axis=1) <= gate[a]
    a_list, b_list = [a[keep]], [b[keep]]
    for u in np.unique(inv[present & ~single]):  # (frame, object) groups with copies
        p = order[first[u] : first[u] + counts[u]]
        v = u_next[p[0]]
        c = order[first[v] : first[v] + counts[v]]
        i, j = match_translations(scene.t_m2c[p], scene.t_m2c[c], float(gate[p[0]]))
        a_list.append(p[i])
        b_list.append(c[j])
    a, b = np.concatenate(a_list), np.concatenate(b_list)
    by_a = np.argsort(a, kind="stable")
    return a[by_a], b[by_a], int(present.sum()) - len(a)


def instance_matches(scene, gap: int, models: Mapping) -> tuple[np.ndarray, np.ndarray]:
    """Every match of a scene between images ``gap`` image ids apart.

    Args:
        scene: a :class:`swifttrack.data.bop.BopScene`.
        gap: image-id difference k >= 1.
        models: ``{obj_id: ObjectModel}``.

    Returns:
        ``(a, b)``: (M,) int64 instance indices at t-k and at t, in scene order. Instances
        whose object is at t but that have no partner within the gate are left out (the
        count is logged at debug level).
    """
    im_ids = np.asarray(scene.im_ids, np.int64)
    pos = np.minimum(np.searchsorted(im_ids, im_ids + gap), len(im_ids) - 1)
    f_next = np.where(im_ids[pos] == im_ids + gap, pos, -1)
    a, b, dropped = _scene_matches(scene, f_next, np.full(len(im_ids), gap), models)
    if dropped:  # per scene and gap: a detail (a fast camera drops some in most scenes)
        log.debug(
            "scene %s gap %d: %d instances whose object is at t found no match within "
            "%.1f diameters per image id (not paired)",
            scene.scene_id, gap, dropped, GATE_DIAMETERS_PER_GAP,
        )  # fmt: skip
    return a, b


def instance_tracks(scene, models: Mapping) -> np.ndarray:
    """Identity chains over consecutive images: a track id per instance.

    Each image is matched to the next one (by index into ``im_ids``; the gate scales with
    their im_id difference); a matched instance continues its partner's track, an
    unmatched one starts a new track.

    Returns:
        (N,) int64 track id of each instance: the index of the track's first instance.
    """
    im_ids = np.asarray(scene.im_ids, np.int64)
    F = len(im_ids)
    f_next = np.where(np.arange(F) + 1 < F, np.arange(F) + 1, -1)
    gap = np.append(np.diff(im_ids), 1)
    a, b, _ = _scene_matches(scene, f_next, gap, models)
    track = np.arange(scene.num_instances, dtype=np.int64)
    for n, m in zip(a.tolist(), b.tolist(), strict=True):  # a ascends: frames in order
        track[m] = track[n]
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
