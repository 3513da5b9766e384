# Jitter of the t-1 estimate (thesis 4.4.2): translation U(-a, a) per axis (metres),
# rotation up to b degrees about a random axis, box size U(-c, c) (px), then an extra
# translation jitter (metres) on the pose only. The crop follows the jittered estimate.
name: jitter
a_m: 0.003
b_deg: 2.0
c_px: 5.0
extra_m: 0.001
brightness: 0.0
saturation: 0.0
