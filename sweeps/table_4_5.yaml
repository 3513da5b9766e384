# @package _global_
# Tables 4.5 (validation sets) and 4.6 (videos): training without / with data augmentation.
#
#   python src/train.py -m sweeps=table_4_5                # 2 rows x 3 seeds = 6 runs
#
# Shared settings (thesis 4.4.2): Essential loss with theta = 0.5 and no balancer (the "No"
# row repeats Table 4.3's theta = 0.5 row, the "Yes" row is Table 4.7's "No Balance" row),
# FlowNet Simple backbone, 64x64 input. Rows: sweeps/rows/aug_no.yaml, aug_yes.yaml.
defaults:
  - override /backbone: flownets
  - override /loss: essential
  - override /balancer: fixed
  - override /hydra/sweeper: basic

loss:
  theta: 0.5
input_size: 64
tags:
  table: "4.5"

hydra:
  sweeper:
    params:
      +sweeps/rows: aug_no,aug_yes
      seed: 0,1,2
