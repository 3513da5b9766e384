# Track one video (a BOP scene) with a trained SwiftTrack and a pose-estimator plug-in
# that resets boxes and poses every `period` frames (thesis 2.1, Figure 2.1).
#   python src/track.py checkpoint=outputs/runs/<run>/model.pt
#   python src/track.py checkpoint=<mlflow run id> estimator=bop_csv estimator.path=gdrnet.csv
defaults:
  - paths: default
  - data: synthetic        # used only when dataset_root is null (the cached synthetic set)
  - estimator: oracle
  - inference: default     # backend / weights (auto); e.g. inference.backend=aoti inference.weights=w8a8
  - _self_
  - override hydra/job_logging: default

task_name: track
# model.pt path, or an MLflow run id (artifact model/model.pt is downloaded).
checkpoint: ???
tracking_uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///${paths.output_dir}/mlflow.db}
dataset_root: null         # a BOP dataset root; null = data group (synthetic)
video:
  split: ${data.test_split}
  scene_id: 1
  obj_ids: null            # null = every object the estimator reports
  max_frames: null         # null = the whole video
period: 30                 # estimator every N frames (thesis: 30)
mirror: null               # null = the checkpoint's model.mirror; true / false overrides it
reverse: null              # null = the checkpoint's model.reverse (time-reversal averaging)
tracker:
  min_box_px: 4            # a box leaving the image / narrower than this is lost
  propagation: chained    # chained (t-1 -> t, the thesis's; with the mirror the best ADD on handheld:
                          # 2.7-5.8 mm under anchored/10 at 300 and 4000 steps, docs/RESULTS.md 2026-12-21)
                          # | anchored (k -> t, k = last anchor; 0.5-1.5 IoU points more)
  anchor_every: 10         # anchored only: re-anchor on its own output every N propagated frames; null = at estimator frames only
  lost_threshold: null     # fall back where the network's lost probability exceeds this; null = never
  fallback: hold           # hold (keep the previous pose this frame) | estimator (ask it for this frame)
outputs:
  video: true              # annotated MP4 (mp4v)
  strip: true              # 8-frame strip PNG (estimator frame + 7 propagated)
  strip_start: 0           # first strip frame (an estimator frame)
  fps: 30
output_dir: null           # null = the Hydra run dir

hydra:
  job:
    chdir: false
  run:
    dir: ${paths.output_dir}/track/${now:%Y-%m-%d_%H-%M-%S}_${swifttrack_pid:}
