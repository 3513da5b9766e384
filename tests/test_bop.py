"""BOP reader/writer: round trips, bop_toolkit-like JSON, and every bad-input message."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from swifttrack.data.bop import (
    BopDataset,
    BopFormatError,
    PlyMesh,
    SceneWriter,
    load_models,
    load_scene,
    read_ply,
    save_json,
    write_camera,
    write_models,
    write_ply,
)
from swifttrack.data.ycbv import YCBV_K, YCBV_OBJECTS, ycbv_object

_CUBE = np.array([[x, y, z] for x in (-20, 20) for y in (-30, 30) for z in (-10, 10)], np.float32)


def _make_dataset(root: Path, ext: str = ".png", frames: int = 2) -> Path:
    """A minimal valid BOP dataset: 1 model (a 40 x 60 x 20 mm box), 1 scene."""
    info = {
        1: {
            "diameter": float(np.linalg.norm([40, 60, 20])),
            "min_x": -20.0,
            "min_y": -30.0,
            "min_z": -10.0,
            "size_x": 40.0,
            "size_y": 60.0,
            "size_z": 20.0,
        }
    }
    write_models(root, info, {1: PlyMesh(_CUBE, np.array([[0, 1, 2], [1, 3, 2]]))})
    write_camera(root, YCBV_K, 640, 480)
    w = SceneWriter(root / "test" / "000001", image_ext=ext)
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[..., 0] = 200
    for f in range(frames):
        w.add_frame(
            im_id=f,
            rgb=rgb,
            K=YCBV_K,
            obj_ids=np.array([1]),
            R_m2c=np.eye(3)[None],
            t_m2c=np.array([[10.0 * f, 0.0, 800.0]]),
            bbox_obj=np.array([[290, 200, 53, 80]]),
            bbox_visib=np.array([[290, 200, 53, 80]]),
            px_count_all=np.array([4000]),
            px_count_visib=np.array([3000]),
        )
    w.close()
    return root


@pytest.fixture()
def ds_root(tmp_path: Path) -> Path:
    return _make_dataset(tmp_path / "ds")


def _scene_dir(root: Path) -> Path:
    return root / "test" / "000001"


def _edit_json(path: Path, fn) -> None:
    content = json.loads(path.read_text())
    fn(content)
    path.write_text(json.dumps(content))


def test_round_trip(ds_root: Path):
    ds = BopDataset.open(ds_root, "test")
    assert ds.root == ds_root and ds.split == "test"
    s = ds.scenes[0]
    assert s.scene_id == 1 and s.num_frames == 2 and s.num_instances == 2
    assert (s.width, s.height) == (640, 480)
    np.testing.assert_allclose(s.K[0], YCBV_K)
    np.testing.assert_allclose(s.t_m2c[1], [10.0, 0.0, 800.0])
    np.testing.assert_allclose(s.R_m2c, np.broadcast_to(np.eye(3), (2, 3, 3)))
    np.testing.assert_array_equal(s.bbox_obj[0], [290, 200, 53, 80])
    assert s.visib_fract[0] == pytest.approx(0.75)
    assert s.px_count_visib[0] == 3000
    rgb = s.load_rgb(0)
    assert rgb.shape == (480, 640, 3) and rgb[0, 0, 0] == 200 and rgb[0, 0, 2] == 0  # RGB order
    m = ds.models[1]
    assert m.name == "obj_000001" and not m.symmetric
    assert m.points_mm.shape == (8, 3) and m.points_mm.dtype == np.float32
    np.testing.assert_allclose(np.sort(m.corners_mm, 0), np.sort(_CUBE, 0))
    assert ds.scene(1) is s


def test_jpg_and_image_size_from_header(tmp_path: Path):
    root = _make_dataset(tmp_path / "ds", ext=".jpg")
    (root / "camera.json").unlink()
    s = BopDataset.open(root, "test").scenes[0]
    assert s.rgb_paths[0].suffix == ".jpg" and (s.width, s.height) == (640, 480)


def test_json_is_bop_toolkit_like(tmp_path: Path):
    path = tmp_path / "x.json"
    save_json(path, {10: [{"b": 1, "a": [1.5, 2]}], 2: []})
    text = path.read_text()
    assert text == '{\n  "2": [],\n  "10": [{"a": [1.5, 2], "b": 1}]\n}'
    assert json.loads(text) == {"2": [], "10": [{"a": [1.5, 2], "b": 1}]}
    assert not list(tmp_path.glob(".*tmp"))


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path: Path, binary: bool):
    colors = np.arange(24, dtype=np.uint8).reshape(8, 3)
    mesh = PlyMesh(_CUBE, np.array([[0, 1, 2], [1, 3, 2]], np.int32), colors)
    write_ply(tmp_path / "m.ply", mesh, binary=binary)
    back = read_ply(tmp_path / "m.ply")
    np.testing.assert_array_equal(back.vertices_mm, _CUBE)
    np.testing.assert_array_equal(back.faces, mesh.faces)
    np.testing.assert_array_equal(back.colors, colors)


def test_model_names_and_symmetry(ds_root: Path):
    info_path = ds_root / "models" / "models_info.json"
    _edit_json(info_path, lambda c: c["1"].update(symmetries_continuous=[{"axis": [0, 0, 1]}]))
    save_json(ds_root / "models" / "models_names.json", {1: "box"})
    m = load_models(ds_root)[1]
    assert m.symmetric and m.name == "box"
    _edit_json(info_path, lambda c: c["1"].update(name="from_info"))
    assert load_models(ds_root, load_points=False)[1].name == "from_info"


def test_symmetries_keep_transforms_axes_and_offsets(ds_root: Path):
    flip_z = [-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 10, 0, 0, 0, 1]  # 180 deg about z, t_z 10 mm
    cont = [{"axis": [0, 0, 2], "offset": [1, 2, 3]}]
    _edit_json(
        ds_root / "models" / "models_info.json",
        lambda c: c["1"].update(symmetries_discrete=[flip_z], symmetries_continuous=cont),
    )
    m = load_models(ds_root, load_points=False)[1]
    assert m.symmetric
    np.testing.assert_array_equal(m.symmetries_discrete, np.reshape(flip_z, (1, 4, 4)))
    np.testing.assert_array_equal(m.symmetry_axes, [[0, 0, 1]])  # unit length
    np.testing.assert_array_equal(m.symmetry_offsets_mm, [[1, 2, 3]])
    R, t = m.symmetry_transformations(max_sym_disc_step=0.5)  # ceil(pi / 0.5) = 7 steps
    assert R.shape == (2 * 7, 3, 3) and t.shape == (2 * 7, 3)
    np.testing.assert_allclose(R[0], np.eye(3)) and np.testing.assert_allclose(t[0], 0)
    np.testing.assert_allclose(R[7], np.diag([-1.0, -1, 1]), atol=1e-12)  # the flip itself
    np.testing.assert_allclose(t[7], [0, 0, 10], atol=1e-12)
    offset = np.array([1.0, 2, 3])  # points on the axis stay fixed by every transform
    np.testing.assert_allclose(R[:7] @ offset + t[:7], np.broadcast_to(offset, (7, 3)))
    assert not load_models(_make_dataset(ds_root.parent / "plain"))[1].symmetric


@pytest.mark.parametrize(
    ("key", "value", "field"),
    [
        ("symmetries_discrete", [[1, 0, 0, 0, 0, 2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]], "4x4 rigid"),
        ("symmetries_discrete", [[1, 0, 0]], "16 numbers"),
        ("symmetries_continuous", [{"axis": [0, 0, 0], "offset": [0, 0, 0]}], "non-zero axis"),
        ("symmetries_continuous", [{"offset": [0, 0, 0]}], "axis"),
    ],
)
def test_bad_symmetry_is_a_format_error(ds_root: Path, key: str, value: list, field: str):
    _edit_json(ds_root / "models" / "models_info.json", lambda c: c["1"].update({key: value}))
    with pytest.raises(BopFormatError) as e:
        load_models(ds_root, load_points=False)
    assert f'models_info.json["1"]["{key}"][0]' in str(e.value) and field in str(e.value)


def test_missing_scene_gt_info_falls_back_to_projection(ds_root: Path, caplog):
    (_scene_dir(ds_root) / "scene_gt_info.json").unlink()
    with caplog.at_level(logging.WARNING):
        s = BopDataset.open(ds_root, "test").scenes[0]
    assert "scene_gt_info.json absent" in caplog.text
    np.testing.assert_allclose(s.visib_fract, 1.0)
    u = YCBV_K[0, 0] * 20 / 790 + YCBV_K[0, 2]  # right edge of the near box face
    assert s.bbox_obj[0, 0] + s.bbox_obj[0, 2] == pytest.approx(u, abs=1e-6)


# ---- bad inputs: each message names the file, the field and the expectation ----------


def _open_error(root: Path) -> str:
    with pytest.raises(BopFormatError) as e:
        BopDataset.open(root, "test")
    return str(e.value)


def test_malformed_json(ds_root: Path):
    p = _scene_dir(ds_root) / "scene_gt.json"
    p.write_text(p.read_text()[:-5])
    msg = _open_error(ds_root)
    assert "scene_gt.json" in msg and "malformed JSON" in msg and "line" in msg


def test_missing_json_file(ds_root: Path):
    (_scene_dir(ds_root) / "scene_camera.json").unlink()
    msg = _open_error(ds_root)
    assert "scene_camera.json" in msg and "not found" in msg


def test_missing_field(ds_root: Path):
    _edit_json(_scene_dir(ds_root) / "scene_gt.json", lambda c: c["1"][0].pop("cam_t_m2c"))
    msg = _open_error(ds_root)
    assert 'scene_gt.json["1"][0]' in msg and "cam_t_m2c" in msg and "expected 3 numbers" in msg


@pytest.mark.parametrize(
    ("file", "key", "value", "n"),
    [
        ("scene_gt.json", "cam_R_m2c", [1, 0, 0, 0, 1, 0], 9),
        ("scene_gt.json", "cam_t_m2c", [1, 2], 3),
        ("scene_gt_info.json", "bbox_obj", [1, 2, 3], 4),
    ],
)
def test_wrong_length(ds_root: Path, file: str, key: str, value: list, n: int):
    _edit_json(_scene_dir(ds_root) / file, lambda c: c["0"][0].update({key: value}))
    msg = _open_error(ds_root)
    assert f'{file}["0"][0]["{key}"]' in msg and f"{n} numbers" in msg and f"{len(value)}" in msg


def test_error_in_a_later_instance_names_its_image(ds_root: Path):
    # The image's second instance: the field path keeps the im_id, not a key read before it.
    def second_instance_without_translation(c: dict) -> None:
        c["1"].append({k: v for k, v in c["1"][0].items() if k != "cam_t_m2c"})

    def second_info(c: dict) -> None:
        c["1"].append(dict(c["1"][0]))

    _edit_json(_scene_dir(ds_root) / "scene_gt.json", second_instance_without_translation)
    _edit_json(_scene_dir(ds_root) / "scene_gt_info.json", second_info)
    msg = _open_error(ds_root)
    assert 'scene_gt.json["1"][1]:' in msg and "cam_t_m2c" in msg


def test_wrong_cam_k_length(ds_root: Path):
    _edit_json(_scene_dir(ds_root) / "scene_camera.json", lambda c: c["1"].update(cam_K=[1, 2]))
    msg = _open_error(ds_root)
    assert 'scene_camera.json["1"]["cam_K"]' in msg and "9 numbers" in msg


def test_non_orthonormal_rotation(ds_root: Path):
    bad = [1, 0, 0, 0, 1.1, 0, 0, 0, 1]
    _edit_json(_scene_dir(ds_root) / "scene_gt.json", lambda c: c["1"][0].update(cam_R_m2c=bad))
    msg = _open_error(ds_root)
    assert 'scene_gt.json["1"][0]["cam_R_m2c"]' in msg and "expected a rotation" in msg


def test_reflection_rejected(ds_root: Path):
    bad = [-1, 0, 0, 0, 1, 0, 0, 0, 1]  # orthonormal, det -1
    _edit_json(_scene_dir(ds_root) / "scene_gt.json", lambda c: c["0"][0].update(cam_R_m2c=bad))
    assert "det = -1" in _open_error(ds_root)


def test_unknown_obj_id(ds_root: Path):
    _edit_json(_scene_dir(ds_root) / "scene_gt.json", lambda c: c["0"][0].update(obj_id=99))
    msg = _open_error(ds_root)
    assert 'scene_gt.json["0"][0]["obj_id"]' in msg and "99" in msg and "models_info" in msg


def test_empty_scene(ds_root: Path):
    (_scene_dir(ds_root) / "scene_camera.json").write_text("{}")
    msg = _open_error(ds_root)
    assert "scene_camera.json" in msg and "empty scene" in msg


def test_missing_split_and_no_scenes(ds_root: Path):
    with pytest.raises(BopFormatError, match="split directory not found"):
        BopDataset.open(ds_root, "train")
    (ds_root / "val").mkdir()
    with pytest.raises(BopFormatError, match="no scene directories"):
        BopDataset.open(ds_root, "val")
    with pytest.raises(BopFormatError, match="000007: scene directory not found"):
        BopDataset.open(ds_root, "test", scene_ids=[7])


def test_missing_image(ds_root: Path):
    (_scene_dir(ds_root) / "rgb" / "000001.png").unlink()
    msg = _open_error(ds_root)
    assert "000001.png" in msg and "image missing" in msg and "im_id 1" in msg


def test_unreadable_image(ds_root: Path):
    s = BopDataset.open(ds_root, "test").scenes[0]
    s.rgb_paths[1].write_bytes(b"not an image at all")
    with pytest.raises(BopFormatError) as e:
        s.load_rgb(1)
    assert "000001.png" in str(e.value) and "unreadable image" in str(e.value)
    s.rgb_paths[1].unlink()
    with pytest.raises(BopFormatError, match="image missing"):
        s.load_rgb(1)


def test_gt_info_length_mismatch(ds_root: Path):
    _edit_json(_scene_dir(ds_root) / "scene_gt_info.json", lambda c: c["1"].append(c["1"][0]))
    msg = _open_error(ds_root)
    assert 'scene_gt_info.json["1"]' in msg and "1 entries aligned" in msg and "got 2" in msg


def test_gt_im_id_not_in_camera(ds_root: Path):
    _edit_json(_scene_dir(ds_root) / "scene_gt.json", lambda c: c.update({"5": []}))
    msg = _open_error(ds_root)
    assert 'scene_gt.json["5"]' in msg and "scene_camera.json" in msg


@pytest.mark.parametrize(
    ("file", "im_id", "key", "value"),
    [
        ("scene_gt.json", "1", "cam_t_m2c", [0.0, math.nan, 800.0]),
        ("scene_gt.json", "0", "cam_R_m2c", [1, 0, 0, 0, 1, 0, 0, 0, math.inf]),
        ("scene_camera.json", "1", "cam_K", [1066.8, 0, 312.9, 0, 1067.5, 241.3, 0, 0, math.nan]),
        ("scene_gt_info.json", "0", "bbox_obj", [290, 200, -math.inf, 80]),
    ],
)
def test_non_finite_number_rejected_at_open(
    ds_root: Path, file: str, im_id: str, key: str, value: list
):
    def put(c: dict) -> None:  # json writes NaN / Infinity, as a careless exporter does
        (c[im_id] if file == "scene_camera.json" else c[im_id][0])[key] = value

    _edit_json(_scene_dir(ds_root) / file, put)
    msg = _open_error(ds_root)
    where = f'["{im_id}"]' if file == "scene_camera.json" else f'["{im_id}"][0]'
    assert f'{file}{where}["{key}"]' in msg and "expected finite numbers" in msg
    assert str(_scene_dir(ds_root) / file) in msg


def test_non_finite_counts_and_camera_size_rejected(ds_root: Path):
    _edit_json(
        _scene_dir(ds_root) / "scene_gt_info.json",
        lambda c: c["1"][0].update(px_count_visib=math.nan),
    )
    assert 'scene_gt_info.json["1"][0]["px_count_visib"]: expected finite' in _open_error(ds_root)
    _make_dataset(ds_root)  # restore
    _edit_json(ds_root / "camera.json", lambda c: c.update(width=math.inf))
    assert 'camera.json["width|height"]: expected finite' in _open_error(ds_root)


def test_non_finite_models_info_rejected(ds_root: Path):
    _edit_json(ds_root / "models" / "models_info.json", lambda c: c["1"].update(diameter=1e400))
    with pytest.raises(BopFormatError, match=r'models_info.json\["1"\].*expected finite'):
        load_models(ds_root)


@pytest.mark.parametrize(
    ("key", "box"), [("bbox_obj", [290, 200, -53, 80]), ("bbox_visib", [290, 200, 53, -1])]
)
def test_negative_box_size_is_a_format_error(ds_root: Path, key: str, box: list):
    _edit_json(_scene_dir(ds_root) / "scene_gt_info.json", lambda c: c["1"][0].update({key: box}))
    msg = _open_error(ds_root)
    assert f'scene_gt_info.json["1"][0]["{key}"]' in msg and "w >= 0 and h >= 0" in msg
    assert str(box[2]) in msg and "scene_gt_info.json" in msg


def test_bop_box_of_an_invisible_instance_is_accepted(ds_root: Path):
    def hide(c: dict) -> None:
        c["1"][0].update(bbox_visib=[-1, -1, -1, -1], visib_fract=0.0, px_count_visib=0)

    _edit_json(_scene_dir(ds_root) / "scene_gt_info.json", hide)
    s = BopDataset.open(ds_root, "test").scenes[0]
    np.testing.assert_array_equal(s.bbox_visib[1], [-1, -1, -1, -1])
    assert s.visib_fract[1] == 0.0


def test_models_info_missing_field(ds_root: Path):
    _edit_json(ds_root / "models" / "models_info.json", lambda c: c["1"].pop("size_y"))
    with pytest.raises(BopFormatError) as e:
        load_models(ds_root)
    assert 'models_info.json["1"]' in str(e.value) and "size_y" in str(e.value)


def test_models_info_disagreeing_with_the_mesh_warns_with_the_numbers(ds_root: Path, caplog):
    with caplog.at_level(logging.WARNING):
        load_models(ds_root)
    assert "models_info.json" not in caplog.text  # the fixture's info matches its PLY
    mdir = ds_root / "models"
    (mdir / "obj_000002.ply").write_bytes((mdir / "obj_000001.ply").read_bytes())  # shared

    def second(c: dict) -> None:  # listed as twice the size of the PLY they share
        c["2"] = {k: 2 * v for k, v in c["1"].items()}

    _edit_json(mdir / "models_info.json", second)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        models = load_models(ds_root)
    assert sorted(models) == [1, 2]
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 3 and all("obj_id 2" in m and "obj_000002.ply" in m for m in lines)
    diam = next(m for m in lines if "diameter" in m)
    assert "149.666" in diam and "74.833" in diam  # listed and measured, mm
    assert any("size_x|y|z = [80.0, 120.0, 40.0]" in m and "[40.0, 60.0, 20.0]" in m for m in lines)


def test_load_scene_directly(ds_root: Path):
    models = load_models(ds_root, load_points=False)
    s = load_scene(_scene_dir(ds_root), models)
    assert s.num_frames == 2 and (s.width, s.height) == (640, 480)


def test_ycbv_table():
    assert len(YCBV_OBJECTS) == 21
    assert [o.obj_id for o in YCBV_OBJECTS] == list(range(1, 22))
    assert ycbv_object("004_sugar_box").obj_id == 3 == ycbv_object("sugar_box").obj_id
    assert ycbv_object(15).name == "035_power_drill"
    assert sum(o.symmetric for o in YCBV_OBJECTS) == 8
    with pytest.raises(KeyError):
        ycbv_object(22)
    assert YCBV_K[0, 0] == 1066.778 and cv2 is not None


def test_max_scenes_opens_the_first_scenes_by_id(tiny_dataset: Path):
    every = BopDataset.open(tiny_dataset, "train", load_points=False)
    assert len(every.scenes) >= 2
    first = BopDataset.open(tiny_dataset, "train", load_points=False, max_scenes=1)
    assert [s.scene_id for s in first.scenes] == [every.scenes[0].scene_id] == [1]
