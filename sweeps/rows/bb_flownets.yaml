# @package _global_
# Tables 4.9/4.10/4.11 row: backbone flownets.
defaults:
  - override /backbone: flownets
tags:
  row: bb_flownets
