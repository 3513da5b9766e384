"""The lost-object detector and the tracker's fallback (issue 26, part 2): its label, its
metric, its training set and training, and the fallback engaging on a pair whose object is
outside the crop."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from swifttrack import geometry as G
from swifttrack.data.bop import BopDataset
from swifttrack.data.pairs import LOST_INSIDE
from swifttrack.metrics import lost_detection
from swifttrack.tracking import OracleEstimator, Tracker, no_motion, track_errors, track_video
from swifttrack.tracking.video_evaluation import video_lost_detection

S = 64


def test_inside_fraction_is_the_share_of_the_box_in_the_window():
    window = torch.tensor([[100.0, 100.0, 60.0, 60.0]] * 3, dtype=torch.float64)
    boxes = torch.tensor(
        [[100.0, 100.0, 20.0, 20.0], [130.0, 100.0, 20.0, 20.0], [300.0, 100.0, 20.0, 20.0]],
        dtype=torch.float64,
    )  # inside; centred on the window's right edge; far away
    assert G.inside_fraction(boxes, window).tolist() == pytest.approx([1.0, 0.5, 0.0])
    assert LOST_INSIDE == 0.5


def test_lost_detection_precision_recall_and_average_precision():
    p = np.array([0.9, 0.8, 0.3, 0.1])
    y = np.array([True, False, True, False])
    res = lost_detection(p, y, 0.5)
    assert res["lost_precision"] == pytest.approx(0.5) and res["lost_recall"] == pytest.approx(0.5)
    # Ranked: hit (P 1, R .5), miss, hit (P 2/3, R 1), miss.
    assert res["lost_ap"] == pytest.approx(0.5 * 1.0 + 0.5 * 2 / 3)
    assert res["lost_recall_at_p80"] == pytest.approx(0.5)
    assert res["lost_positives"] == 2 and res["lost_share"] == pytest.approx(50.0)
    none = lost_detection(p, np.zeros(4, bool), 0.5)
    assert math.isnan(none["lost_recall"]) and math.isnan(none["lost_ap"])
    with pytest.raises(ValueError, match="differ in length"):
        lost_detection(p, y[:3], 0.5)


def test_with_lost_adds_the_detectors_mirror_averaged_logit():
    from swifttrack.models import LostDetector, with_lost

    torch.manual_seed(0)
    det = LostDetector(S)
    x = torch.rand(3, 6, S, S)
    out = with_lost(no_motion, det)(x)
    want = 0.5 * (det(x) + det(x.flip(-1)))
    torch.testing.assert_close(out["lost"], want)
    assert out["lost"].shape == (3, 1) and torch.equal(out["centre"], no_motion(x)["centre"])
    assert with_lost(no_motion, None) is no_motion
    with pytest.raises(ValueError, match="divisible by 16"):
        LostDetector(60)


class _OffsetOracle(OracleEstimator):
    """The oracle, but its box two box widths beside the object, towards the image's
    centre: the tracker's crop (the box enlarged by half) then holds none of the object."""

    def estimate(self, scene, frame, prior=None):
        est = super().estimate(scene, frame, prior)
        est.box_xywh = est.box_xywh.copy()
        right = est.box_xywh[:, 0] + 0.5 * est.box_xywh[:, 2] < 0.5 * scene.width
        est.box_xywh[:, 0] += np.where(right, 2.0, -2.0) * est.box_xywh[:, 2]
        return est


def _unsure(x: torch.Tensor) -> dict[str, torch.Tensor]:
    """A 'network' that moves every box right and says it has lost every object."""
    out = no_motion(x)
    out["centre"][:, 0] = 0.2
    out["lost"] = torch.full_like(out["lost"], 5.0)
    return out


@pytest.fixture(scope="module")
def test_split(tiny_dataset) -> BopDataset:
    return BopDataset.open(tiny_dataset, "test")


@pytest.mark.parametrize("fallback", ["hold", "estimator"])
def test_the_fallback_engages_on_a_pair_whose_object_is_outside_the_crop(test_split, fallback):
    scene = test_split.scenes[0]
    est = _OffsetOracle(test_split.models, obj_ids=[9])
    trackers = [
        Tracker(_unsure, S, name="swifttrack", propagation="anchored", lost_threshold=0.5,
                fallback=fallback),
        Tracker(_unsure, S, name="blind", propagation="anchored"),
    ]  # fmt: skip
    tracks = track_video(scene, est, trackers, period=10, max_frames=5)
    rows = track_errors(scene, tracks["swifttrack"], test_split.models)
    prop = [r for r in rows if r["source"] != "estimator"]
    assert len(prop) == 4
    assert all(r["inside"] == 0.0 and r["p_lost"] > 0.99 and r["fell_back"] for r in prop)
    start = tracks["swifttrack"].states[0]
    blind = tracks["blind"].states
    assert not blind[1].fell_back.any()  # without a threshold the motion is applied
    assert not torch.equal(blind[1].box_cxcywh, start.box_cxcywh)
    states = tracks["swifttrack"].states
    if fallback == "hold":
        assert tracks["swifttrack"].sources[1:] == ["tracker"] * 4
        for s in states[1:]:  # the estimate is held, not moved, and not given up on
            torch.testing.assert_close(s.box_cxcywh, start.box_cxcywh, atol=0, rtol=0)
            assert not s.lost.any()
    else:  # every propagated frame asks the estimator again
        assert tracks["swifttrack"].sources[1:] == ["fallback"] * 4
        for f, s in enumerate(states[1:], start=1):
            want = est.estimate(scene, f)
            np.testing.assert_allclose(s.t_m2c.numpy(), want.t_m2c)
    res = video_lost_detection(rows, 0.5, 1)
    assert res["video/lost_recall"] == 1.0 and res["video/lost_precision"] == 1.0
    assert res["video/fallback_share"] == 100.0
    assert res["video/fallback_calls"] == (4 if fallback == "estimator" else 0)


def test_the_identity_tracker_never_falls_back(test_split):
    scene = test_split.scenes[0]
    est = _OffsetOracle(test_split.models, obj_ids=[9])
    tr = Tracker(no_motion, S, propagation="anchored", lost_threshold=0.01, fallback="estimator")
    track = track_video(scene, est, [tr], period=10, max_frames=4)["swifttrack"]
    assert track.sources == ["estimator", "tracker", "tracker", "tracker"]
    assert not any(s.fell_back.any() for s in track.states)


def test_fallback_settings_fail_naming_the_key():
    from swifttrack.config import fallback_settings

    assert fallback_settings(None, "tracker") == (None, "hold")
    assert fallback_settings({"lost_threshold": 0.7, "fallback": "estimator"}, "t") == (
        0.7,
        "estimator",
    )
    with pytest.raises(ValueError, match="'evaluation.tracker.lost_threshold' must be a prob"):
        fallback_settings({"lost_threshold": 1.5}, "evaluation.tracker")
    with pytest.raises(ValueError, match="'tracker.fallback' must be one of"):
        fallback_settings({"lost_threshold": 0.5, "fallback": "wider"}, "tracker")
    with pytest.raises(ValueError, match="fallback must be one of"):
        Tracker(no_motion, S, fallback="wider")


def test_displaced_pairs_move_the_reference_box_off_the_object(tiny_dataset):
    from swifttrack.data.pairs import build_pairs
    from swifttrack.training.lost import DISPLACEMENT, displaced_pairs, lost_set

    pairs = build_pairs(BopDataset.open(tiny_dataset, "train"), 3)
    moved = displaced_pairs(pairs, 50, seed=0)
    assert len(moved) == 50
    # Each moved box keeps its size; its centre moved by DISPLACEMENT x its larger side.
    src = {k: i for i, k in enumerate(pairs.keys)}
    orig = pairs.box_prev[[src[k] for k in moved.keys]]
    np.testing.assert_array_equal(moved.box_prev[:, 2:], orig[:, 2:])
    r = np.linalg.norm(moved.box_prev[:, :2] - orig[:, :2], axis=1) / orig[:, 2:].max(axis=1)
    assert (r >= DISPLACEMENT[0] - 1e-9).all() and (r <= DISPLACEMENT[1] + 1e-9).all()
    np.testing.assert_array_equal(moved.t_prev, pairs.t_prev[[src[k] for k in moved.keys]])
    natural, displaced = lost_set(pairs, 11, seed=0)
    assert (len(natural), len(displaced)) == (5, 6)


def test_the_detector_learns_the_lost_set(tiny_dataset):
    from swifttrack.data.pairs import ContextCache, PairSampler, PairSet, build_pairs
    from swifttrack.training.lost import lost_set, train_lost_detector

    ds = BopDataset.open(tiny_dataset, "train")
    halves = lost_set(build_pairs(ds, 3), 128, seed=0)
    caches = ContextCache.build_many(
        ds, list(halves), context_scale=1.9, resolution=81, paths=[None, None], progress=False
    )
    sampler = PairSampler(PairSet.concat(list(halves)), ContextCache.concat(caches), S)
    det, res = train_lost_detector(sampler, S, steps=150, batch_size=64)
    assert res["lost/train_pairs"] == 128
    assert 30 < res["lost/train_positives"] < 70  # the displaced half is mostly lost
    b = sampler.batch(np.arange(128))
    with torch.no_grad():
        p = torch.sigmoid(det(b["image"]))[:, 0].numpy()
    found = lost_detection(p, b["inside"].numpy() < LOST_INSIDE, 0.5)
    assert found["lost_ap"] > found["lost_share"] / 100 + 0.2  # well above chance
