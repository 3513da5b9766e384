"""Dataset self-check: the generator's ground truth against its own PLY meshes."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from swifttrack.data import synthetic
from swifttrack.data._check import (
    BBOX_OBJ_TOL_PX,
    CHECKS,
    DatasetCheckError,
    check_dataset,
    projected_boxes,
)
from swifttrack.data.synthetic import (
    SyntheticConfig,
    _assets,
    _render,
    generate,
    plan_scene,
    split_sizes,
)
from swifttrack.data.ycbv import YCBV_K

COMPOSITE = (5, 11, 12)  # mustard bottle, pitcher base, bleach cleanser: elliptic prisms


def _all_objects(**kw) -> SyntheticConfig:
    """3 train scenes x 7 objects: the scene offsets (0, 7, 14) cover all 21 objects."""
    sizes = split_sizes(train=(3, 11), val=(1, 2), test=(2, 3))
    base = {"name": "all_objects", **sizes, "train_keyframes": (0, 5, 10)}
    return SyntheticConfig.tiny(**{**base, "min_objects": 7, "max_objects": 7, **kw})


@pytest.fixture(scope="module")
def all_objects_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return generate(tmp_path_factory.mktemp("check") / "all", _all_objects(), progress=False)


def _info(root: Path, scene: str = "train/000001") -> tuple[Path, dict]:
    path = root / scene / "scene_gt_info.json"
    return path, json.loads(path.read_text())


def test_check_passes_on_all_objects(all_objects_dataset: Path):
    train = {int(o) for s in range(1, 4) for o in plan_scene(_all_objects(), "train", s).obj_ids}
    assert set(COMPOSITE) <= train
    report = check_dataset(all_objects_dataset)
    assert report.ok, report.summary()
    assert report.instances["train"] == 3 * 3 * 7 and set(report.instances) == set(synthetic.SPLITS)
    assert report.bbox_unchecked == 0


def test_check_names_planted_defects(all_objects_dataset: Path, tmp_path: Path):
    root = shutil.copytree(all_objects_dataset, tmp_path / "bad")
    path, info = _info(root)
    e = info["5"][2]
    e["px_count_visib"] = e["px_count_all"] + 7  # more visible than the whole silhouette
    info["10"][1]["bbox_obj"][1] += 8  # box shifted 8 px down
    path.write_text(json.dumps(info))
    report = check_dataset(root)
    assert not report.ok
    assert report.counts["px_count"] == 1 and report.counts["bbox_obj"] == 1
    assert report.counts["visib_fract"] == 1  # the stored fraction no longer matches
    by_check = {v.check: v for v in report.examples}
    assert (by_check["px_count"].im_id, by_check["px_count"].gt_idx) == (5, 2)
    assert (by_check["bbox_obj"].im_id, by_check["bbox_obj"].gt_idx) == (10, 1)
    text = report.summary()
    assert f'{path}["5"][2]' in text and f'{path}["10"][1]' in text
    assert "px_count_visib" in by_check["px_count"].message
    apart = float(re.search(r"\(([0-9.]+) px apart", by_check["bbox_obj"].message)[1])
    assert 8 - BBOX_OBJ_TOL_PX <= apart <= 8 + BBOX_OBJ_TOL_PX
    with pytest.raises(DatasetCheckError, match="bbox_obj"):
        report.raise_if_failed()


def test_check_bbox_visib_and_visib_fract(all_objects_dataset: Path, tmp_path: Path):
    root = shutil.copytree(all_objects_dataset, tmp_path / "bad")
    path, info = _info(root)
    e = info["0"][0]
    e["visib_fract"] = 1.0055
    e["bbox_visib"] = [e["bbox_obj"][0] - 3, *e["bbox_obj"][1:]]  # starts left of bbox_obj
    path.write_text(json.dumps(info))
    report = check_dataset(root, splits=["train"])
    assert report.counts == {**dict.fromkeys(CHECKS, 0), "visib_fract": 1, "bbox_visib": 1}
    assert list(report.instances) == ["train"]


def test_check_checks_every_instance_of_scenes_without_gt_info(
    all_objects_dataset: Path, tmp_path: Path
):
    full = check_dataset(all_objects_dataset, splits=["train"])
    root = shutil.copytree(all_objects_dataset, tmp_path / "no_info")
    (root / "train" / "000002" / "scene_gt_info.json").unlink()
    report = check_dataset(root, splits=["train"])
    # Every instance is checked (was: none of that scene's); the stored-value checks skip it.
    assert report.ok and report.instances == full.instances == {"train": 3 * 3 * 7}
    assert report.projected == 3 * 7 and "only the model, image and depth" in report.summary()
    # A pose behind the camera in that scene fails, naming its scene_gt.json.
    gt = root / "train" / "000002" / "scene_gt.json"
    poses = json.loads(gt.read_text())
    poses["0"][0]["cam_t_m2c"][2] = -500.0
    gt.write_text(json.dumps(poses))
    bad = check_dataset(root, splits=["train"])
    assert bad.counts["depth"] == 1 and not bad.ok
    assert f'{gt}["0"][0]' in bad.summary() and "in front of the camera" in bad.summary()


def test_check_fails_on_a_missing_ply_and_on_models_info_off_the_mesh(
    all_objects_dataset: Path, tmp_path: Path, capsys
):
    root = shutil.copytree(all_objects_dataset, tmp_path / "models")
    info_path = root / "models" / "models_info.json"
    info = json.loads(info_path.read_text())
    first, second = sorted(info, key=int)[:2]
    info[first]["diameter"] *= 4  # 4x the mesh's
    info_path.write_text(json.dumps(info))
    ply = root / "models" / f"obj_{int(second):06d}.ply"
    ply.unlink()
    report = check_dataset(root)
    assert report.counts["models_info"] == 1 and report.counts["model"] == 1
    text = report.summary()
    assert f"{ply} (obj_id {int(second)}): missing" in text
    assert f"obj_id {first}: diameter" in text
    assert synthetic.main(["--out", str(root), "--check"]) == 1
    assert str(ply) in capsys.readouterr().out


def test_cli_check_reports_an_existing_root(all_objects_dataset: Path, tmp_path: Path, capsys):
    assert synthetic.main(["--out", str(all_objects_dataset), "--check"]) == 0
    assert ": ok" in capsys.readouterr().out
    root = shutil.copytree(all_objects_dataset, tmp_path / "bad")
    path, info = _info(root)
    info["0"][0]["px_count_visib"] = info["0"][0]["px_count_all"] + 1
    path.write_text(json.dumps(info))
    assert synthetic.main(["--out", str(root), "--check"]) == 1
    assert f'{path}["0"][0]' in capsys.readouterr().out


def test_generate_refuses_bad_ground_truth(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    real = _render.render_frame

    def shifted(*args, **kwargs):
        out = real(*args, **kwargs)
        out.bbox_obj[:, 0] += 8
        return out

    monkeypatch.setattr(_render, "render_frame", shifted)
    cfg = _all_objects(train_scenes=1, val_scenes=1, test_videos=1, test_frames=1)
    with pytest.raises(DatasetCheckError, match=r"scene_gt_info.json.*bbox_obj"):
        generate(tmp_path / "ds", cfg, progress=False)
    assert list(tmp_path.iterdir()) == []


def _render_one(obj_id: int, R: np.ndarray, t: np.ndarray) -> _render.RenderOutput:
    bg = np.zeros((480, 640, 3), np.uint8)
    light = np.array([0.0, 0.0, -1.0])
    return _render.render_frame(bg, [_assets.build_asset(obj_id)], R[None], t[None], YCBV_K, light)


@pytest.mark.parametrize("obj_id", COMPOSITE)
def test_render_matches_mesh_in_any_pose(obj_id: int):
    """Silhouette box = projected PLY box, visible <= silhouette, also across the border."""
    rng = np.random.default_rng(obj_id)
    mesh = _assets.build_asset(obj_id).mesh.vertices_mm.astype(np.float64)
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
    plan = plan_scene(SyntheticConfig.smooth(), "train", scene_id)
    assets = [_assets.build_asset(int(o)) for o in plan.obj_ids]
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
