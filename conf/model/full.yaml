# The thesis's widths (FlowNetS@64: about 24.9 M parameters with the head).
name: full
width: 1.0
fc_dim: 512
dropout: 0.0
mirror: false            # evaluate as the mean over each pair and its left-right mirror (two passes)
