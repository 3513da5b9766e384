defaults:
  - override hydra/sweeper: swifttrack_optuna
  - _self_

x: 0.0
y: 0.0
epochs: 3
sleep_s: 0.02
slow_on: -1
slow_s: 30.0
terrible_on: -1
nan_on: -1
raise_on: -1
die_on: -1
pid_dir: null
multi: false
# One MLflow run per trial (tracking URI: MLFLOW_TRACKING_URI, else the sweeper's).
mlflow: false
mlflow_experiment: toy_runs
optuna_trial: null

hydra:
  sweeper:
    study_name: toy
    n_trials: 4
    n_jobs: 1
    max_failure_rate: 0.5
    heartbeat_interval: 1
    grace_period: 2
    poll_interval: 0.5
    mlflow_parent: false
    sampler:
      _target_: optuna.samplers.RandomSampler
      seed: 0
    params:
      x: interval(-5, 5)
      y: choice(-1, 0, 1)
