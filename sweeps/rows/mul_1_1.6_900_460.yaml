# @package _global_
# Tables 4.3/4.4 row: Multifaceted loss, scheduler-like weights (Fig. 4.7c).
defaults:
  - override /loss: multifaceted
loss:
  alpha: 1.0
  beta: 1.6
  gamma: 900.0
  delta: 460.0
tags:
  row: mul_1_1.6_900_460
