"""Synthetic generator -> BOP files -> reader round trip, ground-truth checks, cache."""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from swifttrack.data import synthetic
from swifttrack.data._pool import WorkerDied
from swifttrack.data.bop import BopDataset
from swifttrack.data.synthetic import (
    SyntheticConfig,
    _generate,
    config_hash,
    dataset_stats,
    ensure_dataset,
    plan_scene,
    render_scene,
    split_sizes,
)
from swifttrack.data.ycbv import YCBV_K, ycbv_object


def _project_box(points: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray) -> np.ndarray:
    x = (points.astype(np.float64) @ R.T + t) @ K.T
    uv = x[:, :2] / x[:, 2:]
    lo, hi = uv.min(0), uv.max(0)
    return np.array([lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]])


@pytest.mark.parametrize("split", ["train", "val", "test"])
def test_round_trip_poses_and_images(tiny_dataset: Path, tiny_config: SyntheticConfig, split):
    ds = BopDataset.open(tiny_dataset, split)
    n_scenes, n_frames = tiny_config.scenes(split)
    assert [s.scene_id for s in ds.scenes] == list(range(1, n_scenes + 1))
    assert len(ds.models) == 21
    assert ds.models[3].name == "004_sugar_box"
    for scene in ds.scenes:
        plan = plan_scene(tiny_config, split, scene.scene_id)
        n_obj = len(plan.obj_ids)
        assert scene.num_frames == n_frames
        assert scene.num_instances == n_frames * n_obj
        assert (scene.width, scene.height) == (640, 480)
        np.testing.assert_allclose(scene.K, np.broadcast_to(YCBV_K, scene.K.shape), atol=1e-6)
        # Instances are stored frame-major in plan order.
        np.testing.assert_array_equal(scene.obj_id, np.tile(plan.obj_ids, n_frames))
        np.testing.assert_allclose(scene.R_m2c, plan.R_m2c.reshape(-1, 3, 3), atol=1e-8)
        np.testing.assert_allclose(scene.t_m2c, plan.t_m2c.reshape(-1, 3), atol=1e-5)
        for i in (0, scene.num_frames - 1):
            rgb = scene.load_rgb(i)
            assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
        for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
            json.loads((scene.scene_dir / name).read_text())


def test_dataset_root_files(tiny_dataset: Path, tiny_config: SyntheticConfig):
    cam = json.loads((tiny_dataset / "camera.json").read_text())
    assert cam["width"] == 640 and cam["height"] == 480
    assert cam["fx"] == pytest.approx(1066.778)
    videos = json.loads((tiny_dataset / "videos.json").read_text())
    assert videos["1"] == {"obj_id": 3, "name": "004_sugar_box"}
    info = json.loads((tiny_dataset / "dataset_info.json").read_text())
    assert info["config_hash"] == config_hash(tiny_config)
    models_info = json.loads((tiny_dataset / "models" / "models_info.json").read_text())
    assert list(models_info) == [str(i) for i in range(1, 22)]
    assert "symmetries_continuous" in models_info["1"]  # master chef can
    assert "symmetries_discrete" not in models_info["3"]


def test_models_match_ycbv_sizes(tiny_dataset: Path):
    ds = BopDataset.open(tiny_dataset, "val")
    for obj_id, m in ds.models.items():
        np.testing.assert_allclose(m.size_mm, ycbv_object(obj_id).size_mm, atol=0.01)
        np.testing.assert_allclose(m.min_mm, -m.size_mm / 2, atol=0.01)
        assert m.points_mm is not None and len(m.points_mm) > 300
        assert m.symmetric == ycbv_object(obj_id).symmetric
        # Diameter of the primitive itself (the table's sizes and diameters disagree a bit).
        assert m.size_mm.max() <= m.diameter_mm <= np.linalg.norm(m.size_mm) + 0.01


def test_projected_model_box_matches_bbox_obj(tiny_dataset: Path):
    ds = BopDataset.open(tiny_dataset, "train")
    for scene in ds.scenes:
        for n in range(scene.num_instances):
            box = _project_box(
                ds.models[int(scene.obj_id[n])].points_mm,
                scene.R_m2c[n],
                scene.t_m2c[n],
                scene.K[scene.inst_im[n]],
            )
            np.testing.assert_allclose(scene.bbox_obj[n], box, atol=2.0)


def test_visibility(tiny_dataset: Path):
    ds = BopDataset.open(tiny_dataset, "train", load_points=False)
    vf = np.concatenate([s.visib_fract for s in ds.scenes])
    assert np.all((vf >= 0) & (vf <= 1))
    pa = np.concatenate([s.px_count_all for s in ds.scenes])
    pv = np.concatenate([s.px_count_visib for s in ds.scenes])
    np.testing.assert_allclose(vf, pv / pa, atol=1e-5)
    # Some instance occluded by another object (not only cut by the image border).
    inside = np.concatenate(
        [
            (s.bbox_obj[:, 0] >= 0)
            & (s.bbox_obj[:, 1] >= 0)
            & (s.bbox_obj[:, 0] + s.bbox_obj[:, 2] < s.width)
            & (s.bbox_obj[:, 1] + s.bbox_obj[:, 3] < s.height)
            for s in ds.scenes
        ]
    )
    assert np.any(inside & (vf < 0.9) & (vf > 0))
    bv = np.concatenate([s.bbox_visib for s in ds.scenes])
    assert np.all(bv[vf == 0] == -1)


def test_followed_object_mostly_visible(tiny_dataset: Path):
    scene = BopDataset.open(tiny_dataset, "test", load_points=False).scenes[0]
    idx = scene.instances_of(3)  # 004_sugar_box follows video 1
    assert len(idx) == scene.num_frames
    assert np.mean(scene.visib_fract[idx] > 0.7) > 0.9


def test_determinism(tiny_dataset: Path, tiny_config: SyntheticConfig, tmp_path: Path):
    plan = plan_scene(tiny_config, "val", 1)
    render_scene(plan, tmp_path / "val" / "000001", tiny_config)
    ref = tiny_dataset / "val" / "000001"
    for name in ("scene_gt.json", "scene_gt_info.json", "scene_camera.json"):
        assert (tmp_path / "val" / "000001" / name).read_bytes() == (ref / name).read_bytes()
    for im in ("000000.jpg", "000023.jpg"):
        assert (tmp_path / "val" / "000001" / "rgb" / im).read_bytes() == (
            ref / "rgb" / im
        ).read_bytes()
    other = plan_scene(SyntheticConfig.tiny(seed=1), "val", 1)
    assert not np.allclose(other.t_m2c[0, 0], plan.t_m2c[0, 0])


def test_centre_shift_is_ycb_like(tiny_dataset: Path):
    stats = dataset_stats(tiny_dataset)
    for split in ("train", "val", "test"):
        s = stats["splits"][split]
        assert s["shift_gap1_median_px"] < 3.0
        assert 1.5 < s["shift_gap10_median_px"] < 15.0
    assert stats["disk_mb"] > 0


def _micro(**kw) -> SyntheticConfig:
    sizes = split_sizes(train=(1, 2), val=(1, 2), test=(1, 2))
    return SyntheticConfig.tiny(**{"name": "micro", **sizes, **kw})


@pytest.fixture()
def generate_calls(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    """The dataset roots ``ensure_dataset`` generated, in order (generation still runs)."""
    calls: list[Path] = []
    real_generate = _generate.generate

    def counting_generate(*args, **kwargs):
        calls.append(args[0])
        return real_generate(*args, **kwargs)

    monkeypatch.setattr(_generate, "generate", counting_generate)
    return calls


def test_ensure_dataset_cache(tmp_path: Path, generate_calls: list[Path]):
    calls = generate_calls
    cfg = _micro()
    a = ensure_dataset(tmp_path, cfg, progress=False)
    assert len(calls) == 1 and (a / "train" / "000001" / "scene_gt.json").is_file()
    assert ensure_dataset(tmp_path, cfg, progress=False) == a and len(calls) == 1  # hit
    assert ensure_dataset(tmp_path, _micro(workers=2), progress=False) == a  # not hashed
    b = ensure_dataset(tmp_path, _micro(seed=5), progress=False)  # miss
    assert b != a and len(calls) == 2
    assert not list(tmp_path.glob(".*tmp*"))  # no half-written leftovers


def test_ensure_dataset_concurrent(tmp_path: Path, generate_calls: list[Path]):
    calls = generate_calls
    results: list[Path] = []
    threads = [
        threading.Thread(target=lambda: results.append(ensure_dataset(tmp_path, _micro(), False)))
        for _ in range(2)
    ]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(results) == 2 and results[0] == results[1] and len(calls) == 1


def test_generate_refuses_existing(tmp_path: Path):
    (tmp_path / "ds").mkdir()
    with pytest.raises(FileExistsError):
        synthetic.generate(tmp_path / "ds", _micro(), progress=False)


def test_interrupted_generation_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(_generate, "render_scene", boom)
    with pytest.raises(KeyboardInterrupt):
        synthetic.generate(tmp_path / "ds", _micro(), progress=False)
    assert list(tmp_path.iterdir()) == []


def test_cli_prints_stats(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys):
    monkeypatch.setitem(synthetic.PRESETS, "tiny", _micro)
    out = tmp_path / "cli"
    assert (
        synthetic.main(["--out", str(out), "--preset", "tiny", "--video-frames", "12", "--stats"])
        == 0
    )
    printed = capsys.readouterr().out
    stats = json.loads(printed[printed.index("{") :])
    assert stats["splits"]["test"]["frames"] == 12
    assert (
        stats["splits"]["train"]["scenes"] == 1 and "shift_gap1_median_px" in stats["splits"]["val"]
    )


_CATCH_S = 0.5  # s a process must be seen catching SIGTERM to count


def _run_python(code: str, timeout_s: float) -> tuple[int, str, set[int]]:
    """Runs ``python -c code`` in its own session, watching its descendants.

    Returns:
        (exit code, stderr, pids of the session's processes other than the top one that
        were seen catching SIGTERM for at least ``_CATCH_S``). On timeout the whole session
        is killed (a hung generation leaves no worker behind) and the test fails. A spawned
        worker holds its parent's handlers for the instant between fork and exec (exec
        resets them), which a loaded machine can stretch over a poll; a forked worker holds
        them for its whole life.
    """
    seen: dict[int, tuple[float, float]] = {}  # pid -> (first, last) time seen catching
    deadline = time.monotonic() + timeout_s
    with tempfile.TemporaryFile(mode="w+") as err:
        proc = subprocess.Popen(
            [sys.executable, "-c", code],
            stderr=err,
            stdout=subprocess.DEVNULL,
            start_new_session=True,
        )
        try:
            while proc.poll() is None:
                if time.monotonic() > deadline:
                    err.seek(0)
                    pytest.fail(f"hung for {timeout_s} s; stderr:\n{err.read()[-3000:]}")
                now = time.monotonic()
                for pid in _sigterm_catchers(proc.pid) - {proc.pid}:
                    seen[pid] = (seen.get(pid, (now, now))[0], now)
                time.sleep(0.05)
        finally:
            _kill_session(proc.pid)
        err.seek(0)
        catchers = {pid for pid, (first, last) in seen.items() if last - first >= _CATCH_S}
        return proc.returncode, err.read(), catchers


def _sigterm_catchers(pgid: int) -> set[int]:
    """Pids of process group ``pgid`` whose SIGTERM disposition is a handler (Linux /proc)."""
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[2]) != pgid:  # fields after "(comm)": state, ppid, pgrp, ...
                continue
            status = (stat.parent / "status").read_text()
        except (OSError, IndexError, ValueError):
            continue  # the process ended meanwhile
        caught = int(status.split("SigCgt:")[1].split()[0], 16)
        if caught & (1 << (signal.SIGTERM - 1)):
            found.add(int(stat.parent.name))
    return found


def _kill_session(pgid: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(pgid, signal.SIGKILL)


def _session_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


# 2 workers, a few seconds
_MULTI = {"name": "multi", **split_sizes(train=(4, 2), val=(2, 2), test=(1, 4)), "workers": 2}


@pytest.mark.slow
@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")
@pytest.mark.timeout(180)
def test_multi_worker_generation_under_a_training_runs_sigterm_handler(tmp_path: Path):
    # What a sweep's first training job did (issue 13): generate with workers under the
    # SIGTERM handler training/run.py installs. The forked Pool's workers inherited it (seen
    # in /proc as SIGTERM caught), so Pool.terminate() made them raise RunKilled inside the
    # queue lock and the pool hung.
    code = f"""
import signal
from swifttrack.data.synthetic import SyntheticConfig, generate
from swifttrack.training.run import _on_sigterm
signal.signal(signal.SIGTERM, _on_sigterm)
generate({str(tmp_path / "ds")!r}, SyntheticConfig.tiny(**{_MULTI!r}), progress=False)
"""
    rc, err, catchers = _run_python(code, timeout_s=150)
    assert rc == 0, err[-3000:]
    assert not catchers, f"generation processes {catchers} run the caller's SIGTERM handler"
    assert "RunKilled" not in err and "Traceback" not in err, err[-3000:]
    ds = BopDataset.open(tmp_path / "ds", "train", load_points=False)
    assert [s.scene_id for s in ds.scenes] == [1, 2, 3, 4]
    assert (tmp_path / "ds" / "dataset_info.json").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # no temporary folder left


def _kill_a_worker_when_started(pids: list[int], stop: threading.Event) -> None:
    while not stop.is_set():
        children = mp.active_children()
        if children:
            os.kill(children[0].pid, signal.SIGKILL)
            pids.append(children[0].pid)
            return
        time.sleep(0.05)


@pytest.mark.timeout(120)
def test_a_killed_worker_fails_generation_and_leaves_nothing(tmp_path: Path):
    killed: list[int] = []
    stop = threading.Event()
    killer = threading.Thread(target=_kill_a_worker_when_started, args=(killed, stop))
    killer.start()
    try:
        with pytest.raises(WorkerDied, match=r"killed by SIGKILL.*(train|val|test) scene \d"):
            synthetic.generate(tmp_path / "ds", _micro(workers=2, train_scenes=4), progress=False)
    finally:
        stop.set()
        killer.join()
    assert killed
    assert list(tmp_path.iterdir()) == []  # neither the dataset nor its temporary folder
    assert mp.active_children() == []  # the other worker was stopped


@pytest.mark.timeout(240)
def test_a_killed_generation_blocks_no_other_process(tmp_path: Path):
    # Process A generates with 2 workers and is SIGKILLed mid-way (its cleanup cannot run).
    # The cache lock dies with A (its workers hold no copy), so this process generates the
    # dataset itself, removes A's temporary folder, and A's workers are gone.
    multi = {**_MULTI, "test_frames": 60}  # A is killed while rendering
    code = f"""
from swifttrack.data.synthetic import SyntheticConfig, ensure_dataset
ensure_dataset({str(tmp_path)!r}, SyntheticConfig.tiny(**{multi!r}), progress=False)
"""
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not list(tmp_path.glob(".synthetic_multi_*.tmp-*/*/000001")):
            assert proc.poll() is None and time.monotonic() < deadline, "A never started"
            time.sleep(0.1)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        root = ensure_dataset(tmp_path, SyntheticConfig.tiny(**multi), progress=False)
        assert (root / "dataset_info.json").is_file()
        assert not list(tmp_path.glob(".*tmp*")), list(tmp_path.iterdir())
        deadline = time.monotonic() + 30
        while _session_alive(proc.pid):  # A's workers die with it
            assert time.monotonic() < deadline, "A's workers outlived it"
            time.sleep(0.1)
    finally:
        _kill_session(proc.pid)
