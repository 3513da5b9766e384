# torchjd aggregator upgrad (gradient-space method).
name: upgrad
