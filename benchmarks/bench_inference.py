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
present (then also CUDA graphs via ``torch.compile(mode="reduce-overhead")``). A model's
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

``aoti`` packages are cached under outputs/cache/aoti (a rerun loads them: build_s small).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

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
    specialise,
)
from swifttrack.models import SwiftTrack, count_macs, model_preset, model_summary
from swifttrack.tracking.estimators import Estimate
from swifttrack.tracking.tracker import Tracker, no_motion

ROOT = Path(__file__).resolve().parents[1]
BACKBONES = ("flownets", "lightflow", "vgg16")
SIZES = (64, 128)
PRESETS = ("compact", "full")
AOTI_CACHE = ROOT / "outputs" / "cache" / "aoti"
CALIBRATION_PAIRS = 64
MAX_OBJECTS = 36  # end-to-end boxes of 60 x 80 px: 4 rows of 9 fit a 640 x 480 frame
# Besides the pairs (by label or old mode name): auto, the no-network framework, CUDA graphs.
SPECIAL = ("auto", "identity", "cudagraphs")
DEFAULT_MODES = ",".join([c.label for c in COMBINATIONS] + ["auto", "identity"])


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


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def time_calls(fn, warmup: int, iters: int, device: str = "cpu", budget_s: float = 5.0, setup=None):
    """Per-call wall times, s (stops early after ``budget_s``, at least 3 calls);
    ``setup()``, if given, runs untimed before every call, warm-up ones included."""
    for _ in range(warmup):
        if setup is not None:
            setup()
        fn()
    _sync(device)
    times = []
    start = time.perf_counter()
    for _ in range(iters):
        if setup is not None:
            setup()
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t0)
        if len(times) >= 3 and time.perf_counter() - start > budget_s:
            break
    return times


def interleaved(fns: dict, iters: int, device: str = "cpu", rounds: int = 5) -> dict:
    """Per-call wall times, s, of several callables timed in alternating rounds.

    Each round times every callable for ``iters / rounds`` calls (at least 10) after 3
    warm-up calls, so machine drift between rounds reaches all of them alike.
    """
    times: dict = {k: [] for k in fns}
    per_round = max(iters // rounds, 10)
    for _ in range(rounds):
        for k, fn in fns.items():
            times[k] += time_calls(fn, 3, per_round, device, budget_s=2.0)
    return times


def roofline(device: str, quick: bool) -> dict[str, float]:
    """Peak matmul FLOP/s (fp32, bf16; on CPU also int8: oneDNN's u8 x s8 GEMM, the kernel of
    ``fast_w8a8``) and memory read bandwidth (B/s) of ``device``."""
    n = 2048
    res = {}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        a = torch.randn(n, n, device=device, dtype=dtype)
        b = torch.randn(n, n, device=device, dtype=dtype)
        ts = time_calls(lambda a=a, b=b: a @ b, 2, 5 if quick else 20, device, 3.0)
        res[f"peak_{name}_flops"] = 2 * n**3 / min(ts)
    if device == "cpu":
        x = torch.randint(0, 256, (n, n), dtype=torch.uint8)
        w = torch.ops.onednn.qlinear_prepack(
            torch.randint(-127, 128, (n, n), dtype=torch.int8), [n, n]
        )
        ws, wz = torch.ones(n), torch.zeros(n, dtype=torch.int64)
        qlinear = torch.ops.onednn.qlinear_pointwise

        def int8_mm():
            return qlinear(x, 1.0, 128, w, ws, wz, None, 1.0, 0, torch.float32, "none", [], "")

        res["peak_int8_flops"] = 2 * n**3 / min(time_calls(int8_mm, 2, 5 if quick else 20))
    numel = (64 if quick else 256) * 2**20 // 4  # fp32 elements (64 / 256 MiB)
    x = torch.rand(numel, device=device)
    ts = time_calls(lambda: x.sum(), 2, 5 if quick else 20, device, 3.0)
    res["bandwidth_Bps"] = x.numel() * 4 / min(ts)
    return res


def make_fn(model: SwiftTrack, mode: str, device: str, batch: int = 64):
    """The inference callable of ``mode``: a pair (``build``, dropped ones included),
    ``auto`` (``make_predict``, choosing for batch 1, 8 and ``batch``), ``cudagraphs`` on a
    GPU and ``identity`` (the identity tracker's no-op network: the framework's cost
    without a network)."""
    if mode == "identity":
        return no_motion
    if mode == "cudagraphs":
        m = model.eval()
        compiled = torch.compile(m, mode="reduce-overhead")

        def fn(x):
            with torch.no_grad():
                return compiled(x)

        return fn
    S = model.input_size

    def calibration() -> torch.Tensor:  # fast_w8a8: crops like the benchmark's inputs
        return torch.rand(CALIBRATION_PAIRS, 6, S, S, generator=torch.Generator().manual_seed(0))

    if mode == "auto":
        return make_predict(model, "auto", "auto", device, AOTI_CACHE, calibration=calibration,
                            batch_sizes=(1, 8, batch))  # fmt: skip
    pair = pair_of(mode)
    if pair.backend != "eager" and device != "cpu":
        raise ValueError(f"{pair.label} is the CPU path")
    cal = calibration() if pair.weights == "w8a8" else None
    return build(model.to(device).eval(), pair, AOTI_CACHE, calibration=cal)


def max_diff(fn, ref, x) -> tuple[float, float]:
    """(max abs difference of the 16 head outputs to the fp32 reference, that relative)."""
    keys = ("centre", "size", "trans", "rot_raw")
    with torch.no_grad():
        a = torch.cat([fn(x)[k].float() for k in keys], 1)
        b = torch.cat([ref(x)[k].float() for k in keys], 1)
    d = float((a - b).abs().max())
    return d, d / max(float(b.abs().max()), 1e-12)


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


def bench(args) -> list[dict]:
    rows = []
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() and not args.cpu_only else [])
    for device in devices:
        roof = roofline(device, args.quick)
        int8 = roof.get("peak_int8_flops")
        print(
            f"[{device}] roofline: fp32 {roof['peak_fp32_flops'] / 1e9:.1f} GFLOP/s, "
            f"bf16 {roof['peak_bf16_flops'] / 1e9:.1f} GFLOP/s, "
            + (f"int8 {int8 / 1e9:.1f} GOP/s, " if int8 else "")
            + f"read {roof['bandwidth_Bps'] / 1e9:.1f} GB/s"
        )
        for preset in ("full", "compact"):
            m = SwiftTrack("flownets", 64, **model_preset(preset))
            s = model_summary(m)
            spec = specialise(m)
            n_spec = sum(p.numel() for p in spec.parameters())
            macs_spec = count_macs(spec.forward_heads, torch.rand(1, 6, 64, 64))
            kinds = [
                ("fp32", s["params"], s["macs"], 4, roof["peak_fp32_flops"]),
                ("bf16", s["params"], s["macs"], 2, roof["peak_bf16_flops"]),
                ("bf16_specialised", n_spec, macs_spec, 2, roof["peak_bf16_flops"]),
            ]
            if int8:  # fast_w8a8: the specialised network, one byte per weight
                kinds.append(("int8_specialised", n_spec, macs_spec, 1, int8))
            for name, params, macs, nbytes, peak in kinds:
                wbytes = params * nbytes
                t_flop, t_mem = 2 * macs / peak, wbytes / roof["bandwidth_Bps"]
                bound = max(t_flop, t_mem)
                ratio8 = max(8 * t_flop, t_mem) / bound
                print(
                    f"[{device}] bound FlowNetS@64 {preset} {name}: {bound * 1e3:.3f} ms "
                    f"(compute {t_flop * 1e3:.3f} ms, weights {t_mem * 1e3:.3f} ms; "
                    f"{2 * macs / 1e9:.3f} GFLOP, {params / 1e6:.2f} M params = "
                    f"{wbytes / 1e6:.1f} MB); 8 objects / 1 object >= x{ratio8:.2f}"
                )
                rows.append(
                    {"device": device, "kind": "bound", "backbone": "flownets", "input_size": 64,
                     "preset": preset, "mode": name, "mean_s": bound, "params_M": params / 1e6,
                     "e2e_ratio": ratio8}
                )  # fmt: skip
        modes = list(args.modes)
        if device == "cuda" and "cudagraphs" not in modes:
            modes.append("cudagraphs")
        for backbone in args.backbones:
            for S in args.sizes:
                for preset in args.presets:
                    torch.manual_seed(0)
                    model = SwiftTrack(backbone, S, **model_preset(preset)).eval().to(device)
                    s = model_summary(model)
                    ref = build(model, EAGER)
                    x1 = torch.rand(1, 6, S, S, device=device)
                    fns, builds = {}, {}
                    for mode in modes:
                        if device == "cpu" and mode == "cudagraphs":
                            continue
                        heavy = mode not in ("identity", "eager", EAGER.label, "bf16")
                        if heavy and args.quick and (backbone, S) != ("flownets", 64):
                            continue  # --quick compiles only the thesis network
                        try:
                            t0 = time.perf_counter()
                            fns[mode] = make_fn(model, mode, device, args.batch)
                            builds[mode] = time.perf_counter() - t0
                            if hasattr(fns[mode], "choice"):
                                c = fns[mode].choice
                                print(f"  {backbone}@{S} {preset} auto chose in "
                                      f"{builds[mode]:.1f} s: {c.summary()}; rejected: "
                                      f"{c.rejected or 'none'}", flush=True)  # fmt: skip
                        except (RuntimeError, ValueError) as err:  # e.g. fast on cuda
                            print(f"  {backbone}@{S} {preset} {mode}: unavailable ({err})")
                    # Batch 1: the modes in alternating rounds, so a slow spell of the
                    # machine (+-20 % here) hits them alike and their ratios hold.
                    calls = {m: (lambda fn=fn, x1=x1: fn(x1)) for m, fn in fns.items()}
                    batch1 = interleaved(calls, args.iters, device)
                    for mode, fn in fns.items():
                        no_net = mode == "identity"
                        d_abs, d_rel = (math.nan, math.nan) if no_net else max_diff(fn, ref, x1)
                        ts = batch1[mode]
                        mean, median = statistics.mean(ts), statistics.median(ts)
                        sd = statistics.stdev(ts) if len(ts) > 1 else math.nan
                        xb = torch.rand(args.batch, 6, S, S, device=device)
                        tb = time_calls(lambda fn=fn, xb=xb: fn(xb), 1, 3 if args.quick else 10,
                                        device, 5.0)  # fmt: skip
                        e2e, e2e_mean, net = {}, {}, {}
                        if backbone == "flownets" and S == 64 and device == "cpu":
                            inside: dict[int, list[float]] = {}
                            counts = sorted({1, 8, *args.objects})
                            timed = end_to_end(fn, S, args.iters, counts, network=inside)
                            for n, ts_n in timed.items():
                                e2e[n] = statistics.median(ts_n)
                                e2e_mean[n] = statistics.mean(ts_n)
                                net[n] = statistics.median(inside[n])
                        row = {
                            "device": device, "kind": "model", "backbone": backbone,
                            "input_size": S, "preset": preset, "mode": mode,
                            "params_M": s["params"] / 1e6, "gmacs": s["macs"] / 1e9,
                            "mean_s": mean, "median_s": median, "sd_s": sd, "fps": 1 / mean,
                            "batch": args.batch, "batch_fps": args.batch / statistics.median(tb),
                            "e2e_1obj_s": e2e.get(1, math.nan), "e2e_8obj_s": e2e.get(8, math.nan),
                            "e2e_ratio": e2e[8] / e2e[1] if e2e else math.nan,
                            "e2e_1obj_mean_s": e2e_mean.get(1, math.nan),
                            "e2e_8obj_mean_s": e2e_mean.get(8, math.nan),
                            "e2e_1obj_network_s": net.get(1, math.nan),
                            "e2e_8obj_network_s": net.get(8, math.nan),
                            "max_abs_diff": d_abs, "rel_diff": d_rel,
                            "tolerance": tolerance(mode),
                            "within_tol": d_rel <= tolerance(mode),
                            "pair": getattr(fn, "choice", None) and fn.choice.summary() or mode,
                            "build_s": builds[mode], "threads": torch.get_num_threads(),
                        }  # fmt: skip
                        for n in sorted(set(e2e) - {1, 8}):  # --objects beyond 1 and 8
                            row[f"e2e_{n}obj_s"] = e2e[n]
                            row[f"e2e_{n}obj_network_s"] = net[n]
                        rows.append(row)
                        print(
                            f"  {backbone:9s}@{S:<3d} {preset:7s} {mode:10s} "
                            f"{mean * 1e3:8.3f} ms (median {median * 1e3:.3f}, sd {sd * 1e3:.3f})  "
                            f"{1 / mean:7.1f} fps  "
                            f"b{args.batch} {row['batch_fps']:8.1f}/s  "
                            + (
                                f"e2e 1 obj {e2e[1] * 1e3:.2f} ms, 8 obj {e2e[8] * 1e3:.2f} ms "
                                f"(x{row['e2e_ratio']:.2f}; network in the loop "
                                f"{net[1] * 1e3:.2f} / {net[8] * 1e3:.2f} ms)  "
                                if e2e
                                else ""
                            )
                            + (
                                "(no network)"
                                if no_net
                                else f"maxdiff {d_abs:.2e} (rel {d_rel:.1e} "
                                f"{'<=' if row['within_tol'] else '>'} {row['tolerance']:g})"
                            ),
                            flush=True,
                        )
    return rows


def print_tables(rows: list[dict]) -> None:
    """Table 4.12 layout: one column per backbone; rows mean (s), sd (s), fps."""
    models = [r for r in rows if r["kind"] == "model"]
    nets = [r for r in models if r["mode"] != "identity"]
    keys = sorted({(r["device"], r["input_size"], r["preset"], r["mode"]) for r in nets})
    for device, S, preset, mode in keys:
        cols = {
            r["backbone"]: r
            for r in models
            if (r["device"], r["input_size"], r["preset"], r["mode"]) == (device, S, preset, mode)
        }
        names = [b for b in BACKBONES if b in cols]
        print(f"\nTime inference, batch 1 ({device}, {S}x{S}, {preset}, {mode})")
        print("\t" + "\t".join(names))
        print("Average Inference (s)\t" + "\t".join(f"{cols[b]['mean_s']:.5f}" for b in names))
        print("Inference sd (s)\t" + "\t".join(f"{cols[b]['sd_s']:.5f}" for b in names))
        print("Average Inference (fps)\t" + "\t".join(f"{cols[b]['fps']:.0f}" for b in names))
    e2e = [r for r in models if not math.isnan(r["e2e_1obj_s"])]
    if e2e:
        print("\nFramework per frame, median (FlowNetS@64; Table 4.13 layout: SwiftTrack column)")
        for r in e2e:
            ok = "ok" if r["e2e_ratio"] <= 2 else "MISSED"
            print(
                f"  {r['preset']:7s} {r['mode']:8s} 1 obj {r['e2e_1obj_s'] * 1e3:.2f} ms "
                f"({1 / r['e2e_1obj_s']:.0f} fps), 8 obj {r['e2e_8obj_s'] * 1e3:.2f} ms: "
                f"x{r['e2e_ratio']:.2f} (target <= 2: {ok}); network batch 1 back to back "
                f"{r['median_s'] * 1e3:.2f} ms, in the loop {r['e2e_1obj_network_s'] * 1e3:.2f} ms"
            )
    targets = {"full": 2.5e-3, "compact": 1.0e-3}
    print("\nTargets, batch-1 FlowNetS@64 on CPU (best mode):")
    for preset, target in targets.items():
        cand = [
            r
            for r in nets
            if (r["device"], r["backbone"], r["input_size"], r["preset"])
            == ("cpu", "flownets", 64, preset)
        ]
        if cand:
            best = min(cand, key=lambda r: r["mean_s"])
            ok = "met" if best["mean_s"] <= target else "MISSED"
            print(
                f"  {preset:7s}: mean {best['mean_s'] * 1e3:.3f} ms, median "
                f"{best['median_s'] * 1e3:.3f} ms ({best['mode']}, outputs within "
                f"{best['rel_diff']:.1e} of fp32) vs <= {target * 1e3:.1f} ms: {ok}"
            )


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
    p.add_argument("--presets", default="compact,full")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--objects", default="1,8",
                   help="object counts of the end-to-end frames (1 and 8 always; extra "
                   "counts get CSV columns e2e_<n>obj_s)")  # fmt: skip
    p.add_argument("--iters", type=int, default=None)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: all)")
    p.add_argument("--cpu-only", action="store_true")
    p.add_argument("--csv", type=Path, default=ROOT / "outputs" / "bench_inference.csv")
    args = p.parse_args(argv)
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
    rows = bench(args)
    print_tables(rows)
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
