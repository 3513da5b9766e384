# Small enough that a trial trains in minutes on 2 CPU cores.
name: compact
width: 0.25
fc_dim: 512
dropout: 0.0
mirror: false            # evaluate as the mean over each pair and its left-right mirror (two passes)
