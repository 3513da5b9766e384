"""The tracker (thesis 2.1, Figure 2.1): an estimator resets the objects' boxes and poses
every ``period`` frames; SwiftTrack propagates its own output in between, every object
of a frame in one batched forward pass.

Cropping: :mod:`swifttrack.tracking.crops` (one ``grid_sample`` for all objects).

Propagation strategies (``propagation``, :data:`swifttrack.config.PROPAGATIONS`): what the
network's motion is relative to.

- ``chained`` (the thesis): the pair (t-1, t), cut at the t-1 output's box; the motion is
  applied to the t-1 output, so every frame's error carries into the next.
- ``anchored``: the reference stays the last estimator frame k: the pair (k, t), both crops
  cut at the box of the estimate at k enlarged by ``enlarge``; the predicted motion k -> t
  is applied to the estimate at k, so an error at t does not reach t+1. The motion grows
  with t-k, and the training pairs (``data.train_gap``) cover gaps 1 to 10, where the
  object also stays inside the anchor's crop; with ``period`` 30 the later frames of a
  period ask more than the network was trained for.
  ``anchor_every=N`` re-anchors on the tracker's own output every N propagated frames (the
  anchor becomes the frame just propagated): a hybrid whose compounding is N times slower
  than ``chained``'s; ``anchor_every=1`` IS ``chained``.

A network that always predicts zero motion (:func:`no_motion`) returns the reference pose
exactly, so under either strategy it holds the estimator's pose.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
import torch

from swifttrack import geometry as G
from swifttrack.config import FALLBACKS, PROPAGATIONS
from swifttrack.data.bop import BopScene
from swifttrack.losses import decode_prediction
from swifttrack.tracking.crops import crop_pairs, crop_window, frame_size
from swifttrack.tracking.estimators import Estimate, PoseEstimator
from swifttrack.tracking.io import PoseResult

log = logging.getLogger(__name__)

PredictFn = Callable[[torch.Tensor], dict[str, torch.Tensor]]


def no_motion(x: torch.Tensor) -> dict[str, torch.Tensor]:
    """The identity tracker's "network": zero centre/size/translation change, R_delta = I,
    never lost (``lost`` logit -inf)."""
    B = x.shape[0]
    z = x.new_zeros
    return {
        "centre": z(B, 2),
        "size": z(B, 2),
        "trans": z(B, 3),
        "rot_raw": z(B, 9),
        "lost": x.new_full((B, 1), -math.inf),
        "R_delta": torch.eye(3, dtype=x.dtype).expand(B, 3, 3).clone(),
    }


def box_lost(box_cxcywh: torch.Tensor, width: int, height: int, min_box_px: float) -> torch.Tensor:
    """Boxes the tracker gives up on: not finite, or whose part inside the image is narrower
    or lower than ``min_box_px`` (the box left the image or collapsed).

    Args:
        box_cxcywh: (N, 4) px.

    Returns:
        (N,) bool.
    """
    xyxy = G.cxcywh_to_xyxy(box_cxcywh)
    x0, y0 = xyxy[:, 0].clamp(0, width), xyxy[:, 1].clamp(0, height)
    x1, y1 = xyxy[:, 2].clamp(0, width), xyxy[:, 3].clamp(0, height)
    bad = ~torch.isfinite(box_cxcywh).all(dim=1)
    return bad | ((x1 - x0) < min_box_px) | ((y1 - y0) < min_box_px)


@dataclass
class TrackState:
    """The tracked objects of one frame.

    Attributes:
        obj_id: (N,) int64.
        box_cxcywh: (N, 4) float64 px.
        R_m2c: (N, 3, 3) float64; t_m2c: (N, 3) float64 mm.
        lost: (N,) bool: the tracker gave up on the object until the next estimator update
            (its box and pose stay frozen at the last valid values).
        score: (N,) float64 (the estimator's score, carried along).
        p_lost: (N,) float64, the network's probability that the object left this frame's
            crop (NaN on estimator frames, for a lost object, or without a ``lost`` head).
        crop: (N, 4) float64 px, the crop region this frame was cut at (NaN where none).
        fell_back: (N,) bool, the tracker fell back on this frame (``lost_threshold``).
    """

    obj_id: np.ndarray
    box_cxcywh: torch.Tensor
    R_m2c: torch.Tensor
    t_m2c: torch.Tensor
    lost: torch.Tensor
    score: np.ndarray
    p_lost: torch.Tensor | None = None
    crop: torch.Tensor | None = None
    fell_back: torch.Tensor | None = None

    def __post_init__(self) -> None:
        n = len(self.obj_id)
        if self.p_lost is None:
            self.p_lost = torch.full((n,), math.nan, dtype=torch.float64)
        if self.crop is None:
            self.crop = torch.full((n, 4), math.nan, dtype=torch.float64)
        if self.fell_back is None:
            self.fell_back = torch.zeros(n, dtype=torch.bool)

    @classmethod
    def empty(cls) -> TrackState:
        return cls.from_estimate(Estimate.empty())

    @classmethod
    def from_estimate(cls, est: Estimate) -> TrackState:
        return cls(
            est.obj_id.astype(np.int64).copy(),
            G.xywh_to_cxcywh(torch.as_tensor(est.box_xywh, dtype=torch.float64)).reshape(-1, 4),
            torch.as_tensor(est.R_m2c, dtype=torch.float64).reshape(-1, 3, 3).clone(),
            torch.as_tensor(est.t_m2c, dtype=torch.float64).reshape(-1, 3).clone(),
            torch.zeros(len(est), dtype=torch.bool),
            np.asarray(est.score, np.float64).copy(),
        )

    def copy(self) -> TrackState:
        return TrackState(
            self.obj_id.copy(),
            self.box_cxcywh.clone(),
            self.R_m2c.clone(),
            self.t_m2c.clone(),
            self.lost.clone(),
            self.score.copy(),
            self.p_lost.clone(),
            self.crop.clone(),
            self.fell_back.clone(),
        )


class Tracker:
    """Propagates boxes and poses to frame t with SwiftTrack, from frame t-1 (``chained``) or
    from the last estimator frame k (``anchored``; module docstring).

    Args:
        predict: the network's inference function (``(B, 6, S, S) -> outputs``), e.g.
            from :func:`swifttrack.inference.make_predict`; :func:`no_motion` for the
            identity tracker; None for the estimator-only baseline (hold the last
            estimate: no crop, no network).
        input_size: crop side S the network expects.
        enlarge: crop = reference box enlarged by this (0.5, thesis 2.2.1; the checkpoint's).
        min_box_px: an object whose box leaves the image or collapses (inside-image width
            or height below this, px) is reported lost until the next estimator update.
        name: label of the tracker in outputs.
        propagation: ``chained`` (t-1 -> t) or ``anchored`` (k -> t), one of
            :data:`~swifttrack.config.PROPAGATIONS`.
        anchor_every: ``anchored`` only: re-anchor on the tracker's output every this many
            propagated frames (None = only at estimator frames).
        lost_threshold: fall back where the network's ``lost`` probability exceeds this
            (None: never; the network's motion is applied whatever it says).
        fallback: what falling back does, one of :data:`FALLBACKS`: ``hold`` keeps the
            object's previous box and pose for this frame (the anchor stays, so it is
            found again when it comes back into the crop); ``estimator`` asks the
            estimator for this frame (:attr:`wants_estimate`; :func:`track_video` calls it
            and counts the calls).
    """

    def __init__(
        self,
        predict: PredictFn | None,
        input_size: int,
        enlarge: float = 0.5,
        min_box_px: float = 4.0,
        name: str = "swifttrack",
        propagation: str = "chained",
        anchor_every: int | None = None,
        lost_threshold: float | None = None,
        fallback: str = "hold",
    ) -> None:
        if lost_threshold is not None and not 0 < lost_threshold < 1:
            raise ValueError(f"lost_threshold must be in (0, 1) or None, got {lost_threshold=}.")
        if fallback not in FALLBACKS:
            raise ValueError(f"fallback must be one of {FALLBACKS}, but got {fallback=}.")
        if min_box_px < 0:
            raise ValueError(f"min_box_px must be >= 0, but got {min_box_px=}.")
        if propagation not in PROPAGATIONS:
            raise ValueError(f"propagation must be one of {PROPAGATIONS}, but got {propagation=}.")
        if anchor_every is not None and (propagation != "anchored" or anchor_every < 1):
            raise ValueError(
                f"anchor_every must be None, or an int >= 1 with propagation='anchored', but "
                f"got {anchor_every=} with {propagation=}."
            )
        self.predict = predict
        self.input_size = int(input_size)
        self.enlarge = float(enlarge)
        self.min_box_px = float(min_box_px)
        self.name = name
        self.propagation = propagation
        self.lost_threshold = lost_threshold
        self.fallback = fallback
        #: Set by :meth:`step` when ``fallback="estimator"`` fell back: the caller should
        #: reset the tracker with an estimate of this frame.
        self.wants_estimate = False
        # Propagated frames between re-anchorings: chained re-anchors on every frame.
        self.anchor_every = 1 if propagation == "chained" else anchor_every
        self.state = TrackState.empty()
        # anchored: the boxes and poses at the anchor frame, the anchor frame's pixels
        # (slot 0; slot 1 takes frame t) and the propagated frames since the anchor.
        self.anchor = self.state
        self._anchor_frames: torch.Tensor | None = None
        self._since_anchor = 0

    def reset(self, est: Estimate, width: int, height: int) -> TrackState:
        """Replace the tracked objects by the estimator's (an estimator update; the anchor
        of ``anchored``)."""
        self.state = TrackState.from_estimate(est)
        self.state.lost = box_lost(self.state.box_cxcywh, width, height, self.min_box_px)
        self._set_anchor()
        return self.state

    def _set_anchor(self) -> None:
        """The current frame (t-1 of the next step) and state become the reference."""
        self._since_anchor = 0
        self.anchor = self.state if self.anchor_every == 1 else self.state.copy()

    def crops(self, active: torch.Tensor) -> torch.Tensor:
        """(B, 4) crop regions of the objects ``active`` (indices), px: each reference box
        (of ``self.anchor``; the t-1 state under ``chained``) enlarged."""
        return G.crop_box_from_box(self.anchor.box_cxcywh[active], self.enlarge)

    def inputs(
        self, frames: torch.Tensor, prev_slot: int, active: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The crop regions (:meth:`crops`) and network inputs ``(B, 6, S, S)`` of the
        objects ``active`` (indices; None = every non-lost one), cut from ``frames`` as
        they are (the pair :meth:`step` cuts on the first frame after an update).

        Args:
            frames, prev_slot: as :meth:`step`.
        """
        if active is None:
            active = torch.nonzero(~self.state.lost).flatten()
        crop = self.crops(active)
        return crop, crop_pairs(frames, prev_slot, crop, self.input_size)

    def _reference_frames(
        self, frames: torch.Tensor, prev_slot: int, crop: torch.Tensor
    ) -> tuple[torch.Tensor, int]:
        """The frame pair the crops ``crop`` (B, 4) are cut from, and the reference's slot.

        On the first step after an anchoring, t-1 is the reference frame, so ``frames`` serve
        as they are (always, under ``chained``); ``anchored`` then keeps a copy of it (slot
        0 of its own pair) and on later steps copies beside it the part of frame t that the
        crops read (their window of uint8 frames: the anchor's crops never move; the whole
        frame if float).
        """
        if self.anchor_every == 1:
            return frames, prev_slot
        pair = self._anchor_frames
        if self._since_anchor == 0:
            if pair is None or pair.shape != frames.shape or pair.dtype != frames.dtype:
                pair = self._anchor_frames = torch.empty_like(frames)
            pair[0].copy_(frames[prev_slot])
            return frames, prev_slot
        cur = frames[1 - prev_slot]
        if frames.dtype != torch.uint8:
            pair[1].copy_(cur)
            return pair, 0
        H, W = frame_size(frames)
        window = crop_window(crop, W, H)
        if window is not None:
            x0, y0, x1, y1 = window
            pair[1, y0:y1, x0:x1].copy_(cur[y0:y1, x0:x1])
        return pair, 0

    def step(self, frames: torch.Tensor, prev_slot: int, K: np.ndarray) -> TrackState:
        """Propagate every non-lost object to frame t in one forward pass.

        Args:
            frames: frames t-1 and t: (2, H, W, 3) uint8 RGB (as decoded; only the window
                the crops read is converted) or (2, 3, H, W) float in [0, 1].
            prev_slot: the slot of ``frames`` holding t-1.
            K: (3, 3) intrinsics of frame t.

        Returns:
            the new state (also kept as ``self.state``).
        """
        s = self.state
        s.p_lost.fill_(math.nan)
        s.crop.fill_(math.nan)
        s.fell_back.zero_()
        self.wants_estimate = False
        active = torch.nonzero(~s.lost).flatten()
        if self.predict is None or active.numel() == 0:
            return s  # no object left: all stay lost (and the anchor unused) until a reset
        H, W = frame_size(frames)
        ref = self.anchor
        box_ref = ref.box_cxcywh[active]  # (B, 4)
        R_ref, t_ref = ref.R_m2c[active], ref.t_m2c[active]
        crop = self.crops(active)  # (B, 4)
        x = crop_pairs(*self._reference_frames(frames, prev_slot, crop), crop, self.input_size)
        out = self.predict(x)
        out = {k: v.detach().to("cpu", torch.float64) for k, v in out.items()}
        B = active.numel()
        Kb = torch.as_tensor(K, dtype=torch.float64).expand(B, 3, 3)
        dec = decode_prediction(out, box_ref, R_ref, t_ref, Kb, crop)
        lost = box_lost(dec["box_cxcywh"], W, H, self.min_box_px)
        lost |= ~torch.isfinite(dec["t"]).all(dim=1) | ~torch.isfinite(dec["R"]).flatten(1).all(1)
        lost |= dec["t"][:, 2] <= 0
        s.crop[active] = crop.to(torch.float64)
        if "lost" in out:
            s.p_lost[active] = torch.sigmoid(out["lost"][:, 0])
        unsure = torch.zeros_like(lost)
        if self.lost_threshold is not None and "lost" in out:
            unsure = (s.p_lost[active] > self.lost_threshold) & ~lost
            s.fell_back[active[unsure]] = True
            self.wants_estimate = self.fallback == "estimator" and bool(unsure.any())
        move = ~lost & ~unsure  # hold: an unsure object keeps its previous box and pose
        ok = active[move]
        s.box_cxcywh[ok] = dec["box_cxcywh"][move]
        s.R_m2c[ok] = dec["R"][move]
        s.t_m2c[ok] = dec["t"][move]
        s.lost[active[lost]] = True
        self._since_anchor += 1
        if self.anchor_every is not None and self._since_anchor >= self.anchor_every:
            self._set_anchor()
        return s


@dataclass
class VideoTrack:
    """What one tracker produced over a video: one entry per processed frame.

    Attributes:
        name: the tracker's label.
        frames: frame indices (into ``scene.im_ids``).
        states: the state after each frame.
        sources: ``"estimator"`` (an update frame) or ``"tracker"`` (propagated).
        times_s: per-frame time, s: the estimator call on update frames, the crop
            (uint8 -> float conversion of its window included) + forward + decode
            otherwise (reading and decoding the image file excluded).
    """

    name: str
    frames: list[int] = field(default_factory=list)
    states: list[TrackState] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)
    times_s: list[float] = field(default_factory=list)

    def results(self, scene: BopScene) -> list[PoseResult]:
        """The tracked (non-lost) poses as BOP results rows (time = per-frame time, s)."""
        rows = []
        for f, s, dt in zip(self.frames, self.states, self.times_s, strict=True):
            im_id = int(scene.im_ids[f])
            for j in range(len(s.obj_id)):
                if bool(s.lost[j]):
                    continue
                rows.append(
                    PoseResult(
                        int(scene.scene_id),
                        im_id,
                        int(s.obj_id[j]),
                        float(s.score[j]),
                        s.R_m2c[j].numpy(),
                        s.t_m2c[j].numpy(),
                        float(dt),
                    )  # fmt: skip
                )
        return rows


def update_frames(num_frames: int, period: int, start: int = 0) -> set[int]:
    """Frames on which the estimator runs: ``start, start + period, ...``."""
    if period < 1:
        raise ValueError(f"period must be >= 1 frame, but got {period=}.")
    return set(range(start, num_frames, period))


def track_video(
    scene: BopScene,
    estimator: PoseEstimator,
    trackers: Iterable[Tracker],
    period: int = 30,
    max_frames: int | None = None,
    start: int = 0,
    on_frame: Callable[[int, np.ndarray, dict[str, TrackState]], None] | None = None,
) -> dict[str, VideoTrack]:
    """Run trackers side by side over a scene, decoding each frame once.

    The estimator runs on frames ``start, start + period, ...`` (the same estimate
    resets every tracker); in between each tracker propagates its own previous output.

    Args:
        scene: the video.
        estimator: box and pose source on update frames.
        trackers: trackers with distinct names.
        period: estimator period N, frames (30 in the thesis).
        max_frames: process at most this many frames (None = to the end).
        start: first frame (always an update frame).
        on_frame: called after each frame with ``(frame, rgb (H, W, 3) uint8, states)``.

    Returns:
        ``{tracker.name: VideoTrack}``.
    """
    trackers = list(trackers)
    names = [t.name for t in trackers]
    if len(set(names)) != len(names):
        raise ValueError(f"tracker names must be distinct, but got {names}.")
    end = scene.num_frames if max_frames is None else min(scene.num_frames, start + max_frames)
    if not 0 <= start < scene.num_frames:
        raise ValueError(f"start must be a frame of scene {scene.scene_id}, but got {start=}.")
    updates = update_frames(end, period, start)
    out = {t.name: VideoTrack(t.name) for t in trackers}
    H, W = scene.height, scene.width
    frames = torch.zeros(2, H, W, 3, dtype=torch.uint8)  # t-1 and t, as decoded
    slot = 0
    for f in range(start, end):
        rgb = scene.load_rgb(f)
        cur = 1 - slot if f > start else 0
        frames[cur].copy_(torch.from_numpy(np.ascontiguousarray(rgb)))
        if f in updates:
            t0 = time.perf_counter()
            est = estimator.estimate(scene, f, prior=tracked_poses(trackers[0].state))
            dt_est = time.perf_counter() - t0
            for t in trackers:
                t.reset(est, W, H)
                out[t.name].sources.append("estimator")
                out[t.name].times_s.append(dt_est)
        else:
            for t in trackers:
                t0 = time.perf_counter()
                t.step(frames, slot, scene.K[f])
                source = "tracker"
                if t.wants_estimate:  # fell back on the estimator: an extra call
                    source = "fallback"
                    est = estimator.estimate(scene, f, prior=tracked_poses(t.state))
                    _reset_keeping_call(t, est, W, H)
                out[t.name].sources.append(source)
                out[t.name].times_s.append(time.perf_counter() - t0)
        for t in trackers:
            out[t.name].frames.append(f)
            out[t.name].states.append(t.state.copy())
        if on_frame is not None:
            on_frame(f, rgb, {t.name: out[t.name].states[-1] for t in trackers})
        slot = cur
    return out


def _reset_keeping_call(tracker: Tracker, est: Estimate, width: int, height: int) -> None:
    """Reset ``tracker`` with ``est`` (its fallback on the estimator), keeping on the new
    state the step's lost probability, crop and fallback flag of each object it had."""
    before = tracker.state
    state = tracker.reset(est, width, height)
    row = {int(o): j for j, o in enumerate(before.obj_id)}
    for j, o in enumerate(state.obj_id):
        if int(o) in row:
            k = row[int(o)]
            state.p_lost[j], state.fell_back[j] = before.p_lost[k], before.fell_back[k]
            state.crop[j] = before.crop[k]


def tracked_poses(state: TrackState) -> dict[int, np.ndarray] | None:
    """``{obj_id: (3,) t_m2c mm}`` of a state (lost objects' frozen poses included), the
    estimator's ``prior``; None for an empty state."""
    if not len(state.obj_id):
        return None
    return {int(o): state.t_m2c[j].numpy() for j, o in enumerate(state.obj_id)}
