"""Dataset self-check: the generator's ground truth against its own PLY meshes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from swifttrack.data import _render
from swifttrack.data._check import (
    BBOX_OBJ_TOL_PX,
    projected_boxes,
)
from swifttrack.data.synthetic import SyntheticConfig, plan_scene
from swifttrack.data.ycbv import YCBV_K

COMPOSITE = (5, 11, 12)  # mustard bottle, pitcher base, bleach cleanser: elliptic prisms


def _render_one(obj_id: int, R: np.ndarray, t: np.ndarray) -> _render.RenderOutput:
    bg = np.zeros((480, 640, 3), np.uint8)
    light = np.array([0.0, 0.0, -1.0])
    return _render.render_frame(bg, [_render.build_asset(obj_id)], R[None], t[None], YCBV_K, light)


@pytest.mark.parametrize("obj_id", COMPOSITE)
def test_render_matches_mesh_in_any_pose(obj_id: int):
    """Silhouette box = projected PLY box, visible <= silhouette, also across the border."""
    rng = np.random.default_rng(obj_id)
    mesh = _render.build_asset(obj_id).mesh.vertices_mm.astype(np.float64)
    R = Rotation.random(48, random_state=rng).as_matrix()
    u = rng.choice([0.0, 320.0, 640.0], 48) + rng.uniform(-40, 40, 48)  # on a border or not
    v = rng.uniform(0, 480, 48)
    z = rng.uniform(600, 1000, 48)
    t = np.stack(
        [(u - YCBV_K[0, 2]) * z / YCBV_K[0, 0], (v - YCBV_K[1, 2]) * z / YCBV_K[1, 1], z], 1
    )
    box, _ = projected_boxes(mesh, R, t, np.broadcast_to(YCBV_K, (48, 3, 3)))
    for n in range(48):
        out = _render_one(obj_id, R[n], t[n])
        x, y, w, h = out.bbox_obj[0]
        np.testing.assert_allclose([x, y, x + w, y + h], box[n], atol=BBOX_OBJ_TOL_PX)
        assert 0 < out.px_count_visib[0] <= out.px_count_all[0]


@pytest.mark.parametrize(("scene_id", "im_id"), [(344, 10), (763, 0)])
def test_issue_instances_of_the_default_preset(scene_id: int, im_id: int):
    """The two instances the issue names (default preset, seed 0) now pass every check."""
    plan = plan_scene(SyntheticConfig.default(), "train", scene_id)
    assets = [_render.build_asset(int(o)) for o in plan.obj_ids]
    out = _render.render_frame(
        np.zeros((480, 640, 3), np.uint8),
        assets,
        plan.R_m2c[im_id],
        plan.t_m2c[im_id],
        plan.K,
        plan.light_c[im_id],
        plan.gain[im_id],
    )
    assert np.all(out.px_count_visib <= out.px_count_all)
    for n, a in enumerate(assets):
        box, _ = projected_boxes(
            a.mesh.vertices_mm.astype(np.float64),
            plan.R_m2c[im_id, n : n + 1],
            plan.t_m2c[im_id, n : n + 1],
            plan.K[None],
        )
        x, y, w, h = out.bbox_obj[n]
        np.testing.assert_allclose([x, y, x + w, y + h], box[0], atol=BBOX_OBJ_TOL_PX)
