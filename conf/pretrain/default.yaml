# Motion pretraining of the trunk (backbone + fc) that backbone.init=motion loads
# (swifttrack.training.pretrain): FlyingChairs-like pairs drawn on the fly, temporary
# heads predicting an 8x8 flow grid and the central shape's motion from fc, and the
# cell-averaged flow from the stride-8 and stride-16 maps. Cached under
# ${paths.data_dir}/pretrain by a hash of these settings, the backbone, model.width,
# model.fc_dim and input_size; built on first use, shared by every run and trial.
steps: 3000        # the budget: optimizer steps (the compact trunks leave the zero
                   # prediction after ~700 and still improve at 3000)
batch_size: 64
lr: 1.0e-3
seed: 0
grid: 8            # side of the flow grid the temporary head predicts
