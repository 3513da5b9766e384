# @package _global_
# Tables 4.3/4.4 row: Multifaceted loss, components equal from the start (Fig. 4.7b).
defaults:
  - override /loss: multifaceted
loss:
  alpha: 1.0
  beta: 4.75
  gamma: 1495.0
  delta: 1200.0
tags:
  row: mul_1_4.75_1495_1200
