"""The hand-held camera motion of the synthetic data: its statistics land where its
parameters say, the plan-only statistics agree with the rendered dataset's, blur, presets."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from swifttrack.data.synthetic import (
    CROP_OUTCOMES,
    PRESETS,
    HandheldMotion,
    SyntheticConfig,
    config_hash,
    crop_stats,
    generate,
    plan_scene,
    split_sizes,
)
from swifttrack.data.synthetic._fit import (
    HELD_OUT_SEED,
    plan_boxes,
    simulated_crop_stats,
    stats_error,
)
from swifttrack.data.synthetic._motion import blur_kernel, handheld_camera
from swifttrack.data.ycbv import YCBV_CROP_STATS

CELLS = list(YCBV_CROP_STATS)


def test_the_smooth_presets_hash_is_unchanged_by_the_handheld_fields():
    """The smooth preset keeps its dataset (and caches): the handheld fields do not enter
    a smooth preset's hash, while they do enter a handheld one's. (Pinned at its rename
    from ``default`` to ``smooth``, which changed the name field and so the hash.)"""
    assert config_hash(SyntheticConfig.smooth()) == "dfa7e88d6e"
    hand = SyntheticConfig.handheld()
    faster = dataclasses.replace(hand, camera=HandheldMotion(speed_rad=0.02))
    assert len({config_hash(hand), config_hash(faster), config_hash(SyntheticConfig())}) == 3
    assert PRESETS["handheld"]().motion == "handheld"


def test_an_unknown_motion_fails_naming_the_field():
    with pytest.raises(ValueError, match="synthetic motion must be one of .*'jerky'"):
        SyntheticConfig(motion="jerky")


def test_a_camera_that_holds_still_keeps_every_object_in_its_crop():
    """p_still = 1, no tremor, no jerks: the camera never moves, every box is found."""
    still = HandheldMotion(p_still=1.0, shake_rad=0.0, jerk_rate=0.0, object_scale=0.0)
    stats = simulated_crop_stats(still, videos=2, frames=60)
    for k in CELLS:
        assert stats[k]["found"] == pytest.approx(100.0) and stats[k]["pairs"] > 0
    R, t = handheld_camera(np.random.default_rng(0), 50, still)
    np.testing.assert_allclose(R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(t, 0.0, atol=1e-12)


def test_faster_drifts_lose_more_objects_and_the_tail_grows_with_the_gap():
    calm = dict(jerk_rate=0.0, p_still=0.3, speed_sigma=1.5, sweep_rad=0.2, segment_frames=30)
    slow = simulated_crop_stats(HandheldMotion(speed_rad=0.002, **calm), videos=3, frames=200)
    fast = simulated_crop_stats(HandheldMotion(speed_rad=0.02, **calm), videos=3, frames=200)
    assert fast[(10, 10)]["missed"] > slow[(10, 10)]["missed"] + 2
    for s in (slow, fast):  # more is lost after 20 frames than after 10, and than after 1
        assert s[(20, 10)]["found"] <= s[(10, 10)]["found"] <= s[(1, 10)]["found"]
        assert s[(10, 50)]["missed"] <= s[(10, 30)]["missed"] <= s[(10, 10)]["missed"]
        assert all(sum(s[k][q] for q in CROP_OUTCOMES) == pytest.approx(100) for k in CELLS)


def test_the_fitted_defaults_are_far_nearer_the_thesis_than_smooth_motion_and_have_its_tail():
    """The defaults are the fit's result. Measured (not the issue's 3-point target): the
    largest cell error is 5.3 points on 48 held-out videos; here, on 6 held-out videos (9.5
    points, 1000-frame videos vary), the handheld motion's squared error to the 15 cells is
    under an eighth of smooth motion's, and it loses objects where smooth motion never does
    (20 frames at +10 %, 10 frames at +50 %)."""
    hand = simulated_crop_stats(HandheldMotion(), videos=6, frames=1000, seed=HELD_OUT_SEED)
    smooth = simulated_crop_stats(
        HandheldMotion(), videos=6, frames=1000, seed=HELD_OUT_SEED, base=SyntheticConfig.smooth()
    )
    assert stats_error(hand)[0] < stats_error(smooth)[0] / 8
    assert smooth[(10, 50)]["missed"] == 0.0 < hand[(10, 50)]["missed"]
    assert hand[(20, 10)]["missed"] > 10.0 > smooth[(20, 10)]["missed"]
    assert hand[(1, 10)]["found"] > 94.0  # the first fit's defaults: 88.5
    assert stats_error(hand)[1] < 12.0


def test_plan_only_statistics_agree_with_the_rendered_dataset(tmp_path: Path):
    """The fit scores plans without rendering; the rendered BOP files of the same plans give
    the same boxes (to the raster) and nearly the same tables."""
    cfg = SyntheticConfig.handheld(
        **split_sizes(train=(1, 2), val=(1, 2), test=(2, 120)),
        train_keyframes=(),
        val_keyframes=(),
        min_objects=3,
        max_objects=4,
        workers=1,
        camera=HandheldMotion(speed_rad=0.01),
    )
    root = generate(tmp_path / "hand", cfg, progress=False)
    from swifttrack.data.bop import BopDataset

    ds = BopDataset.open(root, "test", load_points=False)
    for scene in ds.scenes:
        boxes, _ = plan_boxes(plan_scene(cfg, "test", scene.scene_id), cfg.width, cfg.height)
        rendered = scene.bbox_obj.reshape(scene.num_frames, -1, 4)
        np.testing.assert_allclose(rendered, boxes.reshape(rendered.shape), atol=2.5)
    on_disk = crop_stats(root, "test", CELLS)
    planned = simulated_crop_stats(cfg.camera, videos=2, frames=120, seed=cfg.seed, base=cfg)
    for k in CELLS:
        for q in CROP_OUTCOMES:
            assert abs(on_disk[k][q] - planned[k][q]) <= 5.0, (k, q, on_disk[k], planned[k])


def test_jerks_make_the_tail_that_grows_with_the_gap_and_barely_shows_at_one_frame():
    """A jerk moves the view within two frames: few 1-frame pairs see it, ten times as many
    10-frame pairs do, so jerks raise the 10-frame misses far more than 1-frame partials."""
    calm = dict(p_still=1.0, shake_rad=0.0)
    none = simulated_crop_stats(HandheldMotion(jerk_rate=0.0, **calm), videos=3, frames=300)
    jerky = simulated_crop_stats(
        HandheldMotion(jerk_rate=0.01, jerk_rad=0.3, **calm), videos=3, frames=300
    )
    assert none[(10, 10)]["missed"] == 0.0 and none[(1, 10)]["partial"] == 0.0
    gain_10 = jerky[(10, 10)]["missed"] - none[(10, 10)]["missed"]
    gain_1 = jerky[(1, 10)]["partial"] + jerky[(1, 10)]["missed"]
    assert gain_10 > 3.0 * gain_1 > 0


def test_blur_kernel_is_a_normalised_line_along_the_motion():
    assert blur_kernel(np.array([0.5, 0.3])) is None
    k = blur_kernel(np.array([6.0, 0.0]))
    assert k.sum() == pytest.approx(1.0, abs=1e-6)
    rows = np.flatnonzero(k.sum(axis=1) > 1e-6)
    assert rows.tolist() == [k.shape[0] // 2]  # horizontal motion: one row
    assert np.count_nonzero(k.sum(axis=0) > 1e-6) >= 6
    diag = blur_kernel(np.array([4.0, 4.0]))
    np.testing.assert_allclose(diag, diag.T, atol=1e-6)  # along the diagonal
