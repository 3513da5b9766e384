"""Fault soak: workers SIGKILLed at random moments and an MLflow server restart mid-sweep.

Runs one study of the toy app (``tests/sweeper_app``) on PostgreSQL with ``--workers`` sweep
processes logging to a real ``mlflow server`` (PostgreSQL backend, proxied artifacts), all on
127.0.0.1. Every 1.5-4 s a random worker gets SIGKILL and is started again, ``--kills`` times;
after half the kills the MLflow server is stopped and started again. Then it waits for the
study total and prints what happened. Bounded: ``--max-minutes`` stops everything.

    scripts/pg_local.sh start && . /tmp/swifttrack-pg-$(id -un)/env
    .venv/bin/python benchmarks/soak_faults.py --workers 3 --trials 30 --kills 10

Needs ``SWIFTTRACK_TEST_PG`` (a role allowed to CREATE DATABASE); prints figures, asserts nothing
about time. Exit status 1 if a must-be-zero figure is not zero.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from swifttrack.testing.services import PG_ENV, MlflowServer, fresh_db, worker_env

ROOT = Path(__file__).resolve().parents[1]
APP = ROOT / "tests" / "sweeper_app" / "app.py"
EXPERIMENT = "soak"


def _worker_cmd(work: Path, n_trials: int) -> list[str]:
    """One sweep worker of the toy app's study, logging to the soak's MLflow experiment."""
    return [
        sys.executable,
        str(APP),
        "-m",
        "hydra.sweeper.storage='${oc.env:SWIFTTRACK_OPTUNA_STORAGE}'",
        f"hydra.sweep.dir={work}/multirun",
        f"hydra.sweeper.n_trials={n_trials}",
        "hydra.sweeper.max_failure_rate=1.0",
        "hydra.sweeper.mlflow_parent=true",
        f"hydra.sweeper.mlflow_experiment={EXPERIMENT}",
        "mlflow=true",
        f"mlflow_experiment={EXPERIMENT}",
        "epochs=4",
        "sleep_s=0.25",
    ]


class Soak:
    """One soak: the study's database, the MLflow server, the workers, and what was seen.

    Args:
        args: The command-line arguments.
        pg_url: Admin DSN of the PostgreSQL (``SWIFTTRACK_TEST_PG``).
    """

    def __init__(self, args: argparse.Namespace, pg_url: str) -> None:
        self.args = args
        self.rng = random.Random(args.seed)
        self.work = Path(tempfile.mkdtemp(prefix="swifttrack-soak-"))
        self.storage = fresh_db(pg_url, "soak_optuna")
        self.server = MlflowServer(fresh_db(pg_url, "soak_mlflow"), self.work)
        self.t_start = time.monotonic()
        self.deadline = self.t_start + 60 * args.max_minutes
        self.env: dict[str, str] = {}
        self.workers: list[subprocess.Popen] = []
        self.n_starts = 0
        self.kills = self.killed_mid_trial = 0
        self.restart_s: float | None = None
        #: Trial number -> value of every trial once seen COMPLETE (must never change).
        self.seen_complete: dict[int, float] = {}

    def _stamp(self) -> str:
        return f"[{time.monotonic() - self.t_start:6.1f} s]"

    def start(self) -> None:
        """Start the MLflow server and the workers."""
        up_s = self.server.start()
        print(f"work dir {self.work}; mlflow server up in {up_s:.1f} s at {self.server.uri}")
        self.env = worker_env(self.server.uri, SWIFTTRACK_OPTUNA_STORAGE=self.storage)
        self.workers = [self.spawn(i) for i in range(self.args.workers)]

    def spawn(self, i: int) -> subprocess.Popen:
        self.n_starts += 1
        log = open(self.work / f"worker_{i}.log", "a")  # noqa: SIM115 - child keeps it
        cmd = _worker_cmd(self.work, self.args.trials)
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env)

    def load(self):
        """The study, or None before a worker created it."""
        import optuna

        try:
            return optuna.load_study(study_name="toy", storage=self.storage)
        except KeyError:
            return None

    def observe(self):
        """Record the COMPLETE trials' values; return the study (None before it exists)."""
        from optuna.trial import TrialState

        study = self.load()
        if study is not None:
            for t in study.get_trials(states=(TrialState.COMPLETE,)):
                self.seen_complete[t.number] = t.value
        return study

    def total_reached(self, study) -> bool:
        from hydra_plugins.swifttrack_sweeper.sweeper import Tally

        return study is not None and Tally(study.get_trials()).finished >= self.args.trials

    def kill_and_restart(self) -> None:
        """Every 1.5-4 s SIGKILL a random worker and start it again; restart the MLflow
        server once, after half the kills."""
        while self.kills < self.args.kills and time.monotonic() < self.deadline:
            time.sleep(self.rng.uniform(1.5, 4.0))
            self.observe()
            study = self.load()
            if self.total_reached(study):
                break
            i = self.rng.randrange(len(self.workers))
            if self.workers[i].poll() is None:
                self._kill(i, study)
            self.workers[i] = self.spawn(i)
            if self.kills == self.args.kills // 2 and self.restart_s is None:
                self._restart_server()

    def _kill(self, i: int, study) -> None:
        from optuna.trial import TrialState

        running = study is not None and bool(
            study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
        )
        self.workers[i].send_signal(signal.SIGKILL)
        self.workers[i].wait()
        self.kills += 1
        self.killed_mid_trial += int(running)
        print(f"{self._stamp()} SIGKILL worker {i} (kill {self.kills})")

    def _restart_server(self) -> None:
        self.server.stop()
        time.sleep(2.0)
        self.restart_s = self.server.start()
        print(f"{self._stamp()} MLflow server restarted: down {self.restart_s + 2.0:.1f} s")

    def wait_for_total(self) -> None:
        """Let the study finish; restart workers that died on their own (e.g. the outage)."""
        while time.monotonic() < self.deadline:
            self.observe()
            done = self.total_reached(self.load())
            if done and all(w.poll() is not None for w in self.workers):
                break
            for i, w in enumerate(self.workers):
                if w.poll() is not None and not done:
                    print(f"worker {i} exited {w.returncode} before the total; restarted")
                    self.workers[i] = self.spawn(i)
            time.sleep(1.0)

    def kill_all(self) -> None:
        for w in self.workers:
            if w.poll() is None:
                w.send_signal(signal.SIGKILL)
                w.wait()


def _trial_figures(soak: Soak, study) -> dict:
    """What the study's trials show after the soak."""
    from hydra_plugins.swifttrack_sweeper.sweeper import REQUEUED_FROM_ATTR, STALE_ATTR, Tally
    from optuna.trial import TrialState

    trials = study.get_trials()
    tally = Tally(trials)
    by_number = {t.number: t for t in trials}
    stale = [t for t in trials if t.user_attrs.get(STALE_ATTR)]
    reruns = {
        t.user_attrs.get(REQUEUED_FROM_ATTR): t
        for t in trials
        if REQUEUED_FROM_ATTR in t.user_attrs
    }
    return {
        "tally": tally,
        "stale": len(stale),
        "rerun_ok": sum(
            1 for t in stale if t.number in reruns and reruns[t.number].state.is_finished()
        ),
        "left_running": sum(1 for t in trials if t.state == TrialState.RUNNING),
        "lost": sum(
            1
            for n, v in soak.seen_complete.items()
            if by_number[n].state != TrialState.COMPLETE or by_number[n].value != v
        ),
        "dup_numbers": len(trials) - len({t.number for t in trials}),
        "complete": [t for t in tally.counted if t.state == TrialState.COMPLETE],
        "other_fails": [t for t in tally.counted if t.state == TrialState.FAIL],
    }


def _run_figures(soak: Soak, complete: list) -> dict:
    """What the MLflow server shows after the soak: the trials' child runs by status."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=soak.server.uri)
    exp = client.get_experiment_by_name(EXPERIMENT)
    runs = client.search_runs([exp.experiment_id], max_results=5000)
    children = [r for r in runs if r.data.tags.get("swifttrack.role") != "optuna_parent"]
    by_status: dict[str, int] = {}
    for r in children:
        by_status[r.info.status] = by_status.get(r.info.status, 0) + 1
    run_ids = {r.info.run_id: r for r in children}
    return {
        "runs_running": sum(1 for r in children if r.info.status == "RUNNING"),
        "by_status": by_status,
        "complete_without_run": sum(
            1
            for t in complete
            if t.user_attrs.get("mlflow_run_id") not in run_ids
            or run_ids[t.user_attrs["mlflow_run_id"]].info.status != "FINISHED"
        ),
    }


def _report(soak: Soak, f: dict, wall: float) -> int:
    """Print the figures; 1 if a must-be-zero figure is not zero or the total was missed."""
    from optuna.trial import TrialState

    args, tally = soak.args, f["tally"]
    restart = f"{soak.restart_s + 2:.1f} s" if soak.restart_s else "no"
    print(f"\nsoak: {args.workers} workers, study total {args.trials}, wall {wall:.0f} s")
    print(
        f"worker SIGKILLs                       {soak.kills} "
        f"({soak.killed_mid_trial} with trials in flight)"
    )
    print(f"worker starts                         {soak.n_starts}")
    print(f"MLflow server restart (down)          {restart}")
    print(f"trials completed                      {tally.by_state[TrialState.COMPLETE]}")
    n_pruned = tally.by_state[TrialState.PRUNED]
    print(f"trials pruned / failed (counted)      {n_pruned} / {len(f['other_fails'])}")
    print(f"trials failed by kills (stale)        {f['stale']}")
    print(f"  ... of which re-run                 {f['rerun_ok']}")
    print(f"trials left RUNNING                   {f['left_running']}   (must be 0)")
    print(f"completed trials lost                 {f['lost']}   (must be 0)")
    print(f"duplicate trial numbers               {f['dup_numbers']}   (must be 0)")
    print(f"COMPLETE trials w/o FINISHED run      {f['complete_without_run']}   (must be 0)")
    print(f"MLflow runs left RUNNING              {f['runs_running']}   (must be 0)")
    print(f"MLflow child runs by status           {f['by_status']}")
    print(f"study total reached                   {tally.finished} / {args.trials}")
    for t in f["other_fails"]:
        print(f"  FAIL trial {t.number}: {t.user_attrs.get('fail_reason')}")
    zeros = ("left_running", "lost", "dup_numbers", "complete_without_run", "runs_running")
    bad = any(f[k] for k in zeros) or tally.finished < args.trials
    return 1 if bad else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=3)
    parser.add_argument("--trials", type=int, default=30, help="study total")
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--max-minutes", type=float, default=12.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    pg = os.environ.get(PG_ENV)
    if not pg:
        print(f"{PG_ENV} is not set: scripts/pg_local.sh start && . <dir>/env")
        return 2
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sys.stdout.reconfigure(line_buffering=True)
    soak = Soak(args, pg)
    soak.start()
    try:
        soak.kill_and_restart()
        soak.wait_for_total()
    finally:
        soak.kill_all()
    wall = time.monotonic() - soak.t_start
    study = soak.observe()
    assert study is not None
    figures = _trial_figures(soak, study)
    figures.update(_run_figures(soak, figures["complete"]))
    soak.server.stop()
    return _report(soak, figures, wall)


if __name__ == "__main__":
    sys.exit(main())
