max_epochs: 40
batch_size: 512          # thesis 4.3
val_batch_size: 64       # thesis 4.3
lr: 1.0e-4               # Adam, thesis 4.3
weight_decay: 0.0
patience: 20             # early stopping on the S-10F validation loss (thesis 4.3)
precision: fp32          # fp32 | bf16 (autocast + channels-last)
max_time_min: null       # stop training after this many minutes (null = no limit)
limit_train_batches: null
num_threads: null        # torch intra-op threads (null = all cores)
accelerator: auto        # auto | cpu | gpu
progress: true
