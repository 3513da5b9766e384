"""What a propagation strategy costs per frame: ``Tracker.step`` under every
``tracker.propagation`` (:data:`swifttrack.config.PROPAGATIONS`) with the no-motion
network, so only the framework is timed (crop window, crops, decode, and for
``anchored`` the copy of frame t's window beside the anchor frame), on 480 x 640 uint8
frames. The strategies are timed in alternating rounds (the machine drifts). Prints
figures; asserts nothing.

    python benchmarks/bench_propagation.py [--objects 4] [--rounds 20] [--steps 29]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from swifttrack.config import PROPAGATIONS
from swifttrack.tracking.estimators import Estimate
from swifttrack.tracking.tracker import Tracker, no_motion

H, W = 480, 640
K = np.array([[1066.8, 0.0, 313.0], [0.0, 1067.5, 241.3], [0.0, 0.0, 1.0]])


def estimate(n: int) -> Estimate:
    """``n`` 60 x 80 px objects side by side, 800 mm away."""
    boxes = np.array([[40.0 + (W - 120) * i / max(n, 1), 150.0, 60.0, 80.0] for i in range(n)])
    return Estimate(
        obj_id=np.arange(1, n + 1),
        box_xywh=boxes,
        R_m2c=np.tile(np.eye(3), (n, 1, 1)),
        t_m2c=np.tile([0.0, 0.0, 800.0], (n, 1)),
        score=np.ones(n),
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--objects", type=int, default=4)
    p.add_argument("--rounds", type=int, default=20, help="estimator periods per strategy")
    p.add_argument("--steps", type=int, default=29, help="propagated frames per period")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    frames = torch.randint(0, 256, (2, H, W, 3), dtype=torch.uint8, generator=torch.Generator())
    est = estimate(args.objects)
    trackers = {name: Tracker(no_motion, 64, propagation=name) for name in PROPAGATIONS}
    times: dict[str, list[float]] = {name: [] for name in trackers}
    for _ in range(args.rounds):
        for name, tr in trackers.items():
            tr.reset(est, W, H)
            for i in range(1, args.steps + 1):
                t0 = time.perf_counter()
                tr.step(frames, (i - 1) % 2, K)
                times[name].append(time.perf_counter() - t0)
    print(f"Tracker.step, no-motion network, {args.objects} objects, {H}x{W} uint8 frames:")
    for name, ts in times.items():
        ms = 1e3 * np.asarray(ts)
        print(
            f"  {name:>9}: median {np.median(ms):.3f} ms, mean {ms.mean():.3f} ms, "
            f"p90 {np.percentile(ms, 90):.3f} ms ({len(ms)} steps)"
        )


if __name__ == "__main__":
    main()
