# @package _global_
# Tables 4.7/4.8 row: balancer uncertainty.
defaults:
  - override /balancer: uncertainty
tags:
  row: bal_uncertainty
