"""Geometry: Cayley, DeepIM translation, boxes; checked against scipy's Rotation."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from swifttrack import geometry as G


def _rand_rotations(n: int, seed: int = 0) -> torch.Tensor:
    return torch.from_numpy(Rotation.random(n, random_state=seed).as_matrix())


def test_axis_angle_matches_scipy():
    rv = np.random.default_rng(0).normal(size=(64, 3))
    ours = G.axis_angle_to_rotation(torch.from_numpy(rv)).numpy()
    np.testing.assert_allclose(ours, Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)


def test_rotation_from_raw_is_proper_rotation():
    raw = torch.randn(128, 9, dtype=torch.float64) * 3
    R = G.rotation_from_raw(raw)
    eye = torch.eye(3, dtype=torch.float64).expand_as(R)
    assert torch.allclose(R @ R.transpose(-1, -2), eye, atol=1e-10)
    assert torch.allclose(torch.linalg.det(R), torch.ones(128, dtype=torch.float64), atol=1e-10)
    assert torch.allclose(G.rotation_from_raw(torch.zeros(1, 9)), torch.eye(3)[None])


def test_cayley_round_trip_and_self_inverse():
    R = _rand_rotations(200, seed=1)
    R = R[G.rotation_angle(R) < 3.0]  # the correspondence excludes angles of pi
    raw = G.raw_from_rotation(R)
    A = raw.reshape(-1, 3, 3)
    assert torch.allclose(A, -A.transpose(-1, -2), atol=1e-10)  # skew-symmetric
    assert torch.allclose(G.rotation_from_raw(raw), R, atol=1e-9)
    assert torch.allclose(G.cayley(G.cayley(R)), R, atol=1e-9)


def test_closed_form_cayley_equals_the_solve():
    g = torch.Generator().manual_seed(3)
    a = torch.randn(300, 3, generator=g, dtype=torch.float64) * 2.0
    np.testing.assert_allclose(G.cayley_skew(a), G.cayley(G.skew(a)), rtol=0, atol=1e-12)
    raw = torch.randn(300, 9, generator=g, dtype=torch.float64)
    M = raw.reshape(-1, 3, 3)
    np.testing.assert_allclose(
        G.rotation_from_raw(raw), G.cayley(0.5 * (M - M.transpose(-1, -2))), rtol=0, atol=1e-12
    )


def test_cayley_matches_gnomonic_projection():
    # For R with quaternion (w, v), the Cayley parameter vector is -v / w (gnomonic map).
    R = _rand_rotations(50, seed=2)
    q = Rotation.from_matrix(R.numpy()).as_quat()  # x, y, z, w
    A = G.cayley(R).numpy()
    vec = np.stack([A[:, 2, 1], A[:, 0, 2], A[:, 1, 0]], axis=-1)
    np.testing.assert_allclose(vec, -q[:, :3] / q[:, 3:4], rtol=1e-7, atol=1e-9)


def test_rotation_from_raw_gradcheck():
    raw = torch.randn(4, 9, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(G.rotation_from_raw, (raw,))


@pytest.mark.parametrize("max_deg", [0.5, 2.0, 20.0])
def test_random_rotation_small_respects_bound(max_deg):
    g = torch.Generator().manual_seed(0)
    R = G.random_rotation_small(1000, np.deg2rad(max_deg), generator=g)
    ang = np.rad2deg(G.rotation_angle(R).numpy())
    assert ang.max() <= max_deg + 1e-9
    assert ang.max() > 0.8 * max_deg  # the bound is actually reached, not a tiny rotation
    np.testing.assert_allclose(np.linalg.det(R.numpy()), 1.0, atol=1e-12)


def test_translation_encode_decode_identity():
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1]]).double()
    K = K.expand(100, 3, 3)
    t_prev = torch.rand(100, 3, generator=g, dtype=torch.float64) * 200 - 100
    t_prev[:, 2] = 500 + 800 * torch.rand(100, generator=g, dtype=torch.float64)
    t_cur = t_prev + torch.randn(100, 3, generator=g, dtype=torch.float64) * 20
    v = G.encode_translation(t_prev, t_cur, K)
    assert torch.allclose(G.decode_translation(t_prev, v, K), t_cur, atol=1e-9)
    # No change decodes to t_prev bit for bit: a held pose does not drift by rounding.
    assert torch.equal(G.decode_translation(t_prev, torch.zeros_like(v), K), t_prev)
    # vx is the shift of the projected centre in pixels.
    uv_prev = G.project_points(
        torch.zeros(1, 3, dtype=torch.float64), torch.eye(3).double().expand(100, 3, 3), t_prev, K
    )[:, 0]
    uv_cur = G.project_points(
        torch.zeros(1, 3, dtype=torch.float64), torch.eye(3).double().expand(100, 3, 3), t_cur, K
    )[:, 0]
    assert torch.allclose(v[:, :2], uv_cur - uv_prev, atol=1e-9)
    assert torch.allclose(v[:, 2], torch.log(t_prev[:, 2] / t_cur[:, 2]))


def test_box_encode_decode_identity_and_formats():
    g = torch.Generator().manual_seed(0)
    prev = torch.rand(50, 4, generator=g, dtype=torch.float64) * 100 + 10
    cur = prev + torch.randn(50, 4, generator=g, dtype=torch.float64)
    crop = G.crop_box_from_box(prev, 0.5)
    assert torch.allclose(crop[:, 2:], 1.5 * prev[:, 2:])
    c, s = G.encode_box(prev, cur, crop)
    assert torch.allclose(G.decode_box(prev, c, s, crop), cur, atol=1e-9)
    xywh = G.cxcywh_to_xywh(cur)
    assert torch.allclose(G.xywh_to_cxcywh(xywh), cur)
    assert torch.allclose(G.xyxy_to_xywh(G.xywh_to_xyxy(xywh)), xywh)
    assert torch.allclose(G.cxcywh_to_xyxy(cur), G.xywh_to_xyxy(xywh))


def test_box_corners_and_projection_box():
    corners = G.box_corners_3d(torch.tensor([[-1.0, -2.0, -3.0]]), torch.tensor([[2.0, 4.0, 6.0]]))
    assert corners.shape == (1, 8, 3)
    assert torch.allclose(corners.amin(1), torch.tensor([[-1.0, -2.0, -3.0]]))
    assert torch.allclose(corners.amax(1), torch.tensor([[1.0, 2.0, 3.0]]))
    uv = torch.tensor([[[1.0, 5.0], [3.0, 2.0], [2.0, 9.0]]])
    assert torch.equal(G.box_from_points(uv), torch.tensor([[1.0, 2.0, 3.0, 9.0]]))


def test_relative_rotation_composes():
    Rp, Rc = _rand_rotations(10, 3), _rand_rotations(10, 4)
    Rd = G.relative_rotation(Rp, Rc)
    assert torch.allclose(Rd @ Rp, Rc, atol=1e-12)


def test_rotation_angle_is_exact_from_tiny_to_large_angles():
    """RoMa's Rodrigues and geodesic distance: the angle of a rotation vector comes back,
    also below 1e-7 rad where arccos((tr R - 1) / 2) rounds to 0."""
    axis = torch.tensor([[1.0, -2.0, 0.5]], dtype=torch.float64)
    axis = axis / axis.norm()
    for angle in (1e-9, 1e-8, 1e-5, 0.3, 3.0):
        R = G.axis_angle_to_rotation(axis * angle)
        ref = torch.from_numpy(Rotation.from_rotvec((axis * angle).numpy()).as_matrix())
        torch.testing.assert_close(R, ref, atol=1e-12, rtol=0)
        assert G.rotation_angle(R).item() == pytest.approx(angle, rel=1e-6), angle
