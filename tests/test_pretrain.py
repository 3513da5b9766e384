"""Motion pretraining: the generator's analytic flow, the settings-keyed cache, and
``backbone.init`` from the composed config to the network's weights."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from _helpers import compose_train, isolate
from swifttrack.config import validate
from swifttrack.data import motion
from swifttrack.data.motion import MotionConfig, MotionPairs
from swifttrack.models import SwiftTrack, list_backbones
from swifttrack.training import pretrain
from swifttrack.training.pretrain import PretrainSettings, ensure_pretrained, load_trunk
from swifttrack.training.run import init_trunk

TINY = PretrainSettings("flownets", 0.125, 32, 64, steps=2, batch_size=4, lr=1e-3, seed=0, grid=8)


def _warp_error(batch: dict, S: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per visible pixel: |frame 2 sampled at p + flow(p) - frame 1 at p|, and the same
    with zero flow (B,) each, means over channels."""
    x, flow, vis = batch["x"], batch["flow"], batch["visible"]
    ys, xs = torch.meshgrid(torch.arange(S) + 0.5, torch.arange(S) + 0.5, indexing="ij")
    target = torch.stack([xs + flow[:, 0], ys + flow[:, 1]], -1) * 2 / S - 1  # (B, S, S, 2)
    warped = F.grid_sample(x[:, 3:], target, align_corners=False)
    err = (warped - x[:, :3]).abs().mean(1)[vis]
    err0 = (x[:, 3:] - x[:, :3]).abs().mean(1)[vis]
    return err, err0


@pytest.mark.parametrize("S", [64, 128])
def test_warping_frame_2_by_the_flow_gives_frame_1_where_visible(S):
    batch = MotionPairs(S, seed=0, bank=16)(16, dense=True)
    assert batch["x"].shape == (16, 6, S, S) and batch["flow"].shape == (16, 2, S, S)
    assert batch["x"].min() >= 0.0 and batch["x"].max() <= 1.0
    assert batch["visible"].float().mean() > 0.4
    err, err0 = _warp_error(batch, S)
    # bilinear resampling of the textures leaves a small residual; no motion is far off
    assert err.median() < 0.02 and err.mean() < 0.25 * err0.mean()


def test_flow_grid_and_central_motion_agree_with_the_dense_flow():
    S, G = 64, 8
    batch = MotionPairs(S, seed=1, bank=16)(32, grid=G, dense=True)
    dense_at_cells = F.avg_pool2d(batch["flow"], S // G)  # (B, 2, G, G)
    assert batch["flow_grid"].shape == (32, 2, G, G)
    close = (batch["flow_grid"] - dense_at_cells).abs().amax(1) < 0.05  # smooth cells agree
    assert close.float().mean() > 0.6
    shift = batch["central"][:, :2].norm(dim=1)  # px
    mc = MotionConfig()
    assert shift.min() >= mc.min_shift_px * 0.99 and shift.max() <= mc.max_shift_px * 1.01
    # The crop centre lies within 0.1 S/2 of the central shape's centre, so where that
    # shape is seen there (not the distractor) its flow is its translation up to what a
    # 10-degree rotation and 10 % scale add that close to its centre (< 0.3 * 0.15 S/2).
    c = S // 2
    at_centre = batch["flow"][:, :, c - 1 : c + 1, c - 1 : c + 1].mean((2, 3))  # (B, 2)
    seen = batch["visible"][:, c - 1 : c + 1, c - 1 : c + 1].flatten(1).all(1)
    near = ((at_centre - batch["central"][:, :2]).abs() < 0.3 * 0.15 * S / 2).all(1)
    assert seen.sum() > 16 and near[seen].float().mean() > 0.7


def _residual(x: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
    """(B, S, S) |frame 2 sampled at p + flow(p) - frame 1 at p|, channel mean."""
    S = x.shape[-1]
    ys, xs = torch.meshgrid(torch.arange(S) + 0.5, torch.arange(S) + 0.5, indexing="ij")
    target = torch.stack([xs + flow[:, 0], ys + flow[:, 1]], -1) * 2 / S - 1
    return (F.grid_sample(x[:, 3:], target, align_corners=False) - x[:, :3]).abs().mean(1)


@pytest.mark.parametrize("code", range(8))
def test_each_symmetry_of_the_square_moves_the_flow_and_the_motion_with_the_pair(code):
    S = 64
    batch = MotionPairs(S, seed=2, bank=16)(16, dense=True)
    moved = motion.dihedral(batch, torch.full((16,), code))
    # The moved frames warp onto each other by the moved flow exactly as the originals did
    # (the symmetry permutes the pixels); a wrong sign or swap would leave a large residual.
    torch.testing.assert_close(
        _residual(moved["x"], moved["flow"]).mean((1, 2)),
        _residual(batch["x"], batch["flow"]).mean((1, 2)), atol=1e-5, rtol=0,
    )  # fmt: skip
    # the grid flow is the moved dense flow's cell average, the translation its centre's
    assert torch.allclose(moved["flow_grid"], F.avg_pool2d(moved["flow"], 8), atol=0.05) == (
        torch.allclose(batch["flow_grid"], F.avg_pool2d(batch["flow"], 8), atol=0.05)
    )
    c = S // 2
    at = moved["flow"][:, :, c - 1 : c + 1, c - 1 : c + 1].mean((2, 3))
    base = batch["flow"][:, :, c - 1 : c + 1, c - 1 : c + 1].mean((2, 3))
    torch.testing.assert_close(
        (at - moved["central"][:, :2]).norm(dim=1), (base - batch["central"][:, :2]).norm(dim=1)
    )
    # a mirror or a transpose reverses the rotation's sense; the scale change stays
    sign = -1.0 if bin(code).count("1") % 2 else 1.0
    torch.testing.assert_close(moved["central"][:, 2], sign * batch["central"][:, 2])
    torch.testing.assert_close(moved["central"][:, 3], batch["central"][:, 3])
    if code == 0:
        assert all(torch.equal(moved[k], batch[k]) for k in ("x", "flow", "flow_grid"))


def test_the_learning_rate_warms_up_holds_and_decays_to_zero():
    f = [pretrain.lr_factor(i, 1000) for i in range(1001)]
    warm, start = int(pretrain.WARMUP_SHARE * 1000), int((1 - pretrain.DECAY_SHARE) * 1000)
    assert f[0] == pytest.approx(1 / warm) and f[warm - 1] == pytest.approx(1.0)
    assert all(v == 1.0 for v in f[warm : start + 1])
    tail = f[start:]
    assert all(a >= b for a, b in zip(tail, tail[1:])) and f[1000] == pytest.approx(0.0)


def test_the_replay_pool_renews_a_share_each_batch_and_repeats_with_its_seed():
    def draws(seed: int) -> list[dict]:
        replay = motion.MotionReplay(MotionPairs(64, seed=seed, bank=8), pool=32, fresh=4,
                                     grid=8)  # fmt: skip
        first = replay.pool["x"].clone()
        out = [replay(8) for _ in range(3)]
        assert (replay.pool["x"] != first).flatten(1).any(1).sum() == 12  # 3 batches x 4 new
        return out

    a, b = draws(5), draws(5)
    for ba, bb in zip(a, b):
        assert ba["x"].shape == (8, 6, 64, 64) and ba["flow"].shape == (8, 2, 64, 64)
        assert ba["x"].min() >= 0 and ba["x"].max() <= 1
        assert all(torch.equal(ba[k], bb[k]) for k in ba)
    assert not torch.equal(a[0]["x"], draws(6)[0]["x"])


def test_same_seed_same_batches():
    a, b = MotionPairs(64, seed=3, bank=8), MotionPairs(64, seed=3, bank=8)
    for _ in range(2):
        ba, bb = a(4), b(4)
        assert all(torch.equal(ba[k], bb[k]) for k in ba)
    assert not torch.equal(
        MotionPairs(64, seed=4, bank=8)(4)["x"], MotionPairs(64, 3, bank=8)(4)["x"]
    )


def test_cache_key_changes_with_every_setting(monkeypatch):
    base = PretrainSettings("flownets", 0.25, 512, 64, 3000, 64, 1e-3, 0, 8)
    other = {"backbone": "vgg16", "width": 0.5, "fc_dim": 256, "input_size": 128, "steps": 7,
             "batch_size": 32, "lr": 2e-3, "seed": 1, "grid": 4}  # fmt: skip
    assert set(other) == {f.name for f in dataclasses.fields(PretrainSettings)}
    names = {base.file_name()}
    for k, v in other.items():
        names.add(dataclasses.replace(base, **{k: v}).file_name())
    assert len(names) == 1 + len(other)
    monkeypatch.setattr(motion, "GENERATOR_VERSION", motion.GENERATOR_VERSION + 1)
    assert base.file_name() not in names
    names.add(base.file_name())
    monkeypatch.setattr(pretrain, "OBJECTIVE_VERSION", pretrain.OBJECTIVE_VERSION + 1)
    assert base.file_name() not in names
    names.add(base.file_name())
    # A backbone whose initialisation changed (its factory's init_version) gets new trunks.
    from swifttrack.models._registry import BACKBONES

    monkeypatch.setattr(BACKBONES["flownets"], "init_version", 7, raising=False)
    assert base.file_name() not in names


@pytest.mark.parametrize("name", list_backbones())
def test_the_shipped_trunk_matches_the_config(name):
    # A change to the pretraining settings, the generator, the objective or a backbone's
    # init changes the key: the shipped trunk is then stale and would be rebuilt by every
    # user's first run. Rebuild it with `python -m swifttrack.training.pretrain --ship`.
    s = pretrain.settings_from_config(compose_train(f"backbone={name}"))
    assert pretrain.shipped_trunk(s) is not None, (
        f"no shipped trunk {pretrain.SHIPPED_DIR / s.file_name()} with the config's settings; "
        "rebuild: python -m swifttrack.training.pretrain --ship"
    )
    payload = torch.load(pretrain.SHIPPED_DIR / s.file_name(), weights_only=True)
    assert payload["loss"] < 0.8 * payload["zero_loss"]  # it learned motion
    assert {v.dtype for v in payload["backbone"].values() if v.is_floating_point()} == {
        torch.float16
    }


def test_the_shipped_trunks_stay_small():
    files = list(pretrain.SHIPPED_DIR.glob("*.pt"))
    assert len(files) == len(list_backbones())  # one each: no superseded file left
    assert sum(f.stat().st_size for f in files) < 10.5e6


def test_a_shipped_trunk_is_used_without_a_build_and_a_stale_one_never(tmp_path, monkeypatch):
    built = _count_builds(monkeypatch)
    shipped = tmp_path / "shipped"
    monkeypatch.setattr(pretrain, "SHIPPED_DIR", shipped)
    overrides = ("model.width=0.125", "model.fc_dim=32", "pretrain.steps=2",
                 "pretrain.batch_size=4")  # fmt: skip
    (path,) = pretrain.ship(tmp_path / "data", ["flownets"], overrides)
    assert path.parent == shipped and len(built) == 1
    s = pretrain.settings_from_config(compose_train("backbone=flownets", *overrides))
    assert ensure_pretrained(tmp_path / "cache", s, progress=False) == path and len(built) == 1
    model = SwiftTrack("flownets", 64, width=0.125, fc_dim=32)
    load_trunk(model, path)  # fp16 weights into the fp32 network
    built_file = tmp_path / "data" / "pretrain" / s.file_name()
    full = torch.load(built_file, weights_only=True)["backbone"]
    for k, v in model.backbone.state_dict().items():
        assert v.dtype == torch.float32 and torch.equal(v, full[k].half().float()), k
    # A shipped file whose stored settings are not the config's is never used.
    payload = torch.load(path, weights_only=True)
    torch.save({**payload, "settings": {**payload["settings"], "steps": 999}}, path)
    assert pretrain.shipped_trunk(s) is None
    assert ensure_pretrained(tmp_path / "cache", s, progress=False).parent == tmp_path / "cache"
    assert len(built) == 2
    # --ship again replaces it and removes a superseded file of the same backbone and size.
    old = shipped / "flownets_w0.125_s64_000000000000.pt"
    old.write_bytes(b"old")
    pretrain.ship(tmp_path / "data", ["flownets"], overrides)
    assert not old.exists() and pretrain.shipped_trunk(s) == path


@pytest.mark.slow
def test_vgg16_trunk_leaves_the_zero_prediction():
    """The compact VGG16 with PyTorch's default init stayed at the zero prediction for 3000
    pretraining steps; with torchvision's VGG init it learns within a few hundred."""
    s = PretrainSettings("vgg16", 0.25, 512, 64, 300, 64, 1e-3, 0, 8)
    out = pretrain.pretrain_trunk(s, progress=False)
    assert out["loss"] < 0.95 * out["zero_loss"], (out["loss"], out["zero_loss"])


def _count_builds(monkeypatch) -> list[PretrainSettings]:
    built: list[PretrainSettings] = []
    real = pretrain.pretrain_trunk

    def counting(s, progress=True):
        built.append(s)
        return real(s, progress=False)

    monkeypatch.setattr(pretrain, "pretrain_trunk", counting)
    return built


def test_cache_is_built_once_and_a_stale_file_is_never_reused(tmp_path, monkeypatch):
    built = _count_builds(monkeypatch)
    path = ensure_pretrained(tmp_path, TINY, progress=False)
    assert path.name.startswith("flownets_w0.125_s64_") and path.suffix == ".pt"
    assert ensure_pretrained(tmp_path, TINY, progress=False) == path and len(built) == 1
    # a file under the right name whose content was built with other settings
    payload = torch.load(path, weights_only=True)
    payload["settings"] = {**payload["settings"], "steps": 999}
    torch.save(payload, path)
    ensure_pretrained(tmp_path, TINY, progress=False)
    assert len(built) == 2
    assert torch.load(path, weights_only=True)["settings"] == TINY.key()
    path.write_bytes(b"truncated")  # a damaged file
    ensure_pretrained(tmp_path, TINY, progress=False)
    assert len(built) == 3


def test_failed_or_killed_build_leaves_no_file(tmp_path, monkeypatch):
    def failing(s, progress=True):
        raise RuntimeError("killed")

    monkeypatch.setattr(pretrain, "pretrain_trunk", failing)
    with pytest.raises(RuntimeError, match="killed"):
        ensure_pretrained(tmp_path, TINY, progress=False)
    assert [p.name for p in tmp_path.iterdir() if not p.name.endswith(".lock")] == []
    # a SIGKILLed build's temporary file (its pid gone) is removed by the next build
    left = tmp_path / f".{TINY.file_name()}.tmp-999999999"
    left.write_bytes(b"partial")
    monkeypatch.undo()
    path = ensure_pretrained(tmp_path, TINY, progress=False)
    assert not left.exists() and path.is_file()


@pytest.mark.parametrize("name", list_backbones())
def test_every_backbone_pretrains_and_loads(name):
    s = dataclasses.replace(TINY, backbone=name, steps=1)
    payload = pretrain.pretrain_trunk(s, progress=False)
    assert payload["settings"] == s.key() and payload["loss"] > 0
    model = SwiftTrack(name, 64, width=0.125, fc_dim=32)
    model.backbone.load_state_dict(payload["backbone"])
    model.fc.load_state_dict(payload["fc"])


@pytest.mark.parametrize("name", list_backbones())
def test_deep_supervision_taps_the_stride_8_and_16_maps_of_every_backbone(name):
    model = SwiftTrack(name, 64, width=0.125, fc_dim=32)
    net = pretrain.MotionObjective(model, grid=8)
    out, aux = net(torch.rand(3, 6, 64, 64))
    assert out.shape == (3, 2 * 8 * 8 + 4)
    assert {r: tuple(a.shape) for r, a in aux.items()} == {8: (3, 2, 8, 8), 16: (3, 2, 4, 4)}
    flow = torch.randn(3, 2, 64, 64)
    dense = pretrain.aux_targets(flow, 64, aux)
    assert torch.allclose(dense[16] * 4.0, F.avg_pool2d(flow, 16))
    # The taps keep nothing between passes: a second pass gives fresh maps.
    assert not net._maps and net(torch.rand(2, 6, 64, 64))[1][8].shape == (2, 2, 8, 8)


def _cfg(tmp_path: Path, *overrides: str):
    return compose_train(
        "debug=smoke",
        "backbone=flownets",
        f"paths.data_dir={tmp_path}",
        "pretrain.steps=2",
        "pretrain.batch_size=4",
        *overrides,
    )


def _build(cfg) -> SwiftTrack:
    torch.manual_seed(0)
    return SwiftTrack("flownets", 64, width=float(cfg.model.width), fc_dim=int(cfg.model.fc_dim))


def test_init_motion_loads_the_cached_trunk(tmp_path):
    cfg = _cfg(tmp_path, "backbone.init=motion")
    validate(cfg)
    model = _build(cfg)
    record = init_trunk(cfg, model, progress=False)
    assert record["backbone_init"] == "motion"
    path = Path(record["pretrain_file"])
    assert path.parent == tmp_path / "pretrain" and record["pretrain_hash"] in path.name
    cached = torch.load(path, weights_only=True)
    trunk = {**{f"backbone.{k}": v for k, v in cached["backbone"].items()},
             **{f"fc.{k}": v for k, v in cached["fc"].items()}}  # fmt: skip
    state = model.state_dict()
    assert all(torch.equal(state[k], v) for k, v in trunk.items())
    scratch = _build(cfg)
    assert init_trunk(_cfg(tmp_path, "backbone.init=scratch"), scratch, progress=False) == {
        "backbone_init": "scratch"
    }
    assert not torch.equal(scratch.state_dict()["fc.1.weight"], state["fc.1.weight"])
    # the same trunk file given as a path, and a network of another size refusing it
    other = _build(cfg)
    assert init_trunk(_cfg(tmp_path, f"backbone.init={path}"), other, progress=False) == {
        "backbone_init": "checkpoint",
        "init_checkpoint": str(path),
    }
    assert torch.equal(other.state_dict()["fc.1.weight"], state["fc.1.weight"])
    with pytest.raises(ValueError, match="pretrained for"):
        load_trunk(SwiftTrack("flownets", 128, width=0.125, fc_dim=64), path)


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        (["backbone.init=pretrained"], "backbone.init"),
        (["backbone.init=/no/such/file.pt"], "backbone.init"),
        (["backbone.init=motion", "backbone.checkpoint=/x.pth"], "backbone.checkpoint"),
        (["backbone.init=motion", "pretrain.steps=0"], "pretrain.steps"),
    ],
)
def test_bad_init_fails_naming_the_key(tmp_path, overrides, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        validate(_cfg(tmp_path, *overrides))


def test_flownetpytorch_checkpoint_for_another_backbone_fails_naming_init(tmp_path):
    ckpt = tmp_path / "flownets.pth"
    torch.save({"state_dict": {}}, ckpt)
    cfg = _cfg(tmp_path, "backbone=lightflow", f"backbone.init={ckpt}")
    validate(cfg)
    model = SwiftTrack("lightflow", 64, width=0.125, fc_dim=64)
    with pytest.raises(ValueError, match=r"backbone\.init"):
        init_trunk(cfg, model, progress=False)


@pytest.mark.slow
def test_motion_init_run_is_tagged_and_logs_its_trunk(tiny_dataset, tmp_path, monkeypatch):
    from mlflow.tracking import MlflowClient

    from swifttrack.training.run import train

    out = isolate(monkeypatch, tmp_path)
    cfg = _cfg(
        tmp_path / "data",
        f"data.root={tiny_dataset}",
        "evaluation.propagation=false",
        "backbone.init=motion",
    )
    train(cfg)
    client = MlflowClient(tracking_uri=f"sqlite:///{out}/mlflow.db")
    (run,) = client.search_runs([client.get_experiment_by_name("swifttrack").experiment_id])
    assert run.info.status == "FINISHED" and run.data.tags["backbone_init"] == "motion"
    (cached,) = (tmp_path / "data" / "pretrain").glob("*.pt")
    assert run.data.params["pretrain_file"] == str(cached)
    assert run.data.params["pretrain_hash"] in cached.name
    assert run.data.params["backbone.init"] == "motion" and run.data.params["pretrain.steps"] == "2"


def test_pretraining_logs_its_progress(caplog):
    """Sweeps turn the progress bar off; a log line each tenth of the steps says how far it is."""
    s = dataclasses.replace(TINY, steps=2)
    with caplog.at_level("INFO", logger="swifttrack.training.pretrain"):
        pretrain.pretrain_trunk(s, progress=False)
    lines = [r.getMessage() for r in caplog.records if "step" in r.getMessage()]
    assert len(lines) == 2 and "step 2/2" in lines[-1] and "motion L1" in lines[-1]


@pytest.mark.parametrize("key, value", [("pretrain_lr", "-1e-3"), ("pretrain_steps", "0")])
def test_a_backbones_own_pretraining_value_must_be_positive(key, value):
    cfg = compose_train("backbone=vgg16", f"backbone.{key}={value}")
    with pytest.raises(ValueError, match=f"'backbone.{key}' must be a positive number"):
        pretrain.settings_from_config(cfg)
