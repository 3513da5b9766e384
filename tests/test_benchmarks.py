"""The inference benchmark runs and writes its table (structure only: times are never asserted)."""

from __future__ import annotations

import csv
import math
import subprocess
import sys

import numpy as np
import pytest

from _helpers import ROOT, SUBPROCESS_TIMEOUT_S, isolated_env

sys.path.insert(0, str(ROOT / "benchmarks"))
from _inference_timing import native_bf16  # noqa: E402


@pytest.mark.slow
def test_bench_inference_writes_rows_for_every_mode_with_end_to_end_figures(tmp_path):
    out = tmp_path / "bench.csv"
    # bf16 is timed where this CPU runs it natively; emulated (an AVX2-only CPU) it is slow
    # and says nothing, so there the benchmark's rows are eager's and identity's.
    modes = ["eager", "identity"] + (["bf16"] if native_bf16("cpu") else [])
    proc = subprocess.run(
        [
            sys.executable, str(ROOT / "benchmarks" / "bench_inference.py"), "--quick",
            "--backbones", "flownets", "--sizes", "64", "--presets", "compact",
            "--modes", ",".join(modes), "--objects", "3", "--iters", "10", "--batch", "4",
            "--csv", str(out),
        ],
        capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT_S, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = list(csv.DictReader(out.open()))
    models = {r["mode"]: r for r in rows if r["kind"] == "model"}
    assert set(models) == set(modes)
    # identity: the framework alone (no network), the floor under every mode's frame cost.
    assert float(models["identity"]["e2e_1obj_s"]) > 0
    assert "(no network)" in proc.stdout
    for mode, r in models.items():
        if mode == "identity":
            continue
        assert float(r["mean_s"]) > 0 and float(r["median_s"]) > 0, mode
        assert float(r["sd_s"]) >= 0 and "var_s" not in r, mode  # a spread in s, not s²
        ratio = float(r["e2e_8obj_s"]) / float(r["e2e_1obj_s"])
        assert math.isclose(float(r["e2e_ratio"]), ratio, rel_tol=1e-9), mode
        assert float(r["e2e_3obj_s"]) > 0 and float(r["e2e_3obj_network_s"]) > 0, mode
        # The network's own time inside the tracking loop is part of the frame's.
        assert 0 < float(r["e2e_1obj_network_s"]) < float(r["e2e_1obj_s"]), mode
        assert r["within_tol"] == "True", (mode, r["rel_diff"])
    bounds = {r["mode"] for r in rows if r["kind"] == "bound" and r["preset"] == "compact"}
    assert bounds == {"fp32", "bf16", "bf16_specialised", "int8_specialised"}
    assert "Time inference, batch 1 (cpu, 64x64, compact, eager)" in proc.stdout
    assert "8 objects / 1 object >=" in proc.stdout


def test_bench_inference_times_each_configuration_step_with_its_own_views():
    import bench_inference as bench
    from omegaconf import OmegaConf

    for preset in ("compact", "full"):
        mirror = bool(OmegaConf.load(ROOT / "conf" / "model" / f"{preset}.yaml").mirror)
        assert bench.step_views("default", preset) == (("mirror",) if mirror else ())
        # make run's quick runs: the default's views and the time reversal
        assert bench.step_views("default_reverse", preset)[-1] == "reverse"
        assert bench.step_views("default_reverse", preset)[:-1] == bench.step_views(
            "default", preset
        )
        assert bench.step_views("auto", preset) == bench.step_views("eager_fp32", preset) == ()


@pytest.mark.slow
def test_bench_inference_rejects_bad_modes_and_object_counts_before_any_work():
    script = str(ROOT / "benchmarks" / "bench_inference.py")
    bad = ((["--modes", "eager,fastest"], "--modes"), (["--objects", "1,40"], "--objects"))
    for args, flag in bad:
        proc = subprocess.run(
            [sys.executable, script, *args], capture_output=True, text=True, timeout=120, cwd=ROOT
        )
        assert proc.returncode == 2, proc.stderr[-2000:]
        assert flag in proc.stderr and "roofline" not in proc.stdout


def test_bench_propagation_prints_every_strategy():
    from swifttrack.config import PROPAGATIONS

    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_propagation.py"), "--rounds", "1",
         "--steps", "2", "--objects", "2"],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in PROPAGATIONS:
        assert f"{name}: median" in proc.stdout and "(2 steps)" in proc.stdout, name


@pytest.mark.slow
def test_bench_train_prints_every_variant_with_its_ratio_and_the_cpu_flags():
    proc = subprocess.run(
        [
            sys.executable, str(ROOT / "benchmarks" / "bench_train.py"), "--backbones", "lightflow",
            "--sizes", "64", "--variants", "fp32,bf16", "--warmup", "1", "--steps", "2",
            "--batch", "8",
        ],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    for flag in ("avx512f=", "avx512_bf16=", "amx_bf16=", "avx512_vnni="):
        assert flag in proc.stdout
    rows = [line.split() for line in proc.stdout.splitlines() if line.startswith(" lightflow")]
    assert [r[2] for r in rows] == ["fp32", "bf16"]
    assert rows[0][4] == "1.00x" and float(rows[1][3]) > 0  # ratios to fp32 of the same run
    bad = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_train.py"), "--variants", "fp16"],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert bad.returncode == 2 and "--variants" in bad.stderr


@pytest.mark.slow
def test_bench_time_to_accuracy_and_bench_strategies_print_their_tables(tiny_dataset, tmp_path):
    env = isolated_env(tmp_path, outputs="out")
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_time_to_accuracy.py"), "--backbone",
         "lightflow", "--inits", "scratch", "--steps", "4", "--every", "2", "--",
         "debug=smoke", f"data.root={tiny_dataset}", "model.width=0.125"],
        capture_output=True, text=True, timeout=600, cwd=ROOT, env=env,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    row = next(
        line.split() for line in proc.stdout.splitlines() if line.strip().startswith("scratch")
    )
    assert row[3] == ">4" or int(row[3]) in (2, 4)  # steps to the threshold, or not reached
    model = next((tmp_path / "out" / "runs").glob("*/model.pt"))
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_strategies.py"), str(model),
         "--strategies", "chained", "anchored/2", "--max-frames", "12", "--period", "6",
         "--dataset-root", str(tiny_dataset)],
        capture_output=True, text=True, timeout=600, cwd=ROOT, env=env,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    names = [line.split()[0] for line in proc.stdout.splitlines() if line.split()[:1]]
    assert "chained" in names and "anchored/2" in names


def test_bench_study_rejects_bad_flags_before_any_study(tmp_path):
    script = str(ROOT / "benchmarks" / "bench_study.py")
    bad = (
        (["--variants", "median"], "--variants"),  # the baseline 'none' is required
        (["--variants", "none,asha"], "--variants"),
        (["--seeds", "0,x"], "--seeds"),
        (["--steps", "10", "--every", "20"], "--every"),
        (["--grid", "1"], "--grid"),
    )
    for args, flag in bad:
        proc = subprocess.run(
            [sys.executable, script, *args, "--out", str(tmp_path)],
            capture_output=True, text=True, timeout=120, cwd=ROOT,
        )  # fmt: skip
        assert proc.returncode == 2, proc.stderr[-2000:]
        assert flag in proc.stderr and "grid reference" not in proc.stdout
    assert not list(tmp_path.iterdir())  # no study folder, no storage


@pytest.mark.slow
def test_bench_study_fills_its_table_from_real_studies(tiny_dataset, tmp_path):
    env = isolated_env(tmp_path, outputs="out")
    out = tmp_path / "bench.csv"
    cmd = [
        sys.executable, str(ROOT / "benchmarks" / "bench_study.py"), "--quick", "--variants",
        "none,sha", "--trials", "2", "--csv", str(out), "--", f"data.root={tiny_dataset}",
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-3000:]
    rows = list(csv.DictReader(out.open()))
    studies = [r for r in rows if r["kind"] == "study"]
    assert [(r["variant"], r["seed"]) for r in studies] == [
        ("none", "0"), ("none", "1"), ("sha", "0"), ("sha", "1"),
    ]  # fmt: skip
    for r in studies:
        assert int(r["trials"]) == 2 and int(r["failed"]) == 0, r
        assert int(r["complete"]) + int(r["pruned"]) == 2, r
        # Steps from the trials' runs: 6 per complete trial, a pruned one's last report.
        assert 2 * 2 <= int(r["steps"]) <= 2 * 6, r
        assert float(r["wall_s"]) > 0 and 0 < float(r["util"]) <= 1, r
        assert math.isfinite(float(r["best"])) and math.isfinite(float(r["regret"])), r
    unpruned = [r for r in studies if r["variant"] == "none"]
    assert all(int(r["steps"]) == 12 and int(r["pruned"]) == 0 for r in unpruned)
    variants = {r["variant"]: r for r in rows if r["kind"] == "variant"}
    assert float(variants["none"]["steps_ratio"]) == 1.0
    assert "noise" in variants["sha"]["verdict"]
    assert "| variant | seed | trials |" in proc.stdout
    # The grid reference is cached: a second run with the same settings reuses it.
    refs = list((tmp_path / "out" / "bench_study").glob("grid_*.json"))
    assert len(refs) == 1
    again = subprocess.run(
        [*cmd[:3], "--variants", "none", "--seeds", "0", "--trials", "1", "--", cmd[-1]],
        capture_output=True, text=True, timeout=600, cwd=ROOT, env=env,
    )  # fmt: skip
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"grid reference: cached {refs[0]}" in again.stdout


def test_jitter_floor_splits_the_identity_error_into_what_the_crops_show_and_what_they_hide():
    """Rotation-only jitter is all invisible; translation-only jitter is invisible only in
    depth; no jitter leaves the motion alone."""
    from types import SimpleNamespace

    import numpy as np

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_jitter_floor import split_errors

    from swifttrack.data.pairs._sampler import JitterConfig

    B = 16
    eye = np.repeat(np.eye(3)[None], B, 0)
    t_prev = np.tile([0.0, 0.0, 800.0], (B, 1))
    corners = np.array([[x, y, z] for x in (-50, 50) for y in (-40, 40) for z in (-30, 30)])
    pairs = SimpleNamespace(
        obj_id=np.zeros(B, int), R_prev=eye, t_prev=t_prev, R_cur=eye.copy(),
        t_cur=t_prev + [5.0, 0.0, 0.0], box_prev=np.tile([320.0, 240.0, 100.0, 80.0], (B, 1)),
        K=np.repeat(np.array([[[1066.8, 0, 313.0], [0, 1067.5, 241.3], [0, 0, 1]]]), B, 0),
        corners=np.repeat(corners[None].astype(np.float32), B, 0),
    )  # fmt: skip
    none = split_errors(pairs, JitterConfig())
    assert none["jitter"] == 0 and none["identity"] == pytest.approx(5.0)
    # The motion is an x shift: both x/y oracles remove it all.
    assert none["xy_motion"] == pytest.approx(0.0) and none["xy"] == pytest.approx(0.0)
    rot = split_errors(pairs, JitterConfig(b_deg=2.0))
    assert rot["invisible"] == pytest.approx(rot["jitter"]) and rot["jitter"] > 0
    shift = split_errors(pairs, JitterConfig(a_m=0.003))
    assert 0 < shift["invisible"] < shift["jitter"]
    # Reading the motion alone leaves the jitter; the x/y oracle leaves only its depth part.
    assert shift["xy_motion"] == pytest.approx(shift["jitter"])
    assert shift["xy"] == pytest.approx(shift["invisible"]) and shift["xy"] < shift["xy_motion"]


def test_error_parts_attribute_an_error_to_the_part_that_made_it():
    """A depth-only error is all ``z``; a rotation-only error is all ``rot``; the parts of a
    perfect estimate are zero."""
    import torch

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_error_parts import error_parts

    from swifttrack.geometry import random_rotation_small

    B = 8
    corners = torch.tensor(
        [[x, y, z] for x in (-50, 50) for y in (-40, 40) for z in (-30, 30)], dtype=torch.float64
    ).expand(B, 8, 3)
    R_gt = torch.eye(3, dtype=torch.float64).expand(B, 3, 3)
    t_gt = torch.tensor([10.0, -5.0, 900.0], dtype=torch.float64).expand(B, 3)
    perfect = error_parts(R_gt, t_gt, R_gt, t_gt, corners)
    assert all(float(v.abs().max()) == 0 for v in perfect.values())
    depth = error_parts(
        R_gt, t_gt + torch.tensor([0.0, 0.0, 4.0], dtype=torch.float64), R_gt, t_gt, corners
    )
    assert torch.allclose(depth["z"], torch.full((B,), 4.0, dtype=torch.float64))
    assert torch.allclose(depth["full"], depth["z"])
    assert float(depth["rot"].abs().max()) == 0 and float(depth["xy"].abs().max()) == 0
    R = random_rotation_small(B, 0.05, generator=torch.Generator().manual_seed(0)).double() @ R_gt
    rot = error_parts(R, t_gt, R_gt, t_gt, corners)
    assert torch.allclose(rot["full"], rot["rot"]) and float(rot["rot"].min()) > 0
    assert float(rot["z"].abs().max()) == 0 and float(rot["xy"].abs().max()) == 0


def test_crop_groups_split_at_the_whole_box_and_the_lost_threshold():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_error_parts import crop_group

    from swifttrack.data.pairs import LOST_INSIDE

    inside = np.array([1.0, 0.999, LOST_INSIDE, LOST_INSIDE - 0.01, 0.0])
    assert list(crop_group(inside)) == ["found", "partial", "partial", "lost", "lost"]


def test_bench_error_parts_measures_a_checkpoint_with_the_views_it_is_told(
    tiny_dataset, tmp_path, capsys, monkeypatch
):
    import torch

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import bench_error_parts

    from swifttrack.models import SwiftTrack

    monkeypatch.setenv("SWIFTTRACK_OUTPUTS", str(tmp_path / "outputs"))
    torch.manual_seed(0)
    model = SwiftTrack("flownets", 64, width=0.125, fc_dim=64).eval()  # mirror, reverse off
    path = tmp_path / "model.pt"
    torch.save({"config": model.config, "state_dict": model.state_dict(), "input_size": 64,
                "enlarge": 0.5}, path)  # fmt: skip
    found = {}
    for reverse in ("false", "true"):
        args = [str(path), f"data.root={tiny_dataset}", "--mirror", "true", "--reverse", reverse]
        assert bench_error_parts.main(args) == 0
        out = capsys.readouterr().out
        assert f"(model.mirror=true, model.reverse={reverse})" in out
        rows = {ln.split()[0]: ln.split()[1] for ln in out.splitlines()[2:] if ln.strip()}
        assert set(rows) == set(bench_error_parts.SETS)
        found[reverse] = rows
    assert found["false"] != found["true"]  # the reversal changes the prediction


@pytest.mark.slow
def test_bench_pretrain_prints_the_generator_and_step_times(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_pretrain.py"), "--backbones",
         "lightflow", "--steps", "2"],
        capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT_S, cwd=ROOT,
        env=isolated_env(tmp_path),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    row = next(line for line in proc.stdout.splitlines() if line.startswith("lightflow"))
    gen_ms, batch_ms, step_s, share, steps, build_s = row.split()[2:]
    assert float(gen_ms) > 0 and float(batch_ms) > 0 and float(step_s) > 0 and share.endswith("%")
    assert int(steps) > 0 and float(build_s) > 0
