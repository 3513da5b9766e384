# Small enough that a trial trains in minutes on 2 CPU cores.
name: compact
width: 0.25
fc_dim: 512
dropout: 0.0
