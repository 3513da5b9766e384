"""Per-frame errors of a tracked video: IoU (%), ADD and ADD-S (mm, over the box corners
of the model) of every tracked object at every frame against the ground truth, one batch
for the whole track (:func:`track_errors`)."""

from __future__ import annotations

import math

import torch

from swifttrack import geometry as G
from swifttrack.data.bop import BopScene, ObjectModel
from swifttrack.data.identity import followed_instances_cached
from swifttrack.metrics import add, adi, iou
from swifttrack.tracking.tracker import TrackState, VideoTrack


def ground_truth(scene: BopScene, frame: int, models: dict[int, ObjectModel]) -> dict[int, int]:
    """``{obj_id: instance index}`` of frame ``frame``: per object the instance the video
    follows (:func:`swifttrack.data.identity.followed_instances`; with copies of one
    object, one identity chain, the one the oracle reports)."""
    followed = followed_instances_cached(scene, models)
    return {o: int(c[frame]) for o, c in followed.items() if c[frame] >= 0}


def frame_errors(
    scene: BopScene, frame: int, state: TrackState, models: dict[int, ObjectModel]
) -> list[dict]:
    """Per-object errors of one frame where ground truth exists.

    IoU (%) against ``bbox_obj``; ADD and ADD-S (mm) over the 8 model box corners
    (thesis 4.2). A lost object counts IoU 0 and the errors of its frozen pose.

    Returns:
        rows with ``frame``, ``im_id``, ``obj_id``, ``lost``, ``iou``, ``add``, ``adds``,
        ``p_lost`` (the network's lost probability, NaN where it did not run),
        ``inside`` (the share of the true box inside the frame's crop, NaN where no crop
        was cut) and ``fell_back`` (0 / 1).
    """
    return _errors(scene, [(frame, state)], models)


def _errors(
    scene: BopScene, frames: list[tuple[int, TrackState]], models: dict[int, ObjectModel],
    columns: list[dict] | None = None,
) -> list[dict]:  # fmt: skip
    """The rows of :func:`frame_errors` of many ``(frame, state)``, in order, computed in
    one batch over every (frame, object) with ground truth (a video's 1000 frames: one
    call of each metric instead of 1000); ``columns[n]`` (if given) leads each row of the
    n-th frame."""
    kf, kj, inst = [], [], []  # per row: which (frame, state), which object, which instance
    for n, (frame, state) in enumerate(frames):
        gt = ground_truth(scene, frame, models)
        for j, o in enumerate(state.obj_id):
            if int(o) in gt:
                kf.append(n)
                kj.append(j)
                inst.append(gt[int(o)])
    if not kf:
        return []
    sizes = [len(state.obj_id) for _, state in frames]
    at = (torch.as_tensor([0, *sizes[:-1]]).cumsum(0)[torch.as_tensor(kf)]
          + torch.as_tensor(kj))  # fmt: skip

    def gather(attr: str) -> torch.Tensor:
        """The rows' entries of ``state.<attr>``, stacked over the frames in one cat."""
        return torch.cat([getattr(state, attr) for _, state in frames])[at]

    obj = [int(frames[n][1].obj_id[j]) for n, j in zip(kf, kj, strict=True)]
    corner_of = {o: torch.as_tensor(models[o].corners_mm, dtype=torch.float64) for o in set(obj)}
    corners = torch.stack([corner_of[o] for o in obj])  # (n, 8, 3)
    R_gt = torch.as_tensor(scene.R_m2c[inst], dtype=torch.float64)
    t_gt = torch.as_tensor(scene.t_m2c[inst], dtype=torch.float64)
    box_xywh = torch.as_tensor(scene.bbox_obj[inst], dtype=torch.float64)
    R, t, lost = gather("R_m2c"), gather("t_m2c"), gather("lost")
    box, crop = gather("box_cxcywh"), gather("crop")
    e_iou = 100.0 * iou(G.cxcywh_to_xyxy(box), G.xywh_to_xyxy(box_xywh))
    e_iou = torch.where(lost, torch.zeros_like(e_iou), e_iou).tolist()
    e_add = add(R, t, R_gt, t_gt, corners).tolist()
    e_adds = adi(R, t, R_gt, t_gt, corners).tolist()
    inside = G.inside_fraction(G.xywh_to_cxcywh(box_xywh), crop)
    inside = torch.where(torch.isfinite(crop).all(1), inside, math.nan).tolist()
    lost, p_lost, fell_back = lost.tolist(), gather("p_lost").tolist(), gather("fell_back").tolist()
    lead = columns if columns is not None else [{}] * len(frames)
    return [
        {
            **lead[n],
            "frame": frames[n][0],
            "im_id": int(scene.im_ids[frames[n][0]]),
            "obj_id": obj[i],
            "lost": int(lost[i]),
            "iou": float(e_iou[i]),
            "add": float(e_add[i]),
            "adds": float(e_adds[i]),
            "p_lost": float(p_lost[i]),
            "inside": float(inside[i]),
            "fell_back": int(fell_back[i]),
        }
        for i, n in enumerate(kf)
    ]


def track_errors(scene: BopScene, track: VideoTrack, models: dict[int, ObjectModel]) -> list[dict]:
    """:func:`frame_errors` over a whole track, with ``tracker`` and ``source`` columns
    (computed in one batch)."""
    pairs = list(zip(track.frames, track.states, strict=True))
    lead = [{"tracker": track.name, "source": src} for src in track.sources]
    return _errors(scene, pairs, models, lead)
