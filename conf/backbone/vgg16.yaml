# VGG16's 13 convs with 6 input channels.
name: vgg16
# How the trunk (backbone + fc) starts: motion (the motion-pretrained trunk of
# conf/pretrain, built and cached on first use; the default: from scratch the compact trunk
# copies its input for ~1,500 steps), scratch (random) or the path of a checkpoint: a
# trunk file of swifttrack.training.pretrain, or (flownets) a FlowNetPytorch checkpoint.
init: motion
checkpoint: null         # deprecated alias of init=<path>
