# @package _global_
# Finishes in seconds: tiny data, a narrow model, two short epochs.
data:
  preset: tiny
  val_max_pairs_per_scene: 64
model:
  width: 0.125
  fc_dim: 64
trainer:
  max_epochs: 2
  batch_size: 32
  val_batch_size: 64
  limit_train_batches: 3
  progress: false
evaluation:
  max_frames: 40
logger:
  log_checkpoint: true
