# Ground truth standing in for GDR-Net, optionally noisy (uniform bounds).
name: oracle
noise_t_mm: 0.0            # translation per axis, mm
noise_r_deg: 0.0           # rotation angle about a random axis, degrees
noise_box_px: 0.0          # box centre and size per component, px
seed: 0
min_visib: 0.0             # skip objects less visible than this
