# The CPU recipe: what makes the compact model beat the identity tracker on the 10-frame
# sets within the step budget of `python src/train.py` (4.6 min with its evaluation on 2 idle AMX cores, 2026-12-16). The thesis's own recipe (batch 512,
# lr 1e-4) is `trainer=thesis`: with the synthetic dataset's ~6,500 training pairs it takes
# only ~13 steps an epoch, and on CPU the network stays a copy of its input (thesis 4.1.1)
# for the whole budget, so the default trades it for more, smaller steps.
max_steps: 4000          # the budget: optimizer steps (the same on a fast or a loaded machine)
val_every_steps: 100     # validate (early stopping, pruning reports) every this many steps
max_epochs: null         # optional extra limit in epochs (null = none)
batch_size: 64
val_batch_size: 64       # thesis 4.3
lr: 1.0e-3
head_lr_scale: 0.01       # the heads learn at lr * this (SwiftTrackModule: Adam and tiny targets)
lost_pairs: 0            # > 0: after training, a lost-object detector is trained on this many training
                         # pairs, half with the t-k box moved off the object (swifttrack.training.lost),
                         # for evaluation.tracker.lost_threshold. Off: on the default crop the test
                         # videos have 1 lost frame in 2898, and at +50 % it ranked the videos' lost
                         # frames worse than chance (docs/RESULTS.md, 2026-12-21); ~2 min a run
lost_steps: 1500         # its optimizer steps (batches of 128)
lr_schedule: cosine      # constant | cosine: lr falls to lr * lr_min_scale over max_steps (half cosine).
                         # Measured, default run otherwise, same seed, 4000 steps: cosine D-10F ADD
                         # 5.48 mm (constant 5.57), S-10F 4.29 (4.38), videos IoU 95.2 % (94.8)
lr_min_scale: 0.05       # cosine's last learning rate, a fraction of lr
ema_decay: null          # null | a decay in (0, 1): validate, checkpoint and evaluate an exponential
                         # moving average of the weights (Lightning's EMAWeightAveraging). Off:
                         # measured on the default run, 0.998 gave D-10F ADD 5.50 mm (off: 5.48)
                         # and videos 95.30 % / 5.27 mm (95.23 / 5.27), no gain beside cosine
weight_decay: 0.0
grad_clip_norm: 5.0        # clip the network's gradient norm (null = off)
patience: 20             # early stopping on the S-10F validation loss (thesis 4.3), in validations
                         # (the default run's 4000 steps run to the end; past ~8000 steps it stops a
                         # cosine run before the lr anneals: raise it with max_steps, docs/RESULTS.md)
precision: auto          # auto | fp32 | bf16 (autocast + channels-last); auto: bf16 where the
                         # device has native bf16 and it measured faster for the backbone
                         # (swifttrack.training.speed.BF16_FASTER), else fp32
compile: auto            # auto | true | false: torch.compile the training step; auto = off
                         # (its compile time is not won back in 4000 steps: docs/training_speed.md)
max_time_min: 27         # safety cap only, ~4x the expected time (null = none); a run it stops
                         # is tagged budget_exhausted=time: its result depends on the load
limit_train_batches: null
num_threads: null        # torch intra-op threads (null = all cores)
accelerator: auto        # auto | cpu | gpu
progress: true
reuse: true              # a run whose config (but its tags), seed, dataset, code, torch and CPU equal a
                         # FINISHED run's in the store copies that run's record (tag reused_from)
                         # instead of training again: tables share rows (swifttrack.training.reuse)
