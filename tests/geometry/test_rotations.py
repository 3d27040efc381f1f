"""Op tests for monodiff9d.geometry.rotations (numpy and torch, batched)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from geometry_helpers import BACKENDS, assert_type_preserved, rz, to_backend, to_numpy
from geometry_helpers import tol as _tol
from scipy.spatial.transform import Rotation

from monodiff9d.geometry import (
    geodesic_angle,
    matrix_to_rotation_6d,
    project_to_so3,
    random_rotations,
    rotation_6d_to_matrix,
    rotation_about_axis,
    rotation_about_y,
    y_axis_angle,
)
from monodiff9d.geometry.rotations import axis_angle_between


def tol(backend: str) -> float:
    return _tol(backend)


def rx(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def assert_so3(R: np.ndarray, atol: float = 1e-9) -> None:
    R = to_numpy(R)
    eye = np.broadcast_to(np.eye(3), R.shape)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), eye, atol=atol)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=atol)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


# --------------------------------------------------------------------------------------------
# Known values
# --------------------------------------------------------------------------------------------


def test_rotation_about_y_matches_nocs_matrix():
    for theta in [0.0, 0.3, math.pi / 2, 2.0, -1.1, math.pi]:
        c, s = math.cos(theta), math.sin(theta)
        expected = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        np.testing.assert_allclose(rotation_about_y(theta), expected, atol=1e-15)
    # Rotating +z by +90° about y gives +x (right-handed).
    np.testing.assert_allclose(rotation_about_y(math.pi / 2) @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], atol=1e-15)


def test_rotation_about_y_batched():
    thetas = np.linspace(-3.0, 3.0, 12).reshape(3, 4)
    R = rotation_about_y(thetas)
    assert R.shape == (3, 4, 3, 3)
    assert R.dtype == np.float64
    for idx in np.ndindex(3, 4):
        np.testing.assert_allclose(R[idx], rotation_about_y(float(thetas[idx])), atol=1e-15)


def test_rotation_about_axis_matches_scipy(rng):
    axes = rng.standard_normal((50, 3)) * rng.uniform(0.1, 5.0, (50, 1))  # not unit: it must normalise
    angles = rng.uniform(-math.pi, math.pi, 50)
    R = rotation_about_axis(axes, angles)
    unit = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    expected = Rotation.from_rotvec(unit * angles[:, None]).as_matrix()
    np.testing.assert_allclose(R, expected, atol=1e-12)
    np.testing.assert_allclose(rotation_about_axis([0.0, 0.0, 1.0], math.pi / 2), rz(math.pi / 2), atol=1e-15)
    np.testing.assert_allclose(rotation_about_axis([0.0, 1.0, 0.0], 0.7), rotation_about_y(0.7), atol=1e-15)


@pytest.mark.parametrize("backend", BACKENDS)
def test_geodesic_angle_known_values(backend):
    eye = to_backend(np.eye(3), backend)
    a = geodesic_angle(to_backend(rz(math.pi / 2), backend), eye)
    assert_type_preserved(a, backend)
    assert float(a) == pytest.approx(math.pi / 2, abs=tol(backend))
    assert float(geodesic_angle(to_backend(rx(math.pi), backend), eye)) == pytest.approx(math.pi, abs=1e-3)
    assert float(geodesic_angle(to_backend(rx(0.25), backend), eye)) == pytest.approx(0.25, abs=tol(backend))
    # Exactly zero for the identity against itself.
    assert float(geodesic_angle(eye, eye)) == 0.0


def test_random_rotations_are_uniform_rotations():
    R = random_rotations(20000, np.random.default_rng(7))
    assert R.shape == (20000, 3, 3)
    assert R.dtype == np.float64
    assert_so3(R)
    # Haar measure on SO(3): every entry has mean 0 and variance 1/3; tr(R) has mean 0.
    assert np.abs(R.mean(0)).max() < 0.03
    np.testing.assert_allclose((R**2).mean(0), 1.0 / 3.0, atol=0.02)
    # Angle distribution of uniform rotations: P(angle <= a) = (a - sin a) / pi.
    ang = np.sort(geodesic_angle(R, np.eye(3)))
    cdf = (ang - np.sin(ang)) / math.pi
    ecdf = np.arange(1, ang.size + 1) / ang.size
    assert np.abs(cdf - ecdf).max() < 0.02  # Kolmogorov-Smirnov, 1.36/sqrt(n) ~ 0.0096 at 5%
    # Seeded: reproducible.
    np.testing.assert_array_equal(
        random_rotations(5, np.random.default_rng(3)), random_rotations(5, np.random.default_rng(3))
    )


# --------------------------------------------------------------------------------------------
# 6D representation
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
def test_6d_roundtrip_random_rotations(backend, rng):
    R = random_rotations(64, rng).reshape(4, 16, 3, 3)
    Rb = to_backend(R, backend)
    d6 = matrix_to_rotation_6d(Rb)
    assert_type_preserved(d6, backend)
    assert tuple(d6.shape) == (4, 16, 6)
    # pytorch3d's convention: the 6D vector is the first row followed by the second row.
    np.testing.assert_array_equal(to_numpy(d6)[..., :3], to_numpy(Rb)[..., 0, :])
    np.testing.assert_array_equal(to_numpy(d6)[..., 3:], to_numpy(Rb)[..., 1, :])
    back = rotation_6d_to_matrix(d6)
    assert_type_preserved(back, backend)
    assert tuple(back.shape) == (4, 16, 3, 3)
    np.testing.assert_allclose(to_numpy(back), R, atol=10 * tol(backend))


def test_6d_known_value():
    d6 = np.array([2.0, 0.0, 0.0, 1.0, 3.0, 0.0])  # a1 along x, a2 in the x-y plane
    np.testing.assert_allclose(rotation_6d_to_matrix(d6), np.eye(3), atol=1e-15)
    d6 = np.array([0.0, -1.0, 0.0, 1.0, 0.0, 0.0])  # the first two rows of a 90° turn about z
    np.testing.assert_allclose(rotation_6d_to_matrix(d6), rz(math.pi / 2), atol=1e-15)
    np.testing.assert_allclose(matrix_to_rotation_6d(rz(math.pi / 2)), d6, atol=1e-15)


def test_6d_is_a_copy():
    R = np.eye(3)
    d6 = matrix_to_rotation_6d(R)
    d6[0] = 5.0
    assert R[0, 0] == 1.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_6d_to_matrix_gram_schmidt_on_arbitrary_inputs(backend, rng):
    d6 = rng.standard_normal((3, 7, 6)) * 3.0
    R = rotation_6d_to_matrix(to_backend(d6, backend))
    assert_type_preserved(R, backend)
    Rn = to_numpy(R)
    assert_so3(Rn, atol=10 * tol(backend))
    a1, a2 = d6[..., :3], d6[..., 3:]
    # First row is a1 normalised; the second lies in span(a1, a2), on a2's side of a1 (rows, as pytorch3d).
    np.testing.assert_allclose(Rn[..., 0, :], a1 / np.linalg.norm(a1, axis=-1, keepdims=True), atol=10 * tol(backend))
    np.testing.assert_allclose(np.einsum("...i,...i->...", Rn[..., 2, :], a2), 0.0, atol=1e-4)
    assert np.all(np.einsum("...i,...i->...", Rn[..., 1, :], a2) > 0)
    # Invariant to positive rescaling of each half.
    scaled = np.concatenate([a1 * 5.0, a2 * 0.2], axis=-1)
    np.testing.assert_allclose(to_numpy(rotation_6d_to_matrix(to_backend(scaled, backend))), Rn, atol=10 * tol(backend))


def test_6d_integer_input_becomes_float64():
    R = rotation_6d_to_matrix(np.array([1, 0, 0, 0, 1, 0]))
    assert R.dtype == np.float64
    np.testing.assert_array_equal(R, np.eye(3))


def test_6d_shape_errors():
    with pytest.raises(ValueError, match=r"d6: expected shape \(\.\.\., 6\)"):
        rotation_6d_to_matrix(np.zeros((4, 5)))
    with pytest.raises(ValueError, match=r"R: expected shape \(\.\.\., 3, 3\)"):
        matrix_to_rotation_6d(np.zeros((4, 3, 2)))
    with pytest.raises(ValueError, match="M: expected shape"):
        project_to_so3(torch.zeros(2, 4))
    with pytest.raises(ValueError, match="R2: expected shape"):
        geodesic_angle(np.eye(3), np.eye(4))
    with pytest.raises(ValueError, match="formula"):
        geodesic_angle(np.eye(3), np.eye(3), formula="atan2")  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------
# project_to_so3
# --------------------------------------------------------------------------------------------


def nearest_rotation_scipy(M: np.ndarray) -> np.ndarray:
    """Nearest rotation via scipy's Kabsch: with a_i = M e_i and b_i = e_i, B = sum a_i b_i^T = M."""
    rot, _ = Rotation.align_vectors(M.T, np.eye(3))
    return rot.as_matrix()


@pytest.mark.parametrize("backend", BACKENDS)
def test_project_to_so3_random_matrices(backend, rng):
    M = rng.standard_normal((5, 8, 3, 3))
    out = project_to_so3(to_backend(M, backend))
    assert_type_preserved(out, backend)
    assert tuple(out.shape) == (5, 8, 3, 3)
    assert_so3(out, atol=10 * tol(backend))
    # About half of Gaussian matrices have det < 0: both branches are exercised.
    assert 0 < np.sum(np.linalg.det(M) < 0) < M.shape[0] * M.shape[1]
    on = to_numpy(out)
    for idx in np.ndindex(5, 8):
        np.testing.assert_allclose(on[idx], nearest_rotation_scipy(M[idx]), atol=1e-4 if backend == "torch32" else 1e-8)


def test_project_to_so3_reflections(rng):
    R = random_rotations(20, rng)
    Q = random_rotations(20, rng)
    # Orthogonal reflections (det -1): every optimum is at Frobenius distance 2 (tr(P^T M) <= 1).
    refl = R @ np.diag([1.0, 1.0, -1.0])
    assert np.allclose(np.linalg.det(refl), -1.0)
    out = project_to_so3(refl)
    assert_so3(out)
    np.testing.assert_allclose(np.linalg.norm(out - refl, axis=(-1, -2)), 2.0, atol=1e-9)
    # Non-orthogonal det < 0 matrices with distinct singular values: unique optimum, compare with scipy.
    M = R @ np.diag([3.0, 2.0, -0.5]) @ np.swapaxes(Q, -1, -2)
    assert np.all(np.linalg.det(M) < 0)
    out = project_to_so3(M)
    assert_so3(out)
    for i in range(20):
        np.testing.assert_allclose(out[i], nearest_rotation_scipy(M[i]), atol=1e-8)
    # The unconstrained (orthogonal) polar factor would be a reflection; the result must differ from it.
    U, _, Vh = np.linalg.svd(M)
    assert not np.allclose(out, U @ Vh, atol=1e-3)
    # -I: every rotation by pi is equally near, but the output must still be a rotation.
    assert_so3(project_to_so3(-np.eye(3)))
    np.testing.assert_allclose(np.linalg.norm(project_to_so3(-np.eye(3)) + np.eye(3)), 2.0, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_project_to_so3_near_singular(backend, rng):
    u, v = rng.standard_normal((2, 6, 3))
    rank1 = u[:, :, None] * v[:, None, :]
    R = random_rotations(6, rng)
    Q = random_rotations(6, rng)
    rank2 = R @ Q @ np.diag([2.0, 0.5, 0.0]) @ np.swapaxes(Q, -1, -2)  # polar factor R, rank 2
    mats = np.concatenate([rank1, rank1 + 1e-9 * rng.standard_normal((6, 3, 3)), rank2, np.zeros((1, 3, 3))])
    out = project_to_so3(to_backend(mats, backend))
    assert not np.any(np.isnan(to_numpy(out)))
    assert_so3(out, atol=10 * tol(backend))
    # Rank 2 still has a unique nearest rotation in SO(3): the polar factor R.
    if backend != "torch32":
        np.testing.assert_allclose(to_numpy(out)[12:18], R, atol=1e-8)


@pytest.mark.parametrize("backend", BACKENDS)
def test_project_to_so3_idempotent_on_rotations(backend, rng):
    R = to_backend(random_rotations(30, rng), backend)
    once = project_to_so3(R)
    np.testing.assert_allclose(to_numpy(once), to_numpy(R), atol=10 * tol(backend))
    np.testing.assert_allclose(to_numpy(project_to_so3(once)), to_numpy(once), atol=10 * tol(backend))


def test_project_to_so3_is_nearest_bruteforce(rng):
    cands = random_rotations(20000, rng)
    for _ in range(5):
        M = rng.standard_normal((3, 3))
        P = project_to_so3(M)
        best = np.linalg.norm(P - M)
        others = np.linalg.norm(cands - M, axis=(-1, -2))
        assert best <= others.min() + 1e-12
        # Small perturbations of the optimum along the manifold are never closer.
        pert = P @ rotation_about_axis(rng.standard_normal((100, 3)), rng.uniform(1e-3, 0.1, 100))
        assert best <= np.linalg.norm(pert - M, axis=(-1, -2)).min()


def test_project_to_so3_numpy_torch_agree(rng):
    M = rng.standard_normal((10, 3, 3))
    np.testing.assert_allclose(project_to_so3(torch.as_tensor(M)).numpy(), project_to_so3(M), atol=1e-10)


# --------------------------------------------------------------------------------------------
# geodesic_angle
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
def test_geodesic_angle_matches_scipy_and_is_symmetric(backend, rng):
    R1 = random_rotations(200, rng).reshape(10, 20, 3, 3)
    R2 = random_rotations(200, rng).reshape(10, 20, 3, 3)
    a12 = geodesic_angle(to_backend(R1, backend), to_backend(R2, backend))
    a21 = geodesic_angle(to_backend(R2, backend), to_backend(R1, backend))
    assert_type_preserved(a12, backend)
    assert tuple(a12.shape) == (10, 20)
    rel = Rotation.from_matrix(R1.reshape(-1, 3, 3)) * Rotation.from_matrix(R2.reshape(-1, 3, 3)).inv()
    expected = rel.magnitude().reshape(10, 20)
    # acos is ill-conditioned near pi: float32 loses precision there.
    np.testing.assert_allclose(to_numpy(a12), expected, atol=2e-3 if backend == "torch32" else 1e-6)
    np.testing.assert_allclose(to_numpy(a12), to_numpy(a21), atol=tol(backend))
    assert np.all((to_numpy(a12) >= 0) & (to_numpy(a12) <= math.pi))


def test_geodesic_angle_broadcasts(rng):
    R = random_rotations(6, rng)
    a = geodesic_angle(R.reshape(2, 3, 3, 3), np.eye(3))
    assert a.shape == (2, 3)
    np.testing.assert_allclose(a.ravel(), Rotation.from_matrix(R).magnitude(), atol=1e-7)


@pytest.mark.parametrize("backend", BACKENDS)
def test_geodesic_angle_clamped_never_nan(backend, rng):
    R = random_rotations(500, rng)
    Rb = to_backend(R, backend)
    a = to_numpy(geodesic_angle(Rb, Rb))
    assert not np.any(np.isnan(a))
    assert np.all(a >= 0)
    assert a.max() < (1e-3 if backend == "torch32" else 1e-6)
    # A cosine above 1 (here by a scale of 1 + 1e-6) must clamp to exactly 0, never NaN.
    a = to_numpy(geodesic_angle(Rb * (1 + 1e-6), Rb))
    assert not np.any(np.isnan(a))
    np.testing.assert_array_equal(a, 0.0)
    # Below -1 (pi rotations, slightly inflated) clamps to exactly pi.
    half_turn = to_backend(rx(math.pi) * (1 + 1e-5), backend)
    a = float(geodesic_angle(half_turn, to_backend(np.eye(3) * (1 + 1e-5), backend)))
    assert a == pytest.approx(math.pi, abs=1e-6)


def test_geodesic_angle_gradcheck():
    gen = torch.Generator().manual_seed(0)
    d6a = torch.randn(4, 6, dtype=torch.float64, generator=gen, requires_grad=True)
    d6b = torch.randn(4, 6, dtype=torch.float64, generator=gen, requires_grad=True)
    ang = geodesic_angle(rotation_6d_to_matrix(d6a), rotation_6d_to_matrix(d6b)).detach()
    assert torch.all((ang > 0.1) & (ang < math.pi - 0.1)), "test inputs must stay away from 0 and pi"
    assert torch.autograd.gradcheck(rotation_6d_to_matrix, (d6a,))
    assert torch.autograd.gradcheck(
        lambda a, b: geodesic_angle(rotation_6d_to_matrix(a), rotation_6d_to_matrix(b)), (d6a, d6b)
    )
    R1 = rotation_6d_to_matrix(d6a).detach().requires_grad_(True)
    R2 = rotation_6d_to_matrix(d6b).detach().requires_grad_(True)
    assert torch.autograd.gradcheck(geodesic_angle, (R1, R2))


@pytest.mark.parametrize("backend", BACKENDS)
def test_chord_formulas_match_acos_and_are_exact_at_zero(backend, rng):
    A, B = to_backend(random_rotations(50, rng), backend), to_backend(random_rotations(50, rng), backend)
    atol = 1e-3 if backend == "torch32" else 1e-7
    for f in (geodesic_angle, y_axis_angle):
        chord = f(A, B, formula="chord")
        assert_type_preserved(chord, backend)
        np.testing.assert_allclose(to_numpy(chord), to_numpy(f(A, B)), atol=atol, rtol=0)
    A32 = to_backend(random_rotations(50, rng), "torch32")
    assert torch.all(geodesic_angle(A32, A32, formula="chord") == 0)
    assert torch.all(y_axis_angle(A32, A32, formula="chord") == 0)
    assert geodesic_angle(A32, A32).max() > 0  # what the chord form is for: acos resolves ~0.02° near 0


def test_project_to_so3_gradcheck():
    M = torch.randn(3, 3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1), requires_grad=True)
    assert torch.autograd.gradcheck(project_to_so3, (M,))


# --------------------------------------------------------------------------------------------
# y_axis_angle
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
def test_y_axis_angle_invariant_to_object_y_rotations(backend, rng):
    R1 = random_rotations(40, rng)
    R2 = random_rotations(40, rng)
    base = to_numpy(y_axis_angle(to_backend(R1, backend), to_backend(R2, backend)))
    Ya = rotation_about_y(rng.uniform(-math.pi, math.pi, 40))
    Yb = rotation_about_y(rng.uniform(-math.pi, math.pi, 40))
    out = y_axis_angle(to_backend(R1 @ Ya, backend), to_backend(R2 @ Yb, backend))
    assert_type_preserved(out, backend)
    np.testing.assert_allclose(to_numpy(out), base, atol=1e-3 if backend == "torch32" else 1e-7)
    # ...while the full geodesic angle does change.
    full = geodesic_angle(R1, R1 @ Ya)
    assert np.all(y_axis_angle(R1, R1 @ Ya) < 1e-6)
    assert full.max() > 1.0


def test_y_axis_angle_known_values(rng):
    R = random_rotations(10, rng)
    for theta in [0.2, 1.0, math.pi / 2, 2.5]:
        # Tilting the object about its x axis by theta tilts its y axis by theta.
        np.testing.assert_allclose(y_axis_angle(R, R @ rx(theta)), theta, atol=1e-7)
    np.testing.assert_allclose(y_axis_angle(np.eye(3), rx(math.pi)), math.pi, atol=1e-7)
    assert y_axis_angle(np.eye(3), np.eye(3)) == 0.0


def test_axis_angle_between_clamped():
    v = np.array([[1.0, 2.0, 3.0], [0.3, -0.1, 0.7]])
    a = axis_angle_between(v, v * 7.0)
    assert not np.any(np.isnan(a))
    np.testing.assert_allclose(a, 0.0, atol=1e-7)
    np.testing.assert_allclose(axis_angle_between(v, -v), math.pi, atol=1e-7)
    t = torch.tensor([[1.0, 1.0, 0.0]], dtype=torch.float32)
    assert not torch.isnan(axis_angle_between(t, t)).any()
