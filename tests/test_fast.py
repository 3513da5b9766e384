"""The exact specialisation of a network for its input size, and the fast inference path."""

from __future__ import annotations

import pytest
import torch
from torch import nn

import swifttrack.inference.compiled as fast_module
from swifttrack.inference import Combination, FastInference, build, make_predict, specialise
from swifttrack.inference.compiled import _bucket
from swifttrack.inference.quantise import Int8Conv, Int8Linear, _int8_small_gemms, _w8a8
from swifttrack.inference.specialise import FlattenLinear, used_taps
from swifttrack.models import SwiftTrack, list_backbones, model_preset

COMPACT = model_preset("compact")
# w8a8 quantises every activation but the heads' input to 8 bits per tensor.
W8A8_REL = 0.05


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


def _trained_like(model: SwiftTrack) -> SwiftTrack:
    """Non-trivial BN statistics and head weights, so folding and comparisons mean something."""
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.3, 0.3)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    for head in model.heads.values():
        nn.init.normal_(head.weight, std=0.05)
    return model.eval()


def _assert_bf16_close(out: dict, ref: dict, rel: float = 0.05) -> None:
    """The head outputs within ``rel`` of the fp32 reference's scale (bf16 / int8 paths)."""
    for k in ("centre", "size", "trans", "rot_raw"):
        assert out[k].shape == ref[k].shape and out[k].dtype == torch.float32, k
        scale = ref[k].abs().max().clamp_min(1e-3)
        assert (out[k] - ref[k]).abs().max() <= rel * scale, k


def test_used_taps_of_flownets_last_convs() -> None:
    # conv6: 3x3 stride 2 pad 1 on a 2x2 map reads taps 1..2; conv6_1 on 1x1 only the centre.
    assert used_taps(2, 3, 2, 1) == (1, 2, 1)
    assert used_taps(1, 3, 1, 1) == (1, 1, 1)
    # No tap is dropped where the map is large enough.
    assert used_taps(8, 3, 1, 1) == (0, 2, 8)
    assert used_taps(64, 7, 2, 3) == (0, 6, 32)


@pytest.mark.parametrize("size", [64, 128])
@pytest.mark.parametrize("name", list_backbones())
def test_specialise_is_exact(name: str, size: int) -> None:
    model = _trained_like(SwiftTrack(name, size, **COMPACT))
    spec = specialise(model)
    x = torch.rand(3, 6, size, size)
    with torch.no_grad():
        ref, out = model(x), spec(x)
    for k in ref:
        scale = ref[k].abs().max().clamp_min(1e-3)
        assert (out[k] - ref[k]).abs().max() <= 1e-5 * scale, k
    assert not any(p.requires_grad for p in spec.parameters())
    assert next(model.parameters()).requires_grad  # the original is untouched


def test_specialise_drops_the_padding_only_weights_of_flownets_at_64() -> None:
    model = SwiftTrack("flownets", 64, **model_preset("full"))
    spec = specialise(model)
    c6, c61 = model.backbone.conv6[0], model.backbone.conv6_1[0]
    # conv6 keeps 4 of 9 taps, conv6_1 1 of 9 (their biases stay).
    expected = c6.weight.numel() * 5 // 9 + c61.weight.numel() * 8 // 9
    assert spec.dropped_params == expected
    assert sum(isinstance(m, FlattenLinear) for m in spec.layers) == 2
    # Nothing to drop at 128 (the last map is 2x2).
    assert specialise(SwiftTrack("flownets", 128, **COMPACT)).dropped_params == 0


def test_specialise_refuses_a_backbone_it_cannot_read() -> None:
    model = SwiftTrack("flownets", 64, **COMPACT)
    model.backbone.conv3.append(nn.GELU())
    with pytest.raises(ValueError, match="GELU"):
        specialise(model)


def test_bucket_sizes() -> None:
    ns = (1, 2, 3, 4, 5, 7, 8, 9, 13, 17, 25, 33, 49, 64, 100)
    assert [_bucket(n, 64) for n in ns] == [1, 2, 3, 4, 6, 8, 8, 12, 16, 24, 32, 48, 64, 64, 64]
    assert _bucket(7, 4) == 4 and _bucket(5, 5) == 5 and _bucket(4, 5) == 4
    # No bucket pads more than a third of its rows.
    assert all((_bucket(n, 10**6) - n) / _bucket(n, 10**6) < 1 / 3 + 1e-9 for n in range(1, 500))


@pytest.mark.slow
def test_fast_aoti_matches_fp32_and_reuses_its_cache(tmp_path, monkeypatch) -> None:
    model = _trained_like(SwiftTrack("flownets", 64, **COMPACT))
    fast = FastInference(model, backend="aoti", cache_dir=tmp_path)
    for n in (1, 5):  # 5 runs padded to the bucket of 6
        x = torch.rand(n, 6, 64, 64)
        with torch.no_grad():
            ref = model(x)
        out = fast(x)
        _assert_bf16_close(out, ref)
        R = out["R_delta"]
        assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3).expand(n, 3, 3), atol=1e-5)
    packages = sorted(p.name for p in tmp_path.glob("*.pt2"))
    assert len(packages) == 2 and packages[0].endswith(".pt2")  # buckets 1 and 6
    again = FastInference(model, backend="aoti", cache_dir=tmp_path)  # loads, no compile
    assert sorted(p.name for p in tmp_path.glob("*.pt2")) == packages
    x = torch.rand(1, 6, 64, 64)
    assert torch.equal(again(x)["trans"], fast(x)["trans"])
    # Other weights, another package.
    other = SwiftTrack("flownets", 64, **COMPACT).eval()
    FastInference(other, backend="aoti", cache_dir=tmp_path)
    assert len(list(tmp_path.glob("*.pt2"))) == 3
    # Other code (what is compiled, or how), another package: an old one is never loaded.
    monkeypatch.setattr(fast_module, "CODE_HASH", "0" * 8)
    FastInference(model, backend="aoti", cache_dir=tmp_path)
    assert len(list(tmp_path.glob(f"*_{'0' * 8}_*.pt2"))) == 1
    with pytest.raises(ValueError, match=r"\(B, 6, 64, 64\)"):
        fast(torch.rand(1, 6, 32, 32))
    assert fast(torch.rand(0, 6, 64, 64))["trans"].shape == (0, 3)


def test_int8_layers_are_the_small_gemms_and_stay_close() -> None:
    model = _trained_like(SwiftTrack("flownets", 64, **COMPACT))
    spec = specialise(model)
    x = torch.rand(1, 6, 64, 64)
    with torch.no_grad():
        ref = spec.forward_heads(x)
    q1 = specialise(model)
    # Batch 1: conv5 (2x2 out), conv5_1 (2x2), conv6, conv6_1 (1x1), fc1, fc2 (1 row each).
    assert _int8_small_gemms(q1, 1) == 6
    assert sum(isinstance(m, Int8Conv) for m in q1.layers) == 2
    assert sum(isinstance(m, Int8Linear) for m in [*q1.layers, *q1.fc]) == 4
    with torch.no_grad():
        out = q1.forward_heads(x)
    assert (out - ref).abs().max() <= 0.05 * ref.abs().max()
    # Batch 8: every GEMM has >= 8 rows, nothing changes.
    q8 = specialise(model)
    assert _int8_small_gemms(q8, 8) == 0


def test_int8_conv_im2col_is_exact_before_quantisation() -> None:
    conv = nn.Conv2d(32, 48, 3, 2, 1)
    q = Int8Conv(conv)
    x = torch.randn(2, 32, 4, 4)
    w = q.lin.q.float() * q.lin.scale[:, None]  # the dequantised weights, (O, kh*kw*C)
    ref = nn.functional.conv2d(
        x, w.reshape(48, 3, 3, 32).permute(0, 3, 1, 2), conv.bias.detach(), 2, 1
    )
    assert torch.allclose(q(x), ref, atol=1e-4)


@pytest.mark.slow
def test_fast_int8_matches_fp32(tmp_path) -> None:
    # lightflow (the default backbone): 1x1 convs, BN, depthwise convs, channels_last weights.
    model = _trained_like(SwiftTrack("lightflow", 64, **COMPACT))
    fast = FastInference(model, cache_dir=tmp_path, weights="int8")
    x = torch.rand(1, 6, 64, 64)
    with torch.no_grad():
        ref = model(x)
    _assert_bf16_close(fast(x), ref)
    assert any("_int8_b1_" in p.name for p in tmp_path.glob("*.pt2"))


@pytest.mark.slow
def test_fast_compile_backend_through_build() -> None:
    # compile_bf16 (the old fast_compile) is no longer offered, but still built for the
    # benchmark's figure that shows why.
    model = _trained_like(SwiftTrack("lightflow", 64, **COMPACT))
    predict = build(model, Combination("compile", "bf16"))
    x = torch.rand(2, 6, 64, 64)
    with torch.no_grad():
        ref = model(x)
    _assert_bf16_close(predict(x), ref)


def test_make_predict_names_bad_modes() -> None:
    model = SwiftTrack("flownets", 64, **COMPACT)
    with pytest.raises(ValueError, match="inference.mode"):
        make_predict(model, "tensorrt")
    with pytest.raises(ValueError, match="CPU path"):
        make_predict(model, "fast", device="cuda")
    with pytest.raises(ValueError, match="backends"):
        FastInference(model, backend="tvm")
    with pytest.raises(ValueError, match="weights"):
        FastInference(model, weights="int4")


@pytest.mark.slow
def test_fast_w8a8_is_calibrated_close_to_fp32_and_the_same_in_every_bucket(tmp_path) -> None:
    model = _trained_like(SwiftTrack("flownets", 64, **COMPACT))
    calibration = torch.rand(24, 6, 64, 64)
    fast = FastInference(model, cache_dir=tmp_path, weights="w8a8", calibration=calibration)
    x = torch.rand(5, 6, 64, 64)  # other crops than the calibration's; bucket 6
    with torch.no_grad():
        ref = model(x)
    out = fast(x)
    _assert_bf16_close(out, ref, rel=W8A8_REL)
    R = out["R_delta"]
    assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3).expand(5, 3, 3), atol=1e-5)
    # Every bucket observed the same ranges (the calibration crops, cycled), and the int8
    # products accumulate exactly in int32: a row does not depend on its batch.
    one = fast(x[:1])
    for k in ("centre", "size", "trans", "rot_raw"):
        assert torch.allclose(one[k], out[k][:1], rtol=0, atol=1e-6), k
    names = sorted(p.name for p in tmp_path.glob("*.pt2"))
    assert len(names) == 2 and all("_w8a8_" in n for n in names)
    # The calibration is part of the key: other crops, another package.
    FastInference(model, cache_dir=tmp_path, weights="w8a8", calibration=calibration[:12])
    assert len(list(tmp_path.glob("*.pt2"))) == 3


def test_w8a8_quantises_every_conv_and_linear_but_the_heads() -> None:
    model = _trained_like(SwiftTrack("flownets", 64, **COMPACT))
    spec = specialise(model)
    graph = _w8a8(spec, torch.rand(20, 6, 64, 64))
    targets = [n.target for n in graph.net.graph.nodes if n.op == "call_function"]
    per_channel = torch.ops.quantized_decomposed.dequantize_per_channel.default
    layers = [m for m in spec.modules() if isinstance(m, nn.Conv2d | nn.Linear)]
    # One int8 weight per layer (the 1 x 1-output convs, FlattenLinear, included); the
    # heads' Linear keeps its float32 weight.
    assert targets.count(per_channel) == len(layers) - 1
    assert graph.net.get_parameter("spec.head.weight").dtype == torch.float32
    x = torch.rand(3, 6, 64, 64)
    with torch.no_grad():
        raw, R = graph(x)
        ref = spec.forward_heads(x)
    assert raw.shape == (3, 16) and R.shape == (3, 3, 3)
    assert (raw - ref).abs().max() <= W8A8_REL * ref.abs().max()


def test_fast_w8a8_needs_calibration_crops_of_the_input_shape() -> None:
    model = SwiftTrack("flownets", 64, **COMPACT)
    with pytest.raises(ValueError, match=r"needs calibration crops \(N, 6, 64, 64\)"):
        FastInference(model, weights="w8a8")
    with pytest.raises(ValueError, match=r"must be \(N >= 1, 6, 64, 64\).*\(4, 6, 32, 32\)"):
        FastInference(model, weights="w8a8", calibration=torch.rand(4, 6, 32, 32))
    with pytest.raises(ValueError, match=r"must be \(N >= 1"):
        FastInference(model, weights="w8a8", calibration=torch.rand(0, 6, 64, 64))
    with pytest.raises(ValueError, match="w8a8' only"):
        FastInference(model, weights="bf16", calibration=torch.rand(4, 6, 64, 64))
    with pytest.raises(ValueError, match="calibrates on crop pairs, but got none"):
        make_predict(model, "fast_w8a8")
    with pytest.raises(ValueError, match="calibrates on crop pairs, but got none"):
        make_predict(model, "fast_w8a8", calibration=lambda: torch.zeros(0, 6, 64, 64))
