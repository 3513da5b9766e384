# @package _global_
# Tables 4.5/4.6 row: no data augmentation of the training pairs.
defaults:
  - override /augmentation: none
tags:
  row: aug_no
