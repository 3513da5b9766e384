"""The Optuna studies in ``sweeps/``: each composes with the real config, and one real study
(essential_theta, shrunk with debug=smoke) runs end to end into Optuna and MLflow."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import optuna
import pytest
import yaml
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.utils import instantiate
from hydra_plugins.swifttrack_sweeper import parse_search_space
from hydra_plugins.swifttrack_sweeper.search_space import format_override_value
from omegaconf import OmegaConf
from optuna.distributions import FloatDistribution
from optuna.trial import TrialState

from _helpers import ROOT, TRAIN, compose_train, isolate, run_python
from swifttrack.config import objective_names, validate

#: study file -> (loss, objectives, directions, searched keys)
STUDIES = {
    "multifaceted_weights": (
        "multifaceted",
        ["d10f/add"],
        ["minimize"],
        {"loss.beta", "loss.gamma", "loss.delta"},
    ),
    "essential_theta": ("essential", ["d10f/add"], ["minimize"], {"loss.theta"}),
    "jitter_bounds": (
        "essential",
        ["d10f/add"],
        ["minimize"],
        {"augmentation.a_m", "augmentation.b_deg", "augmentation.c_px"},
    ),
    "pareto_iou_add": (
        "essential",
        ["d10f/iou", "d10f/add"],
        ["maximize", "minimize"],
        {"loss.theta", "augmentation.a_m", "augmentation.b_deg", "augmentation.c_px"},
    ),
}

#: Values the thesis tried (or chose) that each search space must contain.
THESIS_VALUES = {
    "loss.beta": (4.75, 1.6),
    "loss.gamma": (1495.0, 900.0),
    "loss.delta": (1200.0, 460.0),
    "loss.theta": (0.5, 0.17, 0.3),
    "augmentation.a_m": (0.003,),
    "augmentation.b_deg": (2.0,),
    "augmentation.c_px": (5.0,),
}


@pytest.fixture()
def env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Outputs and data under tmp_path, no MLflow server of the developer's."""
    isolate(monkeypatch, tmp_path, outputs="out")
    return dict(os.environ)


def _compose(name: str, *overrides: str):
    return compose_train(f"sweeps={name}", *overrides, hydra=True)


def _space(cfg):
    return parse_search_space(
        OmegaConf.to_container(cfg.hydra.sweeper.params), parser=OverridesParser.create()
    )


def test_every_study_has_its_file():
    assert all((ROOT / "sweeps" / f"{name}.yaml").is_file() for name in STUDIES)


@pytest.mark.parametrize("name", sorted(STUDIES))
def test_sweep_file_composes_with_the_real_config(name, env, tiny_dataset):
    loss, objectives, directions, keys = STUDIES[name]
    cfg = _compose(name, "debug=smoke", f"data.root={tiny_dataset}")
    sw = cfg.hydra.sweeper
    assert sw._target_.endswith("SwiftTrackOptunaSweeper")
    assert sw.study_name == name and sw.n_jobs == 1 and sw.n_trials >= 20
    direction = list(sw.direction) if len(directions) > 1 else [sw.direction]
    assert direction == directions
    assert cfg.loss.name == loss
    assert cfg.augmentation.name == "jitter" and cfg.model.name == "compact"
    out = env["SWIFTTRACK_OUTPUTS"]
    assert sw.storage == f"sqlite:///{out}/optuna.db"  # resolved: the dashboard's file
    assert sw.mlflow_tracking_uri == cfg.logger.tracking_uri == f"sqlite:///{out}/mlflow.db"
    assert sw.mlflow_experiment == cfg.logger.experiment  # parent and trials side by side
    sampler = instantiate(sw.sampler)
    want = optuna.samplers.NSGAIISampler if len(directions) > 1 else optuna.samplers.TPESampler
    assert isinstance(sampler, want)
    pruner = instantiate(sw.pruner)
    if len(directions) == 1:
        # Multi-fidelity on steps: a first rung after a few validations.
        assert isinstance(pruner, optuna.pruners.SuccessiveHalvingPruner)
        assert sw.pruner.min_resource >= cfg.trainer.val_every_steps
    else:
        assert isinstance(pruner, optuna.pruners.NopPruner)  # Optuna cannot prune these

    space = _space(cfg)
    assert set(space.distributions) == keys
    assert len(space.fixed) == 1 and space.fixed[0].startswith("objective=")
    for key, dist in space.distributions.items():
        assert isinstance(dist, FloatDistribution)
        for value in THESIS_VALUES[key]:
            assert dist.low <= value <= dist.high, (key, value, dist)
    if name == "multifaceted_weights":
        assert cfg.loss.alpha == 1.0
        assert all(space.distributions[k].log for k in keys)

    # Trials sampled from the space compose into configs train() accepts.
    study = optuna.create_study(directions=directions, sampler=sampler)
    for _ in range(3):
        trial = study.ask(fixed_distributions=space.distributions)
        params = [f"{k}={format_override_value(v)}" for k, v in trial.params.items()]
        job = _compose(name, "debug=smoke", f"data.root={tiny_dataset}", *space.fixed, *params)
        validate(job)
        assert objective_names(job) == objectives
        for key, value in trial.params.items():
            assert OmegaConf.select(job, key) == pytest.approx(value)
        study.tell(trial, [0.0] * len(directions) if len(directions) > 1 else 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(STUDIES))
def test_sweep_file_selected_from_another_cwd(name, tmp_path, env):
    """``python src/train.py sweeps=NAME`` finds sweeps/ through the plugin's search path."""
    args = [f"sweeps={name}", "--cfg", "all", "--resolve", "-p", "hydra.sweeper"]
    res = run_python(TRAIN, *args, cwd=tmp_path, env=env, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    sw = yaml.safe_load(res.stdout)  # the resolved hydra.sweeper node
    assert sw["_target_"].endswith("SwiftTrackOptunaSweeper") and sw["study_name"] == name
    assert sw["storage"] == f"sqlite:///{tmp_path}/out/optuna.db"
    assert set(sw["params"]) == {"objective", *STUDIES[name][3]}


def _study_cmd(
    tiny_dataset: Path, tmp_path: Path, *overrides: str, name: str = "essential_theta"
) -> list[str]:
    return [
        sys.executable,
        str(TRAIN),
        "-m",
        f"sweeps={name}",
        "debug=smoke",
        f"data.root={tiny_dataset}",
        "evaluation.propagation=false",
        "trainer.num_threads=1",
        f"hydra.sweeper.storage=sqlite:///{tmp_path}/optuna.db",
        *overrides,
    ]


def _run_study(cmd: list[str], tmp_path: Path, env: dict[str, str]) -> None:
    res = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=400)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-4000:]


def _mlflow_runs(tmp_path: Path):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/out/mlflow.db")
    exp = client.get_experiment_by_name("swifttrack")
    return client.search_runs([exp.experiment_id])


@pytest.mark.slow
def test_essential_theta_study_end_to_end(tiny_dataset, tmp_path, env):
    _run_study(_study_cmd(tiny_dataset, tmp_path, "hydra.sweeper.n_trials=3"), tmp_path, env)

    study = optuna.load_study(
        study_name="essential_theta", storage=f"sqlite:///{tmp_path}/optuna.db"
    )
    trials = study.get_trials()
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 3
    assert all(0.01 <= t.params["loss.theta"] <= 0.99 for t in trials)
    parent_id = study.user_attrs["mlflow_parent_run_id"]

    runs = _mlflow_runs(tmp_path)
    by_id = {r.info.run_id: r for r in runs}
    parent = by_id.pop(parent_id)  # the parent lives in the same store and experiment
    assert (
        parent.info.status == "FINISHED" and parent.data.tags["swifttrack.role"] == "optuna_parent"
    )
    assert len(by_id) == 3
    for t in trials:
        run = by_id[t.user_attrs["mlflow_run_id"]]  # trial -> run
        tags = run.data.tags
        assert tags["optuna_study"] == "essential_theta"
        assert int(tags["optuna_trial"]) == t.number  # run -> trial
        assert tags["mlflow.parentRunId"] == parent_id
        assert run.info.status == "FINISHED"
        assert run.info.run_name == f"essential_theta-t{t.number}"
        assert float(run.data.params["loss.theta"]) == pytest.approx(t.params["loss.theta"])
        assert t.value == pytest.approx(run.data.metrics["d10f/add"])
        assert run.info.artifact_uri.startswith((tmp_path / "out" / "mlartifacts").as_uri())
    # The parent run: the study's name, its best value and params so far.
    assert parent.info.run_name == "essential_theta"
    assert parent.data.metrics["best/d10f/add"] == pytest.approx(study.best_value)
    assert parent.data.metrics["best/loss.theta"] == pytest.approx(study.best_params["loss.theta"])
    assert parent.data.params["space/loss.theta"].startswith("FloatDistribution")
    # Seeded TPE: three distinct draws (restarted processes included).
    assert len({t.params["loss.theta"] for t in trials}) == 3
    assert not (tmp_path / "mlruns").exists()
    best = yaml.safe_load(
        next((tmp_path / "out" / "multirun").rglob("essential_theta/best.yaml")).read_text()
    )
    assert best["value"] == pytest.approx(study.best_value)


@pytest.mark.slow
def test_pruned_trial_kills_its_mlflow_run(tiny_dataset, tmp_path, env):
    """Any D-10F ADD is above 0 mm: a threshold pruner stops the trial at its first report."""
    cmd = _study_cmd(
        tiny_dataset,
        tmp_path,
        "hydra.sweeper.n_trials=1",
        "trainer.max_steps=9",
        "~hydra.sweeper.pruner.min_resource",
        "~hydra.sweeper.pruner.reduction_factor",
        "hydra.sweeper.pruner._target_=optuna.pruners.ThresholdPruner",
        "+hydra.sweeper.pruner.upper=0.0",
    )
    _run_study(cmd, tmp_path, env)
    study = optuna.load_study(
        study_name="essential_theta", storage=f"sqlite:///{tmp_path}/optuna.db"
    )
    (trial,) = study.get_trials()
    assert trial.state == TrialState.PRUNED
    assert list(trial.intermediate_values) == [3]  # reported at step 3 (smoke), then stopped
    runs = {r.info.run_id: r for r in _mlflow_runs(tmp_path)}
    run = runs[trial.user_attrs["mlflow_run_id"]]
    assert run.info.status == "KILLED"
    assert "pruned" in run.data.tags["end_reason"]
    # Where and why it stopped: the step (the resource), its value, the pruner's rule.
    assert run.data.tags["pruned_at_step"] == "3"
    assert float(run.data.tags["pruned_value"]) == pytest.approx(trial.intermediate_values[3])
    assert run.data.tags["prune_reason"].startswith("ThresholdPruner(")
    assert trial.user_attrs["pruned_at_step"] == 3
    assert run.data.tags["mlflow.parentRunId"] == study.user_attrs["mlflow_parent_run_id"]


@pytest.mark.slow
def test_pareto_study_returns_both_objectives_and_writes_the_front(tiny_dataset, tmp_path, env):
    cmd = _study_cmd(tiny_dataset, tmp_path, "hydra.sweeper.n_trials=2", name="pareto_iou_add")
    _run_study(cmd, tmp_path, env)
    study = optuna.load_study(
        study_name="pareto_iou_add", storage=f"sqlite:///{tmp_path}/optuna.db"
    )
    trials = study.get_trials()
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 2
    assert study.metric_names == ["d10f/iou", "d10f/add"]  # what optuna-dashboard shows
    runs = {r.info.run_id: r for r in _mlflow_runs(tmp_path)}
    for t in trials:
        m = runs[t.user_attrs["mlflow_run_id"]].data.metrics
        assert t.values == pytest.approx([m["d10f/iou"], m["d10f/add"]])  # (maximize, minimize)
    front = yaml.safe_load(
        next((tmp_path / "out" / "multirun").rglob("pareto_iou_add/pareto_front.yaml")).read_text()
    )
    assert front["directions"] == ["maximize", "minimize"]
    assert {row["number"] for row in front["trials"]} == {t.number for t in study.best_trials}
