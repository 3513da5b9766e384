"""``swifttrack.tracking.video_evaluation``: the thesis's regime beside the configured one
(issue 27, item 2): chained propagation, one network pass, no fallback, on the same frames."""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf

from swifttrack.models import SwiftTrack
from swifttrack.tracking.video_evaluation import evaluate_videos

S = 64


def _cfg(propagation: str, anchor_every, thesis_regime: bool):
    return OmegaConf.create({
        "evaluation": {"period": 10, "videos": 1, "max_frames": 14, "latency": False,
                       "thesis_regime": thesis_regime,
                       "tracker": {"propagation": propagation, "anchor_every": anchor_every}},
        "data": {"test_split": "test", "enlarge": 0.5}, "input_size": S,
        "inference": {"pair": "eager_fp32"},
    })  # fmt: skip


def test_the_thesis_regime_is_the_chained_one_pass_tracker_on_the_same_frames(
    tiny_dataset, tmp_path
):
    torch.manual_seed(0)
    mirrored = SwiftTrack("flownets", S, width=0.125, fc_dim=64, mirror=True).eval()
    both = evaluate_videos(_cfg("anchored", 3, True), mirrored, tiny_dataset, None, tmp_path / "a")
    assert mirrored.mirror  # restored after building the one-pass predict function
    # The same weights, one pass, chained: what the thesis's regime must have measured.
    plain = SwiftTrack("flownets", S, width=0.125, fc_dim=64, mirror=False).eval()
    plain.load_state_dict(mirrored.state_dict())
    alone = evaluate_videos(_cfg("chained", None, False), plain, tiny_dataset, None, tmp_path / "b")
    assert not any("thesis" in k for k in alone)
    for m in ("iou", "add", "adds"):
        assert both[f"video1/thesis_{m}"] == pytest.approx(alone[f"video1/{m}"], abs=1e-4)
        assert both[f"video/thesis_{m}"] == pytest.approx(alone[f"video/{m}"], abs=1e-4)
    # The configured tracker (anchored, mirrored) is another tracker on the same frames.
    assert both["video1/iou"] != pytest.approx(both["video1/thesis_iou"], abs=1e-6)
    assert both["video1/estimator_add"] == pytest.approx(alone["video1/estimator_add"])
    assert both["video/thesis_iou_over_hold"] == pytest.approx(
        both["video/thesis_iou"] - both["video/estimator_iou"]
    )
    curve = (tmp_path / "a" / "propagation" / "error_vs_frames.csv").read_text()
    assert "thesis" in curve


def test_a_thesis_regime_that_is_not_a_bool_is_named(tiny_dataset):
    from _helpers import compose_train
    from swifttrack.config import validate

    with pytest.raises(ValueError, match="'evaluation.thesis_regime' must be true or false"):
        validate(compose_train("debug=smoke", f"data.root={tiny_dataset}",
                               "evaluation.thesis_regime=often"))  # fmt: skip
