# torchjd aggregator pcgrad (gradient-space method).
name: pcgrad
