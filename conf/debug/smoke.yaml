# @package _global_
# Finishes in seconds: tiny data, a narrow model, 6 steps validated twice.
data:
  preset: tiny
  val_max_pairs_per_scene: 64
model:
  width: 0.125
  fc_dim: 64
trainer:
  max_steps: 6
  val_every_steps: 3
  batch_size: 32
  val_batch_size: 64
  lost_pairs: 64
  lost_steps: 20
  progress: false
pretrain:                # the default backbone.init=motion, in seconds
  steps: 2
  batch_size: 4
evaluation:
  max_frames: 40
inference:                 # no auto measurement in a smoke run
  backend: eager
  weights: fp32
logger:
  log_checkpoint: true
