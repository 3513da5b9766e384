# Final evaluation after training.
val_sets: [ssf, dsf, s10f, d10f]
val_seed: 1234           # fixed jitter of DSF / D-10F
propagation: true        # video protocol (thesis 4.2): estimator every `period` frames
period: 30
videos: null             # null = every test video of the dataset
max_frames: null         # null = whole video
