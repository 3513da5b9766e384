"""The lost-object head and the tracker's fallback (issue 26, part 2): its label, its
metric, a probe that leaves the trunk's training alone, and the fallback engaging on a
pair whose object is outside the crop."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from swifttrack import geometry as G
from swifttrack.data.bop import BopDataset
from swifttrack.data.pairs import LOST_INSIDE
from swifttrack.metrics import lost_detection
from swifttrack.models import SwiftTrack
from swifttrack.models.swifttrack import LOST_PRIOR_LOGIT
from swifttrack.tracking import OracleEstimator, Tracker, no_motion, track_errors, track_video
from swifttrack.tracking.propagation import video_lost_detection
from swifttrack.training.module import lost_loss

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


def test_the_lost_head_its_label_and_old_checkpoints():
    torch.manual_seed(0)
    net = SwiftTrack("flownets", S, width=0.125, fc_dim=64)
    out = net(torch.rand(4, 6, S, S))
    assert out["lost"].shape == (4, 1)
    # Untrained: sure the object is still there (the training set's prior).
    assert torch.sigmoid(out["lost"]).max() < 0.05
    batch = {"inside": torch.tensor([1.0, 0.9, 0.2, 0.0])}
    loss = lost_loss(out, batch)
    # The label: less than LOST_INSIDE of the box inside the crop.
    want = torch.nn.functional.binary_cross_entropy_with_logits(
        out["lost"][:, 0].detach(), torch.tensor([0.0, 0.0, 1.0, 1.0])
    )
    assert float(loss.detach()) == pytest.approx(float(want))
    assert lost_loss({"centre": out["centre"]}, batch) is None
    # A checkpoint written before the head existed loads with the initial head.
    old = {k: v for k, v in net.state_dict().items() if not k.startswith("heads.lost")}
    fresh = SwiftTrack("flownets", S, width=0.125, fc_dim=64)
    fresh.load_state_dict(old)
    assert float(fresh.heads["lost"].bias.detach()) == pytest.approx(LOST_PRIOR_LOGIT)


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


def _pair_batch(tiny_dataset, n: int = 8) -> dict:
    from swifttrack.data.pairs import ContextCache, PairSampler, build_pairs

    ds = BopDataset.open(tiny_dataset, "train")
    pairs = build_pairs(ds, 3)
    cache = ContextCache.build(ds, pairs, context_scale=1.9, resolution=81, progress=False)
    return PairSampler(pairs, cache, S).batch(np.arange(n))


@pytest.mark.parametrize("lost_weight", [0.0, 0.1])
def test_the_lost_head_learns_alone_or_shapes_the_trunk_as_lost_weight_says(
    tiny_dataset, lost_weight
):
    from swifttrack.losses import create_balancer, create_loss
    from swifttrack.training.module import SwiftTrackModule

    batch = _pair_batch(tiny_dataset)
    assert batch["inside"].shape == (8,) and ((0 <= batch["inside"]) & (batch["inside"] <= 1)).all()

    def stepped(batch: dict, weight: float) -> SwiftTrack:
        torch.manual_seed(0)
        net = SwiftTrack("flownets", S, width=0.125, fc_dim=64)
        loss = create_loss("essential", theta=0.5)
        module = SwiftTrackModule(
            net, loss, create_balancer("fixed", len(loss.weights), loss.weights), [],
            lr=1e-3, weight_decay=0.0, head_lr_scale=0.01, lr_schedule="constant",
            max_steps=10, lr_min_scale=1.0, lost_weight=weight,
        )  # fmt: skip
        module.train_step(batch, module.configure_optimizers())
        return net

    without = stepped({k: v for k, v in batch.items() if k != "inside"}, lost_weight)
    with_lost = stepped({**batch, "inside": torch.zeros(8)}, lost_weight)  # all lost
    moved = not torch.equal(with_lost.heads["lost"].bias, without.heads["lost"].bias)
    assert moved  # the head learns either way
    trunk_same = all(
        torch.equal(a, b)
        for a, b in zip(without.backbone.parameters(), with_lost.backbone.parameters(), strict=True)
    )
    assert trunk_same == (lost_weight == 0)  # the trunk only where lost_weight > 0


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


def test_fit_lost_head_learns_the_lost_set_and_touches_nothing_else(tiny_dataset):
    from swifttrack.data.pairs import ContextCache, PairSampler, PairSet, build_pairs
    from swifttrack.training.lost import fit_lost_head, lost_set

    ds = BopDataset.open(tiny_dataset, "train")
    halves = lost_set(build_pairs(ds, 3), 64, seed=0)
    caches = ContextCache.build_many(
        ds, list(halves), context_scale=1.9, resolution=81, paths=[None, None], progress=False
    )
    sampler = PairSampler(PairSet.concat(list(halves)), ContextCache.concat(caches), S)
    torch.manual_seed(0)
    net = SwiftTrack("flownets", S, width=0.125, fc_dim=64)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    res = fit_lost_head(net, sampler, steps=200)
    assert res["lost/fit_pairs"] == 128  # each pair and its mirror
    assert 30 < res["lost/fit_positives"] < 70  # the displaced half is mostly lost
    assert res["lost/fit_bce"] < res["lost/fit_bce_before"]
    changed = {k for k, v in net.state_dict().items() if not torch.equal(v, before[k])}
    assert changed == {"heads.lost.weight", "heads.lost.bias"}
