"""Where a trained tracker's error comes from: rotation, x/y translation or depth.

``python benchmarks/bench_error_parts.py CHECKPOINT [hydra overrides]`` evaluates a
``model.pt`` (a path or an MLflow run id, as ``track.py`` takes it) on the four validation
sets and prints, for the network and for the identity tracker, the ADD (mm, over the 8 box
corners) of the full estimate and of each part of it alone, the other parts set to the
truth at t:

- ``rot``: the estimated rotation with the true translation;
- ``xy``: the estimated x and y of the translation (camera frame), true rotation and depth;
- ``z``: the estimated depth, true rotation, x and y.

A part whose network ADD is close to the identity tracker's is one the network does not
correct. ``--by-crop`` also splits each set by how much of the object's true t box lies
inside the crop the network saw (``found``: all of it; ``partial``: at least
:data:`~swifttrack.data.pairs.LOST_INSIDE`; ``lost``: less), with each group's share of the
pairs and of the network's mean error: what a better network could gain on the pairs it
can see, and what only a wider crop or a fallback can. Every training run logs the same
parts of its final evaluation as metrics (``<set>/add_{rot,xy,z}`` and
``<set>/identity_add_{rot,xy,z}``). The overrides select the dataset (the checkpoint's own
run config is not read, so pass the same ``data.*`` overrides the run had; the input size
and the crop enlargement come from the checkpoint). ``--mirror`` / ``--reverse`` set the
prediction's views (``model.mirror``, ``model.reverse``; default the checkpoint's), so one
checkpoint can be measured with and without each.
Measured figures only; nothing is asserted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

#: The validation sets, in the order the tables print them.
SETS = ("ssf", "dsf", "s10f", "d10f")
#: The parts of an estimate, in print order.
PARTS = ("full", "rot", "xy", "z")
#: The crop groups of ``--by-crop``: the share of the true t box inside the crop.
CROP_GROUPS = ("found", "partial", "lost")


def crop_group(inside: np.ndarray) -> np.ndarray:
    """Each pair's :data:`CROP_GROUPS` entry from the share of its true t box inside the
    crop, (N,) in [0, 1] -> (N,) str."""
    from swifttrack.data.pairs import LOST_INSIDE

    partial = np.where(inside >= LOST_INSIDE, "partial", "lost")
    return np.where(inside >= 1.0 - 1e-6, "found", partial)


def error_parts(
    R: torch.Tensor, t: torch.Tensor, R_gt: torch.Tensor, t_gt: torch.Tensor, corners: torch.Tensor
) -> dict[str, torch.Tensor]:
    """ADD of an estimate (``full``) and of each of its parts alone
    (:func:`swifttrack.metrics.add_parts`: ``rot``, ``xy``, ``z``), (B,) mm each; R, R_gt
    (B, 3, 3), t, t_gt (B, 3) mm, corners (B, 8, 3) mm."""
    from swifttrack.metrics import add, add_parts

    return {"full": add(R, t, R_gt, t_gt, corners), **add_parts(R, t, R_gt, t_gt, corners)}


def set_error_parts(
    model: torch.nn.Module, sampler, batch_size: int = 256, by_crop: bool = False
) -> dict[str, dict]:
    """Mean :func:`error_parts` of the network and of the identity tracker on one set.

    Returns:
        ``{"model": {part: mm}, "identity": {part: mm}}``; with ``by_crop`` also
        ``"groups": {group: {"share": pairs' share, "model": {part: mm}, "identity": ...}}``
        per :data:`CROP_GROUPS` entry with pairs.
    """
    from swifttrack.models.mirror import predictor
    from swifttrack.training.evaluate import decoded_batches

    sums: dict[str, dict[str, list[np.ndarray]]] = {"model": {}, "identity": {}}
    inside: list[np.ndarray] = []
    for b, dec in decoded_batches(predictor(model), sampler, batch_size):
        inside.append(np.asarray(b["inside"], dtype=float))
        R_gt, t_gt, corners = b["R_cur"].double(), b["t_cur"].double(), b["corners"].double()
        for who, (R, t) in (
            ("model", (dec["R"], dec["t"])),
            ("identity", (b["R_prev"], b["t_prev"])),
        ):
            parts = error_parts(R.double(), t.double(), R_gt, t_gt, corners)
            for k, v in parts.items():
                sums[who].setdefault(k, []).append(v.numpy())
    per_pair = {who: {k: np.concatenate(v) for k, v in p.items()} for who, p in sums.items()}
    out: dict[str, dict] = {
        who: {k: float(v.mean()) for k, v in p.items()} for who, p in per_pair.items()
    }
    if by_crop:
        group = crop_group(np.concatenate(inside))
        out["groups"] = {
            g: {
                "share": float((group == g).mean()),
                **{
                    who: {k: float(v[group == g].mean()) for k, v in p.items()}
                    for who, p in per_pair.items()
                },
            }  # fmt: skip
            for g in CROP_GROUPS
            if (group == g).any()
        }
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", help="a model.pt path or an MLflow run id")
    p.add_argument("overrides", nargs="*", help="hydra overrides of conf/train.yaml (data.*)")
    p.add_argument("--by-crop", action="store_true",
                   help="split each set by how much of the object is inside the crop")  # fmt: skip
    for view in ("mirror", "reverse"):
        p.add_argument(f"--{view}", choices=("true", "false"), default=None,
                       help=f"model.{view} here (default: the checkpoint's)")  # fmt: skip
    args = p.parse_args(argv)
    from hydra import compose, initialize_config_dir

    import swifttrack.config  # noqa: F401  (resolvers)
    from swifttrack.tracking.io import load_checkpoint
    from swifttrack.training.data import build_data

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose("train", overrides=args.overrides)
    model, meta = load_checkpoint(args.checkpoint, str(cfg.logger.tracking_uri))
    for view in ("mirror", "reverse"):
        if getattr(args, view) is not None:
            setattr(model, view, getattr(args, view) == "true")
    # The crops as the network was trained on them: its input size and crop enlargement.
    cfg.input_size = int(meta["input_size"])
    cfg.data.enlarge = float(meta["enlarge"])
    data = build_data(cfg, progress=True)
    print(f"{meta['path']} (model.mirror={str(model.mirror).lower()}, model.reverse="
          f"{str(getattr(model, 'reverse', False)).lower()}): ADD over the 8 box corners, mm "
          "(network / identity)")  # fmt: skip
    print("set    " + "  ".join(f"{k:>13}" for k in PARTS))
    for name in SETS:
        e = set_error_parts(model, data.val[name], by_crop=args.by_crop)
        cells = [f"{e['model'][k]:6.2f}/{e['identity'][k]:<6.2f}" for k in PARTS]
        print(f"{name:<6} " + "  ".join(cells))
        for g, ge in e.get("groups", {}).items():
            # The group's share of the pairs and of the network's mean full and x/y error.
            cells = [f"{ge['model'][k]:6.2f}/{ge['identity'][k]:<6.2f}" for k in PARTS]
            owed = {k: ge["share"] * ge["model"][k] / e["model"][k] for k in ("full", "xy")}
            print(f"  {g:<8} " + "  ".join(cells) + f"   {100 * ge['share']:5.1f} % of pairs, "
                  f"{100 * owed['full']:5.1f} % of full, "
                  f"{100 * owed['xy']:5.1f} % of x/y")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
