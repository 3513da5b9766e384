"""The GPU path: CUDA graphs of the whole step (``inference.device=cuda``) against eager.
Skipped without a CUDA GPU (``benchmarks/gpu_check.sh`` runs them on one), except the
message a CPU-only machine gives."""

from __future__ import annotations

import pytest
import torch

from swifttrack.inference import EAGER, build, make_predict
from swifttrack.inference.cuda import CudaGraphInference
from swifttrack.models import SwiftTrack, model_preset

gpu = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")


def _model() -> SwiftTrack:
    torch.manual_seed(0)
    model = SwiftTrack("flownets", 64, **model_preset("compact")).eval()
    with torch.no_grad():
        for head in model.heads.values():
            head.weight.normal_(0, 0.05)
    return model


@pytest.mark.skipif(torch.cuda.is_available(), reason="the CPU-only message")
def test_cuda_graphs_without_a_gpu_say_so():
    with pytest.raises(RuntimeError, match="need a CUDA GPU"):
        CudaGraphInference(_model())


@gpu
@pytest.mark.parametrize("mirror", [False, True])
def test_cuda_graphs_match_eager_at_every_bucket(mirror):
    model = _model().cuda()
    fn = CudaGraphInference(model, mirror=mirror)
    ref = build(model, EAGER, mirror=mirror)
    for n in (1, 3, 8, 70):  # 70: past the largest bucket, in chunks
        x = torch.rand(n, 6, 64, 64, device="cuda")
        with torch.no_grad():
            out, want = fn(x), ref(x)
        for k in ("centre", "size", "trans", "rot_raw", "R_delta"):
            assert torch.allclose(out[k], want[k], atol=1e-4, rtol=1e-3), k


@gpu
def test_auto_on_a_gpu_runs_cuda_graphs_from_cpu_crops():
    model = _model()
    model.mirror = True
    fn = make_predict(model, "auto", "auto", device="cuda")
    x = torch.rand(2, 6, 64, 64)  # the tracker's crops come from the CPU
    out = fn(x)
    assert out["R_delta"].is_cuda and out["R_delta"].shape == (2, 3, 3)
    with torch.no_grad():
        want = build(model.cuda(), EAGER, mirror=True)(x.cuda())
    assert torch.allclose(out["trans"], want["trans"], atol=1e-4, rtol=1e-3)
