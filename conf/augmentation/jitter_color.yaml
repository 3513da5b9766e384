# jitter plus brightness and saturation jitter (same factors on both crops of a pair).
name: jitter_color
a_m: 0.003
b_deg: 2.0
c_px: 5.0
extra_m: 0.001
brightness: 0.2
saturation: 0.2
clean: 0.0               # fraction of training pairs whose estimate stays exact (no jitter)
flip: false              # mirror training pairs left-right / top-bottom at random, outputs mirrored
                         # back before the loss (swifttrack.models.mirror). Measured on the default
                         # run, seeds 0 / 1: D-10F ADD 5.48 / 5.51 mm (off: 5.50 / 5.51), SSF 0.55 /
                         # 0.57 (0.59 / 0.58); off, the thesis's augmentation
