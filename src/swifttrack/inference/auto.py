"""``auto``: the fastest correct (backend, weights) pair for this machine and checkpoint,
per batch size that tracking uses.

No fixed pair is best everywhere: bf16 wins where the CPU has AVX512-BF16 or AMX and loses
where it is emulated, a pair that wins at batch 1 can lose at the batch of 8 objects, and
int8 helps the full model more than the compact one. So ``auto``

1. keeps the offered pairs the request allows (``inference.backend`` / ``weights``, either
   may be fixed) that the CPU's flags do not rule out (:mod:`~swifttrack.inference.cpu`);
2. builds each, checks it against eager fp32 on calibration crops (max abs difference of
   the head outputs within :data:`~swifttrack.inference.settings.TOLERANCE` of their
   scale) and rejects one that fails or does not build;
3. times the survivors at every batch size (in alternating rounds, ``budget_s`` each),
   eager included, and takes the fastest per batch size, eager unless another is faster
   by more than ``MARGIN``, so it is not slower than eager where it measured; a batch
   runs on the pair of the smallest measured size >= it.

The choice is cached as JSON in ``auto_dir``, keyed by the CPU model and flags, the torch
version and threads, the checkpoint's content hash, the batch sizes, the request and the
compiled code's hash: a second run reuses it without measuring. The timings are cached
apart, keyed by the architecture instead of the checkpoint (speed does not depend on the
weights' values, correctness does): another checkpoint of a measured architecture (the
next run of a sweep, the next table row) times nothing and builds only the pairs the cached
timings rank fastest, checking each against eager on its own crops and going down the
ranking past one that fails.
"""

from __future__ import annotations

import json
import logging
import math
import os
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch

from swifttrack.inference.auto_cache import (  # noqa: F401 - cache_key: auto's API
    _cache_path,
    _write_json,
    architecture_hash,
    cache_key,
    checkpoint_hash,
    load_timings,
    save_timings,
    timing_key,
)
from swifttrack.inference.cpu import cpu_info, unsupported
from swifttrack.inference.settings import (
    AUTO,
    EAGER,
    SLOW_BUILDS,
    TOLERANCE,
    Combination,
    matching,
    parse_label,
)

log = logging.getLogger(__name__)

PredictFn = Callable[[torch.Tensor], dict[str, torch.Tensor]]
BUDGET_S = 0.3  # measurement per candidate and batch size, s
ROUNDS = 3  # ... in this many alternating rounds
CHECK_CROPS = 32  # calibration crops the correctness check compares on (at least)
MARGIN = 0.05  # a pair replaces eager only where it is faster by more than this fraction
HEAD_KEYS = ("centre", "size", "trans", "rot_raw")


@dataclass
class AutoChoice:
    """What ``auto`` chose, and why.

    Attributes:
        pairs: ``{batch size: pair}``.
        median_ms: ``{pair label: {batch size: median ms per call}}`` of the measured pairs.
        rel_diff: ``{pair label: relative max difference to eager}``.
        rejected: ``{pair label: reason}`` (pruned by the CPU flags, failed to build, or
            outside its tolerance).
        built: the predict functions built while measuring (not cached).
    """

    pairs: dict[int, Combination]
    median_ms: dict[str, dict[int, float]] = field(default_factory=dict)
    rel_diff: dict[str, float] = field(default_factory=dict)
    rejected: dict[str, str] = field(default_factory=dict)
    built: dict[Combination, PredictFn] = field(default_factory=dict, repr=False)

    def to_json(self) -> dict:
        return {
            "pairs": {str(b): p.label for b, p in self.pairs.items()},
            "median_ms": {k: {str(b): v for b, v in d.items()} for k, d in self.median_ms.items()},
            "rel_diff": self.rel_diff,
            "rejected": self.rejected,
        }

    @classmethod
    def from_json(cls, d: dict) -> AutoChoice:
        return cls(
            {int(b): parse_label(p) for b, p in d["pairs"].items()},
            {k: {int(b): float(v) for b, v in t.items()} for k, t in d["median_ms"].items()},
            {k: float(v) for k, v in d["rel_diff"].items()},
            dict(d["rejected"]),
        )

    def summary(self) -> str:
        """One line: the pair per batch size, its time and eager's."""
        parts = []
        for b, p in sorted(self.pairs.items()):
            ms, eager = self.median_ms.get(p.label, {}).get(b), self.median_ms.get(EAGER.label, {})
            parts.append(
                f"batch {b}: {p.label}"
                + (
                    f" {ms:.3f} ms (eager {eager[b]:.3f} ms)"
                    if ms is not None and b in eager
                    else ""
                )
            )
        return "; ".join(parts)


def candidates(
    backend: str, weights: str, flags: frozenset[str], calibrated: bool
) -> tuple[list[Combination], dict[str, str]]:
    """The pairs worth measuring for a request, and the reasons the others were pruned.

    Eager fp32 is always among them (the reference, and the fallback). With ``backend``
    ``auto``, the backends of :data:`~swifttrack.inference.settings.SLOW_BUILDS` are left
    out (tens of seconds a build, and slower than ``onnx`` where measured); name one as
    ``inference.backend`` to have auto measure its pairs."""
    from swifttrack.inference.onnx import available

    kept, pruned = [EAGER], {}
    onnx_missing = available()
    for pair in matching(backend, weights):
        why = unsupported(pair, flags) if flags else None
        if backend == AUTO and pair.backend in SLOW_BUILDS:
            why = f"slow to build; inference.backend={pair.backend} measures it"
        if pair.backend == "onnx" and onnx_missing:
            why = onnx_missing
        if pair.weights == "w8a8" and not calibrated:
            why = "no calibration crops"
        if why:
            pruned[pair.label] = why
        elif pair != EAGER:
            kept.append(pair)
    return kept, pruned


def choose(
    median_s: dict[Combination, dict[int, float]], batch_sizes: Sequence[int]
) -> dict[int, Combination]:
    """The fastest measured pair per batch size; eager unless another beats it by more than
    ``MARGIN`` (a lead within the measurement's noise could be a loss).

    Args:
        median_s: ``{pair: {batch size: median s per call}}`` of the correct pairs; eager's
            must be there.
    """
    res = {}
    for b in batch_sizes:
        timed = {p: t[b] for p, t in median_s.items() if b in t and math.isfinite(t[b])}
        best = min(timed, key=lambda p: (timed[p], p != EAGER)) if timed else EAGER
        if best != EAGER and EAGER in timed and timed[best] > (1 - MARGIN) * timed[EAGER]:
            best = EAGER
        res[b] = best
    return res


def _heads(fn: PredictFn, x: torch.Tensor, batch: int) -> dict[str, torch.Tensor]:
    """``fn`` over ``x`` in chunks of ``batch`` rows (a compiled pair then compiles no
    bucket beyond those it is measured at)."""
    with torch.no_grad():
        outs = [fn(c) for c in x.split(batch)]
    return {k: torch.cat([o[k] for o in outs]) for k in HEAD_KEYS}


# The smallest output magnitude a difference is taken relative to: the head outputs are crop
# widths, log ratios and the rotation head's raw values, so a thousandth is 0.06 px at 64 px.
# Without it a network whose averaged outputs nearly cancel (an untrained one with
# model.reverse: its pair and reversal predict almost the same raw outputs, ~1e-8) would fail
# fp32 pairs whose outputs agree with eager's to 1e-10.
OUTPUT_FLOOR = 1e-3


def rel_diff(
    fn: PredictFn, ref: dict[str, torch.Tensor], x: torch.Tensor, batch: int | None = None
) -> float:
    """Max abs difference of ``fn(x)``'s head outputs (in chunks of ``batch`` rows; None =
    one call) to ``ref``'s, over their max magnitude or :data:`OUTPUT_FLOOR` if that is
    larger (NaN-safe: a NaN output gives inf)."""
    out = _heads(fn, x, batch or max(len(x), 1))
    a = torch.cat([out[k].float() for k in HEAD_KEYS], 1)
    b = torch.cat([ref[k].float() for k in HEAD_KEYS], 1)
    d = float((a - b).abs().max()) if len(a) else 0.0
    return d / max(float(b.abs().max()), OUTPUT_FLOOR) if math.isfinite(d) else math.inf


def time_call(fn: PredictFn, x: torch.Tensor, budget_s: float) -> list[float]:
    """Per-call wall times, s: one warm-up call, then calls until ``budget_s`` (at least 3)."""
    fn(x)
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < 3 or time.perf_counter() - start < budget_s:
        t0 = time.perf_counter()
        fn(x)
        times.append(time.perf_counter() - t0)
    return times


def measure(
    fns: dict[Combination, PredictFn], inputs: dict[int, torch.Tensor], budget_s: float
) -> dict[Combination, dict[int, float]]:
    """Median s per call of every pair at every batch size, in ``ROUNDS`` alternating rounds
    (a slow spell of the machine reaches every pair alike)."""
    times: dict[Combination, dict[int, list[float]]] = {p: {b: [] for b in inputs} for p in fns}
    for _ in range(ROUNDS):
        for b, x in inputs.items():
            for p, fn in fns.items():
                times[p][b] += time_call(fn, x, budget_s / ROUNDS)
    return {p: {b: statistics.median(ts) for b, ts in d.items()} for p, d in times.items()}


def load_choice(auto_dir: Path | None, key: dict) -> AutoChoice | None:
    """The cached choice for ``key``, or None (absent, unreadable or of another key)."""
    if auto_dir is None:
        return None
    path = _cache_path(auto_dir, key)
    try:
        d = json.loads(path.read_text())
        if d.get("key") == key:
            return AutoChoice.from_json(d["choice"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        if path.exists():
            log.warning("auto: ignoring the unreadable cache %s (%s)", path, err)
    return None


def save_choice(auto_dir: Path | None, key: dict, choice: AutoChoice) -> Path | None:
    """Write the choice atomically (a concurrent process reads all or nothing)."""
    if auto_dir is None:
        return None
    return _write_json(_cache_path(auto_dir, key), {"key": key, "choice": choice.to_json()})


def _checked(
    pairs: list[Combination], build: Callable[[Combination, int], PredictFn],
    crops: torch.Tensor, batch: int, choice: AutoChoice,
) -> dict[Combination, PredictFn]:  # fmt: skip
    """Build every pair and keep those whose outputs match eager's on ``crops`` (run in
    chunks of ``batch``, the largest size measured)."""
    fns = {EAGER: build(EAGER, batch)}
    ref = _heads(fns[EAGER], crops, batch)
    todo = [p for p in pairs if p != EAGER]
    for i, pair in enumerate(todo):
        # Each build (an AOTInductor package) can take tens of seconds: say which is running.
        log.info("auto: building and checking %s (%d/%d)", pair.label, i + 1, len(todo))
        t0 = time.perf_counter()
        if fn := _check_one(pair, build, ref, crops, batch, choice):
            fns[pair] = fn
        log.info("auto: %s %s in %.1f s", pair.label, "ready" if fn else "rejected",
                 time.perf_counter() - t0)  # fmt: skip
    return fns


def _check_one(
    pair: Combination, build: Callable[[Combination, int], PredictFn],
    ref: dict[str, torch.Tensor], crops: torch.Tensor, batch: int, choice: AutoChoice,
) -> PredictFn | None:  # fmt: skip
    """Build ``pair`` and return it if its outputs on ``crops`` are within its tolerance of
    eager's ``ref``; else record why in ``choice.rejected`` and return None."""
    try:
        fn = build(pair, batch)
    except (RuntimeError, ValueError) as err:
        choice.rejected[pair.label] = f"failed to build: {err}"
        return None
    d = choice.rel_diff[pair.label] = rel_diff(fn, ref, crops, batch)
    if d <= TOLERANCE[pair.weights]:
        return fn
    choice.rejected[pair.label] = f"outputs {d:.1e} from eager > {TOLERANCE[pair.weights]:g}"
    return None


def select(
    backend: str, weights: str, batch_sizes: Sequence[int],
    build: Callable[[Combination, int], PredictFn], crops: torch.Tensor | None,
    shape: tuple[int, int], flags: frozenset[str], budget_s: float = BUDGET_S,
    timer: Callable[..., dict[Combination, dict[int, float]]] = measure,
) -> AutoChoice:  # fmt: skip
    """Measure and choose (steps 1 to 3 of the module docstring).

    Args:
        backend, weights: the request (a name or ``auto`` each).
        batch_sizes: the batch sizes to choose for.
        build: ``build(pair, warmup_batch) -> predict`` (raises RuntimeError / ValueError
            where the pair cannot be built).
        crops: ``(N, C, S, S)`` calibration crops (None: w8a8 is pruned and the check runs
            on uniform random crops).
        shape: the network's ``(in_chs, S)``.
        flags: the CPU's flags (empty: nothing is pruned by them).
        timer: ``timer(fns, inputs, budget_s) -> {pair: {batch: median s}}`` (tests inject
            timings here).
    """
    pairs, pruned = candidates(backend, weights, flags, crops is not None and len(crops) > 0)
    choice = AutoChoice({}, rejected=dict(pruned))
    top = max(batch_sizes)
    crops, check = _crops(crops, shape, top)
    fns = _checked(pairs, build, check, top, choice)
    g = torch.Generator().manual_seed(1)
    inputs = {
        b: crops[torch.randint(len(crops), (b,), generator=g)] for b in sorted(set(batch_sizes))
    }
    median_s = (
        timer(fns, inputs, budget_s) if len(fns) > 1 else {EAGER: {b: math.nan for b in inputs}}
    )
    choice.median_ms = {p.label: {b: 1e3 * t for b, t in d.items()} for p, d in median_s.items()}
    choice.pairs = choose(median_s, sorted(inputs))
    choice.built = {p: fn for p, fn in fns.items() if p in choice.pairs.values()}
    return choice


def _crops(
    crops: torch.Tensor | None, shape: tuple[int, int], top: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The crops to time on (uniform random ones without calibration crops) and the check's
    ``(K, C, S, S)`` crops, K >= ``CHECK_CROPS`` a multiple of ``top``."""
    C, S = shape
    if crops is None or not len(crops):
        crops = torch.rand(CHECK_CROPS, C, S, S, generator=torch.Generator().manual_seed(0))
    return crops, crops[torch.arange(-(-CHECK_CROPS // top) * top) % len(crops)]


def select_cached(
    backend: str, weights: str, batch_sizes: Sequence[int],
    build: Callable[[Combination, int], PredictFn], crops: torch.Tensor | None,
    shape: tuple[int, int], flags: frozenset[str], timings_ms: dict[str, dict[int, float]],
) -> AutoChoice:  # fmt: skip
    """Choose from timings measured on another checkpoint of this architecture: rank the
    timed candidates per batch size as :func:`choose` does, build and check only the pairs
    ranked first, and go down the ranking past a pair this checkpoint's outputs reject.
    A pair never timed (the measured checkpoint rejected it) is not considered.

    Args:
        timings_ms: ``{pair label: {batch size: median ms}}`` (:func:`load_timings`).
        Others: as :func:`select`.
    """
    pairs, pruned = candidates(backend, weights, flags, crops is not None and len(crops) > 0)
    choice = AutoChoice({}, rejected=dict(pruned))
    top, sizes = max(batch_sizes), sorted(set(int(b) for b in batch_sizes))
    _, check = _crops(crops, shape, top)
    fns = {EAGER: build(EAGER, top)}
    ref = _heads(fns[EAGER], check, top)
    left = [p for p in pairs if p.label in timings_ms]
    while True:
        median_s = {p: {b: ms / 1e3 for b, ms in timings_ms[p.label].items()} for p in left}
        pick = choose(median_s, sizes)
        new = sorted({p for p in pick.values() if p not in fns}, key=lambda p: p.label)
        if not new:
            break
        for pair in new:
            if fn := _check_one(pair, build, ref, check, top, choice):
                fns[pair] = fn
            else:
                left.remove(pair)
    choice.median_ms = {p.label: dict(timings_ms[p.label]) for p in left}
    choice.pairs = pick
    choice.built = {p: fns[p] for p in set(pick.values())}
    return choice


class AutoInference:
    """The predict function of a choice: a batch runs on the pair chosen for the smallest
    measured batch size >= it (the largest for bigger batches).

    Attributes:
        choice: the :class:`AutoChoice`.
    """

    def __init__(self, choice: AutoChoice, build: Callable[[Combination, int], PredictFn]) -> None:
        self.choice = choice
        self.sizes = sorted(choice.pairs)
        built = dict(choice.built)
        self._fns: dict[int, PredictFn] = {}
        for b in self.sizes:
            pair = choice.pairs[b]
            if pair not in built:
                built[pair] = build(pair, b)
            self._fns[b] = built[pair]

    def __call__(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        n = x.shape[0]
        b = next((s for s in self.sizes if s >= n), self.sizes[-1])
        return self._fns[b](x)


def auto_inference(
    model: torch.nn.Module, backend: str, weights: str, batch_sizes: Sequence[int],
    build: Callable[[Combination, int], PredictFn],
    calibration: Callable[[], torch.Tensor | None], auto_dir: str | os.PathLike[str] | None,
    budget_s: float = BUDGET_S, timer: Callable[..., dict] = measure,
) -> AutoInference:  # fmt: skip
    """``auto``: the cached choice for this machine and checkpoint, or a new one (measured,
    logged and cached); see the module docstring.

    Args:
        calibration: returns the calibration crops (or None); called only to measure.
        budget_s, timer: as :func:`select`.
    """
    cpu = cpu_info()
    key = cache_key(model, batch_sizes, (backend, weights), cpu)
    choice = load_choice(auto_dir, key)
    flags = ", ".join(cpu.reported) or "unknown"
    if choice is not None:
        log.info("auto: cached choice (%s; CPU flags %s): %s", auto_dir, flags, choice.summary())
    else:
        t0 = time.perf_counter()
        shape = (model.in_chs, model.input_size)
        tkey = timing_key(key, model)
        timings = load_timings(auto_dir, tkey)
        if timings is not None:
            how = "from the cached timings of this architecture"
            choice = select_cached(
                backend, weights, batch_sizes, build, calibration(), shape, cpu.flags, timings
            )
        else:
            how = "measured"
            choice = select(backend, weights, batch_sizes, build, calibration(), shape,
                            cpu.flags, budget_s, timer)  # fmt: skip
            save_timings(auto_dir, tkey, choice.median_ms)
        path = save_choice(auto_dir, key, choice)
        log.info(
            "auto: chose in %.1f s (%s) on %s (CPU flags %s): %s; rejected: %s; cached in %s",
            time.perf_counter() - t0, how, cpu.model or "an unknown CPU", flags,
            choice.summary(), "; ".join(f"{k} ({v})" for k, v in choice.rejected.items())
            or "none", path,
        )  # fmt: skip
    return AutoInference(choice, build)
