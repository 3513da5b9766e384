"""Backbone registry, SwiftTrack network, FlowNetS checkpoint loading, inference export."""

from __future__ import annotations

import pytest
import torch

from swifttrack.inference import export_inference
from swifttrack.models import (
    FlowNetSEncoder,
    FlowNetSFull,
    SwiftTrack,
    create_backbone,
    flownets_full_parameter_count,
    list_backbones,
    load_flownets_checkpoint,
    model_preset,
    model_summary,
    register_backbone,
)

SIZES = (64, 128)
COMPACT = model_preset("compact")


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


def test_registry_lists_the_thesis_backbones() -> None:
    assert {"flownets", "lightflow", "vgg16"} <= set(list_backbones())


def test_unknown_backbone_lists_names() -> None:
    with pytest.raises(ValueError, match="nope") as exc:
        create_backbone("nope")
    for name in list_backbones():
        assert name in str(exc.value)


def test_register_twice_fails() -> None:
    with pytest.raises(ValueError, match="already registered"):
        register_backbone("flownets")(lambda **kw: None)


@pytest.mark.parametrize("name", list_backbones())
@pytest.mark.parametrize("size", SIZES)
def test_backbone_feature_contract(name: str, size: int) -> None:
    bb = create_backbone(name, width=COMPACT["width"]).eval()
    side = bb.out_spatial(size)
    assert side == size // bb.reduction
    assert bb.min_input_size == bb.reduction
    with torch.no_grad():
        f = bb(torch.rand(2, 6, size, size))
    assert f.shape == (2, bb.num_chs, side, side)


@pytest.mark.parametrize("name", list_backbones())
def test_width_multiplier_rounds_to_eight(name: str) -> None:
    for m in create_backbone(name, width=0.3).modules():
        if isinstance(m, torch.nn.Conv2d):
            assert m.out_channels % 8 == 0 and m.out_channels >= 8


@pytest.mark.parametrize("name", list_backbones())
@pytest.mark.parametrize("size", SIZES)
def test_swifttrack_outputs(name: str, size: int) -> None:
    model = SwiftTrack(name, size, **COMPACT)
    x = torch.rand(3, 6, size, size)
    out = model(x)
    assert out["centre"].shape == (3, 2)
    assert out["size"].shape == (3, 2)
    assert out["trans"].shape == (3, 3)
    assert out["rot_raw"].shape == (3, 9)
    R = out["R_delta"]
    assert R.shape == (3, 3, 3)
    eye = torch.eye(3).expand(3, 3, 3)
    assert torch.allclose(R @ R.transpose(-1, -2), eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(3), atol=1e-5)

    # Near-identity initial prediction: the "no motion" baseline.
    for k in ("centre", "size", "trans", "rot_raw"):
        assert out[k].abs().max() < 0.05, k
    assert (R - eye).abs().max() < 0.05

    # Gradients reach the first backbone conv.
    loss = sum(out[k].abs().sum() for k in ("centre", "size", "trans", "rot_raw"))
    loss.backward()
    first = next(m for m in model.backbone.modules() if isinstance(m, torch.nn.Conv2d))
    assert first.weight.grad is not None and first.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("name", list_backbones())
def test_bad_input_size_names_backbone_and_sizes(name: str) -> None:
    r = create_backbone(name).reduction
    for size in (r // 2, r + r // 2, 100):
        with pytest.raises(ValueError, match=name) as exc:
            SwiftTrack(name, size, **COMPACT)
        assert f"multiples of {r}" in str(exc.value) and str(2 * r) in str(exc.value)


def test_wrong_input_shape_at_forward() -> None:
    model = SwiftTrack("flownets", 64, **COMPACT)
    with pytest.raises(ValueError, match=r"\(B, 6, 64, 64\)"):
        model(torch.rand(1, 6, 128, 128))


def test_unknown_preset() -> None:
    with pytest.raises(ValueError, match="compact"):
        model_preset("huge")


def test_full_flownets_parameter_count() -> None:
    model = SwiftTrack("flownets", 64, **model_preset("full"))
    assert 24e6 <= model.num_parameters() <= 26e6
    assert model.parameter_bytes() == 4 * model.num_parameters()
    # Whole FlowNetS (encoder + decoder) ~38.7 M; + the ~0.8 M head = thesis' 39.5 M.
    full = flownets_full_parameter_count()
    assert 38.5e6 <= full <= 38.9e6
    head = model.num_parameters() - sum(p.numel() for p in model.backbone.parameters())
    assert abs((full + head) / 1e6 - 39.5) < 0.1


def test_compact_sizes_and_summary() -> None:
    model = SwiftTrack("flownets", 64, **COMPACT)
    assert 1.5e6 <= model.num_parameters() <= 2.3e6
    s = model_summary(model)
    assert s["params"] == model.num_parameters()
    assert s["bytes"] == model.parameter_bytes()
    assert s["macs"] > 0
    assert model.training  # summary restores the mode
    half = sum(p.numel() * 2 for p in model.parameters())
    assert model.to(torch.bfloat16).parameter_bytes() == half


def _fake_flownets_state_dict(batchnorm: bool = False) -> dict[str, torch.Tensor]:
    full = FlowNetSFull(batchnorm=batchnorm)
    for p in full.parameters():
        torch.nn.init.normal_(p)
    sd = full.state_dict()
    assert "deconv5.0.weight" in sd and "predict_flow6.weight" in sd
    return sd


@pytest.mark.parametrize("batchnorm", (False, True))
def test_flownets_checkpoint_round_trip(tmp_path, batchnorm: bool) -> None:
    sd = _fake_flownets_state_dict(batchnorm)
    path = tmp_path / "flownets_fake.pth.tar"
    torch.save({"state_dict": sd, "epoch": 1, "arch": "flownets"}, path)
    bb = create_backbone("flownets", batchnorm=batchnorm)
    n = load_flownets_checkpoint(bb, path)
    own = bb.state_dict()
    enc_keys = [k for k in sd if k.startswith("conv")]
    assert n == len(enc_keys)
    for k in enc_keys:
        assert torch.equal(own[k], sd[k]), k
    if not batchnorm:
        assert "conv1.0.weight" in own and "conv6_1.0.bias" in own


def test_swifttrack_loads_checkpoint(tmp_path) -> None:
    sd = _fake_flownets_state_dict()
    path = tmp_path / "ckpt.pth"
    torch.save(sd, path)  # a bare state dict works too
    from omegaconf import OmegaConf

    from swifttrack.training.run import init_trunk

    def init(name: str) -> OmegaConf:  # backbone.init=<path> (SwiftTrack takes no checkpoint)
        return OmegaConf.create({"backbone": {"name": name, "init": str(path)}})

    model = SwiftTrack("flownets", 64)
    init_trunk(init("flownets"), model, progress=False)
    assert torch.equal(model.backbone.conv6_1[0].bias, sd["conv6_1.0.bias"])
    with pytest.raises(ValueError, match="only valid for backbone 'flownets'"):
        init_trunk(init("vgg16"), SwiftTrack("vgg16", 64, **COMPACT), progress=False)


def test_flownets_checkpoint_shape_mismatch(tmp_path) -> None:
    path = tmp_path / "ckpt.pth"
    torch.save({"state_dict": _fake_flownets_state_dict(), "epoch": 1}, path)
    bb = create_backbone("flownets", width=0.25)
    with pytest.raises(ValueError, match=r"conv1\.0\.weight.*\(64, 6, 7, 7\).*\(16, 6, 7, 7\)"):
        load_flownets_checkpoint(bb, path)


def test_flownets_checkpoint_layout_mismatch(tmp_path) -> None:
    path = tmp_path / "ckpt.pth"
    torch.save({"state_dict": _fake_flownets_state_dict(batchnorm=False)}, path)
    with pytest.raises(ValueError, match="batchnorm"):
        load_flownets_checkpoint(FlowNetSEncoder(batchnorm=True), path)


def test_flownets_checkpoint_missing_file(tmp_path) -> None:
    missing = tmp_path / "nope.pth"
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        load_flownets_checkpoint(create_backbone("flownets"), missing)


@pytest.mark.parametrize("name", list_backbones())
def test_export_eager_and_bf16(name: str) -> None:
    model = SwiftTrack(name, 64, **COMPACT)
    # Larger head weights than the near-zero init, so the comparison is meaningful.
    for head in model.heads.values():
        torch.nn.init.normal_(head.weight, std=0.05)
    x = torch.rand(4, 6, 64, 64)
    ref = export_inference(model, "eager")(x)
    with torch.no_grad():
        again = model(x)
    for k in ref:
        assert torch.equal(ref[k], again[k])
    out = export_inference(model, "bf16")(x)
    assert next(model.parameters()).dtype == torch.float32  # the model is untouched
    for k in ("centre", "size", "trans", "rot_raw"):
        assert out[k].dtype == torch.float32
        # bf16 tolerance: 8-bit mantissa through the whole network.
        scale = ref[k].abs().max().clamp_min(1e-3)
        assert (out[k] - ref[k]).abs().max() <= 0.05 * scale + 1e-3, k
    R = out["R_delta"]
    assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3).expand(4, 3, 3), atol=1e-5)


def test_export_unknown_mode() -> None:
    with pytest.raises(ValueError, match="bf16"):
        export_inference(SwiftTrack("flownets", 64, **COMPACT), "onnx")


@pytest.mark.slow
def test_export_compile_matches_eager() -> None:
    model = SwiftTrack("lightflow", 64, **COMPACT)
    x = torch.rand(2, 6, 64, 64)
    ref = export_inference(model, "eager")(x)
    out = export_inference(model, "compile")(x)
    for k in ref:
        assert torch.allclose(out[k], ref[k], atol=1e-4, rtol=1e-3), k


def test_config_rebuilds_the_same_network() -> None:
    model = SwiftTrack("lightflow", 128, **COMPACT, dropout=0.1)
    clone = SwiftTrack(**model.config)
    clone.load_state_dict(model.state_dict())
    model.eval()
    clone.eval()
    x = torch.rand(2, 6, 128, 128)
    with torch.no_grad():
        assert torch.equal(model(x)["trans"], clone(x)["trans"])
