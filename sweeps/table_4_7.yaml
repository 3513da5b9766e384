# @package _global_
# Tables 4.7 (validation sets) and 4.8 (videos): multi-task balancers on the Essential loss.
#
#   python src/train.py -m sweeps=table_4_7                # 4 rows x 3 seeds = 12 runs
#
# Shared settings (thesis 4.4.3): Essential loss with theta = 0.5 ("No balance: theta is
# set to 0.5"), data augmentation on (the "No Balance" row repeats Table 4.5's "Yes" row),
# FlowNet Simple backbone, 64x64 input. Rows: sweeps/rows/bal_{fixed,rlw,uncertainty,cagrad}.
defaults:
  - override /backbone: flownets
  - override /loss: essential
  - override /augmentation: jitter
  - override /hydra/sweeper: basic

loss:
  theta: 0.5
input_size: 64
tags:
  table: "4.7"

hydra:
  sweeper:
    params:
      +sweeps/rows: bal_fixed,bal_rlw,bal_uncertainty,bal_cagrad
      seed: 0,1,2
