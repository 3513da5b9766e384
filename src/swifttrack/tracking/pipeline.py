"""Track one video and write everything a reader needs: BOP results CSV, per-frame
errors CSV, annotated MP4 and the 8-frame strip PNG. :func:`run_tracking` is what
``src/track.py`` calls.
"""

from __future__ import annotations

import csv
import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from swifttrack.data.bop import BopDataset, BopScene, ObjectModel
from swifttrack.data.root import dataset_root
from swifttrack.inference import predict_from_config
from swifttrack.models.lost import with_lost
from swifttrack.tracking.calibration_crops import split_calibration
from swifttrack.tracking.errors import ground_truth, track_errors
from swifttrack.tracking.estimators import PoseEstimator, create_estimator
from swifttrack.tracking.io import load_checkpoint, write_bop_results
from swifttrack.tracking.tracker import Tracker, TrackState, VideoTrack, track_video
from swifttrack.tracking.visualize import (
    VideoWriter,
    draw_frame,
    strip_image,
    strip_labels,
    write_png,
)

log = logging.getLogger(__name__)

STRIP_FRAMES = 8
ERROR_COLUMNS = (
    "tracker", "frame", "im_id", "obj_id", "source", "lost", "iou", "add", "adds",
    "p_lost", "inside", "fell_back",
)  # fmt: skip


def write_rows_csv(
    path: Path, rows: Sequence[dict], columns: Sequence[str] = ERROR_COLUMNS
) -> Path:
    """Write dict rows as CSV with the given columns."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in r.items()})
    return path


def summarize_errors(rows: Sequence[dict]) -> dict[str, float]:
    """Mean ``iou`` (%), ``add``, ``adds`` (mm) and ``lost`` (fraction) over rows (NaN if none)."""
    if not rows:
        return {k: math.nan for k in ("iou", "add", "adds", "lost")}
    return {k: float(np.mean([float(r[k]) for r in rows])) for k in ("iou", "add", "adds", "lost")}


@dataclass
class TrackOutputs:
    """What :func:`track_and_write` produced.

    Attributes:
        track: the tracker's output.
        errors: per-frame, per-object error rows (where ground truth exists).
        summary: means of ``errors`` plus ``time_ms`` (mean propagated-frame time).
        paths: written files by kind (``results``, ``errors``, ``video``, ``strip``).
    """

    track: VideoTrack
    errors: list[dict]
    summary: dict[str, float]
    paths: dict[str, Path] = field(default_factory=dict)


def _write_outputs(
    out_dir: Path,
    prefix: str,
    scene: BopScene,
    track: Any,
    errors: list[dict],
    writer: VideoWriter | None,
    tiles: list[np.ndarray],
    s0: int,
) -> dict[str, Path]:
    """Write the BOP results, the error rows and (if any tiles) the strip from frame ``s0``;
    return every written file by kind (the closed video's too)."""
    paths = {
        "results": write_bop_results(out_dir / f"{prefix}results.csv", track.results(scene)),
        "errors": write_rows_csv(out_dir / f"{prefix}errors.csv", errors),
    }
    if writer is not None:
        paths["video"] = writer.path
    if tiles:
        labels = strip_labels(track, list(range(s0, s0 + len(tiles))))
        paths["strip"] = write_png(
            out_dir / f"{prefix}strip.png", strip_image(tiles, labels=labels)
        )
    return paths


@dataclass(frozen=True)
class WrittenOutputs:
    """What :func:`track_and_write` writes beside the CSVs (``conf/track.yaml``'s
    ``outputs`` block): the annotated video, the 8-frame strip from ``strip_start`` (an
    estimator frame; None = the first), the video's frame rate, the objects drawn (None =
    every tracked one) and a file-name prefix."""

    video: bool = True
    strip: bool = True
    strip_start: int | None = None
    fps: float = 30.0
    draw_obj_ids: set[int] | None = None
    prefix: str = ""

    @classmethod
    def from_config(cls, node: Any, obj_ids: Sequence[int] | None = None) -> WrittenOutputs:
        """From ``outputs`` of ``conf/track.yaml``, drawing ``obj_ids`` (None = all)."""
        start = node.get("strip_start")
        return cls(
            video=bool(node.video), strip=bool(node.strip),
            strip_start=None if start is None else int(start), fps=float(node.fps),
            draw_obj_ids=None if obj_ids is None else {int(o) for o in obj_ids},
        )  # fmt: skip


def track_and_write(
    scene: BopScene,
    models: dict[int, ObjectModel],
    estimator: PoseEstimator,
    tracker: Tracker,
    out_dir: Path,
    period: int = 30,
    max_frames: int | None = None,
    outputs: WrittenOutputs = WrittenOutputs(),  # noqa: B008 - frozen, shared safely
) -> TrackOutputs:
    """Track a scene with ``tracker`` and write its outputs under ``out_dir``.

    Files: ``<prefix>results.csv`` (BOP results: the tracked, non-lost poses; time = per-frame
    time, s), ``<prefix>errors.csv`` (IoU %, ADD / ADD-S mm over the box corners per frame
    and object), ``<prefix>video.mp4`` (annotated) and ``<prefix>strip.png`` (8 frames, 2 x 4:
    an estimator frame and the 7 propagated frames after it), as ``outputs`` says.

    Args:
        tracker: SwiftTrack with its network, crop settings and strategy
            (:class:`~swifttrack.tracking.tracker.Tracker`).
        period, max_frames: as :func:`~swifttrack.tracking.tracker.track_video`.
        outputs: the video, the strip and their options.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    o, name = outputs, tracker.name
    s0 = 0 if o.strip_start is None else int(o.strip_start)
    if s0 % period:
        raise ValueError(
            f"strip_start must be an estimator frame (a multiple of {period=}), got {s0}."
        )
    tiles: list[np.ndarray] = []
    writer = VideoWriter(out_dir / f"{o.prefix}video.mp4", o.fps) if o.video else None

    def on_frame(f: int, rgb: np.ndarray, states: dict[str, TrackState]) -> None:
        want_strip = o.strip and s0 <= f < s0 + STRIP_FRAMES
        if writer is None and not want_strip:
            return
        img = draw_frame(rgb, scene, f, states[name], models, o.draw_obj_ids)
        if writer is not None:
            writer.write(img)
        if want_strip:
            tiles.append(img)

    try:
        track = track_video(scene, estimator, [tracker], period, max_frames, 0, on_frame)[name]
    finally:
        if writer is not None:
            writer.close()
    errors = track_errors(scene, track, models)
    paths = _write_outputs(
        out_dir, o.prefix, scene, track, errors, writer, tiles if o.strip else [], s0
    )
    return TrackOutputs(track, errors, _summary(track, errors), paths)


def _summary(track: Any, errors: list[dict]) -> dict[str, float]:
    """Mean errors of a track and its mean propagation time per frame, ms."""
    prop = [t for t, s in zip(track.times_s, track.sources, strict=True) if s == "tracker"]
    return {
        **summarize_errors(errors),
        "time_ms": 1e3 * float(np.mean(prop)) if prop else math.nan,
    }


def checkpoint_data(cfg: Any, meta: dict) -> Any:
    """``cfg`` with the dataset the checkpoint was trained on (``meta``'s ``data`` group and
    ``dataset_root``): its folder where it still exists, else its ``data`` group (a
    synthetic preset is generated again, as training did). Unchanged for a checkpoint that
    does not say (written before it was stored)."""
    from omegaconf import OmegaConf

    trained, root = meta.get("data"), meta.get("dataset_root")
    if trained is None:
        return cfg
    cfg = OmegaConf.merge(cfg, {"data": trained})
    if root and Path(root).is_dir():
        cfg.dataset_root = root
        how = root
    else:
        how = f"data={trained.get('name')} preset={trained.get('preset')} (generated if missing)"
    log.info(
        "dataset: %s, the one %s was trained on (dataset_root=... or data.*=... to track "
        "another)", how, meta["path"],
    )  # fmt: skip
    return cfg


def run_tracking(cfg: Any, out_dir: Path | None = None, follow: bool = False) -> dict[str, float]:
    """Track one video as configured by ``conf/track.yaml``; with ``follow``, on the dataset
    the checkpoint was trained on (:func:`checkpoint_data`: what ``track.py`` does unless a
    ``dataset_root`` or ``data.*`` override says otherwise).

    Returns:
        the summary: mean ``iou`` (%), ``add``, ``adds`` (mm), ``lost`` fraction and
        ``time_ms`` of a propagated frame.
    """
    from omegaconf import OmegaConf

    from swifttrack.config import fallback_settings, propagation_label, propagation_settings

    if cfg.get("checkpoint") in (None, "", "???"):
        raise ValueError("track needs checkpoint=<path to model.pt or an MLflow run id>.")
    propagation, anchor_every = propagation_settings(cfg.get("tracker"), "tracker")
    lost_threshold, fallback = fallback_settings(cfg.get("tracker"), "tracker")
    if cfg.inference.get("num_threads"):
        torch.set_num_threads(int(cfg.inference.num_threads))
    model, meta = load_checkpoint(cfg.checkpoint, cfg.get("tracking_uri"))
    for view in ("mirror", "reverse"):  # how the checkpoint predicts, unless told
        if (told := cfg.get(view)) is not None:
            if not isinstance(told, bool):
                raise ValueError(f"config key '{view}' must be true, false or null, got {told!r}")
            setattr(model, view, told)
    if follow:
        cfg = checkpoint_data(cfg, meta)
    root = dataset_root(cfg, progress=False)
    v = cfg.video
    ds = BopDataset.open(root, v.split, scene_ids=[int(v.scene_id)])
    scene = ds.scenes[0]
    obj_ids = None if v.get("obj_ids") is None else [int(o) for o in v.obj_ids]
    est_cfg = OmegaConf.to_container(cfg.estimator, resolve=True)
    estimator = create_estimator(est_cfg, scene, ds.models, obj_ids)
    # The compiled pairs compile per batch bucket, and auto measures: frame 0's object count.
    first = [o for o in ground_truth(scene, 0, ds.models) if obj_ids is None or o in obj_ids]
    predict = predict_from_config(
        model, cfg.inference,
        calibration=lambda: split_calibration(
            root, str(cfg.data.train_split), meta["input_size"], meta["enlarge"]
        ),
        warmup_batch=max(len(first), 1),
    )  # fmt: skip
    predict = with_lost(predict, meta.get("lost_detector"))
    if out_dir is None:
        out_dir = Path(cfg.get("output_dir") or os.getcwd())
    tracker = Tracker(
        predict, meta["input_size"], meta["enlarge"], float(cfg.tracker.min_box_px),
        "swifttrack", propagation, anchor_every, lost_threshold, fallback,
    )  # fmt: skip
    max_frames = None if v.get("max_frames") is None else int(v.max_frames)
    res = track_and_write(
        scene, ds.models, estimator, tracker, out_dir, int(cfg.period), max_frames,
        WrittenOutputs.from_config(cfg.outputs, obj_ids),
    )  # fmt: skip
    log.info(
        "tracked scene %d (%d frames, %s propagation) -> %s: %s",
        scene.scene_id,
        len(res.track.frames),
        propagation_label(propagation, anchor_every),
        out_dir,
        ", ".join(f"{k}={val:.3f}" for k, val in res.summary.items()),
    )
    return res.summary
