# @package _global_
# Multifaceted loss (thesis eq. 4.6): alpha L_centre + beta L_size + gamma L_trans +
# delta L_rot. alpha stays 1 (the scale); beta, gamma, delta are searched on log scales
# that contain the thesis's hand-tuned weights (4.75, 1495, 1200) and (1.6, 900, 460).
# The weights are a hand balance (thesis 4.4.1), so no balancer: balancer=fixed gives
# eq. 4.6 exactly (a balancer such as rlw would multiply them by its own weights).
#   python src/train.py -m sweeps=multifaceted_weights
defaults:
  - override /loss: multifaceted
  - override /balancer: fixed
  - override /augmentation: jitter   # the thesis's jitter on every pair, as in its studies
  - override /hydra/sweeper: swifttrack_optuna

loss:
  alpha: 1.0

hydra:
  sweeper:
    study_name: multifaceted_weights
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
      loss.beta: tag(log, interval(0.1, 100))     # box size term (log size ratio)
      loss.gamma: tag(log, interval(1, 10000))    # translation term (vx/w, vy/h, vz)
      loss.delta: tag(log, interval(1, 10000))    # rotation term (entries of R_delta)
