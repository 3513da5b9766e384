# @package _global_
# Crops resized to 128x128.
input_size: 128
