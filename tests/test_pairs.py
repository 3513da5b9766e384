"""Instance identity: copies of one object are paired, tracked and scored as themselves
(training pairs, the oracle, a BOP CSV estimator, the video protocol).

The fixture writes a tiny BOP scene with the project's writer: three copies of one object
on distinct straight paths plus one single object, gt order shuffled in most images, so
each instance's physical copy is known by construction.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from swifttrack.data.bop import BopDataset, PlyMesh, SceneWriter, write_camera, write_models
from swifttrack.data.identity import followed_instances, match_translations
from swifttrack.data.pairs import build_pairs, instance_pairs
from swifttrack.data.ycbv import YCBV_K
from swifttrack.models import SwiftTrack
from swifttrack.tracking.errors import track_errors
from swifttrack.tracking.estimators import BopCsvEstimator, OracleEstimator
from swifttrack.tracking.io import PoseResult, write_bop_results
from swifttrack.tracking.tracker import Tracker, track_video
from swifttrack.tracking.video_evaluation import evaluate_videos

FRAMES = 8
COPIES = 3
REPEATED, SINGLE = 1, 2  # obj_ids
HALF = np.array([20.0, 30.0, 10.0])  # mm, half sizes of both models' boxes
# Copy c at frame f: START[c] + f * STEP[c] (mm); copy 0 heads for copy 1's start.
START = np.array([[-150.0, 0.0, 800.0], [0.0, 0.0, 800.0], [150.0, 0.0, 800.0]])
STEP = np.array([[15.0, 0.0, 0.0], [0.0, 12.0, 0.0], [0.0, -8.0, 10.0]])
SINGLE_T = np.array([0.0, -150.0, 900.0])


def _box_xywh(t: np.ndarray) -> np.ndarray:
    """bbox_obj of an unrotated model box at ``t`` (mm), px."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * HALF
    uvw = (corners + t) @ YCBV_K.T
    uv = uvw[:, :2] / uvw[:, 2:]
    lo, hi = uv.min(0), uv.max(0)
    return np.concatenate([lo, hi - lo]).round()


def _copy_t(c: int, f: int) -> np.ndarray:
    return START[c] + f * STEP[c]


@pytest.fixture(scope="module")
def repeated(tmp_path_factory: pytest.TempPathFactory) -> tuple[BopDataset, dict]:
    """The dataset and ``{(im_id, gt index): copy}`` (copy 3 is the single object)."""
    root = tmp_path_factory.mktemp("repeated")
    cube = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * HALF
    info = {
        "diameter": float(2 * np.linalg.norm(HALF)),
        **{f"min_{a}": -float(h) for a, h in zip("xyz", HALF, strict=True)},
        **{f"size_{a}": 2 * float(h) for a, h in zip("xyz", HALF, strict=True)},
    }
    mesh = PlyMesh(cube.astype(np.float32), np.array([[0, 1, 2], [1, 3, 2]]))
    write_models(root, {REPEATED: info, SINGLE: info}, {REPEATED: mesh, SINGLE: mesh})
    write_camera(root, YCBV_K, 640, 480)
    writer = SceneWriter(root / "test" / "000001", image_ext=".png")
    rng = np.random.default_rng(0)
    label: dict[tuple[int, int], int] = {}
    for f in range(FRAMES):
        copies = list(range(COPIES + 1))
        order = copies if f in (0, 3) else list(rng.permutation(copies))  # shuffled gt order
        t = np.stack([_copy_t(c, f) if c < COPIES else SINGLE_T for c in order])
        boxes = np.stack([_box_xywh(v) for v in t])
        writer.add_frame(
            im_id=f,
            rgb=np.full((480, 640, 3), 90, np.uint8),
            K=YCBV_K,
            obj_ids=np.array([REPEATED if c < COPIES else SINGLE for c in order]),
            R_m2c=np.repeat(np.eye(3)[None], len(order), axis=0),
            t_m2c=t,
            bbox_obj=boxes,
            bbox_visib=boxes,
            px_count_all=np.full(len(order), 1000),
            px_count_visib=np.full(len(order), 900),
        )
        label.update({(f, j): int(c) for j, c in enumerate(order)})
    writer.close()
    return BopDataset.open(root, "test"), label


def _copies(scene, label: dict, inst: np.ndarray) -> np.ndarray:
    """The physical copy of each instance index."""
    return np.array([label[(int(scene.im_ids[scene.inst_im[n]]), int(scene.inst_gt[n]))]
                     for n in inst])  # fmt: skip


@pytest.mark.parametrize("gap", [1, 2, 5])
def test_instance_pairs_pair_each_copy_with_itself(repeated, gap):
    ds, label = repeated
    scene = ds.scenes[0]
    a, b = instance_pairs(scene, gap, ds.models)
    np.testing.assert_array_equal(_copies(scene, label, a), _copies(scene, label, b))
    assert len(a) == (COPIES + 1) * (FRAMES - gap)
    # Every instance from frame `gap` on is a target exactly once.
    assert sorted(b.tolist()) == np.flatnonzero(scene.inst_im >= gap).tolist()
    np.testing.assert_array_equal(scene.inst_im[b] - scene.inst_im[a], gap)


def test_build_pairs_keys_name_the_instances_and_the_manifest_reselects_them(repeated, tmp_path):
    ds, label = repeated
    manifest = tmp_path / "m.json"
    pairs = build_pairs(ds, 1, max_pairs_per_scene=10, manifest=manifest)
    assert len(pairs) == 10 and len(set(pairs.keys)) == 10
    again = build_pairs(ds, 1, manifest=manifest)
    assert again.keys == pairs.keys
    np.testing.assert_array_equal(again.t_cur, pairs.t_cur)
    all_pairs = build_pairs(ds, 1)
    assert len(all_pairs) == (COPIES + 1) * (FRAMES - 1)
    for _, im_prev, im_cur, _, gt_prev, gt_cur in all_pairs.keys:
        assert label[(im_prev, gt_prev)] == label[(im_cur, gt_cur)]
    # A manifest of the old 4-tuple keys cannot say which copy: refused by name.
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"gap": 1, "pairs": [[1, 0, 1, 1]]}))
    with pytest.raises(ValueError, match=r"old\.json: field 'pairs' expected 6-tuples"):
        build_pairs(ds, 1, manifest=old)


def test_match_translations_trusts_gt_order_only_where_it_is_optimal():
    t = np.array([[0.0, 0, 800], [100.0, 0, 800], [200.0, 0, 800]])
    moved = t + [5.0, 0, 0]
    i, j = match_translations(t, moved[[2, 0, 1]], gate_mm=50.0)  # shuffled at t
    np.testing.assert_array_equal(j, [1, 2, 0])
    # Gt order that the geometry contradicts is not trusted ...
    i, j = match_translations(t[:2], t[[1, 0]] + [2.0, 0, 0], gate_mm=500.0)
    np.testing.assert_array_equal(j, [1, 0])
    # ... gt order breaks a tie (two copies at equal cost).
    same = np.array([[50.0, 0, 800], [50.0, 0, 800]])
    np.testing.assert_array_equal(match_translations(t[:2], same, 500.0)[1], [0, 1])
    # A copy that left and another that entered far away are not paired.
    i, j = match_translations(t, np.array([t[0] + 3, t[1] + 3, [900.0, 0, 800]]), 50.0)
    np.testing.assert_array_equal(i, [0, 1])
    np.testing.assert_array_equal(j, [0, 1])
    # Fewer copies at t: the nearest ones are paired.
    i, j = match_translations(t, t[[2]] + 1, 50.0)
    np.testing.assert_array_equal(i, [2])


def test_the_oracle_and_the_scored_ground_truth_follow_one_copy(repeated):
    ds, label = repeated
    scene = ds.scenes[0]
    followed = followed_instances(scene, ds.models)[REPEATED]
    assert (_copies(scene, label, followed) == 0).all()  # copy 0 is first in frame 0
    oracle = OracleEstimator(ds.models)
    for f in range(FRAMES):
        e = oracle.estimate(scene, f)
        assert sorted(e.obj_id.tolist()) == [REPEATED, SINGLE]
        np.testing.assert_allclose(e.t_m2c[e.obj_id == REPEATED][0], _copy_t(0, f), atol=1e-6)
    # The estimator-only tracker holds copy 0's pose; it is scored against copy 0.
    period = 4
    track = track_video(scene, oracle, [Tracker(None, 64, name="held")], period)["held"]
    errs = [r for r in track_errors(scene, track, ds.models) if r["obj_id"] == REPEATED]
    assert len(errs) == FRAMES
    for r in errs:
        held = _copy_t(0, r["frame"] - r["frame"] % period)
        expected = np.linalg.norm(_copy_t(0, r["frame"]) - held)  # identity rotations
        assert r["add"] == pytest.approx(expected, abs=1e-4)


def test_bop_csv_gives_the_row_nearest_to_the_tracked_copy(repeated, tmp_path: Path):
    ds, _ = repeated
    scene = ds.scenes[0]
    # Every frame lists all three copies; copy 2 scores best on frame 0, copy 0 on the rest.
    rows = [
        PoseResult(1, f, REPEATED, 0.9 if c == (2 if f == 0 else 0) else 0.5, np.eye(3),
                   _copy_t(c, f), 0.01)
        for f in range(FRAMES) for c in range(COPIES)
    ]  # fmt: skip
    path = write_bop_results(tmp_path / "copies.csv", rows)
    est = BopCsvEstimator(path, scene, ds.models)
    np.testing.assert_allclose(est.estimate(scene, 3).t_m2c[0], _copy_t(0, 3), atol=1e-5)
    track = track_video(scene, est, [Tracker(None, 64, name="held")], period=2)["held"]
    for f, s in zip(track.frames, track.states, strict=True):
        np.testing.assert_allclose(s.t_m2c[0].numpy(), _copy_t(2, f - f % 2), atol=1e-5)


def test_the_video_protocol_follows_and_scores_one_copy(repeated, tmp_path: Path):
    ds, _ = repeated
    period = 4
    cfg = OmegaConf.create(
        {
            "evaluation": {"period": period, "videos": None, "max_frames": None},
            "data": {"test_split": "test", "enlarge": 0.5},
            "input_size": 64,
        }
    )
    torch.manual_seed(0)
    model = SwiftTrack("flownets", 64, width=0.125, fc_dim=64).eval()
    res = evaluate_videos(cfg, model, ds.root, None, tmp_path)
    # The followed object is the repeated one (most instances); held between updates,
    # copy 0's pose is scored against copy 0 (identity rotations: ADD = the shift).
    shift = [np.linalg.norm(_copy_t(0, f) - _copy_t(0, f - f % period)) for f in range(FRAMES)]
    assert res["video1/estimator_add"] == pytest.approx(np.mean(shift), abs=1e-4)


def test_matches_beyond_the_gate_are_dropped_and_counted(repeated, monkeypatch, caplog):
    ds, label = repeated
    scene = ds.scenes[0]
    # A gate of 0.1 diameter (7.5 mm) per image id: the copies move 12-16 mm per image,
    # the single object stands still.
    monkeypatch.setattr("swifttrack.data.identity.GATE_DIAMETERS_PER_GAP", 0.1)
    with caplog.at_level("DEBUG", logger="swifttrack.data.identity"):
        a, b = instance_pairs(scene, 1, ds.models)
    assert (_copies(scene, label, a) == COPIES).all() and len(a) == FRAMES - 1
    assert f"{COPIES * (FRAMES - 1)} instances whose object is at t found no match" in caplog.text


def test_clean_fraction_keeps_some_estimates_exact_and_jitters_the_rest_as_before():
    """augmentation.clean: about that fraction of pairs keep the exact t-k estimate; the
    others get the very jitter a run without it draws (the clean draw comes last)."""
    from types import SimpleNamespace

    from swifttrack.data.pairs._sampler import JitterConfig, jitter_estimate

    B = 2000
    pairs = SimpleNamespace(
        R_prev=np.repeat(np.eye(3)[None], B, 0),
        t_prev=np.tile([10.0, -20.0, 900.0], (B, 1)),
        box_prev=np.tile([320.0, 240.0, 100.0, 80.0], (B, 1)),
        K=np.repeat(np.array([[[1066.8, 0, 313.0], [0, 1067.5, 241.3], [0, 0, 1]]]), B, 0),
    )
    index = np.arange(B)
    base = dict(a_m=0.003, b_deg=2.0, c_px=5.0, extra_m=0.001)
    plain = jitter_estimate(pairs, index, JitterConfig(**base), torch.Generator().manual_seed(3))
    mixed = jitter_estimate(
        pairs, index, JitterConfig(**base, clean=0.25), torch.Generator().manual_seed(3)
    )
    exact = (mixed["t_prev"] == torch.from_numpy(pairs.t_prev)).all(1)
    assert abs(float(exact.double().mean()) - 0.25) < 0.04
    assert torch.equal(mixed["box_prev"][exact], torch.from_numpy(pairs.box_prev[index])[exact])
    assert torch.equal(mixed["R_prev"][exact], torch.from_numpy(pairs.R_prev)[exact])
    for k in ("R_prev", "t_prev", "box_prev"):
        assert torch.equal(mixed[k][~exact], plain[k][~exact])
    with pytest.raises(ValueError, match="augmentation.clean"):
        JitterConfig(clean=1.0)
