"""trainer.precision / trainer.compile: what auto resolves to, what a run logs, bad values."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from _helpers import isolate
from _helpers import smoke_cfg as _cfg
from swifttrack.config import PRECISIONS, validate
from swifttrack.models import list_backbones
from swifttrack.training import speed


def test_auto_is_the_default_and_every_backbone_size_has_a_rule(tiny_dataset):
    cfg = _cfg(tiny_dataset)
    assert cfg.trainer.precision == "auto" and cfg.trainer.compile == "auto"
    assert {b for b, _ in speed.BF16_FASTER} == set(list_backbones())
    assert {s for _, s in speed.BF16_FASTER} == {64, 128}


@pytest.mark.parametrize("backbone", sorted(list_backbones()))
@pytest.mark.parametrize("device", ["cpu", "cuda"])
def test_auto_is_fp32_where_bf16_is_emulated(monkeypatch, backbone, device):
    monkeypatch.setattr(speed, "native_bf16", lambda device: False)
    for size in (64, 128):
        assert speed.resolve_precision("auto", backbone, size, device) == "fp32"


def test_auto_follows_the_measured_table_where_bf16_is_native(monkeypatch):
    monkeypatch.setattr(speed, "native_bf16", lambda device: True)
    for (backbone, size), faster in speed.BF16_FASTER.items():
        want = "bf16" if faster else "fp32"
        assert speed.resolve_precision("auto", backbone, size, "cpu") == want
    assert speed.resolve_precision("auto", "flownets", 64, "cpu") == "bf16"
    assert speed.resolve_precision("auto", "lightflow", 64, "cpu") == "fp32"


def test_explicit_precision_is_kept_and_emulated_bf16_is_warned(monkeypatch, caplog):
    monkeypatch.setattr(speed, "native_bf16", lambda device: False)
    assert speed.resolve_precision("fp32", "vgg16", 64, "cpu") == "fp32"
    with caplog.at_level("WARNING", logger="swifttrack.training.speed"):
        assert speed.resolve_precision("bf16", "lightflow", 64, "cpu") == "bf16"
    assert "emulated" in caplog.text


def test_native_bf16_reads_the_cpu_flags(monkeypatch, tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu avx512f avx512_vnni\n")
    assert speed.cpu_flags(info) == {"fpu", "avx512f", "avx512_vnni"}
    assert speed.cpu_flags(tmp_path / "missing") == frozenset()
    speed.native_bf16.cache_clear()
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False)
    monkeypatch.setattr(speed, "cpu_flags", lambda: frozenset({"avx512f"}))
    try:
        assert not speed.native_bf16("cpu")  # AVX512F alone: bf16 is emulated
        speed.native_bf16.cache_clear()
        monkeypatch.setattr(speed, "cpu_flags", lambda: frozenset({"avx512f", "amx_bf16"}))
        assert speed.native_bf16("cpu")
    finally:
        speed.native_bf16.cache_clear()


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("trainer.precision=fp16", "trainer.precision"),
        ("trainer.precision=16-mixed", "trainer.precision"),
        ("trainer.compile=maybe", "trainer.compile"),
        ("trainer.compile=1", "trainer.compile"),
    ],
)
def test_impossible_precision_or_compile_fails_naming_the_key(tiny_dataset, override, key):
    cfg = _cfg(tiny_dataset, override)
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        validate(cfg)


@pytest.mark.parametrize("value", [*PRECISIONS])
def test_every_precision_validates(tiny_dataset, value):
    validate(_cfg(tiny_dataset, f"trainer.precision={value}"))


def test_compiled_training_keeps_the_networks_state_dict():
    from swifttrack.losses import create_balancer, create_loss
    from swifttrack.models import SwiftTrack
    from swifttrack.training.module import SwiftTrackModule

    def module(compiled: bool):
        model = SwiftTrack("lightflow", 64, width=0.125, fc_dim=16)
        loss = create_loss("essential", theta=0.5)
        return SwiftTrackModule(
            model, loss, create_balancer("rlw", len(loss.weights), loss.weights), [],
            lr=1e-3, weight_decay=0.0, head_lr_scale=0.01, compile=compiled,
            lr_schedule="constant", max_steps=10, lr_min_scale=1.0,
        )  # fmt: skip

    assert module(True).state_dict().keys() == module(False).state_dict().keys()


def test_the_heads_learn_at_head_lr_scale_times_lr():
    from swifttrack.losses import create_balancer, create_loss
    from swifttrack.models import SwiftTrack
    from swifttrack.training.module import SwiftTrackModule

    model = SwiftTrack("lightflow", 64, width=0.125, fc_dim=16)
    loss = create_loss("essential", theta=0.5)
    balancer = create_balancer("rlw", len(loss.weights), loss.weights)
    module = SwiftTrackModule(
        model,
        loss,
        balancer,
        [],
        lr=1e-3,
        weight_decay=0.0,
        head_lr_scale=0.01,
        lr_schedule="constant",
        max_steps=10,
        lr_min_scale=1.0,
    )
    trunk, heads = module.configure_optimizers().param_groups
    assert trunk["lr"] == 1e-3 and heads["lr"] == pytest.approx(1e-5)
    assert {id(p) for p in heads["params"]} == {id(p) for p in model.heads.parameters()}
    everything = {id(p) for p in model.parameters()} | {id(p) for p in balancer.parameters()}
    assert {id(p) for g in (trunk, heads) for p in g["params"]} == everything


@pytest.mark.slow
@pytest.mark.parametrize(("native", "want"), [(True, "bf16"), (False, "fp32")])
def test_the_resolved_precision_is_logged_on_the_run(
    tiny_dataset, tmp_path, monkeypatch, native, want
):
    from mlflow.tracking import MlflowClient

    from swifttrack.training.run import train

    isolate(monkeypatch, tmp_path)
    monkeypatch.setattr(speed, "native_bf16", lambda device: native)
    steps = ("trainer.max_steps=2", "trainer.val_every_steps=2")
    cfg = _cfg(tiny_dataset, "backbone=flownets", *steps)
    value = train(cfg)
    assert value == value  # trained to a finite objective in the resolved precision
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/outputs/mlflow.db")
    (run,) = client.search_runs([client.get_experiment_by_name("swifttrack").experiment_id])
    assert run.data.tags["precision"] == want
    assert run.data.tags["compiled"] == "false"
    assert run.data.params["trainer.precision"] == "auto"  # what was asked, beside it


def _val_sampler(tiny_dataset: Path, tmp_path: Path, color: bool = False):
    from swifttrack.data.bop import BopDataset
    from swifttrack.data.pairs import ContextCache, JitterConfig, PairSampler, build_pairs

    ds = BopDataset.open(tiny_dataset, "val")
    pairs = build_pairs(ds, 1)
    cache = ContextCache.build(
        ds, pairs, context_scale=1.9, resolution=41, path=tmp_path / "ctx.npy", progress=False
    )
    jitter = JitterConfig(0.003, 2.0, 5.0, 0.001, brightness=0.2 if color else 0.0)
    return PairSampler(pairs, cache, 32, 0.5, jitter, fixed_seed=7)


def _epochs(batches, n: int = 2) -> list[list[dict]]:
    return [list(batches) for _ in range(n)]


def _same(a: dict, b: dict) -> bool:
    return all(_same(a[k], b[k]) if isinstance(a[k], dict) else torch.equal(a[k], b[k]) for k in a)


def test_validation_batches_are_kept_after_the_first_epoch(tiny_dataset, tmp_path, monkeypatch):
    from swifttrack.data.pairs import PairBatches

    sampler = _val_sampler(tiny_dataset, tmp_path)
    fresh = _epochs(PairBatches(sampler, 16, shuffle=False), 1)[0]
    kept = PairBatches(sampler, 16, shuffle=False, keep_bytes=2**30)
    first = list(kept)
    calls = []
    original = type(sampler).batch
    monkeypatch.setattr(type(sampler), "batch", lambda s, *a: calls.append(1) or original(s, *a))
    second = list(kept)
    assert not calls  # the second validation gathers and samples nothing
    assert len(first) == len(second) == len(fresh) > 1
    assert all(_same(a, b) and _same(a, c) for a, b, c in zip(fresh, first, second, strict=True))


def test_batches_that_change_or_do_not_fit_are_not_kept(tiny_dataset, tmp_path):
    from swifttrack.data.pairs import PairBatches

    sampler = _val_sampler(tiny_dataset, tmp_path)
    assert not PairBatches(sampler, 16, shuffle=True, keep_bytes=2**30).keep
    assert not PairBatches(sampler, 16, shuffle=False).keep
    small = PairBatches(sampler, 16, shuffle=False, keep_bytes=1000)
    list(small)
    assert small.keep and small._kept is None  # over its budget: recomputed every epoch
    colour = _val_sampler(tiny_dataset, tmp_path / "c", color=True)
    a, b = _epochs(PairBatches(colour, 16, shuffle=False, keep_bytes=2**30))
    assert not _same(a[0], b[0])  # colour jitter draws from each epoch's generator
