# @package _global_
# The accuracy-speed front: which tracker to deploy at N ms. Two objectives, measured by
# every trial on the machine that runs the study:
#   video/iou_over_hold  maximize: the video protocol's IoU minus holding the estimate's
#                        (percentage points, the mean over the test videos; > 0 beats hold)
#   latency/batch1_ms    minimize: the median batch-1 latency (ms) of the trial's network
#                        under its inference setting, timed before the videos with the
#                        inference benchmark's routine (swifttrack.inference.timing), at the
#                        trial's torch threads (trainer.num_threads)
# over backbone x model.width x input_size x inference.pair (the offered <backend>_<weights>
# pairs, one categorical, so no trial draws a pair that is not offered; auto is left out: it
# is a chooser, and an explicit pair never runs auto's measurement).
#
#   OMP_NUM_THREADS=1 python src/train.py -m sweeps=accuracy_speed trainer.num_threads=1
#   python reports/make_tables.py           # draws the front and the deploy table
#
# Budget (a 2-core CPU shared with other work): every (backbone, width, input size) needs
# its own motion-pretrained trunk (conf/pretrain; 3000 steps take ~7 min for lightflow
# w0.25 @64 on one thread, ~15 min for flownets), built in the first trial that draws it and
# cached under data/pretrain. 2 x 2 x 2 = 8 trunks at the default 3000 steps would take
# hours, so this study pretrains 200 steps (pretrain.steps; its own cached trunks) and
# trains 150 (trainer.max_steps). Aimed at about 35 minutes for 14 trials, pretrainings
# included; measured (2026-12-16, docs/RESULTS.md) 51.4 min on the 2-core machine at load ~7
# with two other jobs beside it, the default dataset's first generation (~8.5 min) and six
# trunks (14.5 min) included: ~43 min once the dataset exists.
# The accuracies are those of short runs: compare the settings with each other, not with
# the 4000-step runs of the tables.
# vgg16 is left out: its compact trunk costs ~10x lightflow's per step (pretraining and
# training), one vgg16 trial would cost as much as the rest of the study; add it with
# `hydra.sweeper.params.backbone=lightflow,flownets,vgg16` where the budget allows.
defaults:
  - override /hydra/sweeper: swifttrack_optuna

hydra:
  sweeper:
    study_name: accuracy_speed
    direction: [maximize, minimize]   # one per objective, same order
    n_trials: 14            # the study total, across restarts and cooperating processes
    n_jobs: 1               # one trial at a time: parallel trials would distort the latencies
    # The SQLite file optuna-dashboard and the report read (outputs/optuna.db, SWIFTTRACK_OUTPUTS).
    storage: sqlite:///${paths.output_dir}/optuna.db
    # Parent run in the store and experiment the trials log to.
    mlflow_tracking_uri: ${logger.tracking_uri}
    mlflow_experiment: ${logger.experiment}
    sampler:                # multi-objective TPE: fewer trials than NSGA-II's generations need
      _target_: optuna.samplers.TPESampler
      seed: 0
      n_startup_trials: 6
    pruner:                 # multi-objective trials cannot be pruned
      _target_: optuna.pruners.NopPruner
    params:
      # Fixed overrides: every trial and the study's metric names come from these lines.
      objective: '[video/iou_over_hold, latency/batch1_ms]'
      evaluation.propagation: true
      evaluation.latency: true
      pretrain.steps: 200
      trainer.max_steps: 150
      # The search space.
      backbone: lightflow,flownets
      model.width: choice(0.125, 0.25)
      input_size: choice(64, 128)
      inference.pair: eager_fp32,compile_fp32,aoti_fp32,aoti_bf16,aoti_int8,aoti_w8a8,onnx_fp32,onnx_w8a8
