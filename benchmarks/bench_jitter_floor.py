"""How much of the jittered validation sets' error can a tracker see?

``python benchmarks/bench_jitter_floor.py [hydra overrides]`` splits the identity tracker's
ADD (mm, over the 8 box corners) on the jittered sets DSF and D-10F into the motion
between the frames and the jitter of the t-1 estimate (thesis eq. 4.9-4.13, the validation
bounds), and the jitter into the parts the crops show and the parts they do not:

- the crop follows the jittered box, whose centre moves with the x/y translation jitter:
  visible as the object's offset in the crop;
- the rotation jitter and the depth part of the translation jitter (the box size is
  jittered on its own, not with depth) leave no trace in the images: no network can
  correct them from these crops (nor the extra shift of at most 1 mm on the pose only,
  left out of the invisible part here).

It prints, per set, the identity ADD, the motion alone, the jitter alone and its invisible
part, each a mean over the set's pairs with one draw of the jitter; and two oracle trackers
that keep the t-1 estimate's rotation and depth: ``xy motion`` moves the estimate by the
true x/y motion (what a tracker that reads the motion between the crops perfectly, and
nothing else, would score), ``xy`` puts it at the true x/y at t (the jitter's x/y part
corrected too). The sets without jitter (SSF, S-10F) have no jitter columns. Measured
figures only; nothing is asserted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

#: The jittered validation sets (the others have no estimate jitter).
JITTERED = ("dsf", "d10f")
#: Every validation set, in the order the tables print them.
SETS = ("ssf", "dsf", "s10f", "d10f")


def corner_add(R, t, R_ref, t_ref, corners) -> float:
    """Mean over pairs of the ADD over each pair's 8 box corners, mm (``metrics.add``)."""
    from swifttrack.metrics.pose_error import add

    return float(add(R, t, R_ref, t_ref, corners).mean())


def split_errors(pairs, jitter, seed: int = 0) -> dict[str, float]:
    """The identity tracker's ADD on a pair set and its parts, mm.

    Returns:
        ``identity`` (jittered t-1 estimate against the true t pose), ``motion`` (true t-1
        against true t), ``jitter`` (jittered against true t-1) and ``invisible`` (the
        jitter's rotation and depth parts alone against true t-1).
    """
    from swifttrack.data.pairs._sampler import jitter_estimate

    gen = torch.Generator().manual_seed(seed)
    est = jitter_estimate(pairs, np.arange(len(pairs.obj_id)), jitter, gen)
    R, t = torch.from_numpy(pairs.R_prev), torch.from_numpy(pairs.t_prev)
    Rc, tc = torch.from_numpy(pairs.R_cur), torch.from_numpy(pairs.t_cur)
    C = torch.from_numpy(pairs.corners).double()
    # The rotation and the depth part of the translation jitter (the box centre moved with
    # the x/y part; the extra x/y shift, at most 1 mm, is left out).
    t_hidden = t + (est["t_prev"] - t) * torch.tensor([0.0, 0.0, 1.0], dtype=t.dtype)
    t_est = est["t_prev"]
    xy_motion = torch.cat([t_est[:, :2] + (tc - t)[:, :2], t_est[:, 2:]], dim=1)
    xy = torch.cat([tc[:, :2], t_est[:, 2:]], dim=1)
    return {
        "identity": corner_add(est["R_prev"], est["t_prev"], Rc, tc, C),
        "motion": corner_add(R, t, Rc, tc, C),
        "jitter": corner_add(est["R_prev"], est["t_prev"], R, t, C),
        "invisible": corner_add(est["R_prev"], t_hidden, R, t, C),
        "xy_motion": corner_add(est["R_prev"], xy_motion, Rc, tc, C),
        "xy": corner_add(est["R_prev"], xy, Rc, tc, C),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("overrides", nargs="*", help="hydra overrides of conf/train.yaml")
    args = p.parse_args(argv)
    from hydra import compose, initialize_config_dir

    import swifttrack.config  # noqa: F401  (resolvers)
    from swifttrack.training.data import VAL_JITTER, build_data

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose("train", overrides=args.overrides)
    data = build_data(cfg, progress=True)
    from swifttrack.data.pairs._sampler import JitterConfig

    print("ADD over the 8 box corners, mm; oracle trackers keep the estimate's rotation and depth")
    print("set    identity  motion  jitter  invisible   oracle: xy motion      xy")
    for name in SETS:
        jittered = name in JITTERED
        e = split_errors(data.val[name].pairs, VAL_JITTER if jittered else JitterConfig())
        jit = f"{e['jitter']:7.2f} {e['invisible']:10.2f}" if jittered else f"{'-':>7} {'-':>10}"
        print(
            f"{name:<6} {e['identity']:8.2f} {e['motion']:7.2f} {jit} "
            f"{e['xy_motion']:17.2f} {e['xy']:7.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
