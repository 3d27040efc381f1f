"""Op tests for monodiff9d.geometry.camera: intrinsics, back-projection and projection."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from monodiff9d.geometry import CAMERA25, PRESETS, REAL275, Intrinsics, backproject, backproject_pixels, project

SMALL = Intrinsics(fx=10.0, fy=12.0, cx=1.5, cy=1.0, width=4, height=3)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(5)


# --------------------------------------------------------------------------------------------
# Intrinsics
# --------------------------------------------------------------------------------------------


def test_presets_values():
    assert (CAMERA25.fx, CAMERA25.fy, CAMERA25.cx, CAMERA25.cy) == (577.5, 577.5, 319.5, 239.5)
    assert (REAL275.fx, REAL275.fy, REAL275.cx, REAL275.cy) == (591.0125, 590.16775, 322.525, 244.11084)
    for cam in (CAMERA25, REAL275):
        assert (cam.width, cam.height) == (640, 480)
    assert PRESETS == {"camera25": CAMERA25, "real275": REAL275}
    np.testing.assert_array_equal(REAL275.K, [[591.0125, 0.0, 322.525], [0.0, 590.16775, 244.11084], [0.0, 0.0, 1.0]])


def test_intrinsics_frozen_and_validated():
    with pytest.raises(dataclasses.FrozenInstanceError):
        CAMERA25.fx = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="focal lengths must be positive"):
        Intrinsics(0.0, 1.0, 0.0, 0.0, 10, 10)
    with pytest.raises(ValueError, match="focal lengths must be positive"):
        Intrinsics(1.0, -1.0, 0.0, 0.0, 10, 10)
    with pytest.raises(ValueError, match="image size must be positive"):
        Intrinsics(1.0, 1.0, 0.0, 0.0, 0, 10)


@pytest.mark.parametrize("cam", [CAMERA25, REAL275, SMALL])
def test_from_matrix_roundtrip(cam):
    back = Intrinsics.from_matrix(cam.K, cam.width, cam.height)
    assert back == cam
    assert isinstance(back.fx, float)
    assert isinstance(back.width, int)
    np.testing.assert_array_equal(back.K, cam.K)


def test_from_matrix_reads_row_major_and_checks_shape():
    K = np.array([[500.0, 0.0, 300.0], [0.0, 400.0, 200.0], [0.0, 0.0, 1.0]])
    cam = Intrinsics.from_matrix(K, 600, 400)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (500.0, 400.0, 300.0, 200.0)
    with pytest.raises(ValueError, match=r"expected a \(3, 3\) matrix"):
        Intrinsics.from_matrix(np.eye(4), 600, 400)


def test_scaled_known_values():
    half = CAMERA25.scaled(0.5)
    assert (half.width, half.height) == (320, 240)
    assert (half.fx, half.fy) == (288.75, 288.75)
    # Pixel centres at integers: the image edge -0.5 stays at -0.5.
    assert (half.cx, half.cy) == (159.5, 119.5)
    aniso = SMALL.scaled(2.0, 3.0)
    assert (aniso.fx, aniso.fy, aniso.width, aniso.height) == (20.0, 36.0, 8, 9)
    assert (aniso.cx, aniso.cy) == (3.5, 4.0)
    assert CAMERA25.scaled(1.0) == CAMERA25


@pytest.mark.parametrize("sx, sy", [(0.5, 0.5), (2.0, 2.0), (0.25, 0.75), (1.5, None)])
def test_scaled_is_consistent_with_resizing_pixels(sx, sy, rng):
    """Projecting with the scaled camera lands where the resize maps the original pixel."""
    pts = rng.uniform([-0.3, -0.2, 0.5], [0.3, 0.2, 2.0], (100, 3))
    uv = project(pts, REAL275)
    scaled = REAL275.scaled(sx, sy)
    sy_ = sx if sy is None else sy
    expected = (uv + 0.5) * [sx, sy_] - 0.5
    np.testing.assert_allclose(project(pts, scaled), expected, atol=1e-9)
    # And back again.
    back = scaled.scaled(1.0 / sx, 1.0 / sy_)
    for f in ("fx", "fy", "cx", "cy"):
        assert getattr(back, f) == pytest.approx(getattr(REAL275, f), rel=1e-12)
    assert (back.width, back.height) == (640, 480)


@pytest.mark.parametrize("s", [0.5, 2.0, 0.3])
def test_scaled_backprojects_resized_pixels_to_the_same_points(s, rng):
    """An image resized by ``s`` keeps its 3D content: a resized pixel back-projected with the scaled
    camera gives the point that the original pixel gives with the original camera (what running the
    pipeline on a rescaled image with ``scaled`` intrinsics relies on)."""
    v, u = rng.integers(0, 480, 50), rng.integers(0, 640, 50)
    z = rng.uniform(0.3, 2.0, 50)
    scaled = REAL275.scaled(s)
    resized = backproject_pixels((v + 0.5) * s - 0.5, (u + 0.5) * s - 0.5, z, scaled)
    np.testing.assert_allclose(resized, backproject_pixels(v, u, z, REAL275), rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# project / backproject
# --------------------------------------------------------------------------------------------


def test_project_known_value():
    uv = project(np.array([[0.0, 0.0, 1.0], [0.1, -0.2, 2.0]]), CAMERA25)
    np.testing.assert_allclose(uv, [[319.5, 239.5], [319.5 + 577.5 * 0.05, 239.5 - 577.5 * 0.1]])
    assert project(np.zeros((2, 5, 3)) + np.array([0.0, 0.0, 1.0]), CAMERA25).shape == (2, 5, 2)


def test_backproject_known_values():
    depth = np.zeros((3, 4))
    depth[2, 3] = 2.0  # v = 2 (row), u = 3 (column)
    pts = backproject(depth, SMALL)
    np.testing.assert_allclose(pts, [[(3 - 1.5) * 2.0 / 10.0, (2 - 1.0) * 2.0 / 12.0, 2.0]])
    assert pts.dtype == np.float64


@pytest.mark.parametrize("cam", [CAMERA25, REAL275])
def test_backproject_then_project_returns_pixels(cam, rng):
    depth = rng.uniform(0.3, 3.0, (cam.height, cam.width)).astype(np.float32)
    holes = rng.random(depth.shape) < 0.3
    depth[holes] = 0.0
    pts = backproject(depth, cam)
    v, u = np.nonzero(~holes)  # row-major order, like the output
    assert pts.shape == (v.size, 3)
    np.testing.assert_allclose(project(pts, cam), np.stack([u, v], -1), atol=1e-7)
    np.testing.assert_array_equal(pts[:, 2], depth[v, u].astype(np.float64))


def test_backproject_skips_invalid_depth_and_applies_mask():
    depth = np.array(
        [
            [1.0, 0.0, np.nan, 2.0],
            [-1.0, np.inf, 3.0, 4.0],
            [5.0, 6.0, -np.inf, 7.0],
        ]
    )
    pts = backproject(depth, SMALL)
    np.testing.assert_array_equal(pts[:, 2], [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0])
    assert np.all(np.isfinite(pts))
    mask = np.array([[1, 1, 1, 0], [1, 1, 1, 1], [0, 0, 0, 0]], dtype=np.uint8)
    pts = backproject(depth, SMALL, mask)
    np.testing.assert_array_equal(pts[:, 2], [1.0, 3.0, 4.0])
    np.testing.assert_allclose(project(pts, SMALL), [[0, 0], [2, 1], [3, 1]], atol=1e-12)
    assert backproject(depth, SMALL, np.zeros((3, 4), bool)).shape == (0, 3)


def test_backproject_errors():
    with pytest.raises(ValueError, match=r"depth: map is 5x3 but the intrinsics are for 4x3"):
        backproject(np.ones((3, 5)), SMALL)
    with pytest.raises(ValueError, match=r"map is 640x480 but the intrinsics are for 4x3"):
        backproject(np.ones((480, 640)), SMALL)
    # A transposed map (H and W swapped) is a mismatch too.
    with pytest.raises(ValueError, match="intrinsics are for 640x480"):
        backproject(np.ones((640, 480)), CAMERA25)
    with pytest.raises(ValueError, match=r"mask: expected shape \(3, 4\) \(the depth map's\), got \(4, 3\)"):
        backproject(np.ones((3, 4)), SMALL, np.ones((4, 3), bool))
    with pytest.raises(ValueError, match=r"depth: expected an \(H, W\) map"):
        backproject(np.ones((3, 4, 1)), SMALL)
