# @package _global_
# Tables 4.9 (size), 4.10 (validation sets) and 4.11 (videos): the three backbones.
#
#   python src/train.py -m sweeps=table_4_10               # 3 rows x 3 seeds = 9 runs
#
# Shared settings (thesis 4.4.4): the best setting found before, Essential loss with
# theta = 0.5, Random Loss Weighting, data augmentation on (the FlowNet Simple row repeats
# Table 4.7's RLW row), 64x64 input. Rows: sweeps/rows/bb_{vgg16,flownets,lightflow}.yaml.
defaults:
  - override /loss: essential
  - override /balancer: rlw
  - override /augmentation: jitter
  - override /hydra/sweeper: basic

loss:
  theta: 0.5
input_size: 64
tags:
  table: "4.10"

hydra:
  sweeper:
    params:
      +sweeps/rows: bb_vgg16,bb_flownets,bb_lightflow
      seed: 0,1,2
