# Thesis eq. 4.6: alpha L_centre + beta L_size + gamma L_trans + delta L_rot (L1 each).
name: multifaceted
alpha: 1.0
beta: 1.0
gamma: 1.0
delta: 1.0
