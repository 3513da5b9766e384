"""The ONNX Runtime backend (``inference.backend=onnx``) and the mirror in one call: the
exported graph against eager, its cache, its int8 quantisation, its errors, and ``auto``
measuring it (no time is asserted)."""

from __future__ import annotations

import logging

import onnx
import pytest
import torch

from swifttrack.inference import EAGER, TOLERANCE, Combination, build, make_predict
from swifttrack.inference.auto import candidates, rel_diff
from swifttrack.inference.graph import _Graph
from swifttrack.inference.onnx import OnnxInference
from swifttrack.inference.specialise import specialise
from swifttrack.models import SwiftTrack, model_preset
from swifttrack.models.mirror import mirror_averaged

ONNX_FP32, ONNX_W8A8 = Combination("onnx", "fp32"), Combination("onnx", "w8a8")
KEYS = ("centre", "size", "trans", "rot_raw", "R_delta")


def _model(backbone: str = "flownets", seed: int = 0) -> SwiftTrack:
    torch.manual_seed(seed)
    model = SwiftTrack(backbone, 64, **model_preset("compact")).eval()
    with torch.no_grad():  # heads of a trained size: the random init's are ~1e-3
        for head in model.heads.values():
            head.weight.normal_(0, 0.05)
    return model


def _close(out: dict, ref: dict, atol: float = 1e-4) -> None:
    for k in KEYS:
        assert out[k].shape == ref[k].shape, k
        assert torch.allclose(out[k], ref[k], atol=atol, rtol=1e-3), (
            k,
            (out[k] - ref[k]).abs().max(),
        )


def test_the_mirror_graph_is_the_mirror_averaged_step_in_one_batch():
    model = _model()
    x = torch.rand(3, 6, 64, 64)
    with torch.no_grad():
        ref = mirror_averaged(model, stacked=True)(x)
        raw, R = _Graph(specialise(model), torch.float32, mirror=True)(x)
    assert raw.shape == (3, 16) and R.shape == (3, 3, 3)
    assert torch.allclose(raw[:, 4:7], ref["trans"], atol=1e-5)
    assert torch.allclose(raw[:, 7:], ref["rot_raw"], atol=1e-5)
    assert torch.allclose(R, ref["R_delta"], atol=1e-5)


@pytest.mark.parametrize("mirror", [False, True])
@pytest.mark.parametrize("backbone", ["flownets", "lightflow"])
def test_onnx_fp32_matches_eager_at_any_batch(tmp_path, backbone, mirror):
    model = _model(backbone)
    fn = build(model, ONNX_FP32, tmp_path, mirror=mirror)
    ref_fn = build(model, EAGER, mirror=mirror)
    for n in (1, 2, 5):  # one exported graph, a symbolic batch
        x = torch.rand(n, 6, 64, 64)
        with torch.no_grad():
            _close(fn(x), ref_fn(x))
    assert fn.session.get_session_options().intra_op_num_threads == torch.get_num_threads()


@pytest.mark.slow
def test_the_onnx_file_is_cached_by_weights_and_mirror(tmp_path, caplog):
    model = _model()
    with caplog.at_level(logging.INFO, logger="swifttrack.inference.onnx"):
        first = OnnxInference(model, cache_dir=tmp_path)
        assert "exporting" in caplog.text
        caplog.clear()
        again = OnnxInference(model, cache_dir=tmp_path)
        assert "ONNX" not in caplog.text and again.path == first.path  # loaded, not built
        mirrored = OnnxInference(model, cache_dir=tmp_path, mirror=True)
        caplog.clear()
        other_model = _model(seed=1)
        other = OnnxInference(other_model, cache_dir=tmp_path)  # the architecture's graph
        assert "exporting" not in caplog.text and "architecture's graph" in caplog.text
    assert len({first.path, mirrored.path, other.path}) == 3
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp files
    x = torch.rand(3, 6, 64, 64)
    with torch.no_grad():
        _close(other(x), other_model(x))
        _close(first(x), model(x))


def test_onnx_w8a8_quantises_every_conv_and_linear_but_the_heads_and_stays_close(tmp_path):
    model = _model()
    crops = torch.rand(32, 6, 64, 64, generator=torch.Generator().manual_seed(0))
    fn = build(model, ONNX_W8A8, tmp_path, calibration=crops, mirror=True)
    ops = [n.op_type for n in onnx.load(str(fn.path)).graph.node]
    n_conv = sum(isinstance(m, torch.nn.Conv2d) for m in specialise(model).modules())
    assert ops.count("QLinearConv") == n_conv and "Conv" not in ops
    assert ops.count("Gemm") == 1  # the heads, float32; the fc layers are int8
    ref = {k: v for k, v in build(model, EAGER, mirror=True)(crops).items()}
    assert rel_diff(fn, ref, crops, 8) <= TOLERANCE["w8a8"]


def test_onnx_errors_name_what_is_wrong(tmp_path):
    model = _model()
    with pytest.raises(ValueError, match="needs calibration crops"):
        OnnxInference(model, "w8a8", tmp_path)
    with pytest.raises(ValueError, match="stores weights"):
        OnnxInference(model, "bf16", tmp_path)
    with pytest.raises(ValueError, match=r"w8a8' only"):
        OnnxInference(model, "fp32", tmp_path, calibration=torch.rand(2, 6, 64, 64))
    fn = OnnxInference(model, cache_dir=tmp_path)
    with pytest.raises(ValueError, match=r"expects input \(B, 6, 64, 64\).*\(1, 6, 32, 32\)"):
        fn(torch.rand(1, 6, 32, 32))
    with pytest.raises(ValueError, match="onnx_bf16|pair is not offered"):
        make_predict(model, "onnx", "bf16")


def test_auto_measures_onnx_and_leaves_the_slow_builds_to_a_named_backend(tmp_path):
    flags = frozenset({"avx2", "avx512f"})  # no bf16, no VNNI
    kept, pruned = candidates("auto", "auto", flags, calibrated=True)
    assert kept == [EAGER, ONNX_FP32, ONNX_W8A8]
    assert all("slow to build" in pruned[c] for c in ("compile_fp32", "aoti_fp32", "aoti_w8a8"))
    kept, _ = candidates("aoti", "auto", flags, calibrated=True)  # named: measured
    assert Combination("aoti", "w8a8") in kept and Combination("aoti", "fp32") in kept
    model = _model()
    model.mirror = True
    crops = torch.rand(16, 6, 64, 64)
    fn = make_predict(model, "auto", "auto", cache_dir=tmp_path, calibration=lambda: crops,
                      batch_sizes=[1, 4], auto_dir=tmp_path)  # fmt: skip
    assert set(fn.choice.median_ms) <= {"eager_fp32", "onnx_fp32", "onnx_w8a8"}
    assert "onnx_fp32" in fn.choice.median_ms  # built, checked and timed
    x = torch.rand(3, 6, 64, 64)
    with torch.no_grad():
        ref = mirror_averaged(model, stacked=True)(x)
    assert rel_diff(fn, ref, x) <= TOLERANCE["w8a8"]


def test_an_untrained_network_averaged_with_its_reversal_keeps_its_fast_pairs(tmp_path):
    # Its pair and reversal predict almost the same raw outputs, so the averaged step's are
    # ~1e-8: relative to that, onnx_fp32's 1e-10 agreement with eager looked like 3 % (the
    # benchmark's default_reverse rows fell back to eager). OUTPUT_FLOOR measures it in crop units.
    from swifttrack.inference.auto import OUTPUT_FLOOR

    torch.manual_seed(0)
    model = SwiftTrack("flownets", 64, **model_preset("compact")).eval()  # the random init
    views = ("mirror", "reverse")
    x = torch.rand(2, 6, 64, 64)
    with torch.no_grad():
        ref = build(model, EAGER, mirror=views)(x)
        fn = build(model, ONNX_FP32, tmp_path, mirror=views)
        assert max(float(ref[k].abs().max()) for k in KEYS[:4]) < OUTPUT_FLOOR  # near-cancelling
        assert torch.allclose(fn(x)["trans"], ref["trans"], atol=1e-8)
        assert rel_diff(fn, ref, x) <= TOLERANCE["fp32"]
