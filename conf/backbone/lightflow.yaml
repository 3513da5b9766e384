# Light Flow encoder: 3x3 depthwise-separable convs.
name: lightflow
# How the trunk (backbone + fc) starts: scratch (random), motion (the motion-pretrained
# trunk of conf/pretrain, built and cached on first use) or the path of a checkpoint: a
# trunk file of swifttrack.training.pretrain, or (flownets) a FlowNetPytorch checkpoint.
init: scratch
checkpoint: null         # deprecated alias of init=<path>
