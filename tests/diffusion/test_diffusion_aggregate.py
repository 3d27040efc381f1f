"""Aggregation of pose hypotheses: known values, symmetry invariance, spreads."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from monodiff9d.diffusion import (
    aggregate_rotations,
    chordal_mean,
    frame_from_y_axis,
    mean_y_axis,
    reduce_hypotheses,
    rotation_spread_deg,
    symmetric_chordal_mean,
    symmetry_mask,
    vector_spread,
)
from monodiff9d.geometry import (
    geodesic_angle,
    random_rotations,
    rotation_about_axis,
    rotation_about_y,
)


def T(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=torch.float64)


def assert_so3(R: torch.Tensor, atol: float = 1e-9) -> None:
    eye = torch.eye(3, dtype=R.dtype).expand(R.shape)
    torch.testing.assert_close(R @ R.transpose(-1, -2), eye, atol=atol, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(R.shape[:-2], dtype=R.dtype), atol=atol, rtol=0)


def test_identical_hypotheses_zero_spread():
    R = T(random_rotations(3, np.random.default_rng(0)))  # (B=3, 3, 3)
    Rk = R[:, None].expand(3, 5, 3, 3)
    torch.testing.assert_close(chordal_mean(Rk), R)
    torch.testing.assert_close(aggregate_rotations(Rk, torch.tensor([True, False, True])), _sym_ref(R))
    assert torch.all(rotation_spread_deg(Rk, R) < 1e-6)
    R32 = Rk.float()
    assert torch.all(rotation_spread_deg(R32, chordal_mean(R32)) < 1e-3)  # float32 round-off only
    v = torch.randn(3, 1, 3, dtype=torch.float64).expand(3, 5, 3)
    assert torch.all(vector_spread(v) < 1e-12)
    torch.testing.assert_close(reduce_hypotheses(v, "median"), v[:, 0])


def _sym_ref(R: torch.Tensor) -> torch.Tensor:
    """Objects 0 and 2 symmetric: their aggregate is the canonical frame of their own y axis."""
    out = R.clone()
    for i in (0, 2):
        out[i] = frame_from_y_axis(R[i, :, 1])
    return out


@pytest.mark.parametrize("theta_deg", [5.0, 30.0, 80.0])
def test_chordal_mean_recovers_middle(theta_deg):
    rng = np.random.default_rng(1)
    mid = random_rotations(4, rng)
    axis = rng.standard_normal((4, 3))
    th = np.deg2rad(theta_deg)
    plus, minus = mid @ rotation_about_axis(axis, th), mid @ rotation_about_axis(axis, -th)
    R = T(np.stack([plus, minus], axis=1))  # (4, 2, 3, 3)
    torch.testing.assert_close(chordal_mean(R), T(mid), atol=1e-9, rtol=0)
    # ... also with the middle itself among the hypotheses, and for left-multiplied perturbations
    R3 = T(np.stack([rotation_about_axis(axis, th) @ mid, mid, rotation_about_axis(axis, -th) @ mid], axis=1))
    torch.testing.assert_close(chordal_mean(R3), T(mid), atol=1e-9, rtol=0)
    spread = rotation_spread_deg(R, T(mid))
    torch.testing.assert_close(spread, torch.full((4,), theta_deg, dtype=torch.float64), atol=1e-9, rtol=0)
    torch.testing.assert_close(geodesic_angle(R, T(mid)[:, None], formula="chord"), geodesic_angle(R, T(mid)[:, None]))


def test_chordal_mean_is_rotation_and_float32():
    R = torch.as_tensor(random_rotations(20, np.random.default_rng(2)), dtype=torch.float32).reshape(4, 5, 3, 3)
    M = chordal_mean(R)
    assert M.dtype == torch.float32 and M.shape == (4, 3, 3)
    assert_so3(M.double(), atol=1e-5)


def test_symmetric_aggregate_invariant_to_y_turns():
    rng = np.random.default_rng(3)
    base = random_rotations(6, rng)  # K = 6 hypotheses of one object, near-ish each other
    base = random_rotations(1, rng) @ rotation_about_axis(rng.standard_normal((6, 3)), rng.uniform(0, 0.4, 6))
    R = T(base)[None]  # (1, 6, 3, 3)
    turned = T(base @ rotation_about_y(rng.uniform(-np.pi, np.pi, 6)))[None]
    A, A_turned = symmetric_chordal_mean(R), symmetric_chordal_mean(turned)
    torch.testing.assert_close(A, A_turned, atol=1e-12, rtol=0)
    assert_so3(A)
    ys = R[0, :, :, 1].mean(0)
    torch.testing.assert_close(A[0, :, 1], ys / ys.norm())
    torch.testing.assert_close(mean_y_axis(turned)[0], ys / ys.norm())
    # the spread about y ignores the turns, the geodesic one does not
    sym = torch.tensor([True])
    torch.testing.assert_close(rotation_spread_deg(turned, A, sym), rotation_spread_deg(R, A, sym))
    assert rotation_spread_deg(turned, A)[0] > rotation_spread_deg(turned, A, sym)[0]
    # via aggregate_rotations and a mask mixing symmetric and asymmetric objects
    both = torch.cat([R, turned])
    out = aggregate_rotations(both, torch.tensor([True, False]))
    torch.testing.assert_close(out[0], A[0])
    torch.testing.assert_close(out[1], chordal_mean(turned)[0])


def test_symmetric_aggregate_only_y_turns_means_zero_spread():
    rng = np.random.default_rng(4)
    R0 = random_rotations(1, rng)
    R = T(R0 @ rotation_about_y(np.linspace(-3, 3, 7)))[None]
    A = aggregate_rotations(R, torch.tensor([True]))
    torch.testing.assert_close(A[0, :, 1], T(R0[0, :, 1]), atol=1e-12, rtol=0)
    assert rotation_spread_deg(R, A, torch.tensor([True]))[0] < 1e-5


def test_frame_from_y_axis_is_proper_everywhere():
    rng = np.random.default_rng(5)
    y = rng.standard_normal((500, 3))
    y = np.concatenate([y, np.eye(3), -np.eye(3), [[0.9, 0.43589, 0.0], [0.91, 0.0, 0.41461]]])
    y = T(y / np.linalg.norm(y, axis=1, keepdims=True))
    F = frame_from_y_axis(y)
    assert_so3(F, atol=1e-9)
    torch.testing.assert_close(F[..., :, 1], y)
    # an upright object (y along -camera y) gets the camera x axis as its x axis
    torch.testing.assert_close(frame_from_y_axis(T([0.0, -1.0, 0.0]))[:, 0], T([1.0, 0.0, 0.0]))


def test_mean_y_axis_degenerate_falls_back():
    R = T(np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0])]))[None]  # y axes +e_y and -e_y cancel
    torch.testing.assert_close(mean_y_axis(R)[0], T([0.0, 1.0, 0.0]))
    assert torch.isfinite(symmetric_chordal_mean(R)).all()


def test_reduce_hypotheses_known_values():
    v = T([[[1.0, 0.0], [2.0, 10.0], [4.0, 20.0], [100.0, 30.0]]])  # (1, K=4, 2)
    torch.testing.assert_close(reduce_hypotheses(v, "mean"), T([[26.75, 15.0]]))
    torch.testing.assert_close(reduce_hypotheses(v, "median"), T([[3.0, 15.0]]))  # even K: midpoint
    torch.testing.assert_close(reduce_hypotheses(v[:, :3], "median"), T([[2.0, 10.0]]))
    with pytest.raises(ValueError):
        reduce_hypotheses(v, "mode")


def test_vector_spread_known_values():
    v = T([[[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], [[0.0, 3.0, 4.0], [0.0, 3.0, 4.0]]])
    torch.testing.assert_close(vector_spread(v), T([1.0, 0.0]))
    w = T([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 3.0]]])  # mean (0,0,1): sq distances 1,1,4 -> sqrt(2)
    torch.testing.assert_close(vector_spread(w), T([np.sqrt(2.0)]))


def test_symmetry_mask():
    cats = torch.tensor([1, 2, 3, 4, 5, 6, 6])
    hv = torch.tensor([True, True, True, True, True, True, False])
    assert symmetry_mask(cats, hv).tolist() == [True, True, False, True, False, False, True]
    assert symmetry_mask(cats).tolist() == [True, True, False, True, False, False, False]  # mugs: handle assumed
    assert symmetry_mask(None) is None
    assert symmetry_mask(np.array([6]), np.array([0])).tolist() == [True]
