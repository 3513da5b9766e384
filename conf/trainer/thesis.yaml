# The thesis's recipe (section 4.3): Adam lr 1e-4, batches of 512 (validation 64), early
# stopping with patience 20 on the S-10F validation loss. Meant for model=full on a GPU.
max_steps: 13000         # 1,000 epochs of ~13 steps (~6,500 synthetic pairs, batches of 512)
val_every_steps: 13      # about once an epoch
max_epochs: null
batch_size: 512
val_batch_size: 64
lr: 1.0e-4
head_lr_scale: 1.0
lost_pairs: 0            # the lost-object detector (conf/trainer/default.yaml): none, as in the thesis
lost_steps: 1500
lr_schedule: constant    # the thesis's Adam at a fixed lr
lr_min_scale: 0.05
ema_decay: null          # the thesis averages no weights
weight_decay: 0.0
grad_clip_norm: null
patience: 20             # validations
precision: fp32
compile: auto            # auto | true | false (auto = off: docs/training_speed.md)
max_time_min: null
limit_train_batches: null
num_threads: null
accelerator: auto
progress: true
reuse: true              # a run whose config (but its tags), seed, dataset, code, torch and CPU equal a
                         # FINISHED run's in the store copies that run's record (tag reused_from)
                         # instead of training again: tables share rows (swifttrack.training.reuse)
