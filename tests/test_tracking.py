"""Tracking: estimators, the batched tracker, outputs, the CLI and the video protocol,
on the tiny synthetic dataset with a random-init narrow network."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from swifttrack import geometry as G
from swifttrack.config import PROPAGATIONS
from swifttrack.data.bop import BopDataset, BopFormatError
from swifttrack.data.pairs import sample_crops
from swifttrack.inference import CALIBRATION_PAIRS, make_predict
from swifttrack.models import SwiftTrack
from swifttrack.tracking import (
    BopCsvEstimator,
    OracleEstimator,
    PoseResult,
    ResultsFormatError,
    Tracker,
    box_lost,
    calibration_crops,
    create_estimator,
    crop_pairs,
    crop_window,
    load_checkpoint,
    no_motion,
    read_bop_results,
    track_errors,
    track_video,
    write_bop_results,
)
from swifttrack.tracking.calibration_crops import split_calibration
from swifttrack.tracking.curve import error_vs_frames
from swifttrack.tracking.pipeline import track_and_write
from swifttrack.tracking.tracker import VideoTrack
from swifttrack.tracking.video_evaluation import evaluate_videos
from swifttrack.tracking.visualize import LEGEND, LEGEND_H, strip_image, strip_labels

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "conf")
S = 64
# fast_w8a8 (int8 activations) against eager over <= 3 propagated frames: mm, R entries.
W8A8_MM, W8A8_R = 0.5, 5e-3  # seen: 0.07 mm, 2.3e-4


@pytest.fixture(scope="module")
def test_split(tiny_dataset: Path) -> BopDataset:
    return BopDataset.open(tiny_dataset, "test")


@pytest.fixture(scope="module")
def model() -> SwiftTrack:
    torch.manual_seed(0)
    return SwiftTrack("flownets", S, width=0.125, fc_dim=64).eval()


@pytest.fixture(scope="module")
def model_pt(model: SwiftTrack, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("model") / "model.pt"
    torch.save(
        {"config": model.config, "state_dict": model.state_dict(), "input_size": S, "enlarge": 0.5},
        path,
    )
    return path


def _poses(rows: list[PoseResult]) -> dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]:
    return {(r.im_id, r.obj_id): (r.R_m2c, r.t_m2c) for r in rows}


def test_crop_pairs_is_sample_crops_with_the_whole_frame_as_context():
    g = torch.Generator().manual_seed(0)
    frames = torch.rand(2, 3, 48, 64, generator=g)
    crop = torch.tensor([[30.0, 20.0, 20.0, 16.0], [5.0, 40.0, 30.0, 30.0], [60.0, 2.0, 9.0, 7.0]])
    for prev in (0, 1):
        got = crop_pairs(frames, prev, crop, 16)  # (3, 6, 16, 16)
        ctx = torch.cat([frames[prev], frames[1 - prev]])[None].expand(3, -1, -1, -1)
        region = torch.tensor([[32.0, 24.0, 64.0, 48.0]]).expand(3, 4)
        # crop_pairs builds its grid in float64, sample_crops in float32: ~4e-6 apart.
        torch.testing.assert_close(got, sample_crops(ctx, region, crop, 16), atol=1e-5, rtol=0)


def test_crop_pairs_of_uint8_frames_convert_only_their_window_and_match_float_frames():
    g = torch.Generator().manual_seed(1)
    u8 = torch.randint(0, 256, (2, 48, 64, 3), dtype=torch.uint8, generator=g)
    as_float = u8.permute(0, 3, 1, 2).float() / 255.0  # (2, 3, H, W)
    cases = {
        "inside": [[30.0, 20.0, 20.0, 16.0]],
        "several, over the borders": [[30.0, 20.0, 20.0, 16.0], [2.0, 45.0, 30.0, 30.0]],
        "half outside": [[66.0, 10.0, 12.0, 12.0]],
        "sub-pixel": [[10.3, 30.7, 0.6, 0.4]],
    }
    for name, crop in cases.items():
        crop = torch.tensor(crop, dtype=torch.float64)
        for prev in (0, 1):
            got = crop_pairs(u8, prev, crop, 16)
            torch.testing.assert_close(
                got, crop_pairs(as_float, prev, crop, 16), atol=2e-6, rtol=0, msg=name
            )
    # The window: the crop plus 2 px, clipped to the image; None when nothing is inside.
    assert crop_window(torch.tensor([[30.0, 20.0, 20.0, 16.0]]), 64, 48) == (18, 10, 42, 30)
    assert crop_window(torch.tensor([[66.0, 10.0, 12.0, 12.0]]), 64, 48) == (58, 2, 64, 18)
    far = torch.tensor([[200.0, 20.0, 10.0, 10.0]])
    assert crop_window(far, 64, 48) is None
    assert crop_pairs(u8, 0, far, 8).shape == (1, 6, 8, 8)
    assert not crop_pairs(u8, 0, far, 8).any()
    with pytest.raises(ValueError, match=r"\(2, H, W, 3\)"):
        crop_pairs(u8.permute(0, 3, 1, 2), 0, far, 8)


def test_track_end_to_end_python_api(test_split, model, model_pt, tmp_path):
    scene = test_split.scenes[0]
    loaded, meta = load_checkpoint(model_pt)
    assert meta["input_size"] == S and meta["enlarge"] == 0.5
    out = track_and_write(
        scene, test_split.models, OracleEstimator(test_split.models),
        Tracker(make_predict(loaded), S), tmp_path, period=5, max_frames=12,
    )  # fmt: skip
    assert set(out.paths) == {"results", "errors", "video", "strip"}
    for p in out.paths.values():
        assert p.is_file() and p.stat().st_size > 0
    # Every object of the frame is tracked; the results CSV parses back to the same poses.
    assert len(out.track.states[0].obj_id) == len(np.unique(scene.obj_id[scene.inst_im == 0]))
    back = _poses(read_bop_results(out.paths["results"]))
    mem = _poses(out.track.results(scene))
    assert back.keys() == mem.keys() and len(back) == 12 * len(out.track.states[0].obj_id)
    for k, (R, t) in mem.items():
        np.testing.assert_allclose(back[k][0], R, atol=2e-6)
        np.testing.assert_allclose(back[k][1], t, atol=2e-6)
    rows = read_bop_results(out.paths["results"])
    assert all(r.scene_id == scene.scene_id and r.time_s >= 0 for r in rows)
    # The strip: 8 frames as 2 rows of 4 half-size tiles, and the legend bar under them.
    strip = cv2.imread(str(out.paths["strip"]))
    assert strip.shape == (2 * scene.height // 2 + LEGEND_H, 4 * scene.width // 2, 3)
    cap = cv2.VideoCapture(str(out.paths["video"]))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 12
    cap.release()
    # Estimator frames are exact; propagated frames have errors.
    est = [r for r in out.errors if r["source"] == "estimator"]
    assert est and all(r["iou"] == pytest.approx(100.0) and r["add"] < 1e-6 for r in est)


def test_checkpoint_from_an_mlflow_run_id(model_pt, tmp_path, monkeypatch):
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri)
    exp = client.create_experiment("t", artifact_location=str(tmp_path / "artifacts"))
    run = client.create_run(exp)
    client.log_artifact(run.info.run_id, str(model_pt), "model")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    model, meta = load_checkpoint(run.info.run_id)
    assert meta["input_size"] == S and isinstance(model, SwiftTrack)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_checkpoint(tmp_path / "missing.pt")


@pytest.mark.parametrize("propagation", PROPAGATIONS)
def test_track_cli(tiny_dataset, model_pt, tmp_path, propagation):
    out = tmp_path / "track"
    cmd = [
        sys.executable, str(ROOT / "src" / "track.py"), f"checkpoint={model_pt}",
        f"dataset_root={tiny_dataset}", f"output_dir={out}", "video.max_frames=9", "period=4",
        "video.obj_ids=[3]", f"hydra.run.dir={tmp_path / 'hydra'}", "inference.num_threads=1",
        f"tracker.propagation={propagation}", "inference.backend=eager", "inference.weights=fp32",
    ]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    ran = {"chained": "chained", "anchored": "anchored/10"}[propagation]  # default every 10
    assert f"{ran} propagation" in res.stdout + res.stderr  # the log says which ran
    for name in ("results.csv", "errors.csv", "video.mp4", "strip.png"):
        assert (out / name).is_file(), name
    rows = read_bop_results(out / "results.csv")
    assert {r.obj_id for r in rows} == {3} and len(rows) == 9


@pytest.mark.slow
def test_track_cli_follows_the_dataset_its_checkpoint_was_trained_on(tiny_dataset, model, tmp_path):
    # A checkpoint of a run on the tiny preset: track.py, told nothing of the dataset, tracks
    # on that one (the default preset is never generated).
    path = tmp_path / "model.pt"
    trained = {"name": "synthetic", "preset": "tiny", "seed": 0, "root": None}
    ckpt = {"config": model.config, "state_dict": model.state_dict(), "input_size": S,
            "enlarge": 0.5, "data": trained, "dataset_root": str(tiny_dataset)}  # fmt: skip
    torch.save(ckpt, path)
    data_dir = tmp_path / "data"
    cmd = [
        sys.executable, str(ROOT / "src" / "track.py"), f"checkpoint={path}",
        f"output_dir={tmp_path / 'track'}", "video.max_frames=5", "period=4",
        f"hydra.run.dir={tmp_path / 'hydra'}", "inference.backend=eager",
        "inference.weights=fp32", "outputs.video=false", "outputs.strip=false",
    ]  # fmt: skip
    env = {**os.environ, "SWIFTTRACK_DATA": str(data_dir)}
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    assert f"dataset: {tiny_dataset}, the one {path} was trained on" in res.stdout + res.stderr
    assert not data_dir.exists()  # nothing generated
    # Its folder gone, the preset it names is generated (tiny, not the default).
    ckpt = torch.load(path, weights_only=False)
    torch.save({**ckpt, "dataset_root": str(tmp_path / "moved")}, path)
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "data=synthetic preset=tiny (generated if missing)" in res.stdout + res.stderr
    assert [p.name.split("_")[1] for p in data_dir.glob("synthetic_*")] == ["tiny"]


@pytest.mark.parametrize(
    "override, message",
    [
        ("tracker.propagation=hold",
         "Error: config key 'tracker.propagation' must be one of ('chained', 'anchored')"),
        # reverse= / mirror= override the checkpoint's views: true, false or null
        ("reverse=3", "Error: config key 'reverse' must be true, false or null, got 3"),
    ],
    ids=["propagation", "view"],
)  # fmt: skip
def test_track_cli_names_a_bad_value(model_pt, tmp_path, override, message):
    cmd = [
        sys.executable, str(ROOT / "src" / "track.py"), f"checkpoint={model_pt}",
        override, f"hydra.run.dir={tmp_path / 'hydra'}",
    ]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert res.returncode == 1
    assert message in res.stderr


@pytest.mark.slow
def test_track_cli_fast_modes_match_eager(tiny_dataset, model_pt, tmp_path):
    poses = {}
    # mm and rotation-entry bounds over <= 3 propagated frames: bf16, and int8 activations.
    bounds = {"fast": (1.0, 1e-2), "fast_w8a8": (W8A8_MM, W8A8_R)}
    for mode in ("eager", *bounds):
        out = tmp_path / mode
        cmd = [
            sys.executable, str(ROOT / "src" / "track.py"), f"checkpoint={model_pt}",
            f"dataset_root={tiny_dataset}", f"output_dir={out}", "video.max_frames=9",
            "period=4", f"inference.mode={mode}", f"inference.cache_dir={tmp_path / 'aoti'}",
            "outputs.video=false", "outputs.strip=false", f"hydra.run.dir={tmp_path / mode}_h",
        ]  # fmt: skip
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert res.returncode == 0, res.stderr[-3000:]
        poses[mode] = _poses(read_bop_results(out / "results.csv"))
    assert len(poses["eager"]) >= 9
    for mode, (mm, dr) in bounds.items():
        assert poses[mode].keys() == poses["eager"].keys(), mode
        for key, (R, t) in poses["eager"].items():
            R_fast, t_fast = poses[mode][key]
            assert np.abs(t_fast - t).max() < mm, (mode, key)
            assert np.abs(R_fast - R).max() < dr, (mode, key)
    names = [p.name for p in (tmp_path / "aoti").glob("*.pt2")]  # compiled packages, cached
    assert any("_bf16_b" in n for n in names) and any("_w8a8_b" in n for n in names)


def test_calibration_crops_are_the_first_tracker_inputs_after_each_update(test_split):
    scene = test_split.scenes[0]
    seen: list[torch.Tensor] = []

    def record(x: torch.Tensor) -> dict[str, torch.Tensor]:
        seen.append(x.clone())
        return no_motion(x)

    period = 4
    oracle = OracleEstimator(test_split.models)
    track_video(scene, oracle, [Tracker(record, S)], period, max_frames=2 * period)
    # seen[0] is frame 1's input (after the update at 0), seen[period - 1] frame period + 1's.
    first = torch.cat([seen[0], seen[period - 1]])
    crops = calibration_crops(scene, oracle, S, period=period, max_pairs=len(first))
    assert crops.shape == first.shape and torch.equal(crops, first)
    assert len(calibration_crops(scene, oracle, S, period=period, max_pairs=1)) == 1
    with pytest.raises(ValueError, match="max_pairs"):
        calibration_crops(scene, oracle, S, max_pairs=0)


def test_split_calibration_reads_the_training_ground_truth_and_names_a_missing_split(
    tiny_dataset,
):
    crops = split_calibration(tiny_dataset, "train", S)
    assert 0 < len(crops) <= CALIBRATION_PAIRS and crops.shape[1:] == (6, S, S)
    assert float(crops.min()) >= 0 and float(crops.max()) <= 1 and float(crops.std()) > 0
    # The same dataset, the same crops: a checkpoint's packages serve every video.
    assert torch.equal(split_calibration(tiny_dataset, "train", S), crops)
    with pytest.raises(BopFormatError, match=r"train_real: split directory not found.*data\.train"):
        split_calibration(tiny_dataset, "train_real", S)


def test_track_errors_in_one_batch_are_the_rows_of_each_frame(test_split, model):
    """The batched rows equal those of every frame alone (the offsets of the states of many
    frames, some objects lost, all columns)."""
    from swifttrack.tracking import frame_errors

    scene = test_split.scenes[0]
    tracks = track_video(scene, OracleEstimator(test_split.models),
                         [Tracker(make_predict(model), S)], period=4, max_frames=12)  # fmt: skip
    track = tracks["swifttrack"]
    track.states[5].lost[:] = True  # a lost frame: IoU 0
    rows = track_errors(scene, track, test_split.models)
    each = [
        {"tracker": track.name, "source": src, **r}
        for f, st, src in zip(track.frames, track.states, track.sources, strict=True)
        for r in frame_errors(scene, f, st, test_split.models)
    ]
    assert len(rows) == len(each) > len(track.frames) - 1
    for a, b in zip(rows, each, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            assert a[k] == pytest.approx(b[k], nan_ok=True), k
    assert any(r["iou"] == 0 and r["lost"] for r in rows)


def test_perfect_oracle_every_frame_equals_the_estimator(test_split, model):
    scene = test_split.scenes[0]
    trackers = [Tracker(make_predict(model), S, name="swifttrack"), Tracker(None, S, name="est")]
    tracks = track_video(
        scene, OracleEstimator(test_split.models), trackers, period=1, max_frames=10
    )
    ours = track_errors(scene, tracks["swifttrack"], test_split.models)
    theirs = track_errors(scene, tracks["est"], test_split.models)
    assert len(ours) == len(theirs) > 0
    assert all(r["source"] == "estimator" for r in ours)
    assert all(r["iou"] == pytest.approx(100.0) for r in ours)
    assert all(r["add"] == pytest.approx(0.0, abs=1e-9) for r in ours)
    assert [r["iou"] for r in ours] == [r["iou"] for r in theirs]


def test_oracle_noise_is_bounded_and_reproducible(test_split):
    scene = test_split.scenes[0]
    exact = OracleEstimator(test_split.models).estimate(scene, 3)
    a = OracleEstimator(
        test_split.models, noise_t_mm=5, noise_r_deg=2, noise_box_px=3, seed=1
    ).estimate(scene, 3)
    b = OracleEstimator(
        test_split.models, noise_t_mm=5, noise_r_deg=2, noise_box_px=3, seed=1
    ).estimate(scene, 3)
    np.testing.assert_array_equal(a.t_m2c, b.t_m2c)
    d = np.abs(a.t_m2c - exact.t_m2c)
    assert (d <= 5 + 1e-9).all() and d.max() > 0
    cos = (np.einsum("nij,nij->n", a.R_m2c, exact.R_m2c) - 1) / 2
    assert (np.degrees(np.arccos(np.clip(cos, -1, 1))) <= 2 + 1e-6).all()
    with pytest.raises(ValueError, match="noise_t_mm"):
        OracleEstimator(test_split.models, noise_t_mm=-1)


def test_estimator_config_fails_naming_its_key(test_split):
    """``estimator=<name>`` is built from conf/estimator/<name>.yaml's settings (registry):
    an impossible value names its config key, a missing setting names the file."""
    from omegaconf import OmegaConf

    scene = test_split.scenes[0]
    oracle = dict(OmegaConf.load(ROOT / "conf" / "estimator" / "oracle.yaml"))
    est = create_estimator(oracle, scene, test_split.models)
    assert isinstance(est, OracleEstimator) and est.noise_t_mm == 0.0
    with pytest.raises(ValueError, match=r"config key 'estimator\.noise_r_deg' must be a number"):
        create_estimator({**oracle, "noise_r_deg": -1.0}, scene, test_split.models)
    with pytest.raises(ValueError, match=r"missing settings \['seed'\].*conf/estimator/oracle"):
        create_estimator({k: v for k, v in oracle.items() if k != "seed"}, scene, test_split.models)
    with pytest.raises(ValueError, match=r"estimator name must be one of \['bop_csv', 'oracle'\]"):
        create_estimator({"name": "gdrnet"}, scene, test_split.models)


def _gt_results(scene, frames) -> list[PoseResult]:
    rows = []
    for f in frames:
        for i in np.flatnonzero(scene.inst_im == f):
            rows.append(
                PoseResult(
                    scene.scene_id,
                    int(scene.im_ids[f]),
                    int(scene.obj_id[i]),
                    0.9,
                    scene.R_m2c[i],
                    scene.t_m2c[i],
                    0.014,
                )  # fmt: skip
            )
    return rows


def test_bop_csv_estimator_feeds_the_tracker(test_split, model, tmp_path):
    scene = test_split.scenes[0]
    path = write_bop_results(tmp_path / "gdrnet.csv", _gt_results(scene, range(0, 10, 5)))
    est = create_estimator(
        {"name": "bop_csv", "path": str(path), "min_score": None}, scene, test_split.models
    )
    assert isinstance(est, BopCsvEstimator) and est.frames() == [0, 5]
    e = est.estimate(scene, 5)
    gt = OracleEstimator(test_split.models).estimate(scene, 5)
    order = np.argsort(gt.obj_id)
    gt = gt.select(order)
    np.testing.assert_array_equal(e.obj_id, gt.obj_id)
    np.testing.assert_allclose(e.t_m2c, gt.t_m2c, atol=1e-5)
    # The box is the projected model: bbox_obj to the pixel.
    np.testing.assert_allclose(e.box_xywh, gt.box_xywh, atol=1.5)
    tracks = track_video(scene, est, [Tracker(make_predict(model), S)], period=5, max_frames=10)
    errs = track_errors(scene, tracks["swifttrack"], test_split.models)
    assert all(r["add"] < 1e-3 for r in errs if r["source"] == "estimator")


@pytest.mark.parametrize(
    ("row", "message"),
    [
        ("1,9999,3,1.0,1 0 0 0 1 0 0 0 1,0 0 500,-1", r":3: im_id=9999 is not an image"),
        ("1,0,99,1.0,1 0 0 0 1 0 0 0 1,0 0 500,-1", r":3: unknown obj_id=99"),
        ("1,0,3,1.0,1 0 0 0 1 0 0 0,0 0 500,-1", r":3: column 'R' needs 9 .* but got 8"),
        ("1,0,3,1.0,1 0 0 0 1 0 0 0 1,0 zero 500,-1", r":3: column 't' must hold numbers"),
        ("1,0,3,1.0,1 0 0 0 1 0 0 0 1", r":3: expected 7 columns"),
        ("1,x,3,1.0,1 0 0 0 1 0 0 0 1,0 0 500,-1", r":3: column 'im_id' must be an integer"),
    ],
)
def test_bop_csv_errors_name_the_file_and_line(test_split, tmp_path, row, message):
    scene = test_split.scenes[0]
    path = tmp_path / "bad.csv"
    good = "1,0,3,1.0,1 0 0 0 1 0 0 0 1,0 0 500,-1"
    path.write_text(f"scene_id,im_id,obj_id,score,R,t,time\n{good}\n{row}\n")
    with pytest.raises(ResultsFormatError, match=str(path).replace(".", r"\.") + message):
        BopCsvEstimator(path, scene, test_split.models)


def test_bop_csv_header_is_checked(test_split, tmp_path):
    path = tmp_path / "nohead.csv"
    path.write_text("1,0,3,1.0,1 0 0 0 1 0 0 0 1,0 0 500,-1\n")
    with pytest.raises(ResultsFormatError, match=r"nohead\.csv:1: expected the header"):
        read_bop_results(path)


def _fly_away(x: torch.Tensor) -> dict[str, torch.Tensor]:
    """A 'network' that moves every box ten crop widths to the right."""
    out = no_motion(x)
    out["centre"][:, 0] = 10.0
    return out


def test_lost_object_is_reported_and_recovers_at_the_next_update(test_split, tmp_path):
    scene = test_split.scenes[0]
    est = OracleEstimator(test_split.models, obj_ids=[3])
    tracks = track_video(scene, est, [Tracker(_fly_away, S)], period=4, max_frames=9)
    lost = [bool(s.lost[0]) for s in tracks["swifttrack"].states]
    assert lost == [False, True, True, True, False, True, True, True, False]
    # Lost objects are frozen (not flown away) and left out of the results.
    st = tracks["swifttrack"].states
    torch.testing.assert_close(st[1].box_cxcywh, st[0].box_cxcywh)
    rows = tracks["swifttrack"].results(scene)
    assert sorted(r.im_id for r in rows) == [int(scene.im_ids[f]) for f in (0, 4, 8)]
    errs = track_errors(scene, tracks["swifttrack"], test_split.models)
    assert [r["lost"] for r in errs] == [int(v) for v in lost]
    assert all(r["iou"] == 0.0 for r in errs if r["lost"])
    # Collapsed and outside boxes are lost, a normal one is not.
    boxes = torch.tensor(
        [[100.0, 100, 50, 50], [100, 100, 2, 50], [-100, 100, 50, 50], [100, 100, np.nan, 5]],
        dtype=torch.float64,
    )
    assert box_lost(boxes, 640, 480, 4.0).tolist() == [False, True, True, True]


class _FakeRun:
    def __init__(self) -> None:
        self.metrics: dict[str, float] = {}
        self.artifacts: list[tuple[Path, str | None]] = []
        self.tags: dict[str, str] = {}

    def log_metrics(self, metrics, step: int = 0) -> None:
        self.metrics.update(metrics)

    def log_artifact(self, path, artifact_path=None) -> None:
        self.artifacts.append((Path(path), artifact_path))

    def set_tags(self, tags) -> None:
        self.tags.update(tags)


def _eval_cfg(period: int, max_frames: int | None, **tracker):
    ev = {"period": period, "videos": None, "max_frames": max_frames}
    if tracker:
        ev["tracker"] = tracker
    return OmegaConf.create(
        {"evaluation": ev, "data": {"test_split": "test", "enlarge": 0.5}, "input_size": S}
    )


def test_evaluate_videos_logs_the_protocol(tiny_dataset, model, tmp_path):
    run = _FakeRun()
    res = evaluate_videos(_eval_cfg(10, 24), model, tiny_dataset, run, tmp_path)
    for prefix in ("video1/", "video/"):
        for m in ("iou", "add", "adds"):
            for base in ("", "estimator_", "identity_"):
                assert np.isfinite(res[prefix + base + m]), prefix + base + m
    assert run.metrics == res
    assert run.tags == {"propagation": "chained", "fallback": "none"}  # the defaults, tagged
    # Identity tracking (no-motion output on the same loop) == holding the estimate.
    for m in ("iou", "add", "adds"):
        assert res[f"video1/identity_{m}"] == res[f"video1/estimator_{m}"]
    assert res["video1/estimator_add"] > 0  # the object moves between updates
    kinds = {a for _, a in run.artifacts}
    assert kinds == {"strips", "propagation"}
    # The error curve between updates: the per-frame rows bucketed by frames since update.
    logged = {p.name: p for p, a in run.artifacts if a == "propagation"}
    assert {"error_vs_frames.csv", "error_vs_frames.png"} <= set(logged)
    curve = pd.read_csv(logged["error_vs_frames.csv"])
    per_video = [pd.read_csv(p) for n, p in sorted(logged.items()) if n.endswith("_errors.csv")]
    rows = pd.concat(per_video).to_dict("records")
    want = error_vs_frames(rows, 10)
    assert curve[["tracker", "frames_since_update", "n"]].equals(
        want[["tracker", "frames_since_update", "n"]]
    )
    assert np.allclose(curve[["iou", "add"]], want[["iou", "add"]], atol=1e-5)
    at0 = curve[curve.frames_since_update == 0]
    assert np.allclose(at0["add"], at0["add"].iloc[0]) and len(at0) == 3  # all hold the estimate
    sw = curve[curve.tracker == "swifttrack"].set_index("frames_since_update")
    assert res["video/add_at_1"] == pytest.approx(sw.at[1, "add"], abs=1e-5)
    assert "video/estimator_iou_at_1" in res and "video/add_at_10" not in res  # k < period
    strip = next(p for p, a in run.artifacts if a == "strips")
    assert cv2.imread(str(strip)).shape == (480 + LEGEND_H, 1280, 3)
    # With the estimator on every frame everything is exact.
    exact = evaluate_videos(_eval_cfg(1, 6), model, tiny_dataset, None, tmp_path / "p1")
    assert exact["video1/iou"] == pytest.approx(100.0) and exact["video1/add"] < 1e-9


@pytest.mark.slow
def test_evaluate_videos_in_fast_w8a8_calibrates_on_the_training_split(
    tiny_dataset, model, tmp_path
):
    eager = evaluate_videos(_eval_cfg(10, 24), model, tiny_dataset, None, tmp_path / "eager")
    cfg = _eval_cfg(10, 24)
    cfg.evaluation.inference_mode = "fast_w8a8"
    cfg.data.train_split = "train"
    res = evaluate_videos(cfg, model, tiny_dataset, None, tmp_path / "w8a8")
    assert abs(res["video1/add"] - eager["video1/add"]) < W8A8_MM
    assert abs(res["video1/iou"] - eager["video1/iou"]) < 1.0
    assert res["video1/estimator_add"] == eager["video1/estimator_add"]  # no network
    cfg.data.train_split = "train_real"  # missing: the error names the split's path
    with pytest.raises(BopFormatError, match="train_real: split directory not found"):
        evaluate_videos(cfg, model, tiny_dataset, None, tmp_path / "missing")


@pytest.mark.parametrize("estimator", ["oracle", "bop_csv"])
def test_track_config_composes(estimator, model_pt):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        extra = ["estimator.path=x.csv"] if estimator == "bop_csv" else []
        cfg = compose(
            "track", overrides=[f"estimator={estimator}", f"checkpoint={model_pt}", *extra]
        )
    assert cfg.estimator.name == estimator  # file name == command-line value == registry key
    # issue 15: auto is the new default (the one change of behaviour).
    assert cfg.period == 30 and (cfg.inference.backend, cfg.inference.weights) == ("auto", "auto")
    OmegaConf.to_container(cfg.video, resolve=True)


def test_strip_has_a_legend_and_names_each_frame_and_its_source():
    sources = ["estimator", "tracker", "tracker"]
    track = VideoTrack("swifttrack", frames=[30, 31, 32], sources=sources)
    labels = strip_labels(track, [30, 31, 32])
    assert labels == ["frame 30: estimator", "frame 31: propagated", "frame 32: propagated"]
    tiles = [np.full((120, 160, 3), 128, np.uint8) for _ in labels]
    strip = strip_image(tiles, cols=3, scale=1.0, labels=labels)
    assert strip.shape == (120 + LEGEND_H, 480, 3)
    # Each tile's caption: a dark band with white text at its top left.
    for k in range(3):
        band = strip[2:14, 160 * k + 2 : 160 * k + 100]
        assert (band == 0).all(axis=-1).any() and (band == 255).all(axis=-1).any()
    assert (strip[60, 100:] == 128).all()  # the image below the caption is untouched
    # The legend bar: every colour of the key is drawn in it, with black label text.
    bar = strip[120:]
    for colour, _ in LEGEND:
        assert (bar == colour).all(axis=-1).any(), colour
    assert (bar == 0).all(axis=-1).any()
    assert strip_image(tiles, cols=3, scale=1.0, legend=False).shape == (120, 480, 3)
    with pytest.raises(ValueError, match="2 labels for 3 tiles"):
        strip_image(tiles, labels=labels[:2])


# --------------------------------------------------------------------------------------
# Propagation strategies (tracker.propagation)
# --------------------------------------------------------------------------------------


def _assert_same_states(a: VideoTrack, b: VideoTrack) -> None:
    assert a.frames == b.frames and a.sources == b.sources
    for f, sa, sb in zip(a.frames, a.states, b.states, strict=True):
        assert torch.equal(sa.box_cxcywh, sb.box_cxcywh), (a.name, b.name, f)
        assert torch.equal(sa.R_m2c, sb.R_m2c), (a.name, b.name, f)
        assert torch.equal(sa.t_m2c, sb.t_m2c), (a.name, b.name, f)
        assert torch.equal(sa.lost, sb.lost), (a.name, b.name, f)


def test_anchored_propagation_with_a_zero_motion_network_equals_holding(test_split):
    scene = test_split.scenes[0]  # several objects, one batch
    trackers = [
        Tracker(None, S, name="hold"),
        Tracker(no_motion, S, name="chained"),
        Tracker(no_motion, S, name="anchored", propagation="anchored"),
        Tracker(no_motion, S, name="anchored/2", propagation="anchored", anchor_every=2),
    ]
    tracks = track_video(scene, OracleEstimator(test_split.models), trackers, 5, max_frames=12)
    assert len(tracks["hold"].states[0].obj_id) > 1
    assert tracks["hold"].sources.count("tracker") == 9
    for name in ("chained", "anchored", "anchored/2"):
        _assert_same_states(tracks[name], tracks["hold"])  # exactly, at every frame


def test_anchored_crops_pair_the_estimator_frame_with_t_at_the_estimate_box(test_split):
    scene = test_split.scenes[0]
    seen: dict[str, list[torch.Tensor]] = {"chained": [], "anchored": []}

    def recorder(name: str):
        def record(x: torch.Tensor) -> dict[str, torch.Tensor]:
            seen[name].append(x.clone())
            return _drift(x)

        return record

    trackers = [Tracker(recorder(n), S, name=n, propagation=n) for n in seen]
    oracle = OracleEstimator(test_split.models)
    tracks = track_video(scene, oracle, trackers, period=4, max_frames=4)
    ch, an = seen["chained"], seen["anchored"]
    assert len(ch) == len(an) == 3
    # Frame 1: both strategies see the pair (0, 1) at the estimate's box.
    assert torch.equal(ch[0], an[0])
    # Frame t = 2, 3: anchored keeps frame 0 at the estimate's box (the same crops every
    # step) and cuts frame t at that box; chained moved on with its own (drifting) boxes.
    est = tracks["anchored"].states[0]
    frames = torch.stack([torch.from_numpy(scene.load_rgb(f).copy()) for f in (0, 2, 3)])
    crop = G.crop_box_from_box(est.box_cxcywh[~est.lost], 0.5)
    for j, t in ((1, 2), (2, 3)):
        assert torch.equal(an[j][:, :3], an[0][:, :3])
        want = crop_pairs(frames[[0, j]], 0, crop, S)
        torch.testing.assert_close(an[j], want, atol=0, rtol=0)
        assert not torch.equal(ch[j][:, :3], an[j][:, :3]), t


def _drift(x: torch.Tensor) -> dict[str, torch.Tensor]:
    """A 'network' moving every box a tenth of its crop to the right and 5 % closer."""
    out = no_motion(x)
    out["centre"][:, 0] = 0.1
    out["trans"][:, 2] = 0.05  # log(z_prev / z_cur)
    return out


def test_anchored_with_a_real_network_stops_chaining_and_anchor_every_1_is_chained(
    test_split, model
):
    scene = test_split.scenes[0]
    predict = make_predict(model)
    trackers = [
        Tracker(predict, S, name="chained"),
        Tracker(predict, S, name="anchored", propagation="anchored"),
        Tracker(predict, S, name="anchored/1", propagation="anchored", anchor_every=1),
        Tracker(predict, S, name="anchored/2", propagation="anchored", anchor_every=2),
    ]
    tracks = track_video(scene, OracleEstimator(test_split.models), trackers, 5, max_frames=8)
    _assert_same_states(tracks["anchored/1"], tracks["chained"])
    ch, an, an2 = (tracks[n].states for n in ("chained", "anchored", "anchored/2"))
    # Frame 1 is the pair (0, 1) for every strategy; frame 2: anchored = (0, 2) at the
    # estimate, chained = (1, 2) at frame 1's output, anchored/2 still (0, 2).
    ok = ~ch[1].lost & ~an[1].lost
    assert ok.any()
    torch.testing.assert_close(an[1].t_m2c[ok], ch[1].t_m2c[ok], atol=0, rtol=0)
    assert not torch.equal(an[2].t_m2c[ok], ch[2].t_m2c[ok])
    torch.testing.assert_close(an2[2].t_m2c, an[2].t_m2c, atol=0, rtol=0)
    # anchored/2 re-anchors at frame 2: frame 3 = pair (2, 3) from its frame-2 output.
    assert not torch.equal(an2[3].t_m2c[ok], an[3].t_m2c[ok])


def test_propagation_strategy_is_checked_naming_the_key():
    from swifttrack.config import propagation_settings

    assert propagation_settings(None, "tracker") == ("chained", None)
    assert propagation_settings({"propagation": "anchored", "anchor_every": 10}, "tracker") == (
        "anchored",
        10,
    )
    bad = {
        "'tracker.propagation' must be one of": {"propagation": "hold"},
        "'evaluation.tracker.anchor_every' must be an int >= 1": {
            "propagation": "anchored",
            "anchor_every": 0,
        },
    }
    # chained ignores anchor_every (the default 10 stays set when a user picks chained)
    assert propagation_settings({"propagation": "chained", "anchor_every": 3}, "tracker") == (
        "chained",
        None,
    )
    for message, node in bad.items():
        key = "tracker" if message.startswith("'tracker") else "evaluation.tracker"
        with pytest.raises(ValueError, match=message):
            propagation_settings(node, key)
    with pytest.raises(ValueError, match=r"propagation must be one of \('chained', 'anchored'"):
        Tracker(no_motion, S, propagation="hold")
    with pytest.raises(ValueError, match="anchor_every"):
        Tracker(no_motion, S, propagation="chained", anchor_every=2)
    assert PROPAGATIONS[0] == "chained"  # the thesis's


@pytest.mark.parametrize("propagation", ["chained", "anchored"])
def test_lost_objects_under_every_strategy(test_split, propagation):
    scene = test_split.scenes[0]
    est = OracleEstimator(test_split.models, obj_ids=[3])
    tr = Tracker(_fly_away, S, propagation=propagation)
    lost = [bool(s.lost[0]) for s in track_video(scene, est, [tr], 4, 9)["swifttrack"].states]
    assert lost == [False, True, True, True, False, True, True, True, False]


def test_evaluate_videos_runs_the_configured_strategy_and_tags_it(tiny_dataset, model, tmp_path):
    chained = evaluate_videos(_eval_cfg(10, 14), model, tiny_dataset, None, tmp_path / "c")
    run = _FakeRun()
    cfg = _eval_cfg(10, 14, propagation="anchored", anchor_every=None)
    res = evaluate_videos(cfg, model, tiny_dataset, run, tmp_path / "a")
    assert run.tags == {"propagation": "anchored", "fallback": "none"} and run.metrics == res
    for m in ("iou", "add", "adds"):  # zero motion anchored at the estimate == holding it
        assert res[f"video1/identity_{m}"] == res[f"video1/estimator_{m}"]
        assert res[f"video1/estimator_{m}"] == chained[f"video1/estimator_{m}"]
    assert res["video1/add"] != chained["video1/add"]  # another strategy ran
    cfg = _eval_cfg(10, 14, propagation="anchored", anchor_every=3)
    evaluate_videos(cfg, model, tiny_dataset, run, tmp_path / "a3")
    assert run.tags == {"propagation": "anchored/3", "fallback": "none"}
    with pytest.raises(ValueError, match="'evaluation.tracker.propagation' must be one of"):
        evaluate_videos(_eval_cfg(10, 14, propagation="hold"), model, tiny_dataset, None, tmp_path)


def _recorder(inputs: list[torch.Tensor]):
    """A drifting 'network' that keeps a copy of every input it is given."""

    def record(x: torch.Tensor) -> dict[str, torch.Tensor]:
        inputs.append(x.clone())
        return _drift(x)

    return record


def test_anchored_cuts_the_same_crops_from_uint8_and_float_frames(test_split):
    scene = test_split.scenes[0]
    est = OracleEstimator(test_split.models).estimate(scene, 0)
    video = [torch.from_numpy(scene.load_rgb(f).copy()) for f in range(4)]  # (H, W, 3) uint8
    seen: dict[str, list[torch.Tensor]] = {"uint8": [], "float": []}
    for kind, inputs in seen.items():
        tr = Tracker(_recorder(inputs), S, propagation="anchored")
        tr.reset(est, scene.width, scene.height)
        frames = torch.zeros(2, scene.height, scene.width, 3, dtype=torch.uint8)
        frames[0] = video[0]
        for t in range(1, 4):
            frames[t % 2] = video[t]
            pair = frames if kind == "uint8" else frames.permute(0, 3, 1, 2).float() / 255
            tr.step(pair, (t - 1) % 2, scene.K[t])
    assert len(seen["uint8"]) == 3
    # float32 sample positions over a 640 px frame vs over the uint8 window: ~2e-5 apart
    # (a stale pixel would be off by ~0.1).
    for a, b in zip(seen["uint8"], seen["float"], strict=True):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=0)
