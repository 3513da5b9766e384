# Thesis eq. 4.8: theta L_bbox (L1 of box corners, px) + (1 - theta) L_pose (mean 3D
# distance of the 8 model box corners, mm).
name: essential
theta: 0.17
