"""Pinhole cameras: intrinsics, back-projection of masked depth, projection of points.

Pixel convention (the NOCS one): ``u`` is the column, ``v`` the row, pixel centres at integer
coordinates, ``x = (u - cx) z / fx``, ``y = (v - cy) z / fy``; camera frame x right, y down,
z forward, metres.

Every camera the project makes goes through one validator, :func:`check_pinhole` (the
:class:`Intrinsics` constructor calls it; :meth:`Intrinsics.checked` names the argument or file in
its errors), and every camera matrix through :func:`check_camera_matrix` (:meth:`Intrinsics.from_matrix`).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from monodiff9d.constants import CAMERA25_INTRINSICS, REAL275_INTRINSICS

#: Accepted focal lengths, in multiples of the image's longer side S (pixels). Across that side the field of
#: view is ``2 atan(S / 2f)``: 157 degrees at 0.1 S, 0.57 degrees at 100 S. Real cameras lie far inside
#: (RealSense and phone cameras 60-80 degrees, f about 0.6-0.9 S; a long telephoto a few degrees). A pinhole
#: wider than about 157 degrees is a fisheye that must be undistorted first, and a narrower one is a typo or a
#: unit slip (fx = 1e300 or a focal length in metres): both would give point clouds squashed or stretched by
#: orders of magnitude, and poses without meaning, rather than an error.
FOCAL_RANGE: tuple[float, float] = (0.1, 100.0)
#: How far outside the image the principal point may lie, as a fraction of the image's width (cx) and height
#: (cy) beyond each border. Calibrated cameras have it within a few percent of the centre; half an image more
#: still admits an off-centre crop of a larger frame, while a cx of 1e9 (points pushed kilometres aside; reported to
#: crash a later SVD) or a cx given in another image's pixels is refused.
PRINCIPAL_POINT_MARGIN: float = 0.5
#: The entries of K a pinhole without skew has at 0 (K[0, 1], K[1, 0], K[2, 0], K[2, 1]) and 1 (K[2, 2]) may be
#: off by this much: float noise of a computed matrix (1e-17) is not a skew; anything larger is an entry the
#: model cannot represent (and 1e-9 of skew moves no pixel of any real image by a measurable amount).
MATRIX_ATOL: float = 1e-9
#: A resize keeps the aspect ratio up to this relative difference of the two scale factors (or the rounding of
#: the new size to whole pixels, if larger); a larger difference is a crop, a pad or a rotated image, where
#: scaling fx and fy by different factors gives wrong intrinsics.
ASPECT_TOLERANCE: float = 0.01

_EXPECTED_K = "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]"


def _real(value: Any, name: str, what: str) -> float:
    """``value`` as a finite float; booleans (a JSON ``true``), strings and None are refused."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise ValueError(f"{what}: {name} must be a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{what}: {name} must be a finite number, got {out}")
    return out


def _pixels(value: Any, name: str, what: str) -> int:
    """``value`` as a positive int (an image size, pixels); 640.5, True or '640' are refused, not truncated."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{what}: image {name} must be an integer number of pixels, got {value!r}")
    if value <= 0:
        raise ValueError(f"{what}: image size must be positive, got {name} {value}")
    return int(value)


def check_pinhole(
    fx: Any, fy: Any, cx: Any, cy: Any, width: Any = None, height: Any = None, *, what: str = "Intrinsics"
) -> tuple[float, float, float, float, int | None, int | None]:
    """Check pinhole intrinsics (pixels, the module's pixel convention) and return them as floats and ints.

    Always: four finite numbers (booleans refused) and positive focal lengths. With the image size
    ``width`` x ``height`` (pixels; both or neither): a plausible focal length (:data:`FOCAL_RANGE` times the
    longer side) and a principal point inside the image or near it (:data:`PRINCIPAL_POINT_MARGIN`).

    Raises:
        ValueError: ``"{what}: ..."``, saying what was expected.
    """
    fx, fy = _real(fx, "fx", what), _real(fy, "fy", what)
    cx, cy = _real(cx, "cx", what), _real(cy, "cy", what)
    if not (fx > 0 and fy > 0):
        raise ValueError(
            f"{what}: focal lengths must be positive, got fx={fx:g}, fy={fy:g} px (a negative one mirrors the image)"
        )
    if width is None and height is None:
        return fx, fy, cx, cy, None, None
    w, h = _pixels(width, "width", what), _pixels(height, "height", what)
    side = max(w, h)
    lo, hi = FOCAL_RANGE[0] * side, FOCAL_RANGE[1] * side
    for name, f in (("fx", fx), ("fy", fy)):
        if not lo <= f <= hi:
            raise ValueError(
                f"{what}: {name}={f:g} px is not a plausible focal length for a {w}x{h} image (expected "
                f"{lo:g} to {hi:g} px, a field of view between 0.6 and 157 degrees; focal lengths are in pixels)"
            )
    for name, c, n in (("cx", cx, w), ("cy", cy, h)):
        # The image spans [-0.5, n - 0.5] (pixel centres at integers).
        lo, hi = -0.5 - PRINCIPAL_POINT_MARGIN * n, n - 0.5 + PRINCIPAL_POINT_MARGIN * n
        if not lo <= c <= hi:
            raise ValueError(
                f"{what}: {name}={c:g} px puts the principal point far outside the {w}x{h} image (expected "
                f"{name} in [{lo:g}, {hi:g}], within half the image of its border; the centre is {(n - 1) / 2:g})"
            )
    return fx, fy, cx, cy, w, h


def _matrix(K: Any, what: str) -> np.ndarray:
    """``K`` as a (3, 3) float64 array of finite numbers (nested sequences are checked entry by entry, so a
    JSON ``true`` is refused rather than read as 1)."""
    if isinstance(K, list | tuple):
        rows = list(K)
        if len(rows) != 3 or not all(isinstance(r, list | tuple | np.ndarray) and len(r) == 3 for r in rows):
            raise ValueError(f"{what}: expected a 3x3 camera matrix {_EXPECTED_K}, got {K!r}")
        return np.array([[_real(v, f"K[{i}, {j}]", what) for j, v in enumerate(r)] for i, r in enumerate(rows)])
    a = np.asarray(K)
    if a.shape != (3, 3):
        raise ValueError(f"{what}: expected a 3x3 camera matrix {_EXPECTED_K}, got shape {a.shape}")
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{what}: expected a 3x3 matrix of numbers, got dtype {a.dtype}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what}: non-finite entries in {a.tolist()}")
    return a


def check_camera_matrix(K: Any, *, what: str = "K") -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` (pixels) of a row-major pinhole camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``.

    Refused: another shape, non-numbers (booleans) or non-finite entries, a singular matrix, a last row other
    than ``[0, 0, 1]`` (a transposed K has ``[cx, cy, 1]`` there: read as it is it would shift every object by
    a large fraction of its distance), ``K[1, 0] != 0``, a skew ``K[0, 1] != 0`` (the model has no skew: dropping
    it would move the points silently), non-positive focal lengths. The size-dependent checks of
    :func:`check_pinhole` come when the image size is known (:meth:`Intrinsics.from_matrix`).

    Raises:
        ValueError: ``"{what}: ..."``, saying what was expected.
    """
    a = _matrix(K, what)
    # An exact test: a valid K is triangular with det = fx * fy, however badly scaled (a rank estimate would call
    # the K of cx = 1e9 singular); a nearly singular one fails the focal-length bounds once the size is known.
    if np.linalg.det(a) == 0:
        raise ValueError(f"{what}: singular matrix {a.tolist()}; expected a camera matrix {_EXPECTED_K}")
    last = a[2]
    if np.any(np.abs(last - [0.0, 0.0, 1.0]) > MATRIX_ATOL):
        raise ValueError(
            f"{what}: the last row must be [0, 0, 1], got {last.tolist()}: expected {_EXPECTED_K} "
            "(row-major; a last row [cx, cy, 1] is a transposed matrix)"
        )
    if abs(a[1, 0]) > MATRIX_ATOL:
        raise ValueError(f"{what}: K[1, 0] must be 0, got {a[1, 0]:g}: expected {_EXPECTED_K}")
    if abs(a[0, 1]) > MATRIX_ATOL:
        raise ValueError(
            f"{what}: K[0, 1] = {a[0, 1]:g} is a skew, which the model does not support: expected {_EXPECTED_K} "
            "(undistort or resample the image to a camera without skew)"
        )
    fx, fy, cx, cy, _, _ = check_pinhole(a[0, 0], a[1, 1], a[0, 2], a[1, 2], what=what)
    return fx, fy, cx, cy


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels and the image size they belong to.

    Attributes:
        fx, fy: focal lengths, pixels (positive, plausible for the size: :func:`check_pinhole`).
        cx, cy: principal point, pixels, in the module's convention (pixel centres at integers).
        width, height: the image size, pixels.

    The constructor validates (errors start with ``Intrinsics:``); :meth:`checked` does the same with the
    argument or file named instead.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        values = check_pinhole(self.fx, self.fy, self.cx, self.cy, self.width, self.height, what="Intrinsics")
        # Plain floats and ints whatever came in (numpy scalars), so equal cameras compare and serialise alike.
        for name, value in zip(("fx", "fy", "cx", "cy", "width", "height"), values, strict=True):
            object.__setattr__(self, name, value)

    @classmethod
    def checked(cls, fx: Any, fy: Any, cx: Any, cy: Any, width: Any, height: Any, *, what: str) -> Intrinsics:
        """The constructor, its errors naming ``what`` (``--intrinsics``, a file, ``intrinsics of image_0``)."""
        return cls(*check_pinhole(fx, fy, cx, cy, width, height, what=what))  # type: ignore[arg-type]

    @property
    def K(self) -> np.ndarray:
        """The (3, 3) camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_matrix(cls, K: Any, width: Any, height: Any, *, what: str = "K") -> Intrinsics:
        """From a (3, 3) row-major camera matrix (``K[0, 2]`` is cx) for ``width`` x ``height`` images, pixels;
        checked by :func:`check_camera_matrix` and :func:`check_pinhole`, errors naming ``what``."""
        return cls.checked(*check_camera_matrix(K, what=what), width, height, what=what)

    @classmethod
    def from_values(cls, values: Any, width: Any, height: Any, *, what: str = "intrinsics") -> Intrinsics:
        """From ``(fx, fy, cx, cy)`` (pixels) or a (3, 3) camera matrix, for ``width`` x ``height`` images."""
        expected = "expected (fx, fy, cx, cy) or a (3, 3) camera matrix"
        if isinstance(values, list | tuple):
            if len(values) == 4:
                return cls.checked(*values, width, height, what=what)
            if len(values) == 3:
                return cls.from_matrix(values, width, height, what=what)
            raise ValueError(f"{what}: {expected}, got {len(values)} values")
        a = np.asarray(values)
        if a.shape == (4,):
            if a.dtype.kind not in "iuf":
                raise ValueError(f"{what}: expected (fx, fy, cx, cy) numbers, got dtype {a.dtype}")
            return cls.checked(*a.tolist(), width, height, what=what)
        if a.shape == (3, 3):
            return cls.from_matrix(a, width, height, what=what)
        raise ValueError(f"{what}: {expected}, got shape {a.shape}")

    def scaled(self, sx: float, sy: float | None = None) -> Intrinsics:
        """Intrinsics of the same camera after resizing the image by (sx, sy)."""
        sy = sx if sy is None else sy
        return Intrinsics(
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            round(self.width * sx),
            round(self.height * sy),
        )

    def rotated90(self, clockwise: bool = True) -> Intrinsics:
        """The camera of the image turned by 90 degrees (``clockwise`` as seen on screen): fx and fy swap, the
        principal point turns with the pixels (clockwise: ``u' = H - 1 - v``, ``v' = u``)."""
        W, H = self.width, self.height
        if clockwise:
            return Intrinsics(self.fy, self.fx, H - 1 - self.cy, self.cx, H, W)
        return Intrinsics(self.fy, self.fx, self.cy, W - 1 - self.cx, H, W)

    def resized(self, width: int, height: int, *, what: str = "Intrinsics") -> Intrinsics:
        """The same camera for its image resized to ``width`` x ``height`` pixels (:meth:`scaled`).

        Raises:
            ValueError: the new size has another aspect ratio (beyond :data:`ASPECT_TOLERANCE` or a pixel's
                rounding): that image is cropped, padded or rotated, not resized, and scaling fx and fy by
                different factors would give wrong intrinsics. For a rotated image the message gives the
                turned camera's ``fx,fy,cx,cy`` for both directions.
        """
        w, h = _pixels(width, "width", what), _pixels(height, "height", what)
        sx, sy = w / self.width, h / self.height
        rounding = 1.0 / self.width + 1.0 / self.height  # each new side rounded to whole pixels, either way
        if abs(sx - sy) <= max(ASPECT_TOLERANCE * max(sx, sy), rounding):
            return self.scaled(sx, sy)
        problem = (
            f"{what}: the image is {w}x{h} (aspect {w / h:.3f}) but the camera is for {self.width}x{self.height} "
            f"(aspect {self.width / self.height:.3f}): scaling it would stretch fx and fy by different factors "
            f"(to {self.fx * sx:.0f} and {self.fy * sy:.0f} px)"
        )
        turned = [self.rotated90(c) for c in (True, False)]
        rw, rh = turned[0].width, turned[0].height
        if abs(w / rw - h / rh) <= max(ASPECT_TOLERANCE * max(w / rw, h / rh), 1.0 / rw + 1.0 / rh):
            options = [t.scaled(w / rw, h / rh) for t in turned]
            cw, ccw = (f"{o.fx:.6g},{o.fy:.6g},{o.cx:.6g},{o.cy:.6g}" for o in options)
            raise ValueError(
                f"{problem}. The image looks rotated by 90 degrees: give its own intrinsics (fx and fy swap and "
                f"the principal point turns with the image: fx,fy,cx,cy = {cw} if it was turned clockwise, "
                f"{ccw} if counter-clockwise)"
            )
        raise ValueError(f"{problem}. The image is cropped or padded, not resized: give its own intrinsics")


# The two NOCS datasets' cameras (Wang et al., CVPR 2019).
CAMERA25 = Intrinsics(*CAMERA25_INTRINSICS)
REAL275 = Intrinsics(*REAL275_INTRINSICS)
PRESETS: dict[str, Intrinsics] = {"camera25": CAMERA25, "real275": REAL275}


def backproject(depth: np.ndarray, intrinsics: Intrinsics, mask: np.ndarray | None = None) -> np.ndarray:
    """Back-project a metric depth map to camera-frame points.

    Args:
        depth: (H, W) metres; 0, negative or non-finite values mean "no depth" and are skipped.
        intrinsics: the camera; its size must match the depth map.
        mask: optional (H, W) bool, the pixels to keep (e.g. one instance's mask).
    Returns:
        (N, 3) points, metres, camera frame, in row-major pixel order.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth: expected an (H, W) map, got shape {depth.shape}")
    H, W = depth.shape
    if intrinsics.width != W or intrinsics.height != H:
        raise ValueError(f"depth: map is {W}x{H} but the intrinsics are for {intrinsics.width}x{intrinsics.height}")
    valid = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != depth.shape:
            raise ValueError(f"mask: expected shape {depth.shape} (the depth map's), got {mask.shape}")
        valid &= mask.astype(bool)
    v, u = np.nonzero(valid)
    return backproject_pixels(v, u, depth[v, u], intrinsics)


def backproject_pixels(rows: np.ndarray, cols: np.ndarray, z: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Camera-frame points of chosen pixels: ``x = (col - cx) z / fx``, ``y = (row - cy) z / fy``.

    Args:
        rows, cols: (N,) integer (or sub-pixel) pixel coordinates, ``v`` and ``u``.
        z: (N,) depth along the optical axis, metres (computed in float64).
        intrinsics: the camera.
    Returns:
        (N, 3) float64 points, metres, camera frame.
    """
    z = np.asarray(z).astype(np.float64)
    x = (cols - intrinsics.cx) * z / intrinsics.fx
    y = (rows - intrinsics.cy) * z / intrinsics.fy
    return np.stack([x, y, z], axis=-1)


def project(points: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Project camera-frame points ``(..., 3)`` (metres, z > 0) to pixels ``(..., 2)`` as (u, v)."""
    points = np.asarray(points, dtype=np.float64)
    z = points[..., 2]
    u = intrinsics.fx * points[..., 0] / z + intrinsics.cx
    v = intrinsics.fy * points[..., 1] / z + intrinsics.cy
    return np.stack([u, v], axis=-1)
