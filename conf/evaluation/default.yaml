# Final evaluation after training.
val_sets: [ssf, dsf, s10f, d10f]
val_seed: 1234           # fixed jitter of DSF / D-10F
# Video protocol (thesis 4.2): the estimator (oracle = ground truth) resets box and pose
# every `period` frames, SwiftTrack propagates its own output in between.
propagation: true        # run the video protocol; its tracker's strategy is tracker.propagation
period: 30
tracker:                 # as track.yaml's tracker block (README "Propagation strategies")
  propagation: chained   # chained (t-1 -> t, the thesis's; with the mirror the best ADD on handheld:
                         # 2.7-5.8 mm under anchored/10 at 300 and 4000 steps, docs/RESULTS.md 2026-12-21)
                         # | anchored (k -> t, k = last anchor; 0.5-1.5 IoU points more)
  anchor_every: 10       # anchored only: re-anchor on its own output every N propagated frames; null = at estimator frames only
  lost_threshold: null   # fall back where the network's lost probability exceeds this; null = never
  fallback: hold         # hold (keep the previous pose this frame) | estimator (ask it for this frame)
thesis_regime: true      # also run SwiftTrack in the thesis's regime on the same frames (chained,
                         # one pass, no fallback): video<k>/thesis_* metrics, the report's
                         # thesis-regime video tables
videos: null             # null = every test video; an int n = the first n; or a list of scene ids
objects: null            # null = the object each video follows (videos.json)
max_frames: null         # null = whole video
latency: true            # time the videos' predict function at batch 1 first, as bench_inference
                         # does: latency/batch1_ms (median, ms); the study objective of accuracy_speed
inference_mode: null     # deprecated alias (fast, fast_w8a8, ...): the inference group's backend / weights
