name: none
a_m: 0.0
b_deg: 0.0
c_px: 0.0
extra_m: 0.0
brightness: 0.0
saturation: 0.0
