"""Cluster set-up against real servers: Optuna on PostgreSQL, an MLflow tracking server on
PostgreSQL with proxied artifacts, several workers, the submitit_local launcher, and no
database password in anything saved or logged.

PostgreSQL comes from ``SWIFTTRACK_TEST_PG`` (``postgresql+psycopg://user:pw@127.0.0.1:PORT/db``,
a role with CREATEDB); ``bash .ci/run`` starts one with ``scripts/pg_local.sh``. Each test makes
its own databases. The MLflow server is started here on a free loopback port.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import optuna
import pytest
from hydra_plugins.swifttrack_sweeper.sweeper import REQUEUED_FROM_ATTR, STALE_ATTR, Tally
from mlflow.entities import ViewType
from optuna.trial import TrialState
from sqlalchemy.engine import make_url

from swifttrack.testing.services import PG_ENV, MlflowServer, fresh_db, worker_env

APP = Path(__file__).parent / "sweeper_app" / "app.py"
SKIP_REASON = (
    f"{PG_ENV} is not set: no PostgreSQL to test against. Start one with "
    "`scripts/pg_local.sh start && . /tmp/swifttrack-pg-$(id -un)/env` (bash .ci/run does)."
)

pytestmark = pytest.mark.slow


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def pg_url() -> str:
    """The admin DSN of the test PostgreSQL (skips the module when absent)."""
    dsn = os.environ.get(PG_ENV)
    if not dsn:
        pytest.skip(SKIP_REASON)
    pytest.importorskip("psycopg", reason="psycopg is missing: pip install -e '.[cluster]'")
    return dsn


def _password(pg_url: str) -> str:
    password = make_url(pg_url).password
    assert password and len(password) >= 8, "the test role needs a real password"
    return str(password)


@pytest.fixture(scope="module")
def mlflow_server(pg_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A real ``mlflow server`` on PostgreSQL, artifacts proxied, on a free loopback port."""
    server = MlflowServer(fresh_db(pg_url, "st_mlflow"), tmp_path_factory.mktemp("mlflow_server"))
    server.start()
    try:
        yield server.uri
    finally:
        server.stop()


def _cmd(tmp_path: Path, storage: str, *overrides: str) -> list[str]:
    return [
        sys.executable,
        str(APP),
        "-m",
        f"hydra.sweeper.storage={storage}",
        f"hydra.sweep.dir={tmp_path}/multirun",
        "hydra.sweeper.mlflow_parent=true",
        "mlflow=true",
        *overrides,
    ]


def _shared_study(
    pg_url: str, mlflow_server: str, tmp_path: Path, tag: str, *overrides: str
) -> tuple[str, str, dict[str, str], list[str]]:
    """A fresh study database, an experiment ``<tag>_<hex>``, the workers' environment (the
    storage URL in ``SWIFTTRACK_OPTUNA_STORAGE`` only) and their command line."""
    storage = fresh_db(pg_url, "st_optuna")
    experiment = f"{tag}_{uuid.uuid4().hex[:6]}"
    env = worker_env(mlflow_server, SWIFTTRACK_OPTUNA_STORAGE=storage)
    cmd = _cmd(
        tmp_path,
        "'${oc.env:SWIFTTRACK_OPTUNA_STORAGE}'",
        f"hydra.sweeper.mlflow_experiment={experiment}",
        f"mlflow_experiment={experiment}",
        *overrides,
    )
    return storage, experiment, env, cmd


def _child_runs(client, experiment: str) -> list:
    exp = client.get_experiment_by_name(experiment)
    assert exp is not None, f"no MLflow experiment {experiment!r}"
    runs = client.search_runs([exp.experiment_id], max_results=1000)
    return [r for r in runs if r.data.tags.get("swifttrack.role") != "optuna_parent"]


def _check_trials_and_runs(study: optuna.Study, client, experiment: str, n: int) -> None:
    """n counted trials, unique numbers, each COMPLETE trial exactly one run, linked both ways."""
    trials = study.get_trials()
    numbers = [t.number for t in trials]
    assert len(numbers) == len(set(numbers))
    tally = Tally(trials)
    assert (tally.finished, tally.running, tally.waiting) == (n, 0, 0), tally.summary()
    parent = study.user_attrs["mlflow_parent_run_id"]
    runs = {r.info.run_id: r for r in _child_runs(client, experiment)}
    complete = [t for t in tally.counted if t.state == TrialState.COMPLETE]
    assert len(complete) == n
    for t in complete:
        run = runs[t.user_attrs["mlflow_run_id"]]
        assert run.data.tags["optuna_trial"] == str(t.number)
        assert run.data.tags["optuna_study"] == study.study_name
        assert run.data.tags["mlflow.parentRunId"] == parent
        assert run.info.status == "FINISHED"
        assert float(run.data.params["x"]) == pytest.approx(t.params["x"])
        assert run.data.metrics["value"] == pytest.approx(t.value)
    per_trial = [r.data.tags["optuna_trial"] for r in runs.values()]
    assert sorted(per_trial) == sorted({*per_trial}), "a trial number has two MLflow runs"
    assert not [r for r in runs.values() if r.info.status == "RUNNING"]
    assert client.get_run(parent).info.status == "FINISHED"
    # One parent run a study, deleted ones included (the study's creator makes it alone).
    exp = client.get_experiment_by_name(experiment)
    parents = client.search_runs(
        [exp.experiment_id],
        filter_string="tags.`swifttrack.role` = 'optuna_parent'",
        run_view_type=ViewType.ALL,
    )
    assert [r.info.run_id for r in parents] == [parent]


# ----------------------------------------------------------------------------- tests


def test_three_workers_share_one_postgres_study(
    pg_url: str, mlflow_server: str, tmp_path: Path
) -> None:
    """Three processes, one study on PostgreSQL (password from the environment), 9 trials."""
    from mlflow.tracking import MlflowClient

    storage, experiment, env, cmd = _shared_study(
        pg_url, mlflow_server, tmp_path, "three", "hydra.sweeper.n_trials=9", "sleep_s=0.2"
    )
    procs = [
        subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        for _ in range(3)
    ]
    for proc in procs:
        out, err = proc.communicate(timeout=150)
        assert proc.returncode == 0, err[-3000:]
    study = optuna.load_study(study_name="toy", storage=storage)
    client = MlflowClient(tracking_uri=mlflow_server)
    _check_trials_and_runs(study, client, experiment, 9)
    # Over the trials that ran: a racing worker may leave a discarded (never launched) one.
    ran = Tally(study.trials).counted
    assert len({t.user_attrs["job_pid"] for t in ran}) == 3, "a worker did nothing"


def test_submitit_local_study_keeps_the_password_out(
    pg_url: str, mlflow_server: str, tmp_path: Path
) -> None:
    """submitit_local end to end; the password given ON THE COMMAND LINE is saved nowhere.

    The worst case: a password-bearing URL as a Hydra override. The sweeper masks it in the
    master config (hence in every job's .hydra/hydra.yaml and multirun.yaml), hands the jobs a
    masked URL (their overrides.yaml, config.yaml, MLflow params, the launcher's log) and
    gives the full one to its child processes through SWIFTTRACK_OPTUNA_STORAGE.
    """
    from mlflow.tracking import MlflowClient

    storage = fresh_db(pg_url, "st_optuna")
    password = _password(storage)
    experiment = f"submitit_{uuid.uuid4().hex[:6]}"
    proc = subprocess.run(
        _cmd(
            tmp_path,
            f"'{storage}'",
            "hydra/launcher=submitit_local",
            "hydra.launcher.timeout_min=5",
            "hydra.sweeper.n_trials=3",
            "hydra.sweeper.n_jobs=2",
            f"hydra.sweeper.mlflow_experiment={experiment}",
            f"mlflow_experiment={experiment}",
            "epochs=2",
        ),
        capture_output=True,
        text=True,
        timeout=150,
        env=worker_env(mlflow_server),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    study = optuna.load_study(study_name="toy", storage=storage)
    client = MlflowClient(tracking_uri=mlflow_server)
    _check_trials_and_runs(study, client, experiment, 3)
    sweep_dir = tmp_path / "multirun" / "toy"
    # The jobs ran in submitit's processes and wrote their Hydra folders.
    assert list((tmp_path / "multirun").glob(".submitit/*/*_result.pkl"))
    assert all(t.user_attrs["job_pid"] != os.getpid() for t in study.trials)
    saved = sweep_dir / "trial_0" / ".hydra"
    for name in ("config.yaml", "hydra.yaml", "overrides.yaml"):
        assert (saved / name).is_file()
    assert ":***@" in (saved / "overrides.yaml").read_text()
    assert ":***@" in (sweep_dir / "multirun.yaml").read_text()

    leaks = [str(p) for p in tmp_path.rglob("*") if p.is_file() and password in _bytes(p)]
    assert not leaks, f"password found in {leaks}"
    assert password not in proc.stdout + proc.stderr
    for run in _child_runs(client, experiment) + [
        client.get_run(study.user_attrs["mlflow_parent_run_id"])
    ]:
        assert password not in repr(run.data.params) + repr(run.data.tags)
    assert all(password not in repr(t.user_attrs) for t in study.trials)


def _bytes(path: Path) -> str:
    return path.read_bytes().decode("latin-1")


def test_killed_worker_noticed_by_another_and_trial_rerun(
    pg_url: str, mlflow_server: str, tmp_path: Path
) -> None:
    """SIGKILL a worker mid-trial: the other worker's sweeper fails it after the grace period,
    re-runs its params, and ends the killed trial's MLflow run KILLED."""
    from mlflow.tracking import MlflowClient

    storage, experiment, env, cmd = _shared_study(
        pg_url, mlflow_server, tmp_path, "kill", "hydra.sweeper.n_trials=4", "slow_on=0",
        "sleep_s=0.3",
    )  # fmt: skip
    victim = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    other = None
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            time.sleep(0.3)
            try:
                trials = optuna.load_study(study_name="toy", storage=storage).get_trials()
            except KeyError:
                continue
            if trials and trials[0].state == TrialState.RUNNING and trials[0].user_attrs:
                break
        else:
            raise AssertionError("trial 0 never started its MLflow run")
        other = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env
        )
        time.sleep(1.0)
    finally:
        victim.send_signal(signal.SIGKILL)
        victim.wait()
    assert other is not None
    _, err = other.communicate(timeout=120)
    assert other.returncode == 0, err[-3000:]

    study = optuna.load_study(study_name="toy", storage=storage)
    killed = study.trials[0]
    assert killed.state == TrialState.FAIL and killed.user_attrs[STALE_ATTR] is True
    (rerun,) = [t for t in study.trials if t.user_attrs.get(REQUEUED_FROM_ATTR) == 0]
    assert rerun.state == TrialState.COMPLETE and rerun.params == killed.params
    client = MlflowClient(tracking_uri=mlflow_server)
    run = client.get_run(killed.user_attrs["mlflow_run_id"])
    assert run.info.status == "KILLED"
    assert "stale" in run.data.tags["end_reason"]
    assert not [r for r in _child_runs(client, experiment) if r.info.status == "RUNNING"]
    assert Tally(study.trials).finished == 4


def test_pg_local_script_is_loopback_only() -> None:
    """scripts/pg_local.sh binds 127.0.0.1 and never echoes the password."""
    text = (Path(__file__).parents[1] / "scripts" / "pg_local.sh").read_text()
    assert 'PG_LOCAL_LISTEN="${PG_LOCAL_LISTEN:-127.0.0.1}"' in text
    assert "listen_addresses=$PG_LOCAL_LISTEN" in text
    assert "scram-sha-256" in text
    assert shutil.which("bash")
