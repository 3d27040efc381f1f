"""Op tests for monodiff9d.geometry.camera: intrinsics, back-projection and projection."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from monodiff9d.geometry import CAMERA25, PRESETS, REAL275, Intrinsics, backproject, backproject_pixels, project
from monodiff9d.geometry.camera import check_camera_matrix, check_pinhole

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
    with pytest.raises(ValueError, match=r"K: expected a 3x3 camera matrix .*, got shape \(4, 4\)"):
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


# --------------------------------------------------------------------------------------------
# The validator: every camera (constructor, K matrix, (fx, fy, cx, cy), resize) goes through it
# --------------------------------------------------------------------------------------------

# A portrait Wild6D camera (480x640, as tests/data/conftest.py writes the release's layout), row-major.
WILD6D = np.array([[600.0, 0.0, 236.0], [0.0, 610.0, 322.0], [0.0, 0.0, 1.0]])


def test_real_cameras_are_accepted_through_every_path():
    for cam in (REAL275, CAMERA25):
        values = (cam.fx, cam.fy, cam.cx, cam.cy)
        assert Intrinsics.from_matrix(cam.K, 640, 480) == cam
        assert Intrinsics.from_matrix(cam.K.tolist(), 640, 480) == cam  # nested lists, as JSON gives them
        assert Intrinsics.from_values(values, 640, 480) == cam
        assert Intrinsics.from_values(np.array(values), 640, 480) == cam
        assert Intrinsics.checked(*values, np.int64(640), np.int64(480), what="x") == cam
        assert check_pinhole(*values, 640, 480) == (*values, 640, 480)
    portrait = Intrinsics.from_matrix(WILD6D, 480, 640)
    assert (portrait.fx, portrait.fy, portrait.cx, portrait.cy, portrait.width, portrait.height) == (
        600.0,
        610.0,
        236.0,
        322.0,
        480,
        640,
    )
    assert check_camera_matrix(WILD6D) == (600.0, 610.0, 236.0, 322.0)
    # numpy scalars become plain floats and ints
    cam = Intrinsics(np.float32(500.0), np.float64(500.0), np.int64(320), 240, np.int32(640), 480)
    assert type(cam.fx) is float and type(cam.cx) is float and type(cam.width) is int
    # float noise of a computed matrix is not a skew
    K = REAL275.K.copy()
    K[0, 1], K[2, 0] = 1e-17, -1e-17
    assert Intrinsics.from_matrix(K, 640, 480) == REAL275


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ((True, 590.0, 322.0, 244.0, 640, 480), "Intrinsics: fx must be a number, got True"),
        ((591.0, "590", 322.0, 244.0, 640, 480), "Intrinsics: fy must be a number, got '590'"),
        ((591.0, 590.0, None, 244.0, 640, 480), "Intrinsics: cx must be a number, got None"),
        ((np.nan, 590.0, 322.0, 244.0, 640, 480), "Intrinsics: fx must be a finite number, got nan"),
        ((591.0, 590.0, 322.0, np.inf, 640, 480), "Intrinsics: cy must be a finite number, got inf"),
        ((0.0, 590.0, 322.0, 244.0, 640, 480), "Intrinsics: focal lengths must be positive, got fx=0, fy=590 px"),
        ((-591.0, 590.0, 322.0, 244.0, 640, 480), "focal lengths must be positive, got fx=-591, fy=590 px"),
        # plausible focal lengths: 0.1 to 100 times the longer side (64 to 64000 px for 640x480)
        ((1e300, 590.0, 322.0, 244.0, 640, 480), r"fx=1e\+300 px is not a plausible focal length for a 640x480 image"),
        ((591.0, 63.9, 322.0, 244.0, 640, 480), r"fy=63.9 px .* \(expected 64 to 64000 px"),
        ((591.0, 64001.0, 322.0, 244.0, 640, 480), "fy=64001 px is not a plausible focal length"),
        ((0.59, 0.59, 0.32, 0.24, 640, 480), "fx=0.59 px is not a plausible focal length"),  # metres, not pixels
        # the principal point within half an image of the border: cx in [-320.5, 959.5], cy in [-240.5, 719.5]
        ((591.0, 590.0, 1e9, 244.0, 640, 480), r"cx=1e\+09 px puts the principal point far outside the 640x480 image"),
        ((591.0, 590.0, 959.6, 244.0, 640, 480), r"expected cx in \[-320.5, 959.5\]"),
        ((591.0, 590.0, 322.0, -240.6, 640, 480), r"expected cy in \[-240.5, 719.5\]"),
        ((591.0, 590.0, 322.0, 244.0, 640.0, 480), "Intrinsics: image width must be an integer number of pixels"),
        ((591.0, 590.0, 322.0, 244.0, 640, True), "image height must be an integer number of pixels, got True"),
        ((591.0, 590.0, 322.0, 244.0, 0, 480), "Intrinsics: image size must be positive, got width 0"),
    ],
)
def test_refused_intrinsics(values, message):
    with pytest.raises(ValueError, match=message) as e:
        Intrinsics(*values)
    assert str(e.value).startswith("Intrinsics: ")
    # the same check, the argument named
    with pytest.raises(ValueError, match=message.removeprefix("Intrinsics: ")) as e:
        Intrinsics.checked(*values, what="--intrinsics")
    assert str(e.value).startswith("--intrinsics: ")


def test_bounds_are_inclusive():
    assert Intrinsics(64.0, 64000.0, -320.5, 719.5, 640, 480).fx == 64.0
    assert Intrinsics(64.0, 64.0, 959.5, -240.5, 640, 480).cx == 959.5
    # without an image size only what needs none is checked
    assert check_pinhole(1e300, 1.0, 1e9, -1e9) == (1e300, 1.0, 1e9, -1e9, None, None)
    with pytest.raises(ValueError, match="focal lengths must be positive"):
        check_pinhole(-591.0, 590.0, 322.0, 244.0, what="--intrinsics")


def _k(**entries) -> np.ndarray:
    K = REAL275.K.copy()
    for key, v in entries.items():
        K[int(key[1]), int(key[2])] = v
    return K


@pytest.mark.parametrize(
    ("K", "message"),
    [
        (REAL275.K.T, r"K: the last row must be \[0, 0, 1\], got \[322.525, 244.11084, 1.0\].*transposed"),
        (_k(k22=2.0), r"the last row must be \[0, 0, 1\], got \[0.0, 0.0, 2.0\]"),
        (_k(k21=1e-6), r"the last row must be \[0, 0, 1\]"),
        (_k(k10=3.0), r"K: K\[1, 0\] must be 0, got 3"),
        (_k(k01=0.5), r"K: K\[0, 1\] = 0.5 is a skew, which the model does not support"),
        (np.zeros((3, 3)), "K: singular matrix"),
        (_k(k11=0.0), "K: singular matrix"),  # fy = 0
        (_k(k00=-591.0125), "K: focal lengths must be positive, got fx=-591.013"),
        (_k(k02=np.nan), "K: non-finite entries"),
        (np.eye(4), r"K: expected a 3x3 camera matrix .*, got shape \(4, 4\)"),
        (np.full((3, 3), "1"), "K: expected a 3x3 matrix of numbers, got dtype <U1"),
        (REAL275.K.astype(bool), "K: expected a 3x3 matrix of numbers, got dtype bool"),
        ([[True, 0, 322.5], [0, 590.2, 244.1], [0, 0, 1]], r"K: K\[0, 0\] must be a number, got True"),
        ([[591.0, 0, 322.5], [0, 590.2, 244.1]], "K: expected a 3x3 camera matrix"),
        ([[591.0, 0, 322.5], [0, 590.2], [0, 0, 1]], "K: expected a 3x3 camera matrix"),
    ],
)
def test_refused_camera_matrices(K, message):
    with pytest.raises(ValueError, match=message) as e:
        Intrinsics.from_matrix(K, 640, 480)
    assert str(e.value).startswith("K: ")
    with pytest.raises(ValueError, match=message.removeprefix("K: ")) as e:
        Intrinsics.from_matrix(K, 640, 480, what="intrinsics.json")
    assert str(e.value).startswith("intrinsics.json: ")


def test_camera_matrix_then_size_checks():
    with pytest.raises(ValueError, match=r"K: cx=1e\+09 px puts the principal point far outside"):
        Intrinsics.from_matrix(_k(k02=1e9), 640, 480)
    with pytest.raises(ValueError, match="K: fx=1e\\+300 px is not a plausible focal length"):
        Intrinsics.from_matrix(_k(k00=1e300), 640, 480)


def test_from_values_refuses_what_is_not_four_numbers_or_a_matrix():
    with pytest.raises(ValueError, match="intrinsics: cx must be a number, got True"):
        Intrinsics.from_values((591.0, 590.0, True, 244.0), 640, 480)
    with pytest.raises(ValueError, match=r"intrinsics: expected \(fx, fy, cx, cy\) numbers, got dtype bool"):
        Intrinsics.from_values(np.ones(4, bool), 640, 480)
    with pytest.raises(ValueError, match=r"intrinsics: expected \(fx, fy, cx, cy\) or a \(3, 3\) camera matrix, got 2"):
        Intrinsics.from_values([1.0, 2.0], 640, 480)
    with pytest.raises(ValueError, match=r"got shape \(9,\)"):
        Intrinsics.from_values(np.ones(9), 640, 480)


def test_rotated90_turns_the_pixels(rng):
    """Turning the camera (and its image) by 90 degrees about z: a point projects where the turned image has
    the original pixel (clockwise ``u' = H - 1 - v``, ``v' = u``; counter-clockwise ``u' = v``, ``v' = W - 1 - u``)."""
    pts = rng.uniform([-0.3, -0.2, 0.5], [0.3, 0.2, 2.0], (50, 3))
    u, v = project(pts, REAL275).T
    cw, ccw = REAL275.rotated90(True), REAL275.rotated90(False)
    assert (cw.width, cw.height, cw.fx, cw.fy) == (480, 640, REAL275.fy, REAL275.fx)
    x, y, z = pts.T
    np.testing.assert_allclose(project(np.stack([-y, x, z], -1), cw), np.stack([479 - v, u], -1), atol=1e-9)
    np.testing.assert_allclose(project(np.stack([y, -x, z], -1), ccw), np.stack([v, 639 - u], -1), atol=1e-9)
    back, thrice = cw.rotated90(False), REAL275.rotated90().rotated90().rotated90()
    assert dataclasses.astuple(back) == pytest.approx(dataclasses.astuple(REAL275), abs=1e-12)
    assert dataclasses.astuple(thrice) == pytest.approx(dataclasses.astuple(ccw), abs=1e-12)


def test_resized_keeps_the_aspect_ratio_or_refuses():
    assert REAL275.resized(320, 240) == REAL275.scaled(0.5)
    assert REAL275.resized(1280, 960) == REAL275.scaled(2.0)
    assert REAL275.resized(321, 240) == REAL275.scaled(321 / 640, 0.5)  # a pixel of rounding
    portrait = Intrinsics.from_matrix(WILD6D, 480, 640)
    assert portrait.resized(960, 1280) == portrait.scaled(2.0)
    # a portrait (rotated) image with a landscape camera: fx and fy would be scaled by 0.75 and 1.33 (443, 787)
    with pytest.raises(ValueError) as e:
        REAL275.resized(480, 640, what="--camera real275")
    msg = str(e.value)
    assert msg.startswith("--camera real275: the image is 480x640 (aspect 0.750) but the camera is for 640x480")
    assert "(to 443 and 787 px)" in msg and "looks rotated by 90 degrees" in msg
    assert "590.168,591.013,234.889,322.525 if it was turned clockwise" in msg
    assert "590.168,591.013,244.111,316.475 if counter-clockwise" in msg
    with pytest.raises(ValueError, match=r"1180\.34,1182\.03,470\.278,645\.55 if it was turned clockwise"):
        REAL275.resized(960, 1280)  # rotated and twice the size
    with pytest.raises(ValueError, match=r"480x480 \(aspect 1.000\).*cropped or padded, not resized"):
        REAL275.resized(480, 480)
    with pytest.raises(ValueError, match="image width must be an integer number of pixels"):
        REAL275.resized(480.0, 640)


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
