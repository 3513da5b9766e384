# Random Loss Weighting (Lin et al.): fresh softmax(N(0, 1)) weights every step, times the
# loss's own weights.
name: rlw
