"""Pairs (t-k, t), context caches and batched jittered crops (thesis 2.2.1, 4.1, 4.4.2).

The hot path never decodes an image. Each pair gets two *context crops* cut once, at
cache-build time, from the decoded frames t-k and t: both centred on the ground-truth
t-k box, ``context_scale`` times its size, stored as uint8 in a memory-mapped array.
A training batch then jitters the t-k estimate, derives the crop region from it and
samples all crops of the batch with one ``grid_sample`` call.

Batch contract (what :meth:`PairSampler.batch` returns; consumed by losses and metrics):

- ``image``: (B, 6, S, S) float32 in [0, 1]; channels 0-2 the t-k crop, 3-5 the t crop.
- ``box_prev``: (B, 4) cxcywh px, the (jittered) t-k box estimate; ``box_cur``: (B, 4)
  cxcywh px, the ground-truth box at t.
- ``R_prev``, ``t_prev``: (B, 3, 3), (B, 3) mm, the (jittered) t-k pose estimate;
  ``R_cur``, ``t_cur``: the ground truth at t.
- ``K``: (B, 3, 3); ``crop``: (B, 4) cxcywh px, the crop region in the image.
- ``corners``: (B, 8, 3) mm model box corners; ``diameter``: (B,) mm; ``symmetric``: (B,) bool;
  ``obj_id``: (B,) int64.
- ``targets``: dict of the encoded head targets (see ``docs/DESIGN.md``).
- ``inside``: (B,) float32, the share of the t box inside the crop; below
  :data:`LOST_INSIDE` the object has left the crop (the ``lost`` head's label).

Modules: ``_select`` (which pairs, the manifest), ``_context`` (the context caches) and
``_sampler`` (jitter, crops, batches). Import from the package.
"""

from swifttrack.data.pairs._context import ContextCache, gather_rows
from swifttrack.data.pairs._sampler import (
    LOST_INSIDE,
    JitterConfig,
    PairBatches,
    PairSampler,
    crop_grid,
    jitter_estimate,
    sample_crops,
)
from swifttrack.data.pairs._select import (
    PAIRS_VERSION,
    VALIDATION_SETS,
    PairSet,
    build_pairs,
    cache_key,
    instance_pairs,
)

__all__ = [
    "LOST_INSIDE",
    "PAIRS_VERSION",
    "VALIDATION_SETS",
    "ContextCache",
    "JitterConfig",
    "PairBatches",
    "PairSampler",
    "PairSet",
    "build_pairs",
    "cache_key",
    "crop_grid",
    "gather_rows",
    "instance_pairs",
    "jitter_estimate",
    "sample_crops",
]
