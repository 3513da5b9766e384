# @package _global_
# Tables 4.7/4.8 row: balancer cagrad.
defaults:
  - override /balancer: cagrad
tags:
  row: bal_cagrad
