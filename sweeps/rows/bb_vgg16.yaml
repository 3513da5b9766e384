# @package _global_
# Tables 4.9/4.10/4.11 row: backbone vgg16.
defaults:
  - override /backbone: vgg16
tags:
  row: bb_vgg16
