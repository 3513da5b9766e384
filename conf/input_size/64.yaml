# @package _global_
# Crops resized to 64x64 (thesis default).
input_size: 64
