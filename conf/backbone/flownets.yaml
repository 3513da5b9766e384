# FlowNetSimple's first 10 convs (7x7/64 s2 ... 3x3/1024), LeakyReLU 0.1.
name: flownets
# Optional FlowNetS checkpoint in the public FlowNetPytorch format (state_dict with
# conv1.0.weight ... conv6_1.0.bias); nothing is downloaded. null = random init.
checkpoint: null
