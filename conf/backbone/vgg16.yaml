# VGG16's 13 convs with 6 input channels.
name: vgg16
# How the trunk (backbone + fc) starts: motion (the motion-pretrained trunk of
# conf/pretrain, built and cached on first use; the default: from scratch the compact trunk
# copies its input for ~1,500 steps), scratch (random) or the path of a checkpoint: a
# trunk file of swifttrack.training.pretrain, or (flownets) a FlowNetPytorch checkpoint.
init: motion
checkpoint: null         # deprecated alias of init=<path>
# Its motion pretraining's learning rate and budget (replacing pretrain.lr and pretrain.steps;
# null: those): at 2e-3 the compact VGG16 stayed at the zero prediction for 800 steps (with or
# without warm-up), at 1e-3 it leaves it within 300; at 1e-3 and 2000 steps its motion L1 was
# 0.327 against 3000 constant-rate steps' 0.305, so it keeps 3000 steps.
pretrain_lr: 1.0e-3
pretrain_steps: 3000
