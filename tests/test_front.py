"""The accuracy-speed front (issue 16, item 4): the batch-1 latency and the accuracy over
hold that the video protocol logs, ``inference.pair``, the study ``accuracy_speed`` composing
into valid trials, and the report's front and deploy table from a small synthetic study."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import optuna
import pandas as pd
import pytest
import torch
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra_plugins.swifttrack_sweeper import parse_search_space
from hydra_plugins.swifttrack_sweeper.search_space import format_override_value
from omegaconf import OmegaConf
from optuna.distributions import CategoricalDistribution

from _helpers import ROOT, compose_train, isolate
from swifttrack.config import objective_names, validate, validate_inference
from swifttrack.inference import COMBINATIONS, predict_from_config
from swifttrack.inference.settings import from_pair
from swifttrack.inference.timing import batch1_latency
from swifttrack.models import SwiftTrack
from swifttrack.tracking.video_evaluation import evaluate_videos, over_hold

sys.path.insert(0, str(ROOT / "reports"))

import _front  # noqa: E402
from _report import Report  # noqa: E402

S = 64
OBJECTIVES = ["video/iou_over_hold", "latency/batch1_ms"]


@pytest.fixture(scope="module")
def model() -> SwiftTrack:
    torch.manual_seed(0)
    return SwiftTrack("flownets", S, width=0.125, fc_dim=64).eval()


# The two objectives ------------------------------------------------------------------------


def test_batch1_latency_times_the_predict_function_at_batch_1(model):
    shapes = []

    def predict(x):
        shapes.append(tuple(x.shape))
        return model(x)

    res = batch1_latency(predict, S, iters=50)
    assert set(shapes) == {(1, 6, S, S)}
    assert res["latency/batch1_calls"] == 50 and len(shapes) == 50 + 5 * 3  # + warm-up calls
    assert 0 < res["latency/batch1_ms"] < 1e4 and res["latency/batch1_mean_ms"] > 0
    with pytest.raises(ValueError, match="input_size >= 1"):
        batch1_latency(predict, 0)


def test_over_hold_is_iou_points_and_add_ratio_against_the_estimator():
    res = over_hold({"video/iou": 91.5, "video/estimator_iou": 88.0, "video/add": 6.0,
                     "video/estimator_add": 8.0})  # fmt: skip
    assert res == {"video/iou_over_hold": pytest.approx(3.5), "video/add_over_hold": 0.75}
    assert math.isnan(over_hold({"video/iou": 1.0})["video/add_over_hold"])


def test_the_video_protocol_logs_latency_and_over_hold(tiny_dataset, model, tmp_path):
    cfg = OmegaConf.create({
        "evaluation": {"period": 10, "videos": None, "max_frames": 12, "latency": True},
        "data": {"test_split": "test", "enlarge": 0.5}, "input_size": S,
        "inference": {"pair": "eager_fp32"},
    })  # fmt: skip
    res = evaluate_videos(cfg, model, tiny_dataset, None, tmp_path)
    assert res["latency/batch1_ms"] > 0 and res["latency/batch1_calls"] >= 3
    assert res["video/iou_over_hold"] == pytest.approx(
        res["video/iou"] - res["video/estimator_iou"]
    )
    assert res["video/add_over_hold"] == pytest.approx(
        res["video/add"] / res["video/estimator_add"]
    )
    cfg.evaluation.latency = False
    assert "latency/batch1_ms" not in evaluate_videos(cfg, model, tiny_dataset, None, tmp_path)


def test_the_objectives_need_the_video_protocol_and_the_latency(tiny_dataset):
    base = ["debug=smoke", f"data.root={tiny_dataset}", f"objective=[{','.join(OBJECTIVES)}]"]
    validate(compose_train(*base))  # smoke keeps the video protocol and the latency on
    with pytest.raises(ValueError, match="'evaluation.propagation' must be true"):
        validate(compose_train(*base, "evaluation.propagation=false"))
    with pytest.raises(ValueError, match="'evaluation.latency' must be true"):
        validate(compose_train(*base, "evaluation.latency=false"))


# inference.pair -----------------------------------------------------------------------------


def test_inference_pair_sets_both_keys_and_names_a_bad_label(model):
    assert [from_pair(c.label) for c in COMBINATIONS] == list(COMBINATIONS)
    validate_inference({"backend": "auto", "weights": "auto", "pair": "aoti_int8"})
    for bad in ("eager_bf16", "auto", "aoti"):  # dropped, a chooser, half a pair
        with pytest.raises(ValueError, match=r"'inference\.pair' must be null or one of"):
            validate_inference({"pair": bad})
    fn = predict_from_config(model, {"backend": "auto", "weights": "auto", "pair": "eager_fp32"})
    assert not hasattr(fn, "choice")  # an explicit pair: auto measures nothing
    x = torch.rand(2, 6, S, S)
    with torch.no_grad():
        assert torch.equal(fn(x)["trans"], model(x)["trans"])


# The study ----------------------------------------------------------------------------------


def test_accuracy_speed_composes_into_trials_train_accepts(tiny_dataset, tmp_path, monkeypatch):
    out = isolate(monkeypatch, tmp_path)
    cfg = compose_train("sweeps=accuracy_speed", hydra=True)
    sw = cfg.hydra.sweeper
    assert sw.study_name == "accuracy_speed" and sw.n_jobs == 1
    assert list(sw.direction) == ["maximize", "minimize"]
    assert sw.storage == f"sqlite:///{out}/optuna.db"
    space = parse_search_space(OmegaConf.to_container(sw.params), parser=OverridesParser.create())
    assert set(space.distributions) == {"backbone", "model.width", "input_size", "inference.pair"}
    assert set(space.distributions["backbone"].choices) == {"lightflow", "flownets"}
    pairs = space.distributions["inference.pair"]
    assert isinstance(pairs, CategoricalDistribution)
    assert set(pairs.choices) == {c.label for c in COMBINATIONS}  # auto excluded: a chooser
    fixed = dict(f.split("=", 1) for f in space.fixed)
    assert {"pretrain.steps", "trainer.max_steps", "objective"} <= set(fixed)
    sampler = optuna.samplers.TPESampler(seed=0)
    study = optuna.create_study(directions=["maximize", "minimize"], sampler=sampler)
    for _ in range(4):
        trial = study.ask(fixed_distributions=space.distributions)
        params = [f"{k}={format_override_value(v)}" for k, v in trial.params.items()]
        job = compose_train("sweeps=accuracy_speed", "debug=smoke", f"data.root={tiny_dataset}",
                            *space.fixed, *params)  # fmt: skip
        validate(job)
        assert objective_names(job) == OBJECTIVES
        assert job.inference.pair == trial.params["inference.pair"]
        assert job.pretrain.steps == int(fixed["pretrain.steps"])  # the study's own trunks
        study.tell(trial, [0.0, 1.0])


# The report ---------------------------------------------------------------------------------

#: (backbone, width, size, pair, IoU over hold, latency ms, on the front)
TRIALS = [
    ("lightflow", 0.125, 64, "aoti_int8", -1.0, 0.3, True),
    ("lightflow", 0.25, 64, "aoti_bf16", 0.5, 0.5, True),
    ("lightflow", 0.25, 64, "eager_fp32", 0.4, 0.9, False),  # slower and worse than the above
    ("flownets", 0.125, 64, "aoti_fp32", 1.5, 1.1, True),
    ("flownets", 0.25, 64, "compile_fp32", 2.0, 2.4, True),
    ("flownets", 0.25, 128, "aoti_w8a8", 1.9, 6.0, False),
    ("flownets", 0.25, 128, "eager_fp32", 3.0, 8.0, True),
]


def _synthetic_study(storage: str) -> None:
    from optuna.distributions import CategoricalDistribution as C

    study = optuna.create_study(study_name="accuracy_speed", storage=storage,
                                directions=["maximize", "minimize"])  # fmt: skip
    labels = [c.label for c in COMBINATIONS]
    dists = {"backbone": C(["lightflow", "flownets"]), "model.width": C([0.125, 0.25]),
             "input_size": C([64, 128]), "inference.pair": C(labels)}  # fmt: skip
    for i, (b, w, s, p, acc, lat, _) in enumerate(TRIALS):
        params = {"backbone": b, "model.width": w, "input_size": s, "inference.pair": p}
        study.add_trial(optuna.trial.create_trial(
            params=params, distributions=dists, values=[acc, lat],
            user_attrs={"mlflow_run_id": f"run{i:04d}"},
        ))  # fmt: skip
    study.add_trial(optuna.trial.create_trial(  # a failed trial does not count
        params=params, distributions=dists, state=optuna.trial.TrialState.FAIL))  # fmt: skip


def test_front_and_deploy_table_from_a_synthetic_study(tmp_path):
    storage = f"sqlite:///{tmp_path}/optuna.db"
    _synthetic_study(storage)
    trials = _front.load_study_trials(storage)
    assert len(trials) == len(TRIALS)
    want = {t[3] + str(t[5]) for t in TRIALS if t[6]}
    got = trials[trials["front"]]
    assert {p + str(lat) for p, lat in zip(got["inference.pair"], got["latency_ms"])} == want
    assert got["label"].iloc[0] == "lightflow w0.125 @64 aoti_int8"
    # The same front as Optuna's own (what the sweeper writes to pareto_front.yaml).
    study = optuna.load_study(study_name="accuracy_speed", storage=storage)
    assert set(got["number"]) == {t.number for t in study.best_trials}
    budgets = _front.budgets_ms(trials["latency_ms"].to_numpy())
    assert budgets == [0.5, 1.0, 2.0, 5.0, 10.0]
    deploy = _front.deploy_table(trials, [0.2, *budgets]).set_index("budget_ms")
    assert deploy.loc[0.2, "label"] == "" and math.isnan(deploy.loc[0.2, "accuracy"])
    assert deploy.loc[1.0, "label"] == "lightflow w0.25 @64 aoti_bf16"  # 0.5 points, 0.5 ms
    assert deploy.loc[5.0, "accuracy"] == 2.0 and deploy.loc[10.0, "accuracy"] == 3.0
    assert _front.load_study_trials(storage, "no_such_study").empty


def test_non_dominated_keeps_ties_and_drops_dominated_points():
    acc = np.array([1.0, 1.0, 2.0, 0.5])
    lat = np.array([1.0, 1.0, 3.0, 2.0])
    assert _front.non_dominated(acc, lat).tolist() == [True, True, True, False]


def test_report_draws_the_front_and_writes_the_deploy_table(tmp_path):
    storage = f"sqlite:///{tmp_path}/optuna.db"
    _synthetic_study(storage)
    (tmp_path / "figures").mkdir()
    rep = Report(tmp_path)
    trials = _front.front_section(rep, tmp_path, storage)
    md = rep.write().read_text()
    png = tmp_path / "figures" / "accuracy_speed_front.png"
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert "figures/accuracy_speed_front.png" in md and "Which tracker to deploy at N ms" in md
    assert "flownets w0.25 @128 eager_fp32" in md and "5 non-dominated" in md
    deploy = pd.read_csv(tmp_path / "accuracy_speed_deploy.csv")
    assert len(deploy) == 5 and (tmp_path / "accuracy_speed_front.md").is_file()
    assert int(trials["front"].sum()) == 5
    empty = Report(tmp_path)
    _front.front_section(empty, tmp_path, f"sqlite:///{tmp_path}/none.db")
    assert "No complete trial of study `accuracy_speed`" in "\n".join(empty.md)


def test_a_study_with_other_directions_is_named(tmp_path):
    storage = f"sqlite:///{Path(tmp_path)}/optuna.db"
    optuna.create_study(study_name="accuracy_speed", storage=storage,
                        directions=["minimize", "minimize"])  # fmt: skip
    with pytest.raises(ValueError, match=r"expected directions \[maximize, minimize\]"):
        _front.load_study_trials(storage)


def test_the_report_reads_no_study_where_the_storage_file_is_absent(tmp_path):
    """A fresh clone has no outputs/ folder: the front section says the study was not run
    and creates no database."""
    missing = tmp_path / "no_outputs" / "optuna.db"
    trials = _front.load_study_trials(f"sqlite:///{missing}")
    assert trials.empty
    assert not missing.parent.exists()
