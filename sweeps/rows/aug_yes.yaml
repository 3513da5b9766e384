# @package _global_
# Tables 4.5/4.6 row: translation/rotation/size jitter of the t-1 estimate (thesis 4.4.2).
defaults:
  - override /augmentation: jitter
tags:
  row: aug_yes
