"""Training entry: the real Hydra config composed and shrunk, runs checked in MLflow."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

import swifttrack.config  # noqa: F401  (resolvers)
from _helpers import CONF, ROOT, TRAIN, isolated_env, run_python
from _helpers import smoke_cfg as _cfg
from swifttrack.data.bop import BopDataset
from swifttrack.training.build import validate


def _runs(out_dir: Path):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{out_dir}/mlflow.db")
    exp = client.get_experiment_by_name("swifttrack")
    return client, client.search_runs([exp.experiment_id]) if exp else []


def test_every_config_group_option_composes(tiny_dataset):
    groups = {
        g: sorted(p.stem for p in (ROOT / "conf" / g).glob("*.yaml"))
        for g in ("backbone", "model", "loss", "balancer", "augmentation", "data")
    }
    assert set(groups["backbone"]) == {"flownets", "lightflow", "vgg16"}
    for group, options in groups.items():
        for opt in options:
            extra = ["data.root=" + str(tiny_dataset)] if group == "data" else []
            cfg = _cfg(tiny_dataset, f"{group}={opt}", *extra)
            assert cfg[group].name == opt  # file name == command-line value == registry key
            if group != "data":
                validate(cfg)


@pytest.mark.parametrize("size", [64, 128])
def test_input_size_from_the_command_line(tiny_dataset, size):
    cfg = _cfg(tiny_dataset, f"input_size={size}")
    assert cfg.input_size == size
    validate(cfg)


def test_a_gap_mix_trains_on_every_listed_gap(tiny_dataset, out_dir):
    from swifttrack.data.pairs import build_pairs
    from swifttrack.training.run import build_data

    cfg = _cfg(tiny_dataset, "data.train_gap=[1,3,3]", "augmentation=none")
    validate(cfg)
    data = build_data(cfg, progress=False)
    pairs = data.train.pairs
    assert pairs.gap == (1, 3, 3)  # gap 3 listed twice: drawn twice as often
    ds = BopDataset.open(tiny_dataset, "train", load_points=False)
    n1, n3 = (len(build_pairs(ds, g, min_visib=0.3, min_box_px=12)) for g in (1, 3))
    assert len(data.train) == n1 + 2 * n3
    # A batch over the union holds exactly the pairs of its indices, whichever gap.
    idx = np.array([n1 + n3 + 2, 0, n1, n1 - 1, len(data.train) - 1, n1 + 2])
    mixed = data.train.batch(idx, torch.Generator().manual_seed(0))
    torch.testing.assert_close(mixed["t_cur"], torch.from_numpy(pairs.t_cur[idx]).float())
    assert mixed["image"].shape == (len(idx), 6, 64, 64)
    # The twice-listed gap reads the same crops through both of its copies.
    torch.testing.assert_close(mixed["image"][0], mixed["image"][5])


def test_a_missing_model_ply_fails_naming_it_or_if_unused_every_metric_still_comes(
    tiny_dataset, out_dir, tmp_path, caplog
):
    import json
    import logging
    import shutil

    from swifttrack.data.bop import BopFormatError
    from swifttrack.models import SwiftTrack
    from swifttrack.training.run import build_data, final_evaluation

    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset, root)
    val = BopDataset.open(root, "val", load_points=False)
    used = sorted({int(o) for sc in val.scenes for o in sc.obj_id})
    (root / "models" / f"obj_{used[0]:06d}.ply").unlink()
    cfg = _cfg(root, "augmentation=none")
    with pytest.raises(BopFormatError, match=f"obj_{used[0]:06d}.ply: missing.*validation"):
        build_data(cfg, progress=False)
    # An object nobody tracks, listed in models_info without a PLY: every metric comes.
    shutil.rmtree(root)
    shutil.copytree(tiny_dataset, root)
    info_path = root / "models" / "models_info.json"
    info = json.loads(info_path.read_text())
    info["99"] = info[str(used[0])]
    info_path.write_text(json.dumps(info))
    with caplog.at_level(logging.INFO, logger="swifttrack.training.data"):
        data = build_data(cfg, progress=False)
    assert "object(s) [99] missing: none of them is in the validation sets" in caplog.text
    model = SwiftTrack("flownets", 64, width=0.125, fc_dim=64).eval()
    res = final_evaluation(cfg, model, data)
    pts = {k for k in res if k.endswith("_pts")}  # ADD / ADD-S over the model points
    assert len(pts) == 16 and all(np.isfinite(res[k]) for k in pts), sorted(res)
    # Where the error comes from (rotation, x/y, depth alone), for the network and identity.
    for who in ("", "identity_"):
        for s in ("ssf", "dsf", "s10f", "d10f"):
            parts = [res[f"{s}/{who}add_{p}"] for p in ("rot", "xy", "z")]
            assert all(np.isfinite(parts)) and min(parts) >= 0, (s, who, parts)
    assert res["ssf/identity_add_rot"] > 0  # the identity tracker keeps the t-1 rotation


def test_registries_match_config_files():
    from swifttrack.losses import list_balancers, list_losses
    from swifttrack.models import list_backbones

    files = lambda g: {p.stem for p in (ROOT / "conf" / g).glob("*.yaml")}  # noqa: E731
    assert files("backbone") == set(list_backbones())
    assert files("loss") == set(list_losses())
    assert files("balancer") == set(list_balancers())


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("loss.theta=1.5", "loss.theta"),
        ("augmentation.c_px=-1", "augmentation.c_px"),
        ("augmentation.clean=1", "augmentation.clean"),
        ("augmentation.flip=2", "augmentation.flip"),
        ("trainer.batch_size=0", "trainer.batch_size"),
        ("trainer.max_steps=0", "trainer.max_steps"),
        ("trainer.max_steps=null", "trainer.max_steps"),
        ("trainer.val_every_steps=1.5", "trainer.val_every_steps"),
        ("trainer.max_time_min=0", "trainer.max_time_min"),
        ("objective=d10f/nope", "objective"),
        ("data.context_scale=1.2", "data.context_scale"),
        ("evaluation.tracker.propagation=hold", "evaluation.tracker.propagation"),
        ("evaluation.tracker.anchor_every=0", "evaluation.tracker.anchor_every"),
        ("data.train_gap=0", "data.train_gap"),
        ("trainer.head_lr_scale=0", "trainer.head_lr_scale"),
        ("trainer.lr_schedule=linear", "trainer.lr_schedule"),
        ("trainer.lr_min_scale=2", "trainer.lr_min_scale"),
        ("trainer.ema_decay=1", "trainer.ema_decay"),
        ("data.train_gap=[1,0]", "data.train_gap"),
        ("data.train_gap=[]", "data.train_gap"),
        ("data.preset=jerky", "data.preset"),
    ],
)
def test_impossible_values_fail_naming_the_key(tiny_dataset, override, key):
    cfg = _cfg(tiny_dataset, override)
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        validate(cfg)


def test_every_synthetic_preset_is_a_valid_data_preset(tiny_dataset):
    from swifttrack.data.synthetic import PRESETS

    assert {"tiny", "smooth", "handheld"} <= set(PRESETS)
    for name in PRESETS:
        validate(_cfg(tiny_dataset, f"data.preset={name}"))


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["balancer=cagrad", "balancer.c=-1"], "config key 'balancer.c' must be a number >= 0"),
        (["balancer=dwa", "balancer.temperature=0"], "'balancer.temperature' must be a number > 0"),
        (["balancer=mgda", "balancer.epsilon=-1"], "'balancer.epsilon' must be a number > 0"),
        (["model.width=0"], "config key 'model.width' must be a number > 0, got 0"),
        (["loss.theta=abc"], "config key 'loss.theta' must be a number in [0, 1], got 'abc'"),
        (["+balancer.nope=1"], "balancer 'rlw': missing settings [], unknown settings ['nope']"),
    ],
)
def test_constructor_checks_fail_at_start_naming_the_key(tiny_dataset, overrides, message):
    """What a group's constructor checks (swifttrack.registry) fails before anything runs."""
    with pytest.raises(ValueError) as info:
        validate(_cfg(tiny_dataset, *overrides))
    assert message in str(info.value)


def _calls_seen(monkeypatch, owner, name: str, out_dir: Path) -> list[tuple]:
    """Wrap ``owner.name``: each call records (the SIGTERM handler, whether the MLflow store
    exists yet)."""
    seen: list[tuple] = []
    real = getattr(owner, name)

    def recording(*args, **kwargs):
        seen.append((signal.getsignal(signal.SIGTERM), (out_dir / "mlflow.db").exists()))
        return real(*args, **kwargs)

    monkeypatch.setattr(owner, name, recording)
    return seen


@pytest.mark.slow
def test_inputs_are_prepared_before_the_run_and_its_handler(tiny_dataset, out_dir, monkeypatch):
    """The context caches (like the dataset and the trunk) are built before the MLflow run
    starts, under the caller's SIGTERM handler."""
    from swifttrack.data.pairs import ContextCache
    from swifttrack.training.run import train

    seen = _calls_seen(monkeypatch, ContextCache, "build_many", out_dir)
    before = signal.getsignal(signal.SIGTERM)
    train(_cfg(tiny_dataset, "trainer.max_steps=1", "evaluation.val_sets=[d10f]"))
    # train, val and the lost detector's set (debug=smoke trains one), before the run
    assert seen == [(before, False)] * 3
    assert signal.getsignal(signal.SIGTERM) is before
    _, (run,) = _runs(out_dir)
    assert run.info.status == "FINISHED" and int(run.data.tags["train_pairs"]) > 0


def test_negative_multifaceted_weight_fails(tiny_dataset):
    cfg = _cfg(tiny_dataset, "loss=multifaceted", "loss.gamma=-2")
    with pytest.raises(ValueError, match=r"loss\.gamma"):
        validate(cfg)


def test_unknown_bop_path_fails(tiny_dataset, tmp_path):
    cfg = _cfg(tiny_dataset, "data=bop", f"data.root={tmp_path / 'missing'}")
    with pytest.raises(ValueError, match=r"data\.root"):
        validate(cfg)


def test_misspelt_group_value_lists_options(tiny_dataset):
    with pytest.raises(ConfigCompositionException) as info:
        _cfg(tiny_dataset, "backbone=flownet")
    assert "flownets" in str(info.value.__cause__ or info.value) or "flownets" in repr(info.value)


def test_input_size_the_backbone_cannot_take(tiny_dataset, out_dir):
    from swifttrack.training.run import train

    cfg = _cfg(tiny_dataset, "backbone=flownets", "input_size=96")
    with pytest.raises(ValueError, match="flownets"):
        train(cfg)
    assert not (out_dir / "mlflow.db").exists()  # failed before any run was started


def test_run_names_tell_runs_apart(tiny_dataset):
    from types import SimpleNamespace

    from swifttrack.training.run import run_name

    names = {
        run_name(_cfg(tiny_dataset, f"backbone={b}", "seed=0")) for b in ("vgg16", "lightflow")
    }
    assert len(names) == 2
    row = _cfg(tiny_dataset, "seed=1", "+tags.table='4.3'", "+tags.row=ess_0.5")
    assert run_name(row) == "table4.3-ess_0.5-s1"
    trial = SimpleNamespace(study_name="essential_theta", number=4)
    assert run_name(_cfg(tiny_dataset), trial) == "essential_theta-t4"
    assert run_name(_cfg(tiny_dataset, "logger.run_name=mine"), trial) == "mine"


def test_repeated_run_name_gets_a_suffix(tmp_path, monkeypatch):
    from swifttrack.training.mlflow_store import init_store, unique_run_name

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    client, exp_id = init_store(f"sqlite:///{tmp_path}/mlflow.db", "e", tmp_path / "outputs")
    # mlflow.set_tracking_uri exports the URI; the next run in this process must not inherit it.
    assert "MLFLOW_TRACKING_URI" not in os.environ
    assert unique_run_name(client, exp_id, "vgg16-s0") == "vgg16-s0"
    client.create_run(exp_id, run_name="vgg16-s0")
    client.create_run(exp_id, run_name="vgg16-s0-2")
    assert unique_run_name(client, exp_id, "vgg16-s0") == "vgg16-s0-3"


def test_older_experiment_is_tagged_and_its_other_location_warned(tmp_path, caplog):
    from mlflow.tracking import MlflowClient

    from swifttrack.training.mlflow_store import EXPERIMENT_KIND, EXPERIMENT_KIND_TAG, init_store

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    old = MlflowClient(tracking_uri=uri).create_experiment("e", artifact_location=str(tmp_path))
    with caplog.at_level("WARNING", logger="swifttrack.training.mlflow_store"):
        client, exp_id = init_store(uri, "e", tmp_path / "outputs")
    assert exp_id == old
    assert client.get_experiment(exp_id).tags[EXPERIMENT_KIND_TAG] == EXPERIMENT_KIND
    assert "keeps its artifacts at" in caplog.text and "mlartifacts" in caplog.text


def test_ui_url_opens_the_runs_table_in_the_training_view(tmp_path):
    from swifttrack.training.mlflow_store import init_store, ui_url

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    assert ui_url(f"sqlite:///{tmp_path}/none.db", "e").endswith(
        "/#/experiments?workflowType=machine_learning"
    )
    assert not (tmp_path / "none.db").exists()
    _, exp_id = init_store(uri, "e", tmp_path / "outputs")
    assert ui_url(uri, "e", "http://h:1/") == (
        f"http://h:1/#/experiments/{exp_id}/runs?workflowType=machine_learning"
    )


def test_ui_command_names_a_relative_sqlite_store_by_its_absolute_path(tmp_path, monkeypatch):
    from swifttrack.training.mlflow_store import absolute_sqlite, mlflow_ui_command

    monkeypatch.chdir(tmp_path)
    assert mlflow_ui_command("sqlite:///outputs/bc/mlflow.db") == (
        f"mlflow ui --backend-store-uri sqlite:///{tmp_path}/outputs/bc/mlflow.db --host 127.0.0.1"
    )
    assert mlflow_ui_command("sqlite:////abs/m.db").startswith(
        "mlflow ui --backend-store-uri sqlite:////abs/m.db "
    )
    assert mlflow_ui_command("http://u:secret@h:5000") == "served at http://u:***@h:5000"
    assert absolute_sqlite("sqlite:///o/optuna.db") == f"sqlite:///{tmp_path}/o/optuna.db"
    assert absolute_sqlite("postgresql://h/db") == "postgresql://h/db"


@pytest.mark.slow
def test_smoke_training_logs_everything(tiny_dataset, out_dir, tmp_path, monkeypatch):
    from swifttrack.training.mlflow_store import EXPERIMENT_KIND, EXPERIMENT_KIND_TAG
    from swifttrack.training.run import train

    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    monkeypatch.chdir(cwd)  # artifacts go under outputs/, whatever the working directory
    # A short video protocol (8 frames, estimator every 4) with its error curve.
    video = ["evaluation.propagation=true", "evaluation.max_frames=8", "evaluation.period=4"]
    cfg = _cfg(tiny_dataset, *video)
    value = train(cfg)
    assert isinstance(value, float) and value == value
    client, runs = _runs(out_dir)
    assert len(runs) == 1
    run = runs[0]
    assert run.info.status == "FINISHED"
    for tag in (
        "backbone",
        "loss",
        "balancer",
        "augmentation",
        "input_size",
        "model",
        "seed",
        "git_commit",
    ):
        assert tag in run.data.tags
    assert run.data.tags["backbone"] == "flownets" and run.data.tags["loss"] == "essential"
    assert run.data.params["loss.theta"] == str(cfg.loss.theta)
    m = run.data.metrics
    for s in ("ssf", "dsf", "s10f", "d10f"):
        for k in ("iou", "add", "adds"):
            assert f"{s}/{k}" in m and f"{s}/identity_{k}" in m
    assert m["model/parameters"] > 0 and m["model/bytes"] == 4 * m["model/parameters"]
    assert value == pytest.approx(m["d10f/add"])
    # Loss components and balancer weights per validation, at optimizer steps (Figs. 4.7, 4.8).
    hist = client.get_metric_history(run.info.run_id, "train/bbox")
    assert [h.step for h in hist] == [3, 6]
    assert run.data.tags["budget_exhausted"] == "steps" and run.data.tags["train_steps"] == "6"
    assert client.get_metric_history(run.info.run_id, "train/weight_pose")
    assert len(client.get_metric_history(run.info.run_id, "val_loss")) == 2
    arts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert "config_resolved.yaml" in arts and "model" in arts
    # The lost-object detector is trained after the network and saved beside it.
    from swifttrack.tracking.io import load_checkpoint

    assert m["lost/train_pairs"] == cfg.trainer.lost_pairs and "lost/train_bce" in m
    pts = [p for p in out_dir.rglob("model.pt") if "mlartifacts" not in p.parts]
    assert pts and all(load_checkpoint(p)[1]["lost_detector"] is not None for p in pts)
    prop = {a.path for a in client.list_artifacts(run.info.run_id, "propagation")}
    assert {"propagation/error_vs_frames.csv", "propagation/error_vs_frames.png"} <= prop
    csv = client.download_artifacts(
        run.info.run_id, "propagation/error_vs_frames.csv", str(tmp_path)
    )
    curve = pd.read_csv(csv)
    # four trackers: SwiftTrack, the thesis's regime, hold and identity
    assert curve.frames_since_update.tolist() == [0, 1, 2, 3] * 4
    assert m["video/add_at_1"] == pytest.approx(curve["add"].iloc[1], abs=1e-5)
    assert not list(cwd.iterdir())  # no ./mlruns
    exp = client.get_experiment(run.info.experiment_id)
    assert exp.artifact_location == (out_dir / "mlartifacts" / "swifttrack").as_uri()
    assert list((out_dir / "mlartifacts" / "swifttrack").rglob("config_resolved.yaml"))
    # Opens as a model-training experiment (runs table), not MLflow 3's GenAI view.
    assert exp.tags[EXPERIMENT_KIND_TAG] == EXPERIMENT_KIND
    assert run.info.run_name == f"flownets-essential-{cfg.balancer.name}-s{cfg.seed}"


def _final_metrics(out_dir: Path, run_name: str) -> dict[str, float]:
    client, runs = _runs(out_dir)
    (run,) = [r for r in runs if r.info.run_name == run_name]
    return run.data.metrics


@pytest.mark.slow
def test_same_seed_same_step_budget_same_metrics(tiny_dataset, out_dir):
    """The budget is optimizer steps, not minutes: two runs of one seed agree exactly."""
    from swifttrack.training.run import train

    names = ("first", "second")
    values = [
        train(
            _cfg(
                tiny_dataset,
                "trainer.max_steps=4",
                "trainer.val_every_steps=2",
                f"logger.run_name={n}",
                "trainer.reuse=false",  # train twice: the second would copy the first's record
            )
        )
        for n in names
    ]
    assert values[0] == values[1]
    first, second = (_final_metrics(out_dir, n) for n in names)
    assert first == second and "d10f/add" in first


@pytest.mark.slow
def test_ema_decay_checkpoints_and_evaluates_the_averaged_weights(tiny_dataset, out_dir):
    """trainer.ema_decay: the checkpoint holds the moving average, not the raw weights, and
    the run's metrics come from it (they differ from a run without it)."""
    from swifttrack.training.run import train

    base = ("trainer.max_steps=4", "trainer.val_every_steps=2")
    train(_cfg(tiny_dataset, *base, "logger.run_name=raw"))
    train(_cfg(tiny_dataset, *base, "trainer.ema_decay=0.5", "logger.run_name=ema"))
    ckpts = sorted(out_dir.rglob("best.ckpt"), key=lambda p: p.stat().st_mtime)
    state = torch.load(ckpts[-1], map_location="cpu", weights_only=False)
    assert "current_model_state" in state  # Lightning's EMAWeightAveraging wrote it
    averaged, raw = state["state_dict"], state["current_model_state"]
    assert any(not torch.equal(averaged[k], raw[k]) for k in raw if raw[k].is_floating_point())
    assert _final_metrics(out_dir, "ema")["d10f/add"] != _final_metrics(out_dir, "raw")["d10f/add"]


def test_time_cap_before_the_steps_is_tagged(tiny_dataset, out_dir, caplog):
    """A safety cap hit before the step budget: the run says its result depends on the load."""
    from swifttrack.training.run import train

    cfg = _cfg(
        tiny_dataset,
        "trainer.max_steps=1000",
        "trainer.val_every_steps=1",
        "trainer.max_time_min=0.0001",  # 6 ms: stops after the first step
    )
    with caplog.at_level("WARNING", logger="swifttrack.training.run"):
        train(cfg)
    _, (run,) = _runs(out_dir)
    assert run.info.status == "FINISHED"
    assert run.data.tags["budget_exhausted"] == "time"
    assert 1 <= int(run.data.tags["train_steps"]) < 1000
    assert "trainer.max_time_min" in caplog.text


def test_nan_loss_marks_run_failed_and_keeps_its_logs(tiny_dataset, out_dir, monkeypatch):
    from swifttrack.losses import EssentialLoss
    from swifttrack.training.run import train

    original = EssentialLoss.forward

    def nan_forward(self, out, batch):
        res = original(self, out, batch)
        if torch.is_grad_enabled() and self.training and getattr(self, "_calls", 0) >= 3:
            res["pose"] = res["pose"] * float("nan")
        self._calls = getattr(self, "_calls", 0) + 1
        return res

    monkeypatch.setattr(EssentialLoss, "forward", nan_forward)
    cfg = _cfg(tiny_dataset)
    with pytest.raises(FloatingPointError, match="non-finite"):
        train(cfg)
    client, runs = _runs(out_dir)
    assert len(runs) == 1 and runs[0].info.status == "FAILED"
    assert "non-finite" in runs[0].data.tags["failure_reason"]
    assert "loss.theta" in runs[0].data.params  # what it logged before stays
    assert client.get_metric_history(runs[0].info.run_id, "val_loss")  # epoch 0 was logged


@pytest.mark.slow
def test_multirun_over_backbones_leaves_three_runs(tiny_dataset, tmp_path):
    res = run_python(
        TRAIN,
        "-m",
        "backbone=flownets,lightflow,vgg16",
        "debug=smoke",
        f"data.root={tiny_dataset}",
        "evaluation.propagation=false",
        cwd=tmp_path,
        env=isolated_env(tmp_path, outputs="out"),
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    _, runs = _runs(tmp_path / "out")
    assert sorted(r.data.tags["backbone"] for r in runs) == ["flownets", "lightflow", "vgg16"]
    assert all(r.info.status == "FINISHED" for r in runs)
    assert len({r.info.run_name for r in runs}) == 3  # same seed, distinct names
    assert not (tmp_path / "mlruns").exists()
    cfgs = list((tmp_path / "out" / "multirun").rglob("config_resolved.yaml"))
    assert len(cfgs) == 3
    assert OmegaConf.load(cfgs[0]).trainer.max_steps == 6


@pytest.mark.slow
def test_a_smoke_run_ends_with_its_closing_block_and_prints_little_else(tiny_dataset, tmp_path):
    out = tmp_path / "out"
    res = run_python(
        TRAIN, "debug=smoke", f"data.root={tiny_dataset}", "evaluation.max_frames=12",
        cwd=tmp_path, env=isolated_env(tmp_path, outputs="out"), timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    lines = [line for line in (res.stdout + res.stderr).splitlines() if line.strip()]
    start = next(i for i, line in enumerate(lines) if "finished: 6 steps." in line)
    block = lines[start:]
    _, runs = _runs(out)
    run = runs[0]
    assert f"Run {run.info.run_name} finished" in block[0]
    assert f"folder   {run.data.tags['output_dir']}" in block[1]
    assert "mlflow ui --backend-store-uri sqlite:///" in block[2]
    assert block[3].strip() == (
        f"then open http://127.0.0.1:5000/#/experiments/{run.info.experiment_id}/runs/"
        f"{run.info.run_id}?workflowType=machine_learning"
    )
    assert [b.split()[0] for b in block[4:]] == [
        "SSF", "DSF", "S-10F", "D-10F", "videos", "thesis's",
    ]  # fmt: skip
    # Besides the block, the results (video, latency) and progress: at most 5 lines.
    results = ("video1 (", "batch-1 latency", "pretrain flownets: step")  # and progress
    other = [line for line in lines[:start] if not any(r in line for r in results)]
    assert len(other) <= 5, other
    assert not [line for line in lines if "Warning" in line or "INFO: " in line], lines


@pytest.mark.slow
def test_sigterm_stops_the_whole_multirun(tiny_dataset, tmp_path):
    # What a scheduler sends on pre-emption: the run in flight ends KILLED, no other job of
    # the basic multirun starts, and the exit status says it was stopped.
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, str(TRAIN), "-m", "seed=0,1,2", "debug=smoke",
         f"data.root={tiny_dataset}", "evaluation.propagation=false",
         "trainer.max_steps=100000", "trainer.val_every_steps=50"],
        cwd=tmp_path, env=isolated_env(tmp_path, outputs="out"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(1.0)
            try:
                if any(r.info.status == "RUNNING" for r in _runs(out)[1]):
                    break
            except Exception:  # the store is being created
                continue
        else:
            raise AssertionError("job 1's run never started")
        time.sleep(2.0)  # inside the training loop
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err[-3000:]
    assert "no further job starts" in err
    _, runs = _runs(out)
    assert [r.info.status for r in runs] == ["KILLED"], [r.info.status for r in runs]
    assert "signal 15" in runs[0].data.tags["end_reason"]
    jobs = [p for p in (out / "multirun").rglob(".hydra") if p.is_dir()]
    assert len(jobs) == 1, jobs  # job 2 never started


@pytest.mark.slow
@pytest.mark.parametrize(
    "balancer", sorted(p.stem for p in (ROOT / "conf" / "balancer").glob("*.yaml"))
)
def test_every_balancer_trains(tiny_dataset, out_dir, balancer):
    from swifttrack.training.run import train

    cfg = _cfg(
        tiny_dataset,
        f"balancer={balancer}",
        "trainer.max_steps=2",
        "trainer.val_every_steps=2",
        "evaluation.val_sets=[d10f]",
        "logger.log_checkpoint=false",
    )
    try:
        import cvxpy  # noqa: F401
    except ImportError:
        if balancer == "nashmtl":  # torchjd's NashMTL needs cvxpy: a clear error, no run
            with pytest.raises(ImportError, match="cvxpy"):
                train(cfg)
            return
    value = train(cfg)
    assert value == value  # finite objective
    _, runs = _runs(out_dir)
    assert runs[0].info.status == "FINISHED" and runs[0].data.tags["balancer"] == balancer
    assert any(k.startswith("train/weight_") for k in runs[0].data.metrics)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_training_generates_a_multi_worker_dataset_before_its_run(out_dir, monkeypatch):
    # A sweep's first job on a fresh machine (issue 13): the synthetic dataset is generated
    # with several workers, before the MLflow run starts and its SIGTERM handler is set.
    from swifttrack.data import synthetic
    from swifttrack.training.run import train

    monkeypatch.setitem(
        synthetic.PRESETS, "tiny", lambda **kw: synthetic.SyntheticConfig.tiny(workers=2, **kw)
    )
    seen = _calls_seen(monkeypatch, synthetic._generate, "generate", out_dir)
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("train", overrides=["debug=smoke", "evaluation.propagation=false"])
    assert cfg.data.root is None and cfg.data.preset == "tiny"
    before = signal.getsignal(signal.SIGTERM)
    train(cfg)
    assert seen == [(before, False)]  # the caller's handler, and no MLflow run yet
    _, runs = _runs(out_dir)
    assert len(runs) == 1 and runs[0].info.status == "FINISHED"
    root = Path(runs[0].data.tags["dataset_root"])
    assert root.parent == out_dir.parent / "data" and (root / "dataset_info.json").is_file()
    assert not list(root.parent.glob(".*tmp*"))


def test_cosine_schedule_falls_from_each_groups_lr_to_its_floor_over_the_budget():
    """``trainer.lr_schedule=cosine``: trunk and heads start at their own learning rates
    and end, at ``max_steps``, at ``lr_min_scale`` times them; ``constant`` keeps them."""
    from swifttrack.losses import create_balancer, create_loss
    from swifttrack.models import SwiftTrack
    from swifttrack.training.module import SwiftTrackModule

    def module(schedule: str):
        loss = create_loss("essential", theta=0.5)
        return SwiftTrackModule(
            SwiftTrack("lightflow", 64, width=0.125, fc_dim=16), loss,
            create_balancer("rlw", len(loss.weights), loss.weights), [], lr=1e-3,
            weight_decay=0.0, head_lr_scale=0.01, lr_schedule=schedule, max_steps=10,
            lr_min_scale=0.05,
        )  # fmt: skip

    (opt,), (sched,) = module("cosine").configure_optimizers()
    lrs = []
    for _ in range(10):
        lrs.append([g["lr"] for g in opt.param_groups])
        opt.step()
        sched.step()
    assert lrs[0] == pytest.approx([1e-3, 1e-5])
    assert all(a[0] > b[0] for a, b in zip(lrs, lrs[1:], strict=False))
    assert [g["lr"] for g in opt.param_groups] == pytest.approx([5e-5, 5e-7])
    constant = module("constant").configure_optimizers()
    assert isinstance(constant, torch.optim.Adam)


def test_the_pruner_sees_the_objective_of_the_checkpoint_the_run_would_keep():
    """Reports follow the lowest-val_loss checkpoint (the one the run reloads and returns),
    not the current step's objective."""
    from types import SimpleNamespace

    from swifttrack.training.callbacks import MlflowEpochLogger

    reported: list[tuple[float, int]] = []
    reporter = SimpleNamespace(report=lambda v, step: reported.append((v, step)))
    run = SimpleNamespace(log_metrics=lambda metrics, step: None)
    cb = MlflowEpochLogger(run, reporter, "d10f/add")
    for step, (loss, add) in enumerate([(1.0, 5.0), (0.8, 6.0), (0.9, 4.0), (0.7, 4.5)]):
        trainer = SimpleNamespace(sanity_checking=False, global_step=100 * (step + 1))
        module = SimpleNamespace(epoch_metrics={"val_loss": loss, "epoch/d10f/add": add})
        cb.on_validation_end(trainer, module)
    assert reported == [(5.0, 100), (6.0, 200), (6.0, 300), (4.5, 400)]


@pytest.mark.slow
def test_a_run_that_repeats_a_finished_one_copies_its_record(tiny_dataset, out_dir):
    """Tables share rows: the same config under other tags is not trained twice."""
    from swifttrack.training.run import train

    def run(name: str, *extra: str) -> float:
        return train(_cfg(tiny_dataset, "trainer.max_steps=4", "trainer.val_every_steps=2",
                          f"logger.run_name={name}", *extra))  # fmt: skip

    first = run("t45_yes", "+tags.table=4.5", "+tags.row=aug_yes")
    again = run("t47_fixed", "+tags.table=4.7", "+tags.row=bal_fixed")
    other = run("t47_lr", "+tags.table=4.7", "+tags.row=lr", "trainer.lr=2e-3")
    client, runs = _runs(out_dir)
    by = {r.info.run_name: r for r in runs}
    orig, copy, new = by["t45_yes"], by["t47_fixed"], by["t47_lr"]
    assert copy.data.tags["reused_from"] == orig.info.run_id and copy.info.status == "FINISHED"
    assert copy.data.tags["row"] == "bal_fixed" and copy.data.tags["table"] == "4.7"
    assert copy.data.tags["config_key"] == orig.data.tags["config_key"] != ""
    assert again == first and copy.data.metrics == orig.data.metrics
    for key in orig.data.metrics:  # every history, step by step
        hist = [(m.step, m.value) for m in client.get_metric_history(orig.info.run_id, key)]
        assert hist == [(m.step, m.value) for m in client.get_metric_history(copy.info.run_id, key)]
    assert (Path(copy.data.tags["output_dir"]) / "model.pt").is_file()
    assert {a.path for a in client.list_artifacts(copy.info.run_id)} >= {"model"}
    # Another learning rate is another network: trained, not copied.
    assert "reused_from" not in new.data.tags and other != first
    assert new.data.tags["config_key"] != orig.data.tags["config_key"]
