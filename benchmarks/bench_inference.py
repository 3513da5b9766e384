"""SwiftTrack inference speed, in the layout of thesis Tables 4.12 / 4.13.

For each backbone (flownets, lightflow, vgg16), input size (64, 128), preset (compact,
full) and inference pair (``inference.backend`` x ``inference.weights``, named
``<backend>_<weights>``: the offered :data:`swifttrack.inference.COMBINATIONS`, the
:data:`~swifttrack.inference.DROPPED` ones that show why they were dropped, or an old mode
name such as ``fast_w8a8``; w8a8 calibrates on uniform random crops like the benchmark's
inputs), and ``auto`` (:mod:`swifttrack.inference.auto`, choosing for batch 1, 8 and
``--batch``, not cached, its choice printed): batch-1 latency (mean, median,
sd, fps), batched throughput (batch 64), and the framework's end-to-end per-frame
cost (the decoded frame's copy into the tracker's buffer + the crops' window to float +
one batched crop + forward + decode) for 1 and 8 objects. CPU always; a CUDA GPU when
present (then also ``cudagraphs``, :mod:`swifttrack.inference.cuda`; ``gpu_check.sh``
runs the GPU rows alone). The ``default`` mode is the default configuration's tracking step
(its ``model.mirror`` and inference keys), the headline; ``default_reverse`` the same with
``model.reverse=true`` (the time reversal too: the step of ``make run``'s quick runs). A model's
modes are timed in alternating rounds (batch 1), as are the 1- and 8-object frames, so
the machine's drift (+-20 % here) reaches the figures that are compared alike.

Also this machine's roofline: peak fp32 / bf16 matmul FLOP/s (2048 x 2048) and memory
read bandwidth (a large tensor sum), and the batch-1 bound of FlowNetS@64 full and
compact = max(FLOPs / peak, weight bytes / bandwidth), FLOPs = 2 MACs, for the model's
weights and for the weights the specialised model still reads (``specialise``); and the
lowest 8-object / 1-object ratio the roofline allows (8x the FLOPs, the same weights).

Targets reported against (never asserted): end-to-end 8 objects <= 2x 1 object;
batch-1 full FlowNetS@64 <= 2.5 ms and compact <= 1.0 ms with the optimised path.

The CPU's model and the flags ``auto`` prunes by are printed first.

    python benchmarks/bench_inference.py --quick
    python benchmarks/bench_inference.py --modes eager_fp32,aoti_bf16,aoti_w8a8,auto --csv out.csv

``aoti`` packages are cached under data/cache/aoti (``$SWIFTTRACK_DATA``, like the project's
``paths.aoti_dir``; a rerun loads them: build_s small).
"""

from __future__ import annotations

import argparse
import copy
import csv
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from _inference_report import (
    AUTO_WITHIN,
    BACKBONES,
    HEADLINE,
    print_auto_verdict,
    print_default_step,
    print_tables,
)
from _inference_timing import bounds

from swifttrack.config import group_options
from swifttrack.inference import (
    ALIASES,
    COMBINATIONS,
    DROPPED,
    EAGER,
    TOLERANCE,
    Combination,
    build,
    cpu_info,
    make_predict,
)
from swifttrack.inference.auto import OUTPUT_FLOOR
from swifttrack.inference.cpu import unsupported
from swifttrack.inference.timing import interleaved, time_calls
from swifttrack.models import SwiftTrack, model_preset, model_summary
from swifttrack.models.mirror import VIEWS
from swifttrack.tracking.estimators import Estimate
from swifttrack.tracking.tracker import Tracker, no_motion

ROOT = Path(__file__).resolve().parents[1]
SIZES = (64, 128)
PRESETS = tuple(group_options("model"))
AOTI_CACHE = Path(os.environ.get("SWIFTTRACK_DATA", ROOT / "data")) / "cache" / "aoti"
CALIBRATION_PAIRS = 64
MAX_OBJECTS = 36  # end-to-end boxes of 60 x 80 px: 4 rows of 9 fit a 640 x 480 frame
# Besides the pairs (by label or old mode name): auto, the default configuration's step
# (conf/model/<preset>.yaml's mirror, conf/inference's keys), the same with the time reversal
# (model.reverse=true, make run's quick runs), the no-network framework, CUDA
# graphs.
SPECIAL = ("auto", "default", "default_reverse", "identity", "cudagraphs", "openvino_fp32")
STEPS = ("default", "default_reverse")  # the configurations' steps, through make_predict
DEFAULT_MODES = ",".join([c.label for c in COMBINATIONS] + ["auto", *STEPS, "identity"])


def openvino_fn(onnx_fn):
    """OpenVINO's CPU runtime on the graph ``onnx_fp32`` exported (the same file): an
    engine evaluated beside ONNX Runtime, not a project dependency (``pip install
    openvino`` to time it; docs/RESULTS.md, "Inference"). OpenVINO does not read ORT's
    quantised (QOperator) graphs, so there is no ``openvino_w8a8``."""
    try:
        import openvino as ov
    except ImportError as err:
        raise RuntimeError("openvino is not installed (pip install openvino)") from err
    from swifttrack.inference.graph import outputs

    compiled = ov.Core().compile_model(
        str(onnx_fn.path), "CPU",
        {"PERFORMANCE_HINT": "LATENCY", "INFERENCE_NUM_THREADS": torch.get_num_threads(),
         "INFERENCE_PRECISION_HINT": "f32"},  # else bf16 where the CPU has it
    )  # fmt: skip
    request = compiled.create_infer_request()

    def fn(x: torch.Tensor) -> dict[str, torch.Tensor]:
        raw, R = request.infer({0: x.contiguous().numpy()}).values()
        return outputs(torch.from_numpy(raw.copy()), torch.from_numpy(R.copy()))

    return fn


def default_setting(preset: str) -> tuple[bool, str, str]:
    """``(model.mirror, inference.backend, inference.weights)`` of the project's config for
    a model preset: what ``python src/train.py`` and ``track.py`` run."""
    from omegaconf import OmegaConf

    model = OmegaConf.load(ROOT / "conf" / "model" / f"{preset}.yaml")
    inference = OmegaConf.load(ROOT / "conf" / "inference" / "default.yaml")
    return bool(model.get("mirror", False)), str(inference.backend), str(inference.weights)


def step_views(mode: str, preset: str) -> tuple[str, ...]:
    """The prediction views (:data:`swifttrack.models.mirror.VIEWS`) ``mode`` runs with: a
    configuration's step (:data:`STEPS`) its model's, every other mode none (one pass)."""
    if mode not in STEPS:
        return ()
    mirror = default_setting(preset)[0]
    return (("mirror",) if mirror else ()) + (("reverse",) if mode == "default_reverse" else ())


def pair_of(mode: str) -> Combination | None:
    """The (backend, weights) pair a ``--modes`` name stands for (None: auto or special)."""
    if mode in ALIASES:
        return ALIASES[mode]
    return next((c for c in (*COMBINATIONS, *DROPPED) if c.label == mode), None)


def tolerance(mode: str) -> float:
    """Max relative difference to eager fp32 that ``mode`` may show (eager itself: 0)."""
    pair = pair_of(mode)
    if pair == EAGER:
        return 0.0
    return TOLERANCE[pair.weights] if pair is not None else max(TOLERANCE.values())


def make_fn(model: SwiftTrack, mode: str, device: str, batch: int = 64, preset: str = "compact"):
    """The inference callable of ``mode``: a pair (``build``, dropped ones included),
    ``auto`` (``make_predict``, choosing for batch 1, 8 and ``batch``), ``default`` (the
    default configuration of ``preset``: its ``model.mirror`` and ``conf/inference`` keys,
    through ``make_predict``), ``default_reverse`` (that with ``model.reverse``),
    ``cudagraphs`` on a GPU and ``identity`` (the identity tracker's no-op network: the
    framework's cost without a network)."""
    if mode == "identity":
        return no_motion
    if mode == "cudagraphs":  # the project's GPU path (what auto runs on a GPU), one pass
        from swifttrack.inference.cuda import CudaGraphInference

        return CudaGraphInference(model, device)
    S = model.input_size

    def calibration() -> torch.Tensor:  # fast_w8a8: crops like the benchmark's inputs
        return torch.rand(CALIBRATION_PAIRS, 6, S, S, generator=torch.Generator().manual_seed(0))

    if mode == "auto" or mode in STEPS:
        backend = weights = "auto"
        if mode in STEPS:
            _, backend, weights = default_setting(preset)
            model = copy.deepcopy(model)
            model.mirror, model.reverse = (v in step_views(mode, preset) for v in VIEWS)
        return make_predict(model, backend, weights, device, AOTI_CACHE, calibration=calibration,
                            batch_sizes=(1, 8, batch))  # fmt: skip
    if mode.startswith("openvino_"):
        if device != "cpu":
            raise ValueError("OpenVINO is timed on the CPU")
        return openvino_fn(build(model.eval(), Combination("onnx", "fp32"), AOTI_CACHE))
    pair = pair_of(mode)
    if pair.backend != "eager" and device != "cpu":
        raise ValueError(f"{pair.label} is the CPU path")
    cal = calibration() if pair.weights == "w8a8" else None
    return build(model.to(device).eval(), pair, AOTI_CACHE, calibration=cal)


def max_diff(fn, ref, x) -> tuple[float, float]:
    """(max abs difference of the 16 head outputs to the fp32 reference, that relative to
    their magnitude or :data:`~swifttrack.inference.auto.OUTPUT_FLOOR`, as ``auto`` checks)."""
    keys = ("centre", "size", "trans", "rot_raw")
    with torch.no_grad():
        a = torch.cat([fn(x)[k].float() for k in keys], 1)
        b = torch.cat([ref(x)[k].float() for k in keys], 1)
    d = float((a - b).abs().max())
    return d, d / max(float(b.abs().max()), OUTPUT_FLOOR)  # auto's measure (rel_diff)


def end_to_end(
    fn, S: int, iters: int, counts=(1, 8), rounds: int = 5, network: dict | None = None
) -> dict[int, list[float]]:
    """Per-frame costs, s, of the framework for each object count: the decoded frame's copy
    into the tracker's uint8 buffer + the crops' window to float + batched crop + forward +
    decode for ``n`` objects of a 640 x 480 frame (what ``track_video`` times, plus the
    copy). Before each frame the tracker's state is restored, untimed (a random network
    would drift the boxes away).

    The counts are timed in alternating rounds of at least 20 frames (a tracker's object
    count is steady over many frames), so a slow spell of the machine hits all of them
    alike and their ratio stays meaningful. ``counts`` lie in 1..``MAX_OBJECTS`` (``main``
    checks ``--objects`` before any work). If ``network`` is a dict, it receives the
    network call's own times inside those frames, ``{n: [s, ...]}``.
    """
    H, W = 480, 640
    rng = np.random.default_rng(0)
    rgb = torch.from_numpy(rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
    frames = torch.zeros(2, H, W, 3, dtype=torch.uint8)
    K = np.array([[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1]])
    setups = {}
    inner: list[float] = []

    def timed(x: torch.Tensor):
        t0 = time.perf_counter()
        out = fn(x)
        inner.append(time.perf_counter() - t0)
        return out

    for n_obj in counts:
        tr = Tracker(timed, S)
        i = np.arange(n_obj)
        cx = 80.0 + 60 * (i % 9)  # rows of 9 boxes of 60 x 80 px, 100 px apart
        y0 = 200.0 + 100 * (i // 9) - 300 * (i >= 27)  # rows at y 200, 300, 400, then 100
        box = np.stack([cx - 30, y0, np.full(n_obj, 60.0), np.full(n_obj, 80.0)], 1)
        R = np.repeat(np.eye(3)[None], n_obj, 0)
        t = np.stack([(cx - 320) * 0.8, (y0 - 200) * 0.8, np.full(n_obj, 800.0)], 1)
        est = Estimate(np.arange(1, n_obj + 1), box, R, t, np.ones(n_obj))
        setups[n_obj] = (tr, tr.reset(est, W, H).copy())

    def frame(tr: Tracker) -> None:
        frames[1].copy_(rgb)
        tr.step(frames, 0, K)

    times: dict[int, list[float]] = {n: [] for n in counts}
    per_round, warmup = max(iters // rounds, 20), 5
    for _ in range(rounds):
        for n_obj in counts:
            tr, state = setups[n_obj]
            inner.clear()

            def restore(tr=tr, state=state) -> None:
                tr.state = state.copy()

            times[n_obj] += time_calls(
                lambda tr=tr: frame(tr), warmup, per_round, budget_s=math.inf, setup=restore
            )
            if network is not None:
                network.setdefault(n_obj, []).extend(inner[warmup:])
    return times


def build_fns(model, modes, device: str, args, name: str, preset: str) -> tuple[dict, dict]:
    """``{mode: fn}`` and ``{mode: build s}`` of the modes that build here (--quick compiles
    only FlowNetS@64); prints auto's choice."""
    fns, builds = {}, {}
    thesis = (model.backbone_name, model.input_size) == HEADLINE
    for mode in modes:
        if device == "cpu" and mode == "cudagraphs":
            continue
        heavy = mode not in ("identity", "eager", EAGER.label, "bf16", "eager_bf16")
        if heavy and args.quick and not thesis:
            continue
        try:
            t0 = time.perf_counter()
            fns[mode] = make_fn(model, mode, device, args.batch, preset)
            builds[mode] = time.perf_counter() - t0
        except (RuntimeError, ValueError) as err:  # e.g. aoti on cuda
            print(f"  {name} {mode}: unavailable ({err})")
            continue
        if hasattr(fns[mode], "choice"):
            c = fns[mode].choice
            print(f"  {name} {mode} chose in {builds[mode]:.1f} s: {c.summary()}; rejected: "
                  f"{c.rejected or 'none'}", flush=True)  # fmt: skip
    return fns, builds


def end_to_end_row(fn, S: int, args) -> dict:
    """The end-to-end columns (FlowNetS@64 on the CPU): per-frame medians and means, s."""
    inside: dict[int, list[float]] = {}
    timed = end_to_end(fn, S, args.iters, sorted({1, 8, *args.objects}), network=inside)
    row = {}
    for n, ts in timed.items():
        row[f"e2e_{n}obj_s"] = statistics.median(ts)
        row[f"e2e_{n}obj_network_s"] = statistics.median(inside[n])
        if n in (1, 8):
            row[f"e2e_{n}obj_mean_s"] = statistics.mean(ts)
    row["e2e_ratio"] = row["e2e_8obj_s"] / row["e2e_1obj_s"]
    return row


def print_row(row: dict, name: str) -> None:
    """One mode's line."""
    e2e = "e2e_1obj_s" in row and not math.isnan(row["e2e_1obj_s"])
    print(
        f"  {name} {row['mode']:12s} {row['mean_s'] * 1e3:8.3f} ms (median "
        f"{row['median_s'] * 1e3:.3f}, sd {row['sd_s'] * 1e3:.3f})  {row['fps']:7.1f} fps  "
        f"b{row['batch']} {row['batch_fps']:8.1f}/s  "
        + (
            f"e2e 1 obj {row['e2e_1obj_s'] * 1e3:.2f} ms, 8 obj {row['e2e_8obj_s'] * 1e3:.2f} ms "
            f"(x{row['e2e_ratio']:.2f}; network in the loop "
            f"{row['e2e_1obj_network_s'] * 1e3:.2f} / {row['e2e_8obj_network_s'] * 1e3:.2f} ms)  "
            if e2e
            else ""
        )
        + (
            "(no network)"
            if row["mode"] == "identity"
            else f"maxdiff {row['max_abs_diff']:.2e} (rel {row['rel_diff']:.1e} "
            f"{'<=' if row['within_tol'] else '>'} {row['tolerance']:g})"
        ),
        flush=True,
    )


def bench_model(model, preset: str, modes, device: str, args) -> list[dict]:
    """Every mode of one network: batch 1 (the modes in alternating rounds, so a slow spell
    of the machine hits them alike), batch ``args.batch`` and, for FlowNetS@64 on the CPU,
    the end-to-end frames."""
    S = model.input_size
    name = f"{model.backbone_name:9s}@{S:<3d} {preset:7s}"
    s, ref, x1 = model_summary(model), build(model, EAGER), torch.rand(1, 6, S, S, device=device)
    fns, builds = build_fns(model, modes, device, args, name, preset)
    batch1 = interleaved({m: (lambda fn=fn: fn(x1)) for m, fn in fns.items()}, args.iters, device)
    rows = []
    for mode, fn in fns.items():
        # a configuration's step is checked against the eager step of its own views
        vw = step_views(mode, preset)
        r = build(model, EAGER, mirror=vw) if vw else ref
        d_abs, d_rel = (math.nan, math.nan) if mode == "identity" else max_diff(fn, r, x1)
        ts, xb = batch1[mode], torch.rand(args.batch, 6, S, S, device=device)
        tb = time_calls(lambda fn=fn, xb=xb: fn(xb), 1, 3 if args.quick else 10, device, 5.0)
        mean = statistics.mean(ts)
        row = {
            "device": device, "kind": "model", "backbone": model.backbone_name,
            "input_size": S, "preset": preset, "mode": mode,
            "params_M": s["params"] / 1e6, "gmacs": s["macs"] / 1e9,
            "mean_s": mean, "median_s": statistics.median(ts),
            "sd_s": statistics.stdev(ts) if len(ts) > 1 else math.nan, "fps": 1 / mean,
            "batch": args.batch, "batch_fps": args.batch / statistics.median(tb),
            "e2e_1obj_s": math.nan, "e2e_8obj_s": math.nan, "e2e_ratio": math.nan,
            "max_abs_diff": d_abs, "rel_diff": d_rel, "tolerance": tolerance(mode),
            "within_tol": d_rel <= tolerance(mode),
            "pair": fn.choice.summary() if hasattr(fn, "choice") else mode,
            "mirror": "mirror" in vw, "reverse": "reverse" in vw,
            "build_s": builds[mode], "threads": torch.get_num_threads(),
        }  # fmt: skip
        if (model.backbone_name, S) == HEADLINE:  # on a GPU too: crops on the CPU
            on = fn if device == "cpu" else (lambda x, fn=fn: fn(x.to(device, non_blocking=True)))
            row.update(end_to_end_row(on, S, args))
        rows.append(row)
        print_row(row, name)
    return rows


def bench(args) -> list[dict]:
    rows = []
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() and not args.cpu_only else [])
    if args.gpu_only:
        if not torch.cuda.is_available():
            raise SystemExit("--gpu-only: torch sees no CUDA GPU here.")
        devices = ["cuda"]
    for device in devices:
        rows += bounds(device, args.quick)
        modes = list(args.modes)
        if device == "cuda" and "cudagraphs" not in modes:
            modes.append("cudagraphs")
        for backbone in args.backbones:
            for S in args.sizes:
                for preset in args.presets:
                    torch.manual_seed(0)
                    model = SwiftTrack(backbone, S, **model_preset(preset)).eval().to(device)
                    rows += bench_model(model, preset, modes, device, args)
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="few iterations; compile only FlowNetS@64")
    p.add_argument("--modes", default=DEFAULT_MODES,
                   help="comma list of pairs <backend>_<weights> (offered: "
                   f"{', '.join(c.label for c in COMBINATIONS)}; dropped: "
                   f"{', '.join(c.label for c in DROPPED)}), old mode names "
                   f"({', '.join(ALIASES)}), or {', '.join(SPECIAL)} (identity: no network, "
                   "the framework alone; cudagraphs: GPU only)")  # fmt: skip
    p.add_argument("--backbones", default=",".join(BACKBONES))
    p.add_argument("--sizes", default="64,128")
    p.add_argument("--presets", default=",".join(PRESETS))
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--objects", default="1,8",
                   help="object counts of the end-to-end frames (1 and 8 always; extra "
                   "counts get CSV columns e2e_<n>obj_s)")  # fmt: skip
    p.add_argument("--iters", type=int, default=None)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: all)")
    p.add_argument("--cpu-only", action="store_true")
    p.add_argument("--gpu-only", action="store_true", help="the CUDA rows alone (gpu_check.sh)")
    p.add_argument("--csv", type=Path, default=ROOT / "outputs" / "bench_inference.csv")
    args = p.parse_args(argv)
    args.modes_default = args.modes == DEFAULT_MODES
    args.modes = [m for m in args.modes.split(",") if m]
    args.backbones = [b for b in args.backbones.split(",") if b]
    args.sizes = [int(s) for s in args.sizes.split(",") if s]
    args.presets = [s for s in args.presets.split(",") if s]
    args.objects = [int(n) for n in args.objects.split(",") if n]
    if any(not 1 <= n <= MAX_OBJECTS for n in args.objects):
        p.error(f"--objects must be counts in 1..{MAX_OBJECTS} (the boxes that fit), "
                f"got {args.objects}")  # fmt: skip
    if unknown := [m for m in args.modes if m not in SPECIAL and pair_of(m) is None]:
        p.error(f"--modes: unknown {unknown}; see --help for the pairs and names")
    args.iters = args.iters or (30 if args.quick else 200)
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
        f"load average {os.getloadavg()[0]:.1f} (other processes distort CPU timings)"
    )
    cpu = cpu_info()
    print(
        f"CPU {cpu.model or 'unknown'}; flags auto uses: {', '.join(cpu.reported) or 'none read'}"
    )
    if args.modes_default:  # a pair the CPU's flags rule out would spend minutes to lose
        for m in list(args.modes):
            pair = pair_of(m)
            if pair is not None and (why := unsupported(pair, cpu.flags)):
                args.modes.remove(m)
                print(f"skipping {m}: {why} (name it in --modes to time it anyway)")
    rows = bench(args)
    print_tables(rows)
    if any(r["mode"] in STEPS for r in rows):
        print(
            "\nThe default configuration's tracking step, end to end (medians; what "
            "`python src/train.py` / track.py run):"
        )
        print_default_step(rows)
    if any(r["mode"] == "auto" for r in rows):
        print(f"\nauto against its target (within {AUTO_WITHIN:.0%} of the best pair, medians):")
        print_auto_verdict(rows)
    args.csv.parent.mkdir(parents=True, exist_ok=True)
    fields = sorted({k for r in rows for k in r}, key=lambda k: (k not in rows[0], k))
    with args.csv.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    print(f"\nwrote {args.csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
