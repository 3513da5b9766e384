# SwiftTrack training. Defaults follow the thesis's best setting (FlowNetS, essential, rlw,
# jitter, 64x64; thesis 4.3, 4.4) with what the CPU budget and the tracker's regime need,
# each measured (docs/RESULTS.md): the compact FlowNetS starts from its motion-pretrained
# trunk (conf/pretrain), trains on gaps 1-10 (conf/data), keeps half the estimates exact
# (augmentation=jitter_clean; `augmentation=jitter` is the thesis's) and is evaluated
# mirror-averaged (model.mirror). `backbone=lightflow` scored D-10F ADD 5.50 mm there.
defaults:
  - _self_
  - paths: default
  - data: synthetic
  - backbone: flownets
  - pretrain: default
  - model: compact
  - loss: essential
  - balancer: rlw
  - augmentation: jitter_clean
  - trainer: default
  - logger: mlflow
  - evaluation: default
  - inference: default      # how the video evaluation runs the network (auto)
  - sweeps: null
  - debug: null
  - override hydra/job_logging: default

task_name: train
seed: 0
# Crop side in pixels: 64 (thesis default) or 128. A plain key rather than a config group:
# Hydra parses `input_size=128` as an integer, which cannot name a group option, so the
# command line stays `input_size=128` and `-m input_size=64,128` sweeps it.
input_size: 64
# Metrics train.py returns to a sweeper: one name, or a list for multi-objective studies.
# Names as logged in MLflow: <set>/<metric>, set in ssf, dsf, s10f, d10f; metric in iou, add,
# adds; or val_loss (the S-10F validation loss, the early-stopping monitor). With
# evaluation.propagation also the videos' video/{iou,add,adds} and, against holding the
# estimate, video/iou_over_hold (IoU minus hold's, points) and video/add_over_hold (ADD over
# hold's, ratio); with evaluation.latency too, latency/batch1_ms (median batch-1 ms of the
# network under the inference setting, timed as benchmarks/bench_inference.py does) and
# latency/batch1_mean_ms (sweeps/accuracy_speed.yaml).
objective: d10f/add
# Free-form tags added to the MLflow run (the table sweeps set table and row).
tags: {}
# Set by the swifttrack_optuna sweeper for each trial; null outside a sweep.
optuna_trial: null

hydra:
  callbacks:
    # An impossible value fails when the run or multirun starts, in one line
    # (swifttrack.cli; HYDRA_FULL_ERROR=1 for the traceback).
    validate:
      _target_: swifttrack.cli.ValidateCallback
  job:
    chdir: false
  run:
    dir: ${paths.output_dir}/runs/${now:%Y-%m-%d_%H-%M-%S}_${oc.env:HOSTNAME,local}_${swifttrack_pid:}
  sweep:
    dir: ${paths.output_dir}/multirun/${now:%Y-%m-%d_%H-%M-%S}_${swifttrack_pid:}
    subdir: ${hydra.job.num}
