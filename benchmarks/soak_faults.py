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
    rng = random.Random(args.seed)
    import optuna
    from hydra_plugins.swifttrack_sweeper.sweeper import REQUEUED_FROM_ATTR, STALE_ATTR, Tally
    from mlflow.tracking import MlflowClient
    from optuna.trial import TrialState

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    work = Path(tempfile.mkdtemp(prefix="swifttrack-soak-"))
    storage = fresh_db(pg, "soak_optuna")
    server = MlflowServer(fresh_db(pg, "soak_mlflow"), work)
    t_start = time.monotonic()
    deadline = t_start + 60 * args.max_minutes
    sys.stdout.reconfigure(line_buffering=True)
    print(f"work dir {work}; mlflow server up in {server.start():.1f} s at {server.uri}")
    experiment = "soak"
    env = worker_env(server.uri, SWIFTTRACK_OPTUNA_STORAGE=storage)
    cmd = [
        sys.executable,
        str(APP),
        "-m",
        "hydra.sweeper.storage='${oc.env:SWIFTTRACK_OPTUNA_STORAGE}'",
        f"hydra.sweep.dir={work}/multirun",
        f"hydra.sweeper.n_trials={args.trials}",
        "hydra.sweeper.max_failure_rate=1.0",
        "hydra.sweeper.mlflow_parent=true",
        f"hydra.sweeper.mlflow_experiment={experiment}",
        "mlflow=true",
        f"mlflow_experiment={experiment}",
        "epochs=4",
        "sleep_s=0.25",
    ]
    n_starts = 0

    def spawn(i: int) -> subprocess.Popen:
        nonlocal n_starts
        n_starts += 1
        log = open(work / f"worker_{i}.log", "a")  # noqa: SIM115 - child keeps it
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)

    def load() -> optuna.Study | None:
        try:
            return optuna.load_study(study_name="toy", storage=storage)
        except KeyError:
            return None

    seen_complete: dict[int, float] = {}

    def observe() -> None:
        study = load()
        if study is not None:
            for t in study.get_trials(states=(TrialState.COMPLETE,)):
                seen_complete[t.number] = t.value

    workers = [spawn(i) for i in range(args.workers)]
    kills = killed_mid_trial = 0
    restart_s = None
    try:
        while kills < args.kills and time.monotonic() < deadline:
            time.sleep(rng.uniform(1.5, 4.0))
            observe()
            study = load()
            if study is not None and Tally(study.get_trials()).finished >= args.trials:
                break
            i = rng.randrange(len(workers))
            if workers[i].poll() is None:
                running = study is not None and bool(
                    study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
                )
                workers[i].send_signal(signal.SIGKILL)
                workers[i].wait()
                kills += 1
                killed_mid_trial += int(running)
                print(f"[{time.monotonic() - t_start:6.1f} s] SIGKILL worker {i} (kill {kills})")
            workers[i] = spawn(i)
            if kills == args.kills // 2 and restart_s is None:
                server.stop()
                time.sleep(2.0)
                restart_s = server.start()
                print(
                    f"[{time.monotonic() - t_start:6.1f} s] MLflow server restarted: down "
                    f"{restart_s + 2.0:.1f} s"
                )
        # Let the study finish; restart workers that died on their own (e.g. the outage).
        while time.monotonic() < deadline:
            observe()
            study = load()
            done = study is not None and Tally(study.get_trials()).finished >= args.trials
            if done and all(w.poll() is not None for w in workers):
                break
            for i, w in enumerate(workers):
                if w.poll() is not None and not done:
                    print(f"worker {i} exited {w.returncode} before the total; restarted")
                    workers[i] = spawn(i)
            time.sleep(1.0)
    finally:
        for w in workers:
            if w.poll() is None:
                w.send_signal(signal.SIGKILL)
                w.wait()
    wall = time.monotonic() - t_start
    observe()
    study = load()
    assert study is not None
    trials = study.get_trials()
    tally = Tally(trials)
    by_number = {t.number: t for t in trials}
    stale = [t for t in trials if t.user_attrs.get(STALE_ATTR)]
    reruns = {
        t.user_attrs.get(REQUEUED_FROM_ATTR): t
        for t in trials
        if REQUEUED_FROM_ATTR in t.user_attrs
    }
    rerun_ok = sum(1 for t in stale if t.number in reruns and reruns[t.number].state.is_finished())
    left_running = sum(1 for t in trials if t.state == TrialState.RUNNING)
    lost = sum(
        1
        for n, v in seen_complete.items()
        if by_number[n].state != TrialState.COMPLETE or by_number[n].value != v
    )
    dup_numbers = len(trials) - len({t.number for t in trials})
    client = MlflowClient(tracking_uri=server.uri)
    exp = client.get_experiment_by_name(experiment)
    runs = client.search_runs([exp.experiment_id], max_results=5000)
    children = [r for r in runs if r.data.tags.get("swifttrack.role") != "optuna_parent"]
    runs_running = sum(1 for r in children if r.info.status == "RUNNING")
    by_status: dict[str, int] = {}
    for r in children:
        by_status[r.info.status] = by_status.get(r.info.status, 0) + 1
    run_ids = {r.info.run_id: r for r in children}
    complete = [t for t in tally.counted if t.state == TrialState.COMPLETE]
    complete_without_run = sum(
        1
        for t in complete
        if t.user_attrs.get("mlflow_run_id") not in run_ids
        or run_ids[t.user_attrs["mlflow_run_id"]].info.status != "FINISHED"
    )
    other_fails = [t for t in tally.counted if t.state == TrialState.FAIL]
    server.stop()

    print(f"\nsoak: {args.workers} workers, study total {args.trials}, wall {wall:.0f} s")
    print(
        f"worker SIGKILLs                       {kills} ({killed_mid_trial} with trials in flight)"
    )
    print(f"worker starts                         {n_starts}")
    print(
        f"MLflow server restart (down)          {'%.1f s' % (restart_s + 2) if restart_s else 'no'}"
    )
    print(f"trials completed                      {tally.by_state[TrialState.COMPLETE]}")
    n_pruned = tally.by_state[TrialState.PRUNED]
    print(f"trials pruned / failed (counted)      {n_pruned} / {len(other_fails)}")
    print(f"trials failed by kills (stale)        {len(stale)}")
    print(f"  ... of which re-run                 {rerun_ok}")
    print(f"trials left RUNNING                   {left_running}   (must be 0)")
    print(f"completed trials lost                 {lost}   (must be 0)")
    print(f"duplicate trial numbers               {dup_numbers}   (must be 0)")
    print(f"COMPLETE trials w/o FINISHED run      {complete_without_run}   (must be 0)")
    print(f"MLflow runs left RUNNING              {runs_running}   (must be 0)")
    print(f"MLflow child runs by status           {by_status}")
    print(f"study total reached                   {tally.finished} / {args.trials}")
    for t in other_fails:
        print(f"  FAIL trial {t.number}: {t.user_attrs.get('fail_reason')}")
    bad = left_running or lost or dup_numbers or complete_without_run or runs_running
    bad = bad or tally.finished < args.trials
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
