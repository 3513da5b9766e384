"""Synthetic YCB-like videos: the project's embedded default dataset, written as BOP.

The 21 YCB-Video objects are stood in for by textured primitives of the real model box
sizes (see :mod:`~swifttrack.data.synthetic._assets`). Each scene shows 3-9 of them in
front of a textured background plane, with time-varying lighting and mutual occlusion.
How things move is the preset's ``motion``: ``smooth`` (presets ``default`` and
``tiny``: objects and camera on sums of low-frequency sinusoids, YCB-Video-like median
speeds but no tail) or ``handheld`` (preset ``handheld``: a hand-held camera's holds,
tremor, drifts and jerks with motion blur, fitted to the thesis's crop statistics of
YCB-Video by ``python -m swifttrack.data.synthetic.fit_motion``; :mod:`._motion`,
:mod:`._fit`). Ground truth (poses, boxes, visible fractions) comes from the renderer
itself. YCB-Video intrinsics, 640 x 480.

Generated layout (a valid BOP dataset)::

    ROOT/camera.json
    ROOT/models/models_info.json, obj_000001.ply .. obj_000021.ply
    ROOT/models/models_names.json        {"1": "002_master_chef_can", ...} (SwiftTrack)
    ROOT/{train,val,test}/<scene_id:06d>/{scene_camera,scene_gt,scene_gt_info}.json
    ROOT/{train,val,test}/<scene_id:06d>/rgb/000000.jpg ...
    ROOT/videos.json                     test scene -> followed obj_id and name
    ROOT/dataset_info.json               generator version, config, config hash

Scene ids start at 1 in every split; test scene ``i`` is propagation video ``i``
(1: 004_sugar_box, 2: 021_bleach_cleanser, 3: 035_power_drill, then cycling through the
other objects). Image ids start at 0. The followed object is the nearest object of its
video, kept near the image centre, so it is never occluded (it may touch the border).

Command line::

    python -m swifttrack.data.synthetic --out DIR [--preset tiny|default|handheld] [--seed N]
        [--video-frames N] [--stats] [--check]

Every generation ends with a self-check of the written ground truth against the model
PLYs (:func:`~swifttrack.data._check.check_dataset`); ``--check`` prints its report, and
on an existing ``--out`` (without ``--overwrite``) checks that dataset instead.

Modules, in the order a scene goes through them: ``_config`` (settings, presets, cache
hash), ``_motion`` (the hand-held camera), ``_plan`` (objects and trajectories),
``_textures`` and ``_assets`` (the textured primitives and their PLY meshes),
``_render`` (a frame and its ground truth), ``_generate`` (scenes written as BOP, the
dataset, its cache), ``_stats`` (shifts and the crop tables), ``_fit`` (the motion's
fit) and ``_cli``.
Import from the package.
"""

from swifttrack.data.synthetic._cli import main  # noqa: F401  (the command line, not in __all__)
from swifttrack.data.synthetic._config import (
    DEFAULT_PRESET,
    GENERATOR_VERSION,
    PRESETS,
    SPLITS,
    SyntheticConfig,
    camera_K,
    config_hash,
    split_sizes,
)
from swifttrack.data.synthetic._generate import (
    _lock,  # noqa: F401  (the cache lock, for training.pretrain's trunk cache)
    _pid_alive,  # noqa: F401
    ensure_dataset,
    generate,
    render_scene,
)
from swifttrack.data.synthetic._motion import HandheldMotion
from swifttrack.data.synthetic._plan import ScenePlan, plan_scene
from swifttrack.data.synthetic._stats import (
    CROP_OUTCOMES,
    centre_shifts,
    crop_outcomes,
    crop_stats,
    dataset_stats,
    outcome_table,
)

__all__ = [
    "CROP_OUTCOMES",
    "GENERATOR_VERSION",
    "HandheldMotion",
    "DEFAULT_PRESET",
    "PRESETS",
    "SPLITS",
    "ScenePlan",
    "SyntheticConfig",
    "camera_K",
    "centre_shifts",
    "config_hash",
    "crop_outcomes",
    "crop_stats",
    "dataset_stats",
    "ensure_dataset",
    "generate",
    "outcome_table",
    "plan_scene",
    "render_scene",
    "split_sizes",
]
