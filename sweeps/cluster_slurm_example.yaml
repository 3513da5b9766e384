# @package _global_
# Worked example: one study on a SLURM cluster (README: Running on a cluster). The sweeper runs on a login
# node (or in its own SLURM job); every trial is one SLURM job started by hydra-submitit-launcher
# (`submitit_slurm`). The study lives in PostgreSQL, the runs in an MLflow tracking server.
#
#   export SWIFTTRACK_OPTUNA_STORAGE='postgresql+psycopg://swifttrack:PASSWORD@db-host:5432/swifttrack'
#   export MLFLOW_TRACKING_URI=http://mlflow-host:5000
#   python src/train.py -m sweeps=cluster_slurm_example
#
# The storage comes from the environment, never from this file or the command line: it is
# saved unresolved (`${oc.env:...}`) in multirun.yaml and every .hydra/hydra.yaml, jobs get it
# with the password masked and restore it from SWIFTTRACK_OPTUNA_STORAGE, which sbatch exports
# to the job (its default --export=ALL). Several sweeper processes (one per login session or
# per machine) may run this same command: they cooperate on the study total.
# Try the same code path on one machine with `hydra/launcher=submitit_local`.
defaults:
  - override /hydra/sweeper: swifttrack_optuna
  - override /hydra/launcher: submitit_slurm

trainer:
  accelerator: auto          # the GPU of the allocation

hydra:
  sweeper:
    study_name: cluster_example
    direction: minimize
    n_trials: 64             # the study total, across all sweeper processes and restarts
    n_jobs: 8                # SLURM jobs in flight per sweeper process (one job array)
    storage: ${oc.env:SWIFTTRACK_OPTUNA_STORAGE}
    # The sweeper beats for its in-flight trials; a sweeper dead for grace_period seconds has
    # its trials failed and re-run by the others. Keep grace_period well above the beat.
    heartbeat_interval: 60
    grace_period: 300
    poll_interval: 30
    max_failure_rate: 0.3
    mlflow_tracking_uri: ${logger.tracking_uri}
    mlflow_experiment: ${logger.experiment}
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 0
    pruner:
      _target_: optuna.pruners.MedianPruner
      n_startup_trials: 8
      n_warmup_steps: 400
    params:
      objective: d10f/add
      trainer.lr: tag(log, interval(1e-5, 1e-3))
      backbone: choice(flownets, lightflow, vgg16)
  launcher:
    # sbatch settings (hydra-submitit-launcher's SlurmQueueConf); adapt to your cluster.
    partition: gpu
    account: null
    timeout_min: 240
    cpus_per_task: 8
    gpus_per_node: 1
    mem_gb: 32
    array_parallelism: ${hydra.sweeper.n_jobs}
    # SIGUSR1 this long before the time limit; train() then ends its MLflow run KILLED.
    signal_delay_s: 120
    setup:
      # Runs in the sbatch script before srun. No secrets here: the script is saved under
      # .submitit/; the job inherits SWIFTTRACK_OPTUNA_STORAGE / MLFLOW_TRACKING_URI.
      - source ${paths.root}/.venv/bin/activate
