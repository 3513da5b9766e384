"""Tests of the ``swifttrack_optuna`` Hydra sweeper and the job-side TrialReporter."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import optuna
import pytest
from hydra.core.config_search_path import ConfigSearchPath
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra_plugins.swifttrack_sweeper import parse_search_space, search_space
from hydra_plugins.swifttrack_sweeper.searchpath import PROJECT_ROOT, SwiftTrackSearchPathPlugin
from hydra_plugins.swifttrack_sweeper.sweeper import (
    FAIL_REASON_ATTR,
    REQUEUED_FROM_ATTR,
    STALE_ATTR,
    Tally,
)
from omegaconf import OmegaConf
from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution
from optuna.trial import TrialState

from _helpers import SUBPROCESS_TIMEOUT_S
from _helpers import clean_env as _env
from swifttrack.testing.services import free_port as _free_port
from swifttrack.training.trial import TrialReporter, schema_race

APP = Path(__file__).parent / "sweeper_app" / "app.py"


# ----------------------------------------------------------------------------- helpers


def _sweep_cmd(tmp_path: Path, *overrides: str) -> list[str]:
    return [
        sys.executable,
        str(APP),
        "-m",
        f"hydra.sweeper.storage='sqlite:///{tmp_path}/optuna.db'",
        f"hydra.sweep.dir={tmp_path}/multirun",
        *overrides,
    ]


def _run_sweep(tmp_path: Path, *overrides: str, check: bool = True) -> subprocess.CompletedProcess:
    try:
        proc = subprocess.run(
            _sweep_cmd(tmp_path, *overrides),
            capture_output=True,
            text=True,
            timeout=SUBPROCESS_TIMEOUT_S,
            env=_env(SWEEPER_APP_STACKS_AFTER_S=str(SUBPROCESS_TIMEOUT_S - 30)),
        )
    except subprocess.TimeoutExpired as err:  # the sweep's own stacks, dumped before the kill
        out = [x.decode() if isinstance(x, bytes) else (x or "") for x in (err.stdout, err.stderr)]
        raise AssertionError(f"sweep hung:\n{out[0][-3000:]}\n{out[1][-6000:]}") from None
    if check and proc.returncode != 0:
        raise AssertionError(f"sweep failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def _load(tmp_path: Path, name: str = "toy") -> optuna.Study:
    return optuna.load_study(study_name=name, storage=f"sqlite:///{tmp_path}/optuna.db")


def _parent_overrides(tmp_path: Path) -> tuple[str, ...]:
    """Sweep overrides that give the study a parent MLflow run in ``tmp_path/mlflow.db``."""
    return (
        "hydra.sweeper.mlflow_parent=true",
        f"hydra.sweeper.mlflow_tracking_uri='sqlite:///{tmp_path}/mlflow.db'",
        "hydra.sweeper.mlflow_experiment=toy_exp",
    )


def _parent_run(tmp_path: Path):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")
    return client, client.get_run(_load(tmp_path).user_attrs["mlflow_parent_run_id"])


# ----------------------------------------------------------------------------- grammar


# Hydra's plugin scan re-executes plugin modules in place, rebinding their classes: look
# SearchSpaceError up on the module at raise-check time, never bind it at import.


def _space(**params: object):
    return parse_search_space(params, parser=OverridesParser.create())


def test_grammar_interval_is_float() -> None:
    assert _space(x="interval(-1, 2.5)").distributions["x"] == FloatDistribution(-1.0, 2.5)


def test_grammar_int_interval_is_int() -> None:
    assert _space(n="int(interval(1, 8))").distributions["n"] == IntDistribution(1, 8)


def test_grammar_log_interval() -> None:
    dist = _space(lr="tag(log, interval(1e-4, 1e-1))").distributions["lr"]
    assert dist == FloatDistribution(1e-4, 1e-1, log=True)


def test_grammar_choice_and_comma_list() -> None:
    space = _space(opt="choice(adam, sgd)", bs="16,32,64", flag=[True, False])
    assert space.distributions["opt"] == CategoricalDistribution(["adam", "sgd"])
    assert space.distributions["bs"] == CategoricalDistribution([16, 32, 64])
    assert space.distributions["flag"] == CategoricalDistribution([True, False])


def test_grammar_range_is_half_open_with_step() -> None:
    space = _space(k="range(1, 10, 3)", f="range(0.0, 1.0, 0.25)")
    assert space.distributions["k"] == IntDistribution(1, 7, step=3)
    assert space.distributions["f"] == FloatDistribution(0.0, 0.75, step=0.25)


def test_grammar_fixed_value_passes_through_and_cli_overrides_params() -> None:
    space = parse_search_space(
        {"a": 0.5, "b": "interval(0, 1)"}, ["b=3", "c=choice(1,2)"], OverridesParser.create()
    )
    assert space.fixed == ["a=0.5", "b=3"]
    assert set(space.distributions) == {"c"}


@pytest.mark.parametrize(
    ("value", "needle"),
    [
        ("interval(2, 1)", "start <= end"),
        ("tag(log, interval(0, 1))", "start > 0"),
        ("tag(log, range(1, 4))", "not supported on range"),
        ("choice([1, 2], [3])", "lists or dicts"),
        ("interval(0", "Cannot parse"),
    ],
)
def test_grammar_errors_name_param_and_value(value: str, needle: str) -> None:
    with pytest.raises(search_space.SearchSpaceError, match=needle) as info:
        _space(bad=value)
    assert "bad" in str(info.value)


def test_distributions_ask_tell_without_objective() -> None:
    space = _space(
        x="interval(-1, 1)",
        n="int(interval(1, 4))",
        lr="tag(log, interval(1e-3, 1))",
        c="choice(a, b)",
        k="range(0, 10, 5)",
    )
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    for _ in range(10):
        trial = study.ask(fixed_distributions=space.distributions)
        assert -1 <= trial.params["x"] <= 1
        assert trial.params["n"] in {1, 2, 3, 4}
        assert 1e-3 <= trial.params["lr"] <= 1
        assert trial.params["c"] in {"a", "b"}
        assert trial.params["k"] in {0, 5}
        study.tell(trial, trial.params["x"] ** 2)
    assert len(study.get_trials(states=(TrialState.COMPLETE,))) == 10


def _sweeper(sampler: dict, **kw: object):
    from hydra_plugins.swifttrack_sweeper.sweeper import SwiftTrackOptunaSweeper

    args = dict(
        sampler=sampler,
        direction="minimize",
        storage=None,
        study_name="toy",
        n_trials=6,
        n_jobs=1,
        max_failure_rate=0.5,
        pruner=None,
        params=None,
        custom_search_space=None,
        heartbeat_interval=60,
        grace_period=180,
        poll_interval=0.1,
        sweep_dir=None,
        mlflow_parent=False,
        mlflow_experiment=None,
        mlflow_tracking_uri="",
    )
    args.update(kw)
    return SwiftTrackOptunaSweeper(**args)


def _restarted_draws(storage: str, target: str, n: int) -> dict[int, tuple]:
    """``n`` trials, each asked by a fresh sampler (a restarted or cooperating process)."""
    space = _space(theta="interval(0.01, 0.99)", k="int(interval(1, 1000))")
    sweeper = _sweeper({"_target_": target, "seed": 0})
    optuna.create_study(study_name="toy", storage=storage)
    draws = {}
    for _ in range(n):
        study = optuna.load_study(
            study_name="toy", storage=storage, sampler=sweeper._make_sampler(space)
        )
        trial = study.ask(fixed_distributions=space.distributions)
        study.tell(trial, trial.params["theta"])
        draws[trial.number] = (trial.params["theta"], trial.params["k"])
    return draws


@pytest.mark.parametrize(
    "target",
    [
        "optuna.samplers.TPESampler",
        "optuna.samplers.RandomSampler",
        "optuna.samplers.NSGAIISampler",
    ],
)
def test_restarted_seeded_sampler_draws_distinct_reproducible_points(tmp_path, target) -> None:
    first = _restarted_draws(f"sqlite:///{tmp_path}/a.db", target, 6)
    assert len(set(first.values())) == 6, first
    # The same experiment again: the same point per trial number.
    assert _restarted_draws(f"sqlite:///{tmp_path}/b.db", target, 6) == first


# ----------------------------------------------------------------------------- job side


def test_trial_reporter_outside_sweep_is_none() -> None:
    assert TrialReporter.from_config(OmegaConf.create({"x": 1})) is None


def test_trial_reporter_reports_and_prunes(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path}/r.db"
    study = optuna.create_study(study_name="r", storage=url)
    study.set_user_attr(
        "swifttrack_pruner", {"_target_": "optuna.pruners.ThresholdPruner", "upper": 10.0}
    )
    trial = study.ask()
    cfg = OmegaConf.create(
        {
            "optuna_trial": {
                "storage": url,
                "study_name": "r",
                "trial_id": trial._trial_id,
                "number": trial.number,
                "mlflow_parent_run_id": "abc",
            }
        }
    )
    reporter = TrialReporter.from_config(cfg)
    assert reporter is not None
    assert (reporter.number, reporter.study_name, reporter.mlflow_parent_run_id) == (0, "r", "abc")
    reporter.report(1.0, step=0)
    reporter.set_user_attr("mlflow_run_id", "child")
    with pytest.raises(optuna.TrialPruned):
        reporter.report(100.0, step=1)
    frozen = study.get_trials()[0]
    assert frozen.intermediate_values == {0: 1.0, 1: 100.0}
    assert frozen.user_attrs["mlflow_run_id"] == "child"


def test_hyperband_prunes_on_steps_and_says_where_and_why(tmp_path: Path) -> None:
    """Multi-fidelity: the resource is the optimizer step the reports carry; the pruned
    trial records the step, its value and a reason naming the pruner and its resource."""
    url = f"sqlite:///{tmp_path}/h.db"
    pruner_cfg = {
        "_target_": "optuna.pruners.SuccessiveHalvingPruner",
        "min_resource": 100,
        "reduction_factor": 3,
    }
    study = optuna.create_study(study_name="h", storage=url)
    study.set_user_attr("swifttrack_pruner", pruner_cfg)

    def reporter_for(trial):
        node = {"storage": url, "study_name": "h", "trial_id": trial._trial_id, "number": 0}
        return TrialReporter.from_config(OmegaConf.create({"optuna_trial": node}))

    for good in (3.0, 2.0, 1.0):  # each better than the last: promoted to step 300
        trial = study.ask()
        reporter = reporter_for(trial)
        for step in (100, 200, 300):
            reporter.report(good, step=step)
        study.tell(trial, good)
    trial = study.ask()
    reporter = reporter_for(trial)
    with pytest.raises(optuna.TrialPruned) as err:
        reporter.report(50.0, step=100)
    assert reporter.pruned["pruned_at_step"] == "100"
    reason = reporter.pruned["prune_reason"]
    assert "SuccessiveHalvingPruner" in reason and "min_resource=100" in reason
    assert "3 of 3 other trials better at that step" in reason and str(err.value) == reason
    frozen = study.get_trials()[-1]
    assert frozen.user_attrs["pruned_at_step"] == 100
    assert frozen.intermediate_values == {100: 50.0}


def test_search_path_plugin_adds_a_root_holding_only_the_sweeps_folder() -> None:
    from hydra._internal.config_search_path_impl import ConfigSearchPathImpl
    from hydra_plugins.swifttrack_sweeper.searchpath import SEARCH_ROOT

    search_path: ConfigSearchPath = ConfigSearchPathImpl()
    SwiftTrackSearchPathPlugin().manipulate_search_path(search_path)
    paths = [e.path for e in search_path.get_path()]
    assert (f"file://{SEARCH_ROOT}" in paths) == (PROJECT_ROOT / "sweeps").is_dir()
    assert f"file://{PROJECT_ROOT}" not in paths  # the whole checkout is never searched
    assert [p.name for p in SEARCH_ROOT.iterdir()] == ["sweeps"]
    assert (SEARCH_ROOT / "sweeps").resolve() == (PROJECT_ROOT / "sweeps").resolve()


# ----------------------------------------------------------------------------- sweeps


@pytest.mark.slow
def test_sweep_complete_pruned_fail_with_joblib(tmp_path: Path) -> None:
    """COMPLETE, one PRUNED (huge reports), one FAIL (NaN), one whose process died (FAIL,
    and its worker goes on in a new process); jobs in joblib processes. The failure-rate
    stop is raised out of the way: where trial 1's worker starts late, trials 2 and 3 FAIL
    before it is PRUNED, and 2 FAIL of 3 finished would stop the sweep at the default 0.5
    (seen once in CI; that stop has its own test below)."""
    proc = _run_sweep(
        tmp_path,
        "hydra/launcher=joblib",
        "hydra.sweeper.n_jobs=2",
        "hydra.sweeper.n_trials=6",
        "hydra.sweeper.max_failure_rate=0.9",
        "+hydra.sweeper.pruner.upper=100.0",
        "hydra.sweeper.pruner._target_=optuna.pruners.ThresholdPruner",
        "terrible_on=1",
        "nan_on=2",
        "die_on=3",
    )
    trials = _load(tmp_path).get_trials()
    states = {t.number: t.state for t in trials}
    assert states == {
        0: TrialState.COMPLETE,
        1: TrialState.PRUNED,
        2: TrialState.FAIL,
        3: TrialState.FAIL,
        4: TrialState.COMPLETE,
        5: TrialState.COMPLETE,
    }
    assert "non-finite" in trials[2].user_attrs[FAIL_REASON_ATTR]
    assert "launcher error" in trials[3].user_attrs[FAIL_REASON_ATTR]
    # The study ends with its tally, best trial, folder and the dashboard's command.
    said = proc.stdout + proc.stderr
    best = min((t for t in trials if t.state == TrialState.COMPLETE), key=lambda t: t.value)
    assert "Study 'toy' done: 6 trial(s) (COMPLETE 3, FAIL 2, PRUNED 1)." in said, said[-3000:]
    assert f"best     trial {best.number}: " in said
    assert f"optuna-dashboard sqlite:///{tmp_path}/optuna.db" in said
    # Jobs ran in other processes and reported through the storage.
    assert trials[0].user_attrs["job_pid"] != os.getpid()
    # Two at once on this machine: each took half the cores' threads (at least one).
    cores = os.cpu_count() or 1
    assert {t.user_attrs["train_threads"] for t in trials if "train_threads" in t.user_attrs} == {
        max(1, cores // 2)
    }
    assert trials[1].intermediate_values == {0: 1e6}
    sweep_dir = tmp_path / "multirun" / "toy"
    assert {p.name for p in sweep_dir.glob("trial_*")} == {f"trial_{i}" for i in range(6)}
    best = OmegaConf.load(sweep_dir / "best.yaml")
    assert best.value == min(t.value for t in trials if t.state == TrialState.COMPLETE)
    # Re-running the same command runs nothing more: n_trials is the study total.
    _run_sweep(tmp_path, "hydra.sweeper.n_trials=6", "nan_on=2")
    assert len(_load(tmp_path).get_trials()) == 6


@pytest.mark.slow
def test_a_free_worker_starts_the_next_trial_while_a_slow_one_runs(tmp_path: Path) -> None:
    """No idle workers: with 2 joblib workers and trial 0 slow, trials 1-3 run one after the
    other beside it (a batch of 2 would hold trial 2 until trial 0 had ended)."""
    proc = _run_sweep(
        tmp_path,
        "hydra/launcher=joblib",
        "hydra.sweeper.n_jobs=2",
        "hydra.sweeper.n_trials=4",
        "hydra.sweeper.heartbeat_interval=1",
        "hydra.sweeper.grace_period=60",
        "slow_on=0",
        "slow_s=12",
        *_parent_overrides(tmp_path),
    )
    trials = {t.number: t for t in _load(tmp_path).get_trials()}
    assert sorted(trials) == [0, 1, 2, 3]
    assert all(t.state == TrialState.COMPLETE for t in trials.values())
    slow = trials[0]
    for n in (1, 2, 3):
        assert trials[n].datetime_complete < slow.datetime_complete, n
    assert "worker utilisation" in proc.stderr + proc.stdout
    _, parent = _parent_run(tmp_path)
    assert 0.0 < parent.data.metrics["sweep/worker_utilisation"] <= 1.0


def test_cores_are_shared_among_the_workers_of_a_local_launcher(monkeypatch) -> None:
    from hydra_plugins.swifttrack_sweeper.workers import share_cores

    from swifttrack.sweeps_api import CONCURRENT_JOBS_ENV
    from swifttrack.training.speed import train_threads

    class JoblibLauncher: ...

    class SlurmLauncher: ...

    env: dict[str, str] = {}
    share_cores(SlurmLauncher(), 2, env)  # a cluster's jobs have machines of their own
    share_cores(JoblibLauncher(), 1, env)
    assert env == {}
    share_cores(JoblibLauncher(), 2, env)
    assert env == {CONCURRENT_JOBS_ENV: "2"}
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.setenv(CONCURRENT_JOBS_ENV, "2")
    assert train_threads(None) == 1 and train_threads(3) == 3  # set: as set
    monkeypatch.setenv(CONCURRENT_JOBS_ENV, "4")
    assert train_threads(None) == 1  # never below one
    monkeypatch.delenv(CONCURRENT_JOBS_ENV)
    assert train_threads(None) == 2  # alone (outside a Hydra job): every core


@pytest.mark.slow
def test_grid_sampler_study_ends_cleanly_after_its_last_point(tmp_path: Path) -> None:
    """GridSampler calls study.stop() after the last grid point, which raises outside
    study.optimize: the sweep still exits 0 with every point COMPLETE."""
    proc = _run_sweep(
        tmp_path,
        "hydra.sweeper.sampler._target_=optuna.samplers.GridSampler",
        "hydra.sweeper.n_trials=4",
        "x=0.0,1.0",
        "y=-1,0",
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    trials = _load(tmp_path).get_trials()
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 4
    assert {(t.params["x"], t.params["y"]) for t in trials} == {
        (0.0, -1), (0.0, 0), (1.0, -1), (1.0, 0),
    }  # fmt: skip


@pytest.mark.slow
def test_raise_counts_as_fail_and_failure_rate_stops_sweep(tmp_path: Path) -> None:
    proc = _run_sweep(
        tmp_path,
        "hydra.sweeper.n_trials=6",
        "hydra.sweeper.max_failure_rate=0.3",
        "raise_on=0",
        "nan_on=1",
        *_parent_overrides(tmp_path),
        check=False,
    )
    assert proc.returncode != 0
    assert "max_failure_rate=0.3" in proc.stderr
    _, parent = _parent_run(tmp_path)
    assert parent.info.status == "FAILED"
    assert "max_failure_rate=0.3" in parent.data.tags["failure_reason"]
    trials = _load(tmp_path).get_trials()
    assert len(trials) < 6
    assert trials[0].state == TrialState.FAIL
    assert "RuntimeError: injected failure in trial 0" in trials[0].user_attrs[FAIL_REASON_ATTR]
    assert not [t for t in trials if t.state == TrialState.RUNNING]


@pytest.mark.slow
@pytest.mark.parametrize(
    "launch", [(), ("hydra/launcher=joblib", "hydra.sweeper.n_jobs=2")], ids=["basic", "2_workers"]
)
def test_resume_after_sigkill_requeues_stale_trial(tmp_path: Path, launch: tuple) -> None:
    overrides = ("hydra.sweeper.n_trials=4", "slow_on=1", *launch)
    proc = subprocess.Popen(
        _sweep_cmd(tmp_path, *overrides),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=_env(),
    )
    deadline = time.monotonic() + SUBPROCESS_TIMEOUT_S
    try:
        while time.monotonic() < deadline:
            time.sleep(0.3)
            try:
                running = _load(tmp_path).get_trials(states=(TrialState.RUNNING,))
            except (KeyError, Exception):
                continue
            # Started: asked (RUNNING) and its parameters suggested, two writes apart; a
            # kill between them leaves a trial with no params, requeued as a fresh sample.
            if [t for t in running if t.number == 1 and t.params]:
                break
        else:
            raise AssertionError("trial 1 never started")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    killed = _load(tmp_path).get_trials()[1]
    assert killed.state == TrialState.RUNNING

    _run_sweep(tmp_path, *overrides)

    trials = _load(tmp_path).get_trials()
    assert not [t for t in trials if t.state == TrialState.RUNNING]
    stale = trials[1]
    assert stale.state == TrialState.FAIL and stale.user_attrs[STALE_ATTR] is True
    rerun = [t for t in trials if t.user_attrs.get(REQUEUED_FROM_ATTR) == 1]
    assert len(rerun) == 1 and rerun[0].params == stale.params
    assert rerun[0].state == TrialState.COMPLETE
    tally = Tally(trials)
    assert tally.finished == 4 and tally.by_state[TrialState.COMPLETE] == 4


@pytest.mark.slow
def test_sigterm_to_a_two_worker_sweep_ends_its_jobs_too(tmp_path: Path) -> None:
    """A stop request to the sweeper reaches the jobs in their own processes: none is left
    running (orphaned, training on), and the sweep ends by the signal."""
    pids = tmp_path / "pids"
    pids.mkdir()
    overrides = ("hydra/launcher=joblib", "hydra.sweeper.n_jobs=2", "hydra.sweeper.n_trials=4",
                 "slow_on=0", "slow_s=120", f"pid_dir={pids}")  # fmt: skip
    proc = subprocess.Popen(
        _sweep_cmd(tmp_path, *overrides),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=_env(),
    )
    deadline = time.monotonic() + SUBPROCESS_TIMEOUT_S
    try:
        while not (pids / "0.pid").exists():
            assert time.monotonic() < deadline and proc.poll() is None, "trial 0 never started"
            time.sleep(0.3)
        job = int((pids / "0.pid").read_text())
        proc.send_signal(signal.SIGTERM)
        said, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGTERM, said[-3000:]
    assert "passed on to the jobs in flight" in said
    gone = time.monotonic() + 30
    while Path(f"/proc/{job}").exists() and time.monotonic() < gone:
        time.sleep(0.2)
    assert not Path(f"/proc/{job}").exists(), "the slow trial's job is still running"


@pytest.mark.slow
def test_two_concurrent_sweeps_share_one_study(tmp_path: Path) -> None:
    overrides = ("hydra.sweeper.n_trials=6", "sleep_s=0.1")
    procs = [
        subprocess.Popen(
            _sweep_cmd(tmp_path, *overrides),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=_env(),
        )
        for _ in range(2)
    ]
    for proc in procs:
        _, err = proc.communicate(timeout=SUBPROCESS_TIMEOUT_S)
        assert proc.returncode == 0, err
    trials = _load(tmp_path).get_trials()
    numbers = [t.number for t in trials]
    assert len(numbers) == len(set(numbers))
    tally = Tally(trials)
    assert tally.finished == 6 and tally.running == 0 and tally.waiting == 0
    dirs = [t.user_attrs["output_dir"] for t in tally.counted]
    assert len(set(dirs)) == 6
    assert len({t.user_attrs["job_pid"] for t in tally.counted}) == 2


@pytest.mark.slow
def test_multi_objective_writes_pareto_front(tmp_path: Path) -> None:
    _run_sweep(
        tmp_path,
        "hydra.sweeper.n_trials=3",
        "multi=true",
        "epochs=1",
        "hydra.sweeper.direction=[minimize,maximize]",
        *_parent_overrides(tmp_path),
    )
    study = _load(tmp_path)
    assert len(study.directions) == 2
    front = OmegaConf.load(tmp_path / "multirun" / "toy" / "pareto_front.yaml")
    assert {r.number for r in front.trials} == {t.number for t in study.best_trials}
    # The parent run carries the front as a table and its size as a metric.
    client, parent = _parent_run(tmp_path)
    assert parent.data.metrics["pareto_front/size"] == len(study.best_trials)
    csv_path = client.download_artifacts(parent.info.run_id, "pareto_front.csv", str(tmp_path))
    rows = Path(csv_path).read_text().splitlines()
    assert rows[0] == "number,value_0,value_1,params.x,params.y"
    assert len(rows) == 1 + len(study.best_trials)


def test_naming_the_metrics_warns_nothing() -> None:
    """set_metric_names (what optuna-dashboard reads) is experimental in Optuna: a sweep
    names its objectives without printing an ExperimentalWarning."""
    import types
    import warnings

    from hydra_plugins.swifttrack_sweeper import sweeper as sweeper_module

    study = optuna.create_study(directions=["minimize", "maximize"])
    fake = types.SimpleNamespace(
        config=OmegaConf.create({"objective": ["d10f/add", "d10f/iou"]}),
        params={},
        directions=["minimize", "maximize"],
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sweeper_module.SwiftTrackOptunaSweeper._name_metrics(fake, study)
    assert not [w for w in caught if issubclass(w.category, optuna.exceptions.ExperimentalWarning)]
    assert study.metric_names == ["d10f/add", "d10f/iou"]


@pytest.mark.slow
def test_optuna_dashboard_lists_study(tmp_path: Path) -> None:
    _run_sweep(tmp_path, "hydra.sweeper.n_trials=2", "epochs=1")
    port = _free_port()
    dashboard = subprocess.Popen(
        [
            str(Path(sys.executable).parent / "optuna-dashboard"),
            f"sqlite:///{tmp_path}/optuna.db",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 30
        while True:
            try:
                with urllib.request.urlopen(f"{base}/api/studies", timeout=2) as resp:
                    studies = json.load(resp)["study_summaries"]
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)
        (study,) = [s for s in studies if s["study_name"] == "toy"]
        with urllib.request.urlopen(f"{base}/api/studies/{study['study_id']}", timeout=5) as resp:
            detail = json.load(resp)
        assert [t["number"] for t in detail["trials"]] == [0, 1]
        assert all(t["state"] == "Complete" for t in detail["trials"])
        assert all(math.isfinite(t["values"][0]) for t in detail["trials"])
    finally:
        dashboard.terminate()
        dashboard.wait(timeout=10)


@pytest.mark.slow
def test_mlflow_parent_run_created_once_and_passed_to_jobs(tmp_path: Path) -> None:
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    mlflow_overrides = (
        "hydra.sweeper.mlflow_parent=true",
        f"hydra.sweeper.mlflow_tracking_uri='{uri}'",
        "hydra.sweeper.mlflow_experiment=toy_exp",
        "epochs=1",
    )
    _run_sweep(tmp_path, "hydra.sweeper.n_trials=2", *mlflow_overrides)
    study = _load(tmp_path)
    run_id = study.user_attrs["mlflow_parent_run_id"]
    assert [t.user_attrs["seen_parent"] for t in study.trials] == [run_id, run_id]
    client = MlflowClient(tracking_uri=uri)
    run = client.get_run(run_id)
    assert run.info.run_name == "toy"
    assert client.get_experiment(run.info.experiment_id).name == "toy_exp"
    # Settings as params; the best value and params as the study goes.
    assert run.info.status == "FINISHED"
    assert run.data.params["sampler"] == "optuna.samplers.RandomSampler"
    assert "space/x" in run.data.params
    best = study.best_trial
    assert run.data.metrics["best/value"] == pytest.approx(best.value)
    assert run.data.metrics["best/x"] == pytest.approx(best.params["x"])
    assert run.data.metrics["trials/complete"] == 2
    history = client.get_metric_history(run_id, "best/value")
    assert [h.step for h in history] == [1, 2]
    # A resumed (bigger) study reuses the parent run.
    _run_sweep(tmp_path, "hydra.sweeper.n_trials=3", *mlflow_overrides)
    study = _load(tmp_path)
    assert study.user_attrs["mlflow_parent_run_id"] == run_id
    assert study.trials[2].user_attrs["seen_parent"] == run_id


def test_hydra_discovers_search_path_plugin(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(APP), "--info", "searchpath"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
        env=_env(),
    )
    assert proc.returncode == 0, proc.stderr
    assert ("swifttrack-sweeps" in proc.stdout) == (PROJECT_ROOT / "sweeps").is_dir()


def test_schema_race_retries_only_a_concurrent_create_of_the_same_schema():
    """PostgreSQL: two workers' ``CREATE TYPE studydirection`` on a fresh database (seen in CI)."""
    from sqlalchemy.exc import IntegrityError, OperationalError, ProgrammingError

    class PgError(Exception):
        def __init__(self, sqlstate: str) -> None:
            super().__init__(sqlstate)
            self.sqlstate = sqlstate

    def prog(code: str) -> ProgrammingError:
        return ProgrammingError("CREATE TYPE studydirection ...", {}, PgError(code))

    assert schema_race(prog("42710")) and schema_race(prog("42P07"))
    assert not schema_race(prog("42501"))  # insufficient_privilege: a real error
    assert schema_race(IntegrityError("INSERT", {}, Exception()))
    assert schema_race(OperationalError("INSERT", {}, Exception()))


def _imported_modules(path: Path) -> set[str]:
    """Every module named by an ``import`` / ``from ... import`` in one source file."""
    import ast

    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
    return names


def test_plugin_and_app_depend_one_way_through_the_sweeps_api():
    """The plugin imports swifttrack.sweeps_api and no other swifttrack module; the app never
    imports the plugin."""
    plugin = PROJECT_ROOT / "hydra_plugins" / "swifttrack_sweeper"
    used = {
        name
        for path in plugin.glob("*.py")
        for name in _imported_modules(path)
        if name == "swifttrack" or name.startswith("swifttrack.")
    }
    assert used == {"swifttrack.sweeps_api"}
    app = PROJECT_ROOT / "src" / "swifttrack"
    into_plugin = {
        str(path.relative_to(app))
        for path in app.rglob("*.py")
        if any(n.startswith("hydra_plugins") for n in _imported_modules(path))
    }
    assert into_plugin == set()


@pytest.mark.filterwarnings("ignore:Heartbeat of storage")  # ask/tell, as the sweeper does
def test_a_trial_killed_before_its_first_heartbeat_is_stale(tmp_path: Path) -> None:
    """A sweep killed between ``study.ask`` and the trial's first heartbeat leaves a RUNNING
    trial with no heartbeat row, which Optuna's own stale check skips: it must still go
    stale after the grace period (or a resumed sweep waits on it for ever)."""
    from hydra_plugins.swifttrack_sweeper import lifecycle

    storage = optuna.storages.RDBStorage(
        f"sqlite:///{tmp_path}/optuna.db", heartbeat_interval=60, grace_period=120
    )
    study = optuna.create_study(storage=storage, study_name="race")
    orphan = study.ask()  # RUNNING, never beaten: the kill came before HeartbeatThread.add
    beaten = study.ask()
    storage.record_heartbeat(beaten._trial_id)
    assert lifecycle._stale_trial_ids(study, 3600.0) == []  # within the grace period
    time.sleep(0.05)
    # Past the grace period: the never-beaten trial is stale, the beaten one is not (its
    # heartbeat is fresh by the storage's own 120 s).
    assert lifecycle._stale_trial_ids(study, 0.01) == [orphan._trial_id]
    assert lifecycle.fail_and_requeue_stale(study, 0.01, lambda *a: None) == 1
    assert study.get_trials()[0].state == optuna.trial.TrialState.FAIL
