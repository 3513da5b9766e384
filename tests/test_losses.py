"""Losses: target round trip, loss components, validation, and every balancer's backward."""

from __future__ import annotations

import inspect
import math
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from torch import nn

from swifttrack.geometry import (
    box_corners_3d,
    crop_box_from_box,
    random_rotation_small,
    rotation_from_raw,
)
from swifttrack.losses import (
    BATCH_KEYS,
    EssentialLoss,
    MultifacetedLoss,
    create_balancer,
    create_loss,
    decode_prediction,
    encode_targets,
    list_balancers,
    list_losses,
)
from swifttrack.losses._cagrad_scipy import has_cvxpy as _has_cvxpy
from swifttrack.metrics import add

CONF = Path(__file__).resolve().parents[1] / "conf"


def _conf(group: str, name: str) -> dict:
    """The settings of ``conf/<group>/<name>.yaml`` (its ``name`` key dropped)."""
    cfg = OmegaConf.to_container(OmegaConf.load(CONF / group / f"{name}.yaml"))
    return {k: v for k, v in cfg.items() if k != "name"}


def _batch(B: int = 4, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)

    def rn(*s: int) -> torch.Tensor:
        return torch.randn(*s, generator=g, dtype=torch.float64)

    R_prev = random_rotation_small(B, math.pi * 0.9, generator=g)
    R_cur = random_rotation_small(B, 0.4, generator=g) @ R_prev
    t_prev = rn(B, 3) * 60 + torch.tensor([0.0, 0.0, 900.0], dtype=torch.float64)
    t_cur = t_prev + rn(B, 3) * 15
    K = torch.tensor([[1066.8, 0, 312.99], [0, 1067.5, 241.31], [0, 0, 1]], dtype=torch.float64)
    K = K.expand(B, 3, 3).clone()
    box_prev = torch.cat([rn(B, 2) * 40 + 300, rn(B, 2).abs() * 20 + 60], dim=-1)
    box_cur = box_prev + torch.cat([rn(B, 2) * 5, rn(B, 2) * 3], dim=-1)
    crop = crop_box_from_box(box_prev, 0.5)
    corners = box_corners_3d(-(rn(B, 3).abs() * 20 + 30), rn(B, 3).abs() * 40 + 60)
    batch = dict(
        box_prev=box_prev,
        box_cur=box_cur,
        R_prev=R_prev,
        t_prev=t_prev,
        R_cur=R_cur,
        t_cur=t_cur,
        K=K,
        crop=crop,
        corners=corners,
    )
    batch["targets"] = encode_targets(box_prev, box_cur, R_prev, R_cur, t_prev, t_cur, K, crop)
    return batch


def _out_from(targets: dict) -> dict:
    """A network output that predicts exactly ``targets``."""
    raw = targets["rot_raw"].clone()
    return {
        "centre": targets["centre"].clone(),
        "size": targets["size"].clone(),
        "trans": targets["trans"].clone(),
        "rot_raw": raw,
        "R_delta": rotation_from_raw(raw),
    }


def test_encode_decode_round_trip() -> None:
    b = _batch()
    out = _out_from(b["targets"])
    assert torch.allclose(out["R_delta"], b["targets"]["R_delta"], atol=1e-10)
    est = decode_prediction(out, b["box_prev"], b["R_prev"], b["t_prev"], b["K"], b["crop"])
    assert torch.allclose(est["box_cxcywh"], b["box_cur"], atol=1e-9)
    assert torch.allclose(est["t"], b["t_cur"], atol=1e-8)
    assert torch.allclose(est["R"], b["R_cur"], atol=1e-10)
    assert set(BATCH_KEYS) <= set(b)


def test_multifaceted_zero_at_target_and_validates() -> None:
    b = _batch()
    loss = create_loss("multifaceted", alpha=1.0, beta=4.75, gamma=1495.0, delta=1200.0)
    parts = loss(_out_from(b["targets"]), b)
    assert list(parts) == ["centre", "size", "trans", "rot"] == list(loss.weights)
    assert all(abs(v.item()) < 1e-9 for v in parts.values())
    assert loss.weights == {"centre": 1.0, "size": 4.75, "trans": 1495.0, "rot": 1200.0}
    # without 'targets' the loss encodes them itself
    no_tg = {k: v for k, v in b.items() if k != "targets"}
    out = _out_from(b["targets"])
    out["trans"] = out["trans"] + 0.1
    assert loss(out, no_tg)["trans"].item() == pytest.approx(0.1)
    with pytest.raises(ValueError, match=r"loss\.beta must be >= 0, got -1"):
        MultifacetedLoss(alpha=1.0, beta=-1, gamma=1.0, delta=1.0)


def test_essential_components_and_validation() -> None:
    b = _batch()
    loss = EssentialLoss(theta=0.17)
    assert loss.weights == pytest.approx({"bbox": 0.17, "pose": 0.83})
    parts = loss(_out_from(b["targets"]), b)
    assert list(parts) == ["bbox", "pose"]
    assert parts["bbox"].item() < 1e-8 and parts["pose"].item() < 1e-6
    # a perturbed prediction: pose term == mean ADD over the 8 box corners
    out = _out_from(b["targets"])
    out["trans"] = out["trans"] + torch.tensor([0.01, -0.02, 0.03], dtype=torch.float64)
    out["rot_raw"] = out["rot_raw"] + 0.05
    out["R_delta"] = rotation_from_raw(out["rot_raw"])
    out["centre"] = out["centre"] + 0.05
    parts = loss(out, b)
    est = decode_prediction(out, b["box_prev"], b["R_prev"], b["t_prev"], b["K"], b["crop"])
    ref = add(est["R"], est["t"], b["R_cur"], b["t_cur"], b["corners"]).mean()
    assert parts["pose"].item() == pytest.approx(ref.item(), rel=1e-10)
    assert parts["bbox"].item() > 0
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match=r"loss\.theta must be in \[0, 1\]"):
            EssentialLoss(theta=bad)
    with pytest.raises(KeyError, match="corners"):
        loss(out, {k: v for k, v in b.items() if k != "corners"})
    with pytest.raises(ValueError, match="loss name"):
        create_loss("nope")
    assert list_losses() == ["essential", "multifaceted"]


def test_losses_backpropagate_through_the_heads() -> None:
    b = _batch()
    raw = torch.zeros(4, 9, dtype=torch.float64, requires_grad=True)
    heads = {
        k: torch.zeros(4, n, dtype=torch.float64, requires_grad=True)
        for k, n in (("centre", 2), ("size", 2), ("trans", 3))
    }
    out = {**heads, "rot_raw": raw, "R_delta": rotation_from_raw(raw)}
    for loss in (EssentialLoss(0.3), create_loss("multifaceted", **_conf("loss", "multifaceted"))):
        total = loss.weighted_sum(loss(out, b))
        grads = torch.autograd.grad(total, [raw, *heads.values()], retain_graph=True)
        assert all(torch.isfinite(gr).all() and gr.abs().sum() > 0 for gr in grads)


class _Tiny(nn.Module):
    def __init__(self, n_tasks: int) -> None:
        super().__init__()
        self.shared = nn.Sequential(nn.Linear(3, 8), nn.Tanh(), nn.Linear(8, 8))
        self.heads = nn.ModuleList(nn.Linear(8, 1) for _ in range(n_tasks))

    def forward(self, x: torch.Tensor) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        feat = self.shared(x)
        losses = {f"task{i}": (h(feat) - i).abs().mean() for i, h in enumerate(self.heads)}
        return losses, feat


_NAMES = [n for n in list_balancers() if n != "nashmtl" or _has_cvxpy()]


@pytest.mark.parametrize("use_features", [True, False])
@pytest.mark.parametrize("n_tasks", [2, 4])
@pytest.mark.parametrize("name", _NAMES)
def test_every_balancer_backward(name: str, n_tasks: int, use_features: bool) -> None:
    torch.manual_seed(0)
    model = _Tiny(n_tasks)
    own = {f"task{i}": 1.0 + i for i in range(n_tasks)}
    bal = create_balancer(name, n_tasks, weights=own, **_conf("balancer", name))
    shared = list(model.shared.parameters())
    heads = list(model.heads.parameters())
    for _ in range(2):  # two steps (stateful balancers)
        model.zero_grad()
        losses, feat = model(torch.randn(16, 3))
        used = bal.backward(
            losses, shared, heads if not use_features else None, feat if use_features else None
        )
        assert list(used) == list(losses)
        assert math.isfinite(bal.total(losses).item())
        for p in shared + heads:
            assert p.grad is not None and torch.isfinite(p.grad).all()
        assert any(p.grad.abs().sum() > 0 for p in shared)
        bal.epoch_end()
    if name != "nashmtl":
        assert all(math.isfinite(w) for w in used.values())


@pytest.mark.parametrize("name", [n for n in _NAMES if n in ("upgrad", "dualproj", "imtlg")])
def test_gradient_balancers_step_under_bf16_autocast(name: str) -> None:
    """The training step runs the network under bf16 autocast; the balancer's backward is
    called inside it and must still aggregate (the Gramian in the parameters' fp32)."""
    torch.manual_seed(0)
    model = _Tiny(2)
    bal = create_balancer(name, 2, **_conf("balancer", name))
    shared = list(model.shared.parameters())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        losses, feat = model(torch.randn(16, 3))
        bal.backward(losses, shared, list(model.heads.parameters()))
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in shared)
    assert all(p.grad.dtype == torch.float32 for p in shared)


def test_fixed_weights_are_the_loss_weights() -> None:
    losses = {"bbox": torch.tensor(2.0, requires_grad=True), "pose": torch.tensor(3.0)}
    bal = create_balancer("fixed", 2, weights={"bbox": 0.3, "pose": 0.7})
    assert bal.backward(losses) == pytest.approx({"bbox": 0.3, "pose": 0.7})
    assert bal.total(losses).item() == pytest.approx(0.3 * 2 + 0.7 * 3)
    assert losses["bbox"].grad.item() == pytest.approx(0.3)
    assert not bal.is_gradient_method and create_balancer("cagrad", 2, c=0.4).is_gradient_method


def test_rlw_weights_sum_to_one_and_change() -> None:
    torch.manual_seed(0)
    bal = create_balancer("rlw", 3)
    draws = []
    for _ in range(3):
        losses = {k: torch.tensor(1.0, requires_grad=True) for k in "abc"}
        used = bal.backward(losses)
        assert sum(used.values()) == pytest.approx(1.0)
        assert all(w > 0 for w in used.values())
        assert losses["a"].grad.item() == pytest.approx(used["a"])
        draws.append(tuple(used.values()))
    assert len(set(draws)) == 3
    # with the loss's own weights: effective weight = lambda_i * w_i
    bal = create_balancer("rlw", 2, weights={"a": 2.0, "b": 0.0})
    used = bal.backward({"a": torch.tensor(1.0, requires_grad=True), "b": torch.tensor(1.0)})
    assert used["b"] == 0.0 and 0.0 < used["a"] < 2.0


def test_uncertainty_has_learnable_log_variances() -> None:
    bal = create_balancer("uncertainty", 2)
    params = list(bal.parameters())
    assert len(params) == 1 and params[0].shape == (2,) and params[0].requires_grad
    x = torch.tensor(4.0, requires_grad=True)
    used = bal.backward({"a": x, "b": x * 0 + 1.0})
    assert used == pytest.approx({"a": 0.5, "b": 0.5})  # s = 0 -> 0.5 exp(0)
    # d/ds_i [0.5 exp(-s_i) L_i + 0.5 s_i] at s = 0 is 0.5 (1 - L_i)
    assert params[0].grad.tolist() == pytest.approx([0.5 * (1 - 4.0), 0.0])
    opt = torch.optim.SGD(params, lr=0.1)
    opt.step()
    assert bal.backward({"a": x, "b": x * 0 + 1.0})["a"] < 0.5  # large loss -> smaller weight


def test_cagrad_backends_agree_and_validation() -> None:
    torch.manual_seed(0)
    J = torch.randn(3, 20, dtype=torch.float64)
    G = J @ J.T
    from swifttrack.losses import ScipyCAGradWeighting

    w0 = ScipyCAGradWeighting(c=0.0)(G)
    assert torch.allclose(w0, torch.full((3,), 1 / 3, dtype=torch.float64))  # c=0: mean
    assert torch.isfinite(ScipyCAGradWeighting(c=0.4)(G)).all()
    if _has_cvxpy():
        from torchjd.aggregation import CAGradWeighting

        assert torch.allclose(ScipyCAGradWeighting(c=0.4)(G), CAGradWeighting(c=0.4)(G), atol=1e-4)
    with pytest.raises(ValueError, match=r"balancer\.c must be >= 0"):
        create_balancer("cagrad", 2, c=-1.0)
    with pytest.raises(ValueError, match="balancer name"):
        create_balancer("nope", 2)
    with pytest.raises(ValueError, match=r"balancer\.weights"):
        create_balancer("fixed", 2, weights={"a": 1.0})
    with pytest.raises(ValueError, match=r"unknown settings \['c'\]"):
        create_balancer("fixed", 2, c=0.4)


def test_essential_loss_with_cagrad_end_to_end() -> None:
    """The loss -> balancer path the training loop uses, on a toy network."""
    b = _batch()
    torch.manual_seed(0)
    backbone = nn.Sequential(nn.Linear(5, 16), nn.Tanh()).double()
    heads = nn.ModuleDict(
        {k: nn.Linear(16, n) for k, n in (("centre", 2), ("size", 2), ("trans", 3), ("rot_raw", 9))}
    ).double()
    feat = backbone(torch.randn(4, 5, dtype=torch.float64))
    out = {k: h(feat) for k, h in heads.items()}
    out["R_delta"] = rotation_from_raw(out["rot_raw"])
    loss = create_loss("essential", theta=0.5)
    bal = create_balancer("cagrad", 2, weights=loss.weights, c=0.4)
    used = bal.backward(loss(out, b), list(backbone.parameters()), None, feat)
    assert set(used) == {"bbox", "pose"}
    for p in [*backbone.parameters(), *heads.parameters()]:
        assert p.grad is not None and torch.isfinite(p.grad).all()


def test_upgrad_matches_torchjd_example_and_removes_conflict() -> None:
    """torchjd's quadprog projector (the torchjd[quadprog-projector] dependency)."""
    from torchjd.aggregation import UPGrad

    agg = UPGrad()
    J = torch.tensor([[-1.0, 1.0], [2.0, 4.0]])  # torchjd's jac_to_grad doc example
    assert agg(J).tolist() == pytest.approx([0.5, 2.5], abs=1e-4)
    J = torch.tensor([[1.0, 0.0], [-0.9, 0.3]], dtype=torch.float64)  # conflicting rows
    g = agg(J)
    assert bool((J @ g >= -1e-6).all())  # no task is made worse to first order


@pytest.mark.parametrize(
    "group, name", [("loss", n) for n in list_losses()] + [("balancer", n) for n in _NAMES]
)
def test_defaults_live_only_in_the_config(group: str, name: str) -> None:
    """Every setting conf/<group>/<name>.yaml holds is a required constructor argument (one
    default per number, in the config), and leaving one out names it."""
    from swifttrack.losses import BALANCERS, LOSSES

    cls = (LOSSES if group == "loss" else BALANCERS)[name]
    params = inspect.signature(cls.__init__).parameters
    settings = _conf(group, name)
    for key in settings:
        assert key in params, f"conf/{group}/{name}.yaml: {key} is no argument of {cls.__name__}"
        assert params[key].default is inspect.Parameter.empty, (
            f"{cls.__name__}({key}={params[key].default!r}) repeats conf/{group}/{name}.yaml's "
            f"{key}: {settings[key]!r}"
        )
    build = create_loss if group == "loss" else lambda n, **p: create_balancer(n, 2, **p)
    build(name, **settings)  # the config's settings are enough
    for key in settings:
        rest = {k: v for k, v in settings.items() if k != key}
        with pytest.raises(ValueError, match=rf"{group} '{name}': missing settings \['{key}'\]"):
            build(name, **rest)
