# @package _global_
# Tables 4.7/4.8 row: no balance (the loss's own weights, theta = 0.5).
defaults:
  - override /balancer: fixed
tags:
  row: bal_fixed
