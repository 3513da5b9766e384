# A real BOP dataset (ycbv, lm, ...) at a path, read unchanged.
name: bop
preset: null
seed: 0
video_frames: null
root: ???                # e.g. /datasets/bop/ycbv
train_split: train_real
val_split: test
test_split: test
train_gap: 10            # k, or a list of gaps pooled (as data=synthetic)
min_visib: 0.3
min_box_px: 12
box: obj
max_pairs_per_scene: 200
val_max_pairs_per_scene: 200
enlarge: 0.5             # the thesis's 50 %; the synthetic default is 1.0 (measured there only)
context_scale: 1.9
