# The default: the thesis's jitter (conf/augmentation/jitter.yaml) on half the training
# pairs, the other half keeping the exact t-1 estimate, the regime of the static validation
# sets (SSF, S-10F) and of the first frame after an estimator update. Measured on the
# default run (flownets, seed 0): clean 0.5 gave D-10F ADD 5.42 mm, S-10F 4.16, SSF 0.56;
# clean 0.25 5.42 / 4.24 / 0.65; the thesis's jitter alone 5.47 / 4.35 / 0.88, worse than
# the identity tracker's 0.78 on SSF (docs/RESULTS.md).
name: jitter_clean
a_m: 0.003
b_deg: 2.0
c_px: 5.0
extra_m: 0.001
brightness: 0.0
saturation: 0.0
clean: 0.5               # fraction of training pairs whose estimate stays exact (no jitter)
flip: false              # mirror training pairs at random (see jitter.yaml); off: model.mirror gains less
