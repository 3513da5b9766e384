# @package _global_
# Tables 4.3/4.4 row: Essential loss, theta = 0.5 (Fig. 4.8).
defaults:
  - override /loss: essential
loss:
  theta: 0.5
tags:
  row: ess_0.5
