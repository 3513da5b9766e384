# Multiple-gradient descent (Sener & Koltun), torchjd.
name: mgda
epsilon: 0.001
