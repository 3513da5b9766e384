# Motion pretraining of the trunk (backbone + fc) that backbone.init=motion loads
# (swifttrack.training.pretrain): FlyingChairs-like pairs drawn on the fly, temporary
# heads predicting an 8x8 flow grid and the central shape's motion from fc, and the
# cell-averaged flow from the stride-8 and stride-16 maps. Cached under
# ${paths.data_dir}/pretrain by a hash of these settings, the backbone, model.width,
# model.fc_dim and input_size; built on first use, shared by every run and trial.
steps: 2000        # the budget: optimizer steps; the rate warms up over the first 5 % and
                   # decays over the last 30 % (pretrain.lr_factor). The compact trunks leave the
                   # zero prediction after ~800 steps (README, "Motion pretraining")
batch_size: 64     # drawn from a replay pool of 2048 pairs, a quarter of them new each step
lr: 2.0e-3         # a backbone's pretrain_lr / pretrain_steps replace lr / steps (vgg16: 1e-3, 3000)
seed: 0
grid: 8            # side of the flow grid the temporary head predicts
