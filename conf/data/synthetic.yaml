# The embedded default: a synthetic YCB-like video dataset rendered by the project in the
# BOP format, generated on first use and cached under data_dir (a changed setting makes a
# new cache).
name: synthetic
preset: handheld         # handheld (YCB-Video-like hand-held motion, 1000-frame videos) | smooth (slow
                         # sinusoids, no motion tail; the default until 2026-12-20) | tiny (tests)
seed: 0
video_frames: null       # test-video length override (up to 1000); null = the preset's
root: null               # generated; set to reuse a dataset written elsewhere
train_split: train
val_split: val
test_split: test
train_gap: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]  # training pairs (t-k, t): k, or a list of gaps pooled (a gap listed
                         # twice is drawn twice as often); the thesis: 10 (4.1.1)
min_visib: 0.3           # both frames of a pair need visib_fract >= min_visib
min_box_px: 12
box: obj                 # obj (bbox_obj, projection of the model) | visib
max_pairs_per_scene: null
val_max_pairs_per_scene: 400
enlarge: 1.0             # crop = t-1 box enlarged by 100%; the thesis's 50 % (2.2.1): 0.5 (with
                         # context_scale 1.9). On handheld 1.0 measured better at 3 seeds: videos
                         # -2.9 mm ADD, +2.0 IoU points, D-10F -0.48 mm (docs/RESULTS.md, 2026-12-21)
context_scale: 2.4       # cached context around the box (> 1 + enlarge, leaves room for jitter)
