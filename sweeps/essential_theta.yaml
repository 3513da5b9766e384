# @package _global_
# Essential loss (thesis eq. 4.8): theta L_bbox + (1 - theta) L_pose. The thesis tried
# theta = 0.5, 0.17 (its pick) and 0.3; this study searches the whole open interval.
#   python src/train.py -m sweeps=essential_theta
defaults:
  - override /loss: essential
  - override /augmentation: jitter   # the thesis's jitter on every pair, as in its studies
  - override /hydra/sweeper: swifttrack_optuna


hydra:
  sweeper:
    study_name: essential_theta
    direction: minimize
    n_trials: 20            # the study total, across restarts and cooperating processes
    n_jobs: 1
    # The SQLite file optuna-dashboard is pointed at (outputs/optuna.db, SWIFTTRACK_OUTPUTS).
    storage: sqlite:///${paths.output_dir}/optuna.db
    # Parent run in the store and experiment the trials log to.
    mlflow_tracking_uri: ${logger.tracking_uri}
    mlflow_experiment: ${logger.experiment}
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 0
    # Multi-fidelity on optimizer steps (benchmarks/bench_study.py: within the seed noise of
    # the unpruned study's best with 30 % of its steps; the median rule needed 69 %). The
    # resource runs from min_resource (the first rung, the 4th validation at
    # trainer.val_every_steps=100) to trainer.max_steps (a trial never pruned); a rung keeps
    # the best third. Reports carry the objective of the checkpoint the trial would return.
    pruner:
      _target_: optuna.pruners.SuccessiveHalvingPruner
      min_resource: 400
      reduction_factor: 3
    params:
      # The objective travels as a fixed override, so every trial and the study's metric
      # names (optuna-dashboard) come from this one line.
      objective: d10f/add              # mean ADD (mm) on D-10F, lower is better
      loss.theta: interval(0.01, 0.99)
