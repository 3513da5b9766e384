"""The inference settings (two keys, one list each, old modes as aliases) and ``auto``: its
choice from injected timings (no time is asserted), its correctness check and its cache."""

from __future__ import annotations

import json
import logging
import math

import pytest
import torch
from hydra import compose, initialize_config_dir

from swifttrack.config import project_root, validate_inference
from swifttrack.inference import (
    ALIASES,
    COMBINATIONS,
    DROPPED,
    EAGER,
    Combination,
    auto_inference,
    choose,
    make_predict,
    predict_from_config,
)
from swifttrack.inference.auto import cache_key, candidates, select
from swifttrack.inference.cpu import CpuInfo, _parse
from swifttrack.inference.settings import from_alias, requested
from swifttrack.models import SwiftTrack, model_preset

AOTI_BF16, AOTI_W8A8 = Combination("aoti", "bf16"), Combination("aoti", "w8a8")
COMPILE = Combination("compile", "fp32")
X86 = frozenset({"avx2", "avx512f", "avx512_bf16", "avx512_vnni"})
WIDTHS = {"centre": 2, "size": 2, "trans": 3, "rot_raw": 9}


def _outputs(x: torch.Tensor, scale: float) -> dict[str, torch.Tensor]:
    """Fake head outputs: every entry ``scale`` (eager's are 1)."""
    return {k: torch.full((len(x), n), scale) for k, n in WIDTHS.items()}


class _FakeBuild:
    """``build(pair, batch)`` of fake predict functions: outputs ``1 + error[pair]``; records
    which pairs were built, and tags each output with its pair."""

    def __init__(self, error: dict[Combination, float] | None = None) -> None:
        self.error = error or {}
        self.built: list[tuple[Combination, int]] = []

    def __call__(self, pair: Combination, batch: int):
        self.built.append((pair, batch))

        def fn(x: torch.Tensor) -> dict[str, torch.Tensor]:
            return {**_outputs(x, 1.0 + self.error.get(pair, 0.0)), "pair": pair}

        return fn


def _timer(table: dict[Combination, dict[int, float]], calls: list | None = None):
    """A ``timer`` that returns ``table`` (s) for the pairs it is given (others: 9 s)."""

    def timer(fns, inputs, budget_s):
        if calls is not None:
            calls.append(sorted(p.label for p in fns))
        return {p: {b: table.get(p, {}).get(b, 9.0) for b in inputs} for p in fns}

    return timer


def test_choose_takes_the_fastest_pair_per_batch_size_and_eager_on_a_tie():
    timings = {
        EAGER: {1: 10.0, 8: 20.0, 64: 100.0},
        AOTI_BF16: {1: 4.0, 8: 25.0, 64: 300.0},  # wins at batch 1 only
        AOTI_W8A8: {1: 5.0, 8: 12.0, 64: 100.0},  # ties eager at 64
    }
    assert choose(timings, [1, 8, 64]) == {1: AOTI_BF16, 8: AOTI_W8A8, 64: EAGER}
    # A lead within the noise margin (4 %) keeps eager; 10 % replaces it.
    assert choose({EAGER: {1: 1.0}, AOTI_W8A8: {1: 0.96}}, [1]) == {1: EAGER}
    assert choose({EAGER: {1: 1.0}, AOTI_W8A8: {1: 0.90}}, [1]) == {1: AOTI_W8A8}
    assert choose({EAGER: {1: math.nan}}, [1]) == {1: EAGER}


def test_select_rejects_an_incorrect_candidate_even_when_it_is_fastest():
    build = _FakeBuild({AOTI_BF16: 0.2, AOTI_W8A8: 0.01})  # bf16 20 % off: beyond 5e-2
    table = {c: {1: 1.0, 8: 1.0} for c in COMBINATIONS}
    table[AOTI_BF16] = {1: 0.1, 8: 0.1}
    table[AOTI_W8A8] = {1: 0.5, 8: 2.0}
    choice = select("aoti", "auto", [1, 8], build, torch.rand(4, 6, 8, 8), (6, 8), X86,
                    timer=_timer(table))  # fmt: skip
    assert choice.pairs == {1: AOTI_W8A8, 8: EAGER}
    assert "aoti_bf16" in choice.rejected and "from eager" in choice.rejected["aoti_bf16"]
    assert choice.rel_diff["aoti_w8a8"] == pytest.approx(0.01)
    assert "aoti_bf16" not in choice.median_ms  # never timed


def test_candidates_are_pruned_by_the_cpu_flags_and_the_calibration():
    kept, pruned = candidates("aoti", "auto", frozenset({"avx2", "avx512f"}), calibrated=True)
    assert kept[0] == EAGER and AOTI_W8A8 in kept  # int8 kernels without VNNI still run
    assert {"aoti_bf16", "aoti_int8"} == set(pruned) and "emulated" in pruned["aoti_bf16"]
    kept, pruned = candidates("aoti", "w8a8", X86, calibrated=False)
    assert kept == [EAGER] and pruned == {"aoti_w8a8": "no calibration crops"}
    assert _parse("model name\t: Xeon\nflags\t\t: fpu avx2\n", "model name", "flags") == (
        "Xeon", frozenset({"fpu", "avx2"}),
    )  # fmt: skip


def test_auto_dispatches_each_batch_to_the_pair_of_the_next_measured_size(tmp_path, monkeypatch):
    # A CPU with native bf16 and int8 kernels, whatever this one has.
    monkeypatch.setattr("swifttrack.inference.auto.cpu_info", lambda: CpuInfo("Test CPU", X86))
    build = _FakeBuild()
    table = {EAGER: {1: 1.0, 8: 1.0}, AOTI_BF16: {1: 0.5, 8: 2.0}, AOTI_W8A8: {1: 2, 8: 2}}
    model = SwiftTrack("flownets", 64, **model_preset("compact"))
    fn = auto_inference(model, "aoti", "auto", [1, 8], build, lambda: torch.rand(4, 6, 64, 64),
                        None, timer=_timer(table))  # fmt: skip
    assert fn.choice.pairs == {1: AOTI_BF16, 8: EAGER}
    assert [fn(torch.rand(n, 6, 64, 64))["pair"] for n in (1, 2, 8, 20)] == [
        AOTI_BF16, EAGER, EAGER, EAGER,
    ]  # fmt: skip


def test_auto_cache_is_reused_and_keyed_by_the_checkpoint(tmp_path, caplog, monkeypatch):
    # A CPU with native bf16 and int8 kernels, whatever this one has: on an AVX2-only CPU
    # auto rightly prunes aoti_bf16 by its flags before any (here faked) timing.
    fake = CpuInfo("Test CPU", X86)
    monkeypatch.setattr("swifttrack.inference.auto.cpu_info", lambda: fake)
    model = SwiftTrack("flownets", 64, **model_preset("compact"))
    table = {EAGER: {1: 1.0, 3: 1.0}, AOTI_BF16: {1: 0.5, 3: 0.5}, AOTI_W8A8: {1: 2, 3: 2}}
    calls: list = []

    def run(m):
        crops = torch.rand(4, 6, 64, 64)
        return auto_inference(m, "aoti", "auto", [1, 3], _FakeBuild(), lambda: crops, tmp_path,
                              timer=_timer(table, calls))  # fmt: skip

    with caplog.at_level(logging.INFO, logger="swifttrack.inference.auto"):
        first = run(model)
    assert len(calls) == 1 and "auto: chose" in caplog.text and "CPU flags" in caplog.text
    files = list(tmp_path.glob("auto_*.json"))
    assert len(files) == 1
    saved = json.loads(files[0].read_text())
    key = cache_key(model, [1, 3], ("aoti", "auto"), fake)
    assert saved["key"] == key and saved["choice"]["pairs"] == {"1": "aoti_bf16", "3": "aoti_bf16"}
    assert {"cpu", "flags", "torch", "checkpoint", "batch_sizes"} <= set(key)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="swifttrack.inference.auto"):
        again = run(model)
    assert len(calls) == 1 and "auto: cached choice" in caplog.text  # not measured again
    assert again.choice.pairs == first.choice.pairs
    # Another checkpoint (one weight changed), another key and a second file; the same
    # architecture, so its timings are reused: nothing is timed again.
    with torch.no_grad():
        next(model.parameters()).view(-1)[0] += 1.0
    assert cache_key(model, [1, 3], ("aoti", "auto"), fake)["checkpoint"] != key["checkpoint"]
    run(model)
    assert len(calls) == 1 and len(list(tmp_path.glob("auto_*.json"))) == 2
    assert len(list(tmp_path.glob("timings_*.json"))) == 1
    # Other batch sizes, another key.
    assert cache_key(model, [1, 8], ("aoti", "auto"), fake) != cache_key(
        model, [1, 3], ("aoti", "auto"), fake
    )
    # Another rule (auto.py changed, e.g. its tolerance check): the choice is made again,
    # from the cached timings (they do not depend on the rule).
    import swifttrack.inference.auto_cache as auto_cache

    monkeypatch.setattr(auto_cache, "RULE_HASH", "another")
    assert cache_key(model, [1, 3], ("aoti", "auto"), fake)["rule"] == "another"
    run(model)
    assert len(calls) == 1 and len(list(tmp_path.glob("auto_*.json"))) == 3
    assert len(list(tmp_path.glob("timings_*.json"))) == 1


def test_old_modes_are_aliases_with_a_deprecation_line_or_name_the_new_keys(caplog):
    with caplog.at_level(logging.WARNING, logger="swifttrack.inference.settings"):
        assert from_alias("fast_w8a8") == AOTI_W8A8
    assert "inference.mode=fast_w8a8 is deprecated" in caplog.text
    assert "inference.backend=aoti inference.weights=w8a8" in caplog.text
    assert {m: tuple(ALIASES[m]) for m in ("eager", "compile", "fast", "fast_int8")} == {
        "eager": ("eager", "fp32"), "compile": ("compile", "fp32"),
        "fast": ("aoti", "bf16"), "fast_int8": ("aoti", "int8"),
    }  # fmt: skip
    for dropped in ("bf16", "fast_compile"):  # never the fastest: dropped, the keys named
        assert ALIASES[dropped] in DROPPED
        with pytest.raises(ValueError, match=r"inference\.backend.*inference\.weights.*dropped"):
            from_alias(dropped)
    with pytest.raises(ValueError, match=r"evaluation\.inference_mode.*inference\.backend"):
        requested(mode="fastest", mode_key="evaluation.inference_mode")


def test_a_bad_value_names_its_config_key():
    with pytest.raises(ValueError, match=r"'inference\.backend' must be auto or one of"):
        requested("tvm", "fp32")
    with pytest.raises(ValueError, match=r"'inference\.weights' must be auto or one of"):
        validate_inference({"backend": "aoti", "weights": "int4"})
    with pytest.raises(ValueError, match=r"inference\.backend=eager.*inference\.weights=bf16"):
        requested("eager", "bf16")  # a dropped pair
    with pytest.raises(ValueError, match=r"'inference\.weights' must be"):
        make_predict(SwiftTrack("flownets", 64, **model_preset("compact")), "eager", "fp16")
    validate_inference({"backend": "auto", "weights": "auto"})
    validate_inference(None, "fast")  # the deprecated evaluation.inference_mode


def test_the_inference_group_composes_into_track_and_train():
    with initialize_config_dir(config_dir=str(project_root() / "conf"), version_base="1.3"):
        for name in ("track", "train"):
            cfg = compose(name, overrides=["checkpoint=x.pt"] if name == "track" else [])
            assert (cfg.inference.backend, cfg.inference.weights) == ("auto", "auto"), name
            assert cfg.inference.auto_dir.endswith("cache/auto"), name
        smoke = compose("train", overrides=["debug=smoke"])
        assert (smoke.inference.backend, smoke.inference.weights) == ("eager", "fp32")


def test_a_fixed_eager_request_builds_eager_without_measuring(tmp_path):
    model = SwiftTrack("flownets", 64, **model_preset("compact")).eval()
    fn = predict_from_config(model, {"backend": "eager", "weights": "auto", "auto_dir": tmp_path})
    x = torch.rand(2, 6, 64, 64)
    with torch.no_grad():
        assert torch.equal(fn(x)["trans"], model(x)["trans"])
    assert fn.choice.pairs == {1: EAGER}  # the only candidate: nothing timed
    assert not fn.choice.median_ms["eager_fp32"] or math.isnan(fn.choice.median_ms["eager_fp32"][1])


def test_auto_goes_on_without_w8a8_where_the_calibration_source_fails(tmp_path, caplog):
    def missing() -> torch.Tensor:
        raise ValueError("train: split directory not found")

    model = SwiftTrack("flownets", 64, **model_preset("compact")).eval()
    with caplog.at_level(logging.WARNING, logger="swifttrack.inference.predict"):
        fn = make_predict(model, "eager", "auto", calibration=missing, auto_dir=tmp_path)
    assert "no calibration crops" in caplog.text and fn.choice.pairs == {1: EAGER}
    with pytest.raises(ValueError, match="split directory not found"):  # fixed w8a8: fails
        make_predict(model, "aoti", "w8a8", calibration=missing)


@pytest.mark.slow
def test_auto_measures_real_pairs_and_matches_eager(tmp_path):
    model = SwiftTrack("flownets", 64, **model_preset("compact")).eval()
    crops = torch.rand(16, 6, 64, 64)
    fn = make_predict(model, "compile", "auto", cache_dir=tmp_path, calibration=lambda: crops,
                      batch_sizes=[1, 4], auto_dir=tmp_path)  # fmt: skip
    assert set(fn.choice.pairs) == {1, 4}
    assert set(fn.choice.median_ms) == {"eager_fp32", "compile_fp32"}
    assert all(t > 0 for d in fn.choice.median_ms.values() for t in d.values())
    x = torch.rand(3, 6, 64, 64)
    with torch.no_grad():
        ref = model(x)
    assert torch.allclose(fn(x)["trans"], ref["trans"], atol=1e-4, rtol=1e-3)


@pytest.mark.slow
def test_compile_stays_compiled_past_dynamo_recompile_limit(caplog):
    """Each copy compiled in one process (the benchmark's, auto's candidates) is compiled, not
    eager after Dynamo's recompile limit: with the limit at 1, a second build still compiles."""
    from swifttrack.inference.eager import compile_fp32

    x = torch.rand(1, 6, 64, 64)  # the warm-up's batch size: one cache entry per build
    with torch._dynamo.config.patch(recompile_limit=1), caplog.at_level(logging.WARNING):
        for seed in (0, 1):
            torch.manual_seed(seed)
            model = SwiftTrack("lightflow", 64, **model_preset("compact")).eval()
            fn = compile_fp32(model)
            with torch.no_grad():
                ref = model(x)
            assert torch.allclose(fn(x)["trans"], ref["trans"], atol=1e-4, rtol=1e-3)
    assert not [r for r in caplog.records if "recompile_limit" in r.getMessage()]


def test_another_checkpoint_of_a_timed_architecture_builds_only_what_the_timings_rank_first(
    tmp_path, caplog, monkeypatch
):
    """Speed is the architecture's, correctness the checkpoint's: the second checkpoint times
    nothing, builds eager and the pair ranked first, and goes down the ranking when its own
    outputs reject that pair."""
    monkeypatch.setattr("swifttrack.inference.auto.cpu_info", lambda: CpuInfo("Test CPU", X86))
    model = SwiftTrack("flownets", 64, **model_preset("compact"))
    aoti_fp32 = Combination("aoti", "fp32")
    table = {EAGER: {1: 1.0}, AOTI_BF16: {1: 0.2}, AOTI_W8A8: {1: 0.5}, aoti_fp32: {1: 0.8}}
    calls: list = []
    crops = torch.rand(4, 6, 64, 64)

    def run(build):
        return auto_inference(model, "aoti", "auto", [1], build, lambda: crops, tmp_path,
                              timer=_timer(table, calls))  # fmt: skip

    first = run(_FakeBuild())
    assert first.choice.pairs == {1: AOTI_BF16} and len(calls) == 1
    with torch.no_grad():
        next(model.parameters()).view(-1)[0] += 1.0
    build = _FakeBuild({AOTI_BF16: 0.5})  # this checkpoint's bf16 outputs are off
    with caplog.at_level(logging.INFO, logger="swifttrack.inference.auto"):
        second = run(build)
    assert len(calls) == 1 and "cached timings of this architecture" in caplog.text
    assert second.choice.pairs == {1: AOTI_W8A8}
    assert "aoti_bf16" in second.choice.rejected
    assert {p for p, _ in build.built} == {EAGER, AOTI_BF16, AOTI_W8A8}  # not aoti_fp32
    assert second(torch.rand(1, 6, 64, 64))["pair"] == AOTI_W8A8
