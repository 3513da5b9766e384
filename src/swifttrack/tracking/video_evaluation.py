"""The thesis's video protocol (4.2, Table 4.11): on each test video the estimator (here
the oracle: exact ground truth) resets the followed object every ``period`` frames and
SwiftTrack propagates its own output in between. Reported per video ``k`` (1, 2, ...):
IoU (%) and ADD / ADD-S (mm, over the 8 model box corners, as the thesis) averaged over
the frames, for the followed object: with several copies of it in the video, one copy,
the identity chain of :func:`swifttrack.data.identity.followed_instances` (the oracle
resets to it and the errors are measured against it).

Three trackers run on the same loop over the same decoded frames, four with
``evaluation.thesis_regime``:

- ``video<k>/iou|add|adds``: SwiftTrack as configured (``evaluation.tracker``, and the
  mirror-averaged network where ``model.mirror`` is set);
- ``video<k>/thesis_*``: SwiftTrack in the thesis's regime (4.2): chained propagation
  (t-1 -> t), one network pass (no mirror), no fallback, so that its drift is measured
  where the thesis measured it, on the same frames;
- ``video<k>/estimator_*``: the estimator only, its pose held constant between updates;
- ``video<k>/identity_*``: the identity tracker, the network replaced by the "no motion"
  output (:func:`~swifttrack.tracking.tracker.no_motion`) on the same propagation loop
  and strategy (``evaluation.tracker.propagation``: ``chained`` or ``anchored``).
  Decoding zero motion returns the reference box and pose exactly, so this COINCIDES with
  the estimator-only hold (both are logged; the pair is a check of the decoding and the
  loop, and names the baseline the way the pair evaluation does).

``video/<metric>`` is the mean over videos. ``video<k>/lost`` is the fraction of frames
on which SwiftTrack had lost the object (a lost frame counts IoU 0 and the frozen pose's
ADD).

The per-frame errors of every video, pooled, against the frames since the last update
(:mod:`swifttrack.tracking.curve`) are the artifacts ``propagation/error_vs_frames.csv``
and ``.png`` (SwiftTrack against hold), and ``video/{,estimator_}{iou,add}_at_<k>`` a few
of their points.

Against holding (:func:`over_hold`): ``video/iou_over_hold`` (IoU minus hold's, points)
and ``video/add_over_hold`` (ADD over hold's, ratio). With ``evaluation.latency`` the
video's predict function is timed at batch 1 first
(:func:`swifttrack.inference.timing.batch1_latency`, the inference benchmark's routine):
``latency/batch1_ms`` (median), ``latency/batch1_{mean,sd}_ms``, ``latency/batch1_calls``.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from swifttrack.data.bop import BopDataset, BopScene
from swifttrack.data.pairs import LOST_INSIDE
from swifttrack.inference import predict_from_config
from swifttrack.inference.settings import node_request
from swifttrack.inference.timing import batch1_latency
from swifttrack.metrics import lost_detection
from swifttrack.models.lost import with_lost
from swifttrack.models.mirror import views
from swifttrack.tracking.calibration_crops import split_calibration
from swifttrack.tracking.curve import at_frames, write_error_curve
from swifttrack.tracking.errors import track_errors
from swifttrack.tracking.estimators import OracleEstimator
from swifttrack.tracking.pipeline import STRIP_FRAMES, summarize_errors, write_rows_csv
from swifttrack.tracking.tracker import Tracker, TrackState, no_motion, track_video
from swifttrack.tracking.visualize import draw_frame, strip_image, strip_labels, write_png

log = logging.getLogger(__name__)

METRICS = ("iou", "add", "adds")
BASELINES = {"swifttrack": "", "estimator": "estimator_", "identity": "identity_"}
#: The thesis's regime (``evaluation.thesis_regime``): its tracker name and metric prefix.
THESIS = {"thesis": "thesis_"}
THESIS_HOW = {"propagation": "chained", "anchor_every": None}


def followed_objects(root: Path, split: str, scenes: list[BopScene]) -> dict[int, int]:
    """``{scene_id: followed obj_id}`` from ``ROOT/videos.json`` (the synthetic dataset
    writes it), else the object with the most instances of each scene."""
    path = Path(root) / "videos.json"
    table = json.loads(path.read_text()) if path.is_file() and split == "test" else {}
    res = {}
    for s in scenes:
        entry = table.get(str(s.scene_id))
        if entry is not None:
            res[s.scene_id] = int(entry["obj_id"])
        else:
            ids, counts = np.unique(s.obj_id, return_counts=True)
            res[s.scene_id] = int(ids[np.argmax(counts)])
    return res


def _select_scenes(ds: BopDataset, videos: Any) -> list[BopScene]:
    """``videos``: None = all; an int n = the first n; a list (or ListConfig) = those ids."""
    if videos is None:
        return list(ds.scenes)
    if isinstance(videos, int):
        if videos < 1:
            raise ValueError(f"evaluation.videos must be >= 1, null or a list, got {videos=}.")
        return list(ds.scenes[:videos])
    return [ds.scene(int(v)) for v in videos]


def _strip_collector(tiles: list[np.ndarray], scene: BopScene, models: dict, obj_ids: set[int]):
    """A ``track_video`` callback drawing the first 8 frames (frame 0 is an estimator frame)."""

    def on_frame(f: int, rgb: np.ndarray, states: dict[str, TrackState]) -> None:
        if f < STRIP_FRAMES:
            tiles.append(draw_frame(rgb, scene, f, states["swifttrack"], models, obj_ids))

    return on_frame


def _video_predict(cfg: Any, model: torch.nn.Module, root: Path, objects: Any):
    """The network's predict function as the ``inference`` group (and the deprecated
    ``evaluation.inference_mode``) say, calibrated on ``data.train_split``."""
    S, enlarge = int(cfg.input_size), float(cfg.data.enlarge)
    return predict_from_config(
        model.cpu(), cfg.get("inference"),
        calibration=lambda: split_calibration(root, str(cfg.data.train_split), S, enlarge),
        batch_sizes=[len(objects)] if objects is not None else None,
        mode=cfg.evaluation.get("inference_mode"), mode_key="evaluation.inference_mode",
    )  # fmt: skip


def _latency(cfg: Any, predict: Any, S: int) -> dict[str, float]:
    """``latency/batch1_*`` of ``predict`` where ``evaluation.latency`` is true, else {}."""
    if not cfg.evaluation.get("latency", False):
        return {}
    setting = "_".join(node_request((cfg.get("inference") or {}).get))
    res = batch1_latency(predict, S)
    log.info("batch-1 latency (%s): median %.3f ms, mean %.3f ms over %d calls", setting,
             res["latency/batch1_ms"], res["latency/batch1_mean_ms"],
             res["latency/batch1_calls"])  # fmt: skip
    return res


def _pooled(
    res: dict[str, float], n_videos: int, rows: list[dict], period: int, folder: Path,
    run: Any, n_frames: int,
) -> None:  # fmt: skip
    """Add the means over videos (``video/<metric>``) and the error curve's points to
    ``res``; write (and log) the curve."""
    prefixes = [*BASELINES.values(), *(p for p in THESIS.values() if f"video1/{p}iou" in res)]
    for name in [f"{p}{m}" for p in prefixes for m in METRICS] + ["lost"]:
        vals = [res[f"video{k}/{name}"] for k in range(1, n_videos + 1)]
        finite = [v for v in vals if not math.isnan(v)]
        if vals:
            res[f"video/{name}"] = float(np.mean(finite)) if finite else math.nan
    if n_videos:
        res.update(over_hold(res))
        if "video/thesis_iou" in res:
            res.update(over_hold(res, "thesis_"))
    if rows:
        title = f"{n_videos} video(s), {n_frames} frames, estimator every {period} frames"
        curve, curve_csv, curve_png = write_error_curve(rows, period, folder, title)
        res.update(at_frames(curve, {t: BASELINES[t] for t in ("swifttrack", "estimator")}))
        if run is not None:
            run.log_artifact(curve_csv, "propagation")
            run.log_artifact(curve_png, "propagation")


def _fallback_label(lost_threshold: float | None, fallback: str) -> str:
    return "none" if lost_threshold is None else f"{fallback}@{lost_threshold:g}"


def video_lost_detection(
    rows: list[dict], lost_threshold: float | None, n_videos: int
) -> dict[str, float]:
    """How well SwiftTrack knew it had lost the object, over the propagated frames of every
    video pooled: :func:`~swifttrack.metrics.lost_detection` of its ``p_lost`` against
    "less than :data:`~swifttrack.data.pairs.LOST_INSIDE` of the true box inside the
    frame's crop", at ``lost_threshold`` (0.5 where the tracker has none), as
    ``video/lost_*``; and ``video/fallback_share`` (% of propagated frames it fell back
    on) and ``video/fallback_calls`` (the estimator calls its fallback added per video,
    counted per followed object: one each with the default single followed object).
    {} without a network ``lost`` head."""
    own = [r for r in rows if r["tracker"] == "swifttrack" and r["source"] != "estimator"]
    scored = [r for r in own if math.isfinite(r["p_lost"]) and math.isfinite(r["inside"])]
    if not scored:
        return {}
    p = np.array([r["p_lost"] for r in scored])
    truth = np.array([r["inside"] for r in scored]) < LOST_INSIDE
    thr = 0.5 if lost_threshold is None else lost_threshold
    found = lost_detection(p, truth, thr)
    res = {f"video/{k}": v for k, v in found.items() if math.isfinite(v)}  # none: no lost frame
    res["video/fallback_share"] = 100.0 * float(np.mean([r["fell_back"] for r in own]))
    calls = sum(r["source"] == "fallback" for r in own)  # one row per followed object
    res["video/fallback_calls"] = calls / max(n_videos, 1)
    return res


def over_hold(res: dict[str, float], prefix: str = "") -> dict[str, float]:
    """SwiftTrack against holding the estimate, from the means over videos.

    Args:
        res: the metrics, with ``video/<prefix>{iou,add}`` and ``video/estimator_{iou,add}``.
        prefix: ``""`` (SwiftTrack as configured) or ``"thesis_"`` (the thesis's regime).

    Returns:
        ``video/<prefix>iou_over_hold``: ``video/<prefix>iou - video/estimator_iou``,
        percentage points (> 0: tracking beats holding); ``video/<prefix>add_over_hold``:
        ``video/<prefix>add / video/estimator_add``, a ratio (< 1: tracking beats holding;
        NaN where hold's ADD is 0 or either is missing).
    """
    iou = res.get(f"video/{prefix}iou", math.nan)
    add = res.get(f"video/{prefix}add", math.nan)
    hold_iou = res.get("video/estimator_iou", math.nan)
    hold_add = res.get("video/estimator_add", math.nan)
    ratio = add / hold_add if hold_add and not math.isnan(hold_add) else math.nan
    return {f"video/{prefix}iou_over_hold": iou - hold_iou, f"video/{prefix}add_over_hold": ratio}


def _video_errors(
    k: int, scene: BopScene, tracks: dict, models: dict, res: dict[str, float]
) -> list[dict]:
    """Per-frame error rows of every tracker of video ``k``; their means go into ``res``."""
    rows = []
    for name, prefix in {**BASELINES, **THESIS}.items():
        if name not in tracks:
            continue
        errs = track_errors(scene, tracks[name], models)
        rows.extend(errs)
        summ = summarize_errors(errs)
        for m in METRICS:
            res[f"video{k}/{prefix}{m}"] = summ[m]
        if name == "swifttrack":
            res[f"video{k}/lost"] = summ["lost"]
    return rows


def _write_video(
    folder: Path, k: int, rows: list[dict], track: Any, tiles: list[np.ndarray], run: Any
) -> None:
    """Video ``k``'s errors CSV and strip PNG (frames 0..7), logged to ``run`` if any."""
    csv_path = write_rows_csv(folder / f"video{k}_errors.csv", rows)
    labels = strip_labels(track, list(range(len(tiles))))
    strip_path = write_png(folder / f"video{k}_strip.png", strip_image(tiles, labels=labels))
    if run is not None:
        run.log_artifact(strip_path, "strips")
        run.log_artifact(csv_path, "propagation")


def _trackers(
    predict: Any, S: int, enlarge: float, how: dict, falls: dict, one_pass: Any = None
) -> list[Tracker]:  # fmt: skip
    """SwiftTrack (with its fallback), the estimator alone and the identity tracker, the
    first and the last under the same propagation strategy ``how``; with ``one_pass`` (the
    network's one-pass predict function), SwiftTrack in the thesis's regime as well."""
    trackers = [
        Tracker(predict, S, enlarge, name="swifttrack", **how, **falls),
        Tracker(None, S, enlarge, name="estimator"),
        Tracker(no_motion, S, enlarge, name="identity", **how),
    ]
    if one_pass is not None:
        trackers.append(Tracker(one_pass, S, enlarge, name="thesis", **THESIS_HOW))
    return trackers


def _predicts(
    cfg: Any, model: torch.nn.Module, root: Path, objects: Any, lost_detector: Any
) -> tuple[Any, Any]:  # fmt: skip
    """SwiftTrack's predict function (with the lost detector's output) and, with
    ``evaluation.thesis_regime``, the thesis regime's one-pass one (else None)."""
    raw = _video_predict(cfg, model, root, objects)
    thesis = cfg.evaluation.get("thesis_regime", False)
    one_pass = _one_pass_predict(cfg, model, root, objects, raw) if thesis else None
    return with_lost(raw, lost_detector), one_pass


def _one_pass_predict(cfg: Any, model: torch.nn.Module, root: Path, objects: Any, predict: Any):
    """The thesis regime's predict function: ``predict`` itself where the network runs one
    pass, else the same inference settings built with the mirror and the reversal off."""
    on = views(model)
    if not on:
        return predict
    for v in on:
        setattr(model, v, False)
    try:
        return _video_predict(cfg, model, root, objects)
    finally:
        for v in on:
            setattr(model, v, True)


def _one_video(
    k: int,
    scene: Any,
    models: dict,
    obj_ids: list[int],
    trackers: list[Tracker],
    timing: tuple[int, int | None],
    res: dict[str, float],
    where: tuple[Path, Any, str],
) -> tuple[list[dict], int]:
    """Track video ``k`` with the three trackers, add its metrics to ``res``, write its
    strip and error rows (``where``: folder, run, strategy label for the log).

    Returns:
        (its per-frame error rows, its number of frames).
    """
    period, max_frames = timing
    folder, run, strategy = where
    tiles: list[np.ndarray] = []
    on_frame = _strip_collector(tiles, scene, models, set(obj_ids))
    oracle = OracleEstimator(models, obj_ids=obj_ids)
    tracks = track_video(scene, oracle, trackers, period, max_frames, 0, on_frame)
    rows = _video_errors(k, scene, tracks, models, res)
    _write_video(folder, k, rows, tracks["swifttrack"], tiles, run)
    n = len(tracks["swifttrack"].frames)
    thesis = (
        f"; thesis's regime {res[f'video{k}/thesis_iou']:.2f}% {res[f'video{k}/thesis_add']:.2f} mm"
        if f"video{k}/thesis_iou" in res
        else ""
    )
    log.info(
        "video%d (scene %d, obj %s, %d frames, %s): IoU %.2f%% ADD %.2f mm (estimator "
        "only %.2f%% %.2f mm%s)",
        k, scene.scene_id, obj_ids, n, strategy, res[f"video{k}/iou"], res[f"video{k}/add"],
        res[f"video{k}/estimator_iou"], res[f"video{k}/estimator_add"], thesis,
    )  # fmt: skip
    return rows, n


def evaluate_videos(
    cfg: Any,
    model: torch.nn.Module,
    dataset_root: Path,
    run: Any,
    out_dir: Path,
    lost_detector: torch.nn.Module | None = None,
    open_split: Callable[[str], BopDataset] | None = None,
) -> dict[str, float]:
    """Run the video protocol after training and log it to MLflow.

    Config read: ``cfg.evaluation.period`` (estimator period, frames), ``videos`` (null =
    every test video, an int = the first n, or a list of scene ids), ``max_frames`` (null =
    whole videos), optional ``objects`` (null = the followed object of ``videos.json``, or a
    list of obj_ids to follow in every video); ``cfg.inference`` (the ``conf/inference``
    group; absent: eager) and the deprecated alias ``evaluation.inference_mode``;
    ``cfg.data.test_split``, ``cfg.data.enlarge``, ``cfg.input_size``;
    ``cfg.data.train_split`` for the calibration crops of ``w8a8`` and ``auto``; optional
    ``evaluation.tracker.propagation`` / ``anchor_every`` (default ``chained``; SwiftTrack
    and the identity tracker both run it), tagged on the run as ``propagation``.

    ``evaluation.thesis_regime`` adds SwiftTrack in the thesis's regime (chained, one pass,
    no fallback) on the same frames: ``[video<k>|video]/thesis_*``.
    Logs ``video<k>/{iou,add,adds,lost}``, ``video<k>/{estimator,identity}_{iou,add,adds}``,
    the means over videos ``video/...``, ``video/{iou,add}_over_hold`` (:func:`over_hold`),
    ``latency/batch1_*`` (if ``evaluation.latency``: the predict function timed first) and
    ``video/{,estimator_}{iou,add}_at_<k>`` (the curve's points); artifacts:
    ``strips/video<k>_strip.png`` (SwiftTrack, the first estimator frame and the next 7
    propagated), ``propagation/video<k>_errors.csv`` (per frame, all three trackers) and
    ``propagation/error_vs_frames.{csv,png}`` (errors against frames since the update).

    Args:
        cfg: the training config.
        model: the trained network (CPU).
        dataset_root: the dataset root.
        run: a :class:`swifttrack.training.mlflow_store.RunLogger` (or None: no logging).
        out_dir: the run's output folder (files go to ``out_dir/propagation``).
        lost_detector: the run's :class:`~swifttrack.models.lost.LostDetector` (None: no
            ``lost`` output, so no fallback and no ``video/lost_*`` detection metrics).
        open_split: ``open_split(split) -> BopDataset`` without model points (the training
            run's parsed-annotation cache); None: parsed from ``dataset_root``.

    Returns:
        the logged metrics.
    """
    from swifttrack.config import fallback_settings, propagation_label, propagation_settings

    ev = cfg.evaluation
    period = int(ev.period)
    propagation, anchor_every = propagation_settings(ev.get("tracker"), "evaluation.tracker")
    lost_threshold, fallback = fallback_settings(ev.get("tracker"), "evaluation.tracker")
    strategy = propagation_label(propagation, anchor_every)
    how = {"propagation": propagation, "anchor_every": anchor_every}
    falls = {"lost_threshold": lost_threshold, "fallback": fallback}
    max_frames = None if ev.get("max_frames") is None else int(ev.max_frames)
    objects = ev.get("objects")
    test_split = str(cfg.data.test_split)
    ds = (open_split(test_split) if open_split is not None
          else BopDataset.open(Path(dataset_root), test_split, load_points=False))  # fmt: skip
    scenes = _select_scenes(ds, ev.get("videos"))
    followed = followed_objects(Path(dataset_root), str(cfg.data.test_split), scenes)
    S, enlarge = int(cfg.input_size), float(cfg.data.enlarge)
    predict, one_pass = _predicts(cfg, model, Path(dataset_root), objects, lost_detector)
    res: dict[str, float] = _latency(cfg, predict, S)
    folder = Path(out_dir) / "propagation"
    all_rows: list[dict] = []
    n_frames = 0
    for k, scene in enumerate(scenes, start=1):
        obj_ids = [int(o) for o in objects] if objects is not None else [followed[scene.scene_id]]
        trackers = _trackers(predict, S, enlarge, how, falls, one_pass)
        rows, frames = _one_video(k, scene, ds.models, obj_ids, trackers, (period, max_frames),
                                  res, (folder, run, strategy))  # fmt: skip
        all_rows.extend(rows)
        n_frames += frames
    _pooled(res, len(scenes), all_rows, period, folder, run, n_frames)
    res.update(video_lost_detection(all_rows, lost_threshold, len(scenes)))
    if run is not None and res:
        run.set_tags({"propagation": strategy, "fallback": _fallback_label(*falls.values())})
        run.log_metrics(res)
    return res
