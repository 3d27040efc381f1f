"""Pinhole cameras: intrinsics, back-projection of masked depth, projection of points.

Pixel convention (the NOCS one): ``u`` is the column, ``v`` the row, pixel centres at integer
coordinates, ``x = (u - cx) z / fx``, ``y = (v - cy) z / fy``; camera frame x right, y down,
z forward, metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from monodiff9d.constants import CAMERA25_INTRINSICS, REAL275_INTRINSICS


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels and the image size they belong to."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"Intrinsics: focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if not (self.width > 0 and self.height > 0):
            raise ValueError(f"Intrinsics: image size must be positive, got {self.width}x{self.height}")

    @property
    def K(self) -> np.ndarray:
        """The (3, 3) camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_matrix(cls, K: np.ndarray, width: int, height: int) -> Intrinsics:
        """From a (3, 3) camera matrix (row-major: ``K[0, 2]`` is cx)."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"Intrinsics.from_matrix: expected a (3, 3) matrix, got shape {K.shape}")
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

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
