# @package _global_
# Tables 4.3 (validation sets) and 4.4 (videos): Multifaceted vs Essential loss with the
# thesis's balancing coefficients. One command runs the table (rows x seeds):
#
#   python src/train.py -m sweeps=table_4_3                # 6 rows x 3 seeds = 18 runs
#   python src/train.py -m sweeps=table_4_3 'seed=0'       # one seed per row
#
# Shared settings (thesis 4.4.1): the coefficients are balanced by hand, so no balancer
# (fixed); no data augmentation (Table 4.5's "No" row repeats the theta = 0.5 row here and
# 4.4.2 introduces augmentation after this study); FlowNet Simple backbone, 64x64 input.
# Each row is an overlay sweeps/rows/<row>.yaml that sets the loss and tags.row.
defaults:
  - override /backbone: flownets
  - override /balancer: fixed
  - override /augmentation: none
  - override /hydra/sweeper: basic

input_size: 64
tags:
  table: "4.3"

hydra:
  sweeper:
    params:
      +sweeps/rows: mul_1_1_1_1,mul_1_4.75_1495_1200,mul_1_1.6_900_460,ess_0.5,ess_0.17,ess_0.3
      seed: 0,1,2
