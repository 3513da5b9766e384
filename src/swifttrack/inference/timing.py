"""Wall-clock timing of an inference callable: what ``benchmarks/bench_inference.py`` times
and what a training run logs as ``latency/batch1_ms`` (one routine, so a study's latency
objective is the benchmark's batch-1 figure for the same setting on the same machine).

Figures only: nothing here asserts a time. Other processes on the machine distort them;
the median resists a slow spell better than the mean.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import torch

#: Calls per batch-1 measurement (the benchmark's default ``--iters``).
BATCH1_ITERS = 200


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def time_calls(
    fn: Callable[[], object], warmup: int, iters: int, device: str = "cpu",
    budget_s: float = 5.0, setup: Callable[[], object] | None = None,
) -> list[float]:  # fmt: skip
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


def interleaved(
    fns: dict[str, Callable[[], object]], iters: int, device: str = "cpu", rounds: int = 5
) -> dict[str, list[float]]:
    """Per-call wall times, s, of several callables timed in alternating rounds.

    Each round times every callable for ``iters / rounds`` calls (at least 10) after 3
    warm-up calls, so machine drift between rounds reaches all of them alike.
    """
    times: dict[str, list[float]] = {k: [] for k in fns}
    per_round = max(iters // rounds, 10)
    for _ in range(rounds):
        for k, fn in fns.items():
            times[k] += time_calls(fn, 3, per_round, device, budget_s=2.0)
    return times


def batch1_latency(
    predict: Callable[[torch.Tensor], object], input_size: int, iters: int = BATCH1_ITERS,
    channels: int = 6, seed: int = 0,
) -> dict[str, float]:  # fmt: skip
    """Batch-1 latency of a predict function on the CPU, timed as the inference benchmark
    times its batch-1 column (:func:`interleaved`: 5 rounds, 3 warm-up calls each, at most
    2 s a round) on one uniform random crop pair.

    Args:
        predict: the network's inference function, ``(1, C, S, S)`` crops -> head outputs
            (the pairs' functions run under ``torch.no_grad`` themselves).
        input_size: S, pixels.
        iters: calls in all, at least 10 in each of the 5 rounds (fewer where a round's 2 s
            run out).
        channels: C (6: two RGB crops).
        seed: of the random crop pair.

    Returns:
        ``latency/batch1_ms`` (median ms per call), ``latency/batch1_mean_ms``,
        ``latency/batch1_sd_ms`` and ``latency/batch1_calls`` (calls timed).
    """
    if int(input_size) < 1 or int(iters) < 1:
        raise ValueError(f"batch1_latency needs input_size >= 1 and iters >= 1, got "
                         f"{input_size=}, {iters=}.")  # fmt: skip
    gen = torch.Generator().manual_seed(int(seed))
    x1 = torch.rand(1, channels, int(input_size), int(input_size), generator=gen)

    ts = interleaved({"predict": lambda: predict(x1)}, int(iters))["predict"]
    return {
        "latency/batch1_ms": statistics.median(ts) * 1e3,
        "latency/batch1_mean_ms": statistics.mean(ts) * 1e3,
        "latency/batch1_sd_ms": (statistics.stdev(ts) if len(ts) > 1 else 0.0) * 1e3,
        "latency/batch1_calls": float(len(ts)),
    }
