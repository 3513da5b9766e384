# Light Flow encoder: 3x3 depthwise-separable convs.
name: lightflow
checkpoint: null
