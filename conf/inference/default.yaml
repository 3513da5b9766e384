# How the network runs (swifttrack.inference; README "Fast inference"): two orthogonal keys.
# auto picks, per machine and checkpoint, the fastest pair whose outputs match eager on
# calibration crops, for batch 1 and the tracked object count; the choice is cached.
backend: auto            # auto | eager | compile | aoti | onnx (auto measures eager and onnx; it
                         # measures compile / aoti, tens of seconds a build, when named here)
weights: auto            # auto | fp32 | bf16 | int8 | w8a8
pair: null               # a <backend>_<weights> label of an offered pair (eager_fp32, compile_fp32,
                         # aoti_fp32, aoti_bf16, aoti_int8, aoti_w8a8, onnx_fp32, onnx_w8a8): sets
                         # both keys; studies sweep it
mode: null               # deprecated: the old one-string setting (fast, fast_w8a8, ...), mapped to the two keys
device: cpu
cache_dir: ${paths.aoti_dir}         # compiled aoti packages and exported onnx graphs, reused
auto_dir: ${paths.cache_dir}/auto    # auto's choices (JSON per CPU, torch, checkpoint, batch sizes)
num_threads: null        # torch intra-op threads (track.py); null = torch's default
