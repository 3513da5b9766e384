# @package _global_
# Tables 4.3/4.4 row: Multifaceted loss, alpha = beta = gamma = delta = 1 (unbalanced, Fig. 4.7a).
defaults:
  - override /loss: multifaceted
loss:
  alpha: 1.0
  beta: 1.0
  gamma: 1.0
  delta: 1.0
tags:
  row: mul_1_1_1_1
