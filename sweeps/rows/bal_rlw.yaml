# @package _global_
# Tables 4.7/4.8 row: balancer rlw.
defaults:
  - override /balancer: rlw
tags:
  row: bal_rlw
