"""Fit the hand-held camera motion to YCB-Video's crop statistics (thesis Tables 4.1, 4.2).

Tables 4.1 / 4.2 need only each object's box at every frame, and a box is the projection
of the model's vertices, so a candidate motion is scored from scene plans alone (no
rendering): :func:`simulated_crop_stats` plans long test-like videos, projects each
object's vertices (``bbox_obj``; an object counts while its box overlaps the image, the
renderer's "at least partly visible" without occlusion) and tabulates the 15 cells.
:func:`fit` searches :class:`~swifttrack.data.synthetic._motion.HandheldMotion` with an
Optuna study (stored, so ``optuna-dashboard`` shows it) for the least squared error to
:data:`~swifttrack.data.ycbv.YCBV_CROP_STATS`; the defaults of ``HandheldMotion`` are
its result. Command line::

    python -m swifttrack.data.synthetic.fit_motion [--trials 120] [--videos 16]
        [--frames 1000] [--storage sqlite:///outputs/optuna.db]
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence

import numpy as np

from swifttrack.data.synthetic._assets import build_asset
from swifttrack.data.synthetic._config import SyntheticConfig, split_sizes
from swifttrack.data.synthetic._motion import HandheldMotion
from swifttrack.data.synthetic._plan import ScenePlan, plan_scene
from swifttrack.data.synthetic._stats import CROP_OUTCOMES, outcome_table
from swifttrack.data.ycbv import YCBV_CROP_STATS

log = logging.getLogger(__name__)

#: The parameters the fit searches, with their ranges (log scale where the flag is set).
SEARCH: dict[str, tuple[float, float, bool]] = {
    "segment_frames": (8.0, 80.0, True),
    "p_still": (0.1, 0.8, False),
    "sweep_rad": (0.05, 0.5, True),
    "speed_rad": (0.001, 0.03, True),
    "speed_sigma": (0.2, 1.5, False),
    "depth_mm": (10.0, 300.0, True),
    "shake_rad": (0.0002, 0.004, True),
    "shake_rho": (0.0, 0.95, False),
    "ease": (0.0, 0.9, False),
    "jerk_rate": (0.0005, 0.03, True),
    "jerk_rad": (0.03, 0.5, True),
    "jerk_sigma": (0.05, 1.2, False),
}


#: The target: every cell within this many points of the thesis's (issue 26).
TOLERANCE_PTS = 3.0
#: The objective is the squared error plus this weight x the squared excess of the worst
#: cell over :data:`TOLERANCE_PTS`: the sum alone trades the small "missed" cells away.
WORST_WEIGHT = 10.0
#: YCB-Video's objects stay in view: a motion whose objects are out of the image more than
#: this share of the time pays for it (without it the fit sends the camera away to make
#: "missed" pairs).
MIN_SEEN = 0.85
#: The simulated videos' seeds: the fit's own, and the ones it never sees, on which
#: ``--show`` and the fit's result are reported (1000-frame videos vary a lot: a motion
#: tuned to 12 videos can be 4 points worse on 24 others).
FIT_SEED, HELD_OUT_SEED = 1000, 5000


def plan_boxes(plan: ScenePlan, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Every object's ``bbox_obj`` at every frame of a plan, from its model's vertices.

    Returns:
        ``(boxes, seen)``: (F, N, 4) xywh px and (F, N) bool, the box overlaps the image
        with the object in front of the camera.
    """
    F, N = plan.R_m2c.shape[:2]
    boxes = np.zeros((F, N, 4))
    seen = np.zeros((F, N), bool)
    for n, oid in enumerate(plan.obj_ids):
        a = build_asset(int(oid))
        V = a.vertices_mm[np.unique(np.concatenate(a.face_poly))]  # (M, 3) the silhouette's
        p = np.einsum("fij,mj->fmi", plan.R_m2c[:, n], V) + plan.t_m2c[:, n, None]
        front = p[..., 2].min(axis=1) > 1.0
        uv = (p @ plan.K.T)[..., :2] / np.maximum(p[..., 2:3], 1.0)
        lo, hi = uv.min(axis=1), uv.max(axis=1)
        boxes[:, n] = np.concatenate([lo, hi - lo], axis=1)
        seen[:, n] = (
            front & (hi[:, 0] > 0) & (lo[:, 0] < width) & (hi[:, 1] > 0) & (lo[:, 1] < height)
        )
    return boxes, seen


def simulated_crop_stats(
    motion: HandheldMotion,
    videos: int = 16,
    frames: int = 1000,
    seed: int = FIT_SEED,
    cells: Sequence[tuple[int, int]] = tuple(YCBV_CROP_STATS),
    base: SyntheticConfig | None = None,
    info: dict | None = None,
) -> dict[tuple[int, int], dict[str, float]]:
    """Tables 4.1 / 4.2 of ``videos`` planned test-like videos of ``frames`` frames moved by
    ``motion`` (seeds apart from the dataset's own, ``seed``; ``base``: the preset, default
    ``handheld``, whose ``motion`` says whether ``motion`` is used); ``info`` (when given)
    receives ``seen_fraction``, the share of object-frames whose box overlaps the image."""
    cfg = dataclasses.replace(
        base or SyntheticConfig.handheld(),
        camera=motion,
        seed=seed,
        **split_sizes(train=(1, 2), val=(1, 2), test=(videos, frames)),
    )
    gaps = sorted({g for g, _ in cells})
    pairs: dict[int, tuple[list, list]] = {g: ([], []) for g in gaps}
    seen_n = total = 0
    for sid in range(1, videos + 1):
        boxes, seen = plan_boxes(plan_scene(cfg, "test", sid), cfg.width, cfg.height)
        seen_n, total = seen_n + int(seen.sum()), total + seen.size
        for g in gaps:
            both = seen[:-g] & seen[g:]
            pairs[g][0].append(boxes[:-g][both])
            pairs[g][1].append(boxes[g:][both])
    if info is not None:
        info["seen_fraction"] = seen_n / max(1, total)
    return outcome_table(
        {g: (np.concatenate(a), np.concatenate(b)) for g, (a, b) in pairs.items()}, cells
    )


def stats_error(stats: dict) -> tuple[float, float]:
    """(sum of squared errors, largest absolute error), percentage points, of ``stats``
    against the thesis's 15 cells."""
    err = [stats[k][q] - YCBV_CROP_STATS[k][q] for k in YCBV_CROP_STATS for q in CROP_OUTCOMES]
    return float(np.sum(np.square(err))), float(np.max(np.abs(err)))


def fit(
    trials: int = 120,
    videos: int = 16,
    frames: int = 1000,
    storage: str | None = None,
    study_name: str = "handheld_motion_fit",
    seed: int = 0,
) -> tuple[HandheldMotion, dict]:
    """Search :data:`SEARCH` for the motion whose simulated Tables 4.1 / 4.2 are nearest the
    thesis's (TPE, ``trials`` trials, resumed when the stored study exists).

    Returns:
        ``(the best motion, its stats on as many videos the fit did not see)``
        (:data:`HELD_OUT_SEED`).
    """
    import optuna

    def objective(trial: optuna.Trial) -> float:
        values = {
            k: trial.suggest_float(k, lo, hi, log=log_scale)
            for k, (lo, hi, log_scale) in SEARCH.items()
        }
        info: dict = {}
        stats = simulated_crop_stats(HandheldMotion(**values), videos, frames, info=info)
        sse, worst = stats_error(stats)
        trial.set_user_attr("max_abs_error_pts", worst)
        trial.set_user_attr("sum_sq_error_pts", sse)
        trial.set_user_attr("seen_fraction", info["seen_fraction"])
        away = max(0.0, MIN_SEEN - info["seen_fraction"]) * 100  # points of object-frames
        return sse + WORST_WEIGHT * (max(0.0, worst - TOLERANCE_PTS) ** 2 + away**2)

    study = optuna.create_study(
        study_name=study_name,
        storage=storage,
        load_if_exists=True,
        sampler=optuna.samplers.TPESampler(seed=seed, multivariate=True),
    )
    if not study.trials:  # start from today's defaults
        study.enqueue_trial({k: getattr(HandheldMotion(), k) for k in SEARCH})
    study.optimize(objective, n_trials=trials, show_progress_bar=True)
    best = HandheldMotion(**study.best_params)
    return best, simulated_crop_stats(best, videos, frames, seed=HELD_OUT_SEED)


def format_stats(stats: dict) -> str:
    """The 15 cells beside the thesis's, one line per cell."""
    lines = ["gap, enlarge   found / partial / missed (thesis)"]
    for k, ref in YCBV_CROP_STATS.items():
        got = " / ".join(f"{stats[k][q]:5.1f}" for q in CROP_OUTCOMES)
        want = " / ".join(f"{ref[q]:5.1f}" for q in CROP_OUTCOMES)
        lines.append(f"{k[0]:3d}, +{k[1]:2d} %     {got}   ({want})  {stats[k]['pairs']} pairs")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m swifttrack.data.synthetic.fit_motion``: fit, print the best parameters
    (the values to give :class:`HandheldMotion`) and their Tables 4.1 / 4.2."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m swifttrack.data.synthetic.fit_motion")
    ap.add_argument("--trials", type=int, default=120)
    ap.add_argument("--videos", type=int, default=16, help="simulated videos per trial")
    ap.add_argument("--frames", type=int, default=1000, help="frames per simulated video")
    ap.add_argument("--storage", default=None, help="Optuna storage URL (default: in memory)")
    ap.add_argument("--seed", type=int, default=0, help="the sampler's seed")
    ap.add_argument("--study", default="handheld_motion_fit", help="study name")
    ap.add_argument(
        "--show",
        action="store_true",
        help="only print the current defaults' stats on videos the fit did not see",
    )
    args = ap.parse_args(argv)
    for name in ("trials", "videos", "frames"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.show:
        motion, stats = (
            HandheldMotion(),
            simulated_crop_stats(HandheldMotion(), args.videos, args.frames, seed=HELD_OUT_SEED),
        )
    else:
        motion, stats = fit(
            args.trials, args.videos, args.frames, args.storage, args.study, args.seed
        )
    sse, worst = stats_error(stats)
    print(format_stats(stats))
    print(
        f"{args.videos} videos the fit did not see (seed {HELD_OUT_SEED}): "
        f"squared error {sse:.1f}, largest cell error {worst:.2f} points"
    )
    print("HandheldMotion(" + ", ".join(
        f"{k}={getattr(motion, k):.4g}" for k in SEARCH) + ")")  # fmt: skip
    return 0
