# @package _global_
# Multi-objective: maximize D-10F IoU (%) and minimize D-10F ADD (mm) over the essential
# loss's theta and the jitter bounds, with NSGA-II. No pruning (Optuna cannot prune
# multi-objective trials). At the end the sweeper writes
# <sweep dir>/pareto_iou_add/pareto_front.yaml.
#   python src/train.py -m sweeps=pareto_iou_add
defaults:
  - override /loss: essential
  - override /augmentation: jitter
  - override /hydra/sweeper: swifttrack_optuna

hydra:
  sweeper:
    study_name: pareto_iou_add
    direction: [maximize, minimize]   # one per objective, same order
    n_trials: 40            # the study total, across restarts and cooperating processes
    n_jobs: 1
    # The SQLite file optuna-dashboard is pointed at (outputs/optuna.db, SWIFTTRACK_OUTPUTS).
    storage: sqlite:///${paths.output_dir}/optuna.db
    # Parent run in the store and experiment the trials log to.
    mlflow_tracking_uri: ${logger.tracking_uri}
    mlflow_experiment: ${logger.experiment}
    sampler:
      _target_: optuna.samplers.NSGAIISampler
      seed: 0
      population_size: 10
    pruner:
      _target_: optuna.pruners.NopPruner
    params:
      # The objective travels as a fixed override, so every trial and the study's metric
      # names (optuna-dashboard) come from this one line.
      objective: '[d10f/iou, d10f/add]'   # IoU (%), ADD (mm) on D-10F
      loss.theta: interval(0.01, 0.99)
      augmentation.a_m: interval(0.0005, 0.01)   # translation, metres per axis
      augmentation.b_deg: interval(0.25, 8)      # rotation, degrees
      augmentation.c_px: interval(0, 15)         # box size, pixels
