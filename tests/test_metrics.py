"""Metrics: ADD / ADD-S against a numpy transcription of bop_toolkit, IoU, accuracy, AUC."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from swifttrack.data._symmetry import symmetry_transformations
from swifttrack.geometry import axis_angle_to_rotation, box_corners_3d, random_rotation_small
from swifttrack.metrics import (
    accuracy_within,
    add,
    add_min_over_symmetries,
    add_sym,
    adi,
    auc,
    iou,
    mssd,
)


def _poses(B: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    R_gt = random_rotation_small(B, math.pi, generator=g)
    R_est = random_rotation_small(B, 0.3, generator=g) @ R_gt
    t_gt = torch.randn(B, 3, generator=g, dtype=torch.float64) * 50 + torch.tensor([0, 0, 800.0])
    t_est = t_gt + torch.randn(B, 3, generator=g, dtype=torch.float64) * 10
    return R_est, t_est, R_gt, t_gt


def _np_add(R_e, t_e, R_g, t_g, pts):  # bop_toolkit pose_error.add
    pe = (R_e @ pts.T + t_e.reshape(3, 1)).T
    pg = (R_g @ pts.T + t_g.reshape(3, 1)).T
    return np.linalg.norm(pe - pg, axis=1).mean()


def _np_adi(R_e, t_e, R_g, t_g, pts):  # bop_toolkit pose_error.adi (KD-tree -> brute force)
    pe = (R_e @ pts.T + t_e.reshape(3, 1)).T
    pg = (R_g @ pts.T + t_g.reshape(3, 1)).T
    d = np.linalg.norm(pg[:, None, :] - pe[None, :, :], axis=-1)
    return d.min(axis=1).mean()


def test_add_zero_for_identical_poses() -> None:
    R, t, _, _ = _poses(5)
    pts = torch.randn(30, 3, dtype=torch.float64) * 40
    assert torch.allclose(add(R, t, R, t, pts), torch.zeros(5, dtype=torch.float64))
    assert torch.allclose(adi(R, t, R, t, pts), torch.zeros(5, dtype=torch.float64))


def test_add_of_pure_translation_offset_is_its_norm() -> None:
    R, t, _, _ = _poses(3)
    d = torch.tensor([3.0, -4.0, 12.0], dtype=torch.float64)  # |d| = 13 mm
    pts = torch.randn(10, 3, dtype=torch.float64) * 40
    assert torch.allclose(add(R, t + d, R, t, pts), torch.full((3,), 13.0, dtype=torch.float64))


@pytest.mark.parametrize("batched_pts", [False, True])
def test_add_adi_match_numpy_bop_reference(batched_pts: bool) -> None:
    B, P = 6, 40
    R_e, t_e, R_g, t_g = _poses(B, seed=1)
    pts = (
        torch.randn(B, P, 3, dtype=torch.float64) * 60
        if batched_pts
        else (torch.randn(P, 3, dtype=torch.float64) * 60)
    )
    e_add, e_adi = add(R_e, t_e, R_g, t_g, pts), adi(R_e, t_e, R_g, t_g, pts)
    for b in range(B):
        p = (pts[b] if batched_pts else pts).numpy()
        args = (R_e[b].numpy(), t_e[b].numpy(), R_g[b].numpy(), t_g[b].numpy(), p)
        assert e_add[b].item() == pytest.approx(_np_add(*args), rel=1e-10)
        assert e_adi[b].item() == pytest.approx(_np_adi(*args), rel=1e-10)
    assert bool((e_adi <= e_add + 1e-9).all())


def test_add_parts_put_an_error_in_the_part_that_made_it() -> None:
    from swifttrack.metrics import add_parts

    pts = torch.tensor([[x, y, z] for x in (-50.0, 50) for y in (-30.0, 30) for z in (-20.0, 20)])
    R_gt, t_gt = torch.eye(3)[None], torch.tensor([[10.0, -5.0, 800.0]])
    deeper = add_parts(R_gt, t_gt + torch.tensor([[0.0, 0.0, 7.0]]), R_gt, t_gt, pts)
    assert deeper["z"].item() == pytest.approx(7.0) and deeper["xy"].item() == 0.0
    assert deeper["rot"].item() == 0.0
    shifted = add_parts(R_gt, t_gt + torch.tensor([[3.0, 4.0, 0.0]]), R_gt, t_gt, pts)
    assert shifted["xy"].item() == pytest.approx(5.0) and shifted["z"].item() == 0.0
    turned = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])[None]
    rot = add_parts(turned, t_gt, R_gt, t_gt, pts)
    assert rot["rot"].item() > 0 and rot["xy"].item() == rot["z"].item() == 0.0
    single = add_parts(turned[0], t_gt[0], R_gt[0], t_gt[0], pts)
    assert single["rot"].dim() == 0 and single["rot"].item() == pytest.approx(rot["rot"].item())


def test_numpy_inputs_and_unbatched_call() -> None:
    R_e, t_e, R_g, t_g = (a[0].numpy() for a in _poses(1, seed=2))
    pts = np.random.default_rng(0).normal(size=(20, 3)) * 30
    e = add(R_e, t_e, R_g, t_g, pts)
    assert e.dim() == 0 and e.item() == pytest.approx(_np_add(R_e, t_e, R_g, t_g, pts))
    assert adi(R_e, t_e, R_g, t_g, pts).item() == pytest.approx(_np_adi(R_e, t_e, R_g, t_g, pts))


def test_adi_invariant_to_box_symmetry_and_add_sym() -> None:
    corners = box_corners_3d(
        torch.tensor([[-30.0, -20.0, -50.0]], dtype=torch.float64),
        torch.tensor([[60.0, 40.0, 100.0]], dtype=torch.float64),
    )[0]  # (8, 3), centred box: symmetric under 180 deg about z
    _, _, R_gt, t_gt = _poses(2, seed=3)
    flip = axis_angle_to_rotation(torch.tensor([0.0, 0.0, math.pi], dtype=torch.float64))
    R_est = R_gt @ flip  # same box, different correspondences
    e_adi = adi(R_est, t_gt, R_gt, t_gt, corners)
    e_add = add(R_est, t_gt, R_gt, t_gt, corners)
    assert torch.allclose(e_adi, torch.zeros(2, dtype=torch.float64), atol=1e-9)
    assert bool((e_add > 10).all())
    sym = torch.tensor([True, False])
    e = add_sym(R_est, t_gt, R_gt, t_gt, corners, sym)
    assert e[0].item() == pytest.approx(e_adi[0].item(), abs=1e-9)
    assert e[1].item() == pytest.approx(e_add[1].item())


def _np_mssd(R_e, t_e, R_g, t_g, pts, syms):  # bop_toolkit pose_error.mssd
    pe = (R_e @ pts.T + t_e.reshape(3, 1)).T
    es = []
    for R_s, t_s in zip(*syms):
        pg = ((R_g @ R_s) @ pts.T + (R_g @ t_s + t_g).reshape(3, 1)).T
        es.append(np.linalg.norm(pe - pg, axis=1).max())
    return min(es)


def test_symmetry_aware_errors_are_zero_for_a_listed_symmetry() -> None:
    pts = torch.randn(40, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 30
    flip = np.array([[-1, 0, 0, 5], [0, -1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])  # about x=2.5
    R_s, t_s = symmetry_transformations(flip[None], np.zeros((0, 3)), np.zeros((0, 3)))
    _, _, R_gt, t_gt = _poses(3, seed=4)
    R_est = R_gt @ torch.from_numpy(R_s[1])
    t_est = (R_gt @ torch.from_numpy(t_s[1])) + t_gt  # (3, 3) @ (3,) -> (B, 3)
    zero = torch.zeros(3, dtype=torch.float64)
    assert torch.allclose(add_min_over_symmetries(R_est, t_est, R_gt, t_gt, pts, R_s, t_s), zero)
    assert torch.allclose(mssd(R_est, t_est, R_gt, t_gt, pts, R_s, t_s), zero)
    assert bool((add(R_est, t_est, R_gt, t_gt, pts) > 10).all())
    only_identity = add_min_over_symmetries(R_est, t_est, R_gt, t_gt, pts, R_s[:1], t_s[:1])
    assert torch.allclose(only_identity, add(R_est, t_est, R_gt, t_gt, pts))


def test_continuous_symmetry_and_mssd_against_bop_toolkit() -> None:
    pts = torch.randn(25, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(2)) * 30
    axis, offset = np.array([[0.0, 0.6, 0.8]]), np.array([[3.0, 0.0, 0.0]])
    R_s, t_s = symmetry_transformations(np.zeros((0, 4, 4)), axis, offset, 0.05)
    R_est, t_est, R_gt, t_gt = _poses(4, seed=5)
    e = mssd(R_est, t_est, R_gt, t_gt, pts, R_s, t_s)
    for b in range(4):
        args = [a[b].numpy() for a in (R_est, t_est, R_gt, t_gt)]
        assert e[b].item() == pytest.approx(_np_mssd(*args, pts.numpy(), (R_s, t_s)), rel=1e-10)
    # Turned about the axis by an angle between two samples: within the sampling step.
    turn = axis_angle_to_rotation(torch.from_numpy(axis[0] * 1.234))  # (3, 3), 1.234 rad
    R_sym = R_gt @ turn
    t_sym = R_gt @ (torch.from_numpy(offset[0]) - turn @ torch.from_numpy(offset[0])) + t_gt
    diameter = float(torch.pdist(pts).max())
    e_sym = add_min_over_symmetries(R_sym, t_sym, R_gt, t_gt, pts, R_s, t_s)
    assert bool((e_sym < 0.05 * diameter).all())
    assert bool((add(R_sym, t_sym, R_gt, t_gt, pts) > 0.2 * diameter).all())


def test_iou() -> None:
    a = torch.tensor([[0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 10.0, 10.0]])
    b = torch.tensor([[0.0, 0.0, 10.0, 10.0], [20.0, 20.0, 30.0, 30.0], [5.0, 0.0, 15.0, 10.0]])
    out = iou(a, b)
    assert out.tolist() == pytest.approx([1.0, 0.0, 50.0 / 150.0])
    assert iou(np.array([0.0, 0.0, 2.0, 2.0]), np.array([1.0, 1.0, 3.0, 3.0])).item() == (
        pytest.approx(1.0 / 7.0)
    )
    assert iou(torch.zeros(1, 4), torch.zeros(1, 4)).item() == 0.0  # empty union


def test_accuracy_within() -> None:
    e = torch.tensor([1.0, 9.9, 10.0, 50.0])
    assert accuracy_within(e, 100.0) == pytest.approx(0.5)
    assert accuracy_within(e, torch.tensor([100.0, 100.0, 200.0, 1000.0])) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="frac"):
        accuracy_within(e, 100.0, frac=0.0)


def test_auc() -> None:
    assert auc(torch.zeros(10)) == pytest.approx(1.0)
    assert auc(torch.zeros(10), n_steps=1000) == pytest.approx(1.0)
    assert auc(torch.full((10,), 100.5)) == 0.0
    assert auc(torch.full((10,), 250.0), n_steps=1000) == 0.0
    rng = np.random.default_rng(0)
    e = rng.uniform(0, 150, size=2000)
    exact = np.mean(np.clip(100.0 - e, 0, None)) / 100.0  # area of the empirical curve
    assert auc(e) == pytest.approx(exact, abs=1.0 / len(e))
    assert auc(e, n_steps=1000) == pytest.approx(exact, abs=2e-3)
    with pytest.raises(ValueError, match="max_threshold_mm"):
        auc(e, max_threshold_mm=0.0)
