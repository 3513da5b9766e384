# jitter plus brightness and saturation jitter (same factors on both crops of a pair).
name: jitter_color
a_m: 0.003
b_deg: 2.0
c_px: 5.0
extra_m: 0.001
brightness: 0.2
saturation: 0.2
