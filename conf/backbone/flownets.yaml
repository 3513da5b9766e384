# FlowNetSimple's first 10 convs (7x7/64 s2 ... 3x3/1024), LeakyReLU 0.1.
name: flownets
# The backbone's own settings (its constructor's; conf/backbone/<name>.yaml holds them):
batchnorm: false         # BatchNorm after each conv (FlowNetS-BN's layout)
# How the trunk (backbone + fc) starts: motion (the motion-pretrained trunk of
# conf/pretrain, built and cached on first use; the default: from scratch the compact trunk
# copies its input for ~1,500 steps), scratch (random) or the path of a checkpoint: a
# trunk file of swifttrack.training.pretrain, or (flownets) a FlowNetPytorch checkpoint.
init: motion
# Deprecated alias of init=<path>: a FlowNetS checkpoint in the public FlowNetPytorch
# format (state_dict with conv1.0.weight ... conv6_1.0.bias); nothing is downloaded.
checkpoint: null
