# Conflict-Averse Gradient descent (Liu et al.), a gradient-space method (torchjd).
name: cagrad
c: 0.4
