# @package _global_
# Tables 4.9/4.10/4.11 row: backbone lightflow.
defaults:
  - override /backbone: lightflow
tags:
  row: bb_lightflow
