# The thesis's widths (FlowNetS@64: about 24.9 M parameters with the head).
name: full
width: 1.0
fc_dim: 512
dropout: 0.0
mirror: false            # see compact.yaml (measured there, not at the thesis's widths)
reverse: false           # see compact.yaml
