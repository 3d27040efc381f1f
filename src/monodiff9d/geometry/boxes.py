"""3D boxes: corners in the NOCS order and the three 3D-IoU variants (numpy, batched over pairs).

The NOCS protocol scores box overlap by a "3D IoU". Three variants are offered, every report says
which one produced its numbers:

``legacy``
    Bit-compatible with the evaluator published with NOCS (CVPR 2019) and copied by every later
    method, MonoDiff9D included. It reduces the (3, 8) corner array over the *coordinate* axis
    instead of the corner axis (``np.amax(bbox, axis=0)``), so the "box" it intersects is an
    8-dimensional interval of per-corner maxima/minima. This inflates IoU (NOCS_CVPR2019 issue 47,
    CPPF issue 5). Only for comparing with published tables.
``aabb``
    The corrected reduction (as Diff9D/CATRE fixed it): the IoU of the camera-frame axis-aligned
    bounding boxes of the two transformed boxes. Still not the oriented-box IoU.
``obb``
    The exact IoU of the two oriented boxes: the volume of the convex polytope in which they
    intersect, over the union. None of the published evaluators computes it.

For y-symmetric objects every variant takes the maximum over 20 rotations of the prediction about
its own y axis (the NOCS search), see :func:`symmetric_iou_3d`.
"""

from __future__ import annotations

import numpy as np

from monodiff9d.constants import IOU_VARIANTS, IoUVariant
from monodiff9d.geometry.rotations import rotation_about_y
from monodiff9d.geometry.transforms import transform_points_srt

# Corner signs in the order of NOCS ``get_3d_bbox`` (x fastest-varying last): +y face first.
CORNER_SIGNS = np.array(
    [
        [+1, +1, +1],
        [+1, +1, -1],
        [-1, +1, +1],
        [-1, +1, -1],
        [+1, -1, +1],
        [+1, -1, -1],
        [-1, -1, +1],
        [-1, -1, -1],
    ],
    dtype=np.float64,
)

# The 12 edges of a box as corner index pairs (corners that differ in exactly one sign).
BOX_EDGES = np.array(
    [(i, j) for i in range(8) for j in range(i + 1, 8) if np.sum(CORNER_SIGNS[i] != CORNER_SIGNS[j]) == 1]
)


def box_corners(extents: np.ndarray) -> np.ndarray:
    """Corners of origin-centred boxes: ``extents (..., 3)`` -> ``(..., 8, 3)`` in the NOCS order."""
    extents = np.asarray(extents, dtype=np.float64)
    return CORNER_SIGNS * (extents[..., None, :] / 2.0)


def transformed_box_corners(RT: np.ndarray, extents: np.ndarray) -> np.ndarray:
    """Camera-frame corners ``(..., 8, 3)`` of boxes ``extents (..., 3)`` under sRT ``RT (..., 4, 4)``
    (:func:`box_corners` through :func:`~monodiff9d.geometry.transforms.transform_points_srt`, float64)."""
    return transform_points_srt(box_corners(extents), np.asarray(RT, dtype=np.float64))


def _interval_iou(min1: np.ndarray, max1: np.ndarray, min2: np.ndarray, max2: np.ndarray) -> np.ndarray:
    """IoU of axis-aligned intervals along the last axis, the way NOCS computes it.

    Returns NaN where both volumes are zero and there is no overlap (0/0), as the published code.
    """
    lo = np.maximum(min1, min2)
    hi = np.minimum(max1, max2)
    ext = hi - lo
    inter = np.where(np.amin(ext, axis=-1) < 0, 0.0, np.prod(ext, axis=-1))
    union = np.prod(max1 - min1, axis=-1) + np.prod(max2 - min2, axis=-1) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return inter / union


def iou_legacy(RT1: np.ndarray, RT2: np.ndarray, ext1: np.ndarray, ext2: np.ndarray) -> np.ndarray:
    """The published evaluator's IoU, bug included (reduction over x/y/z instead of corners).

    Args:
        RT1, RT2: (..., 4, 4) sRT; ext1, ext2: (..., 3) NOCS-normalised extents.
    Returns:
        (...) the published number (can be NaN for identical boxes, as there).
    """
    c1 = transformed_box_corners(RT1, ext1)  # (..., 8, 3); the published array is its transpose
    c2 = transformed_box_corners(RT2, ext2)
    # np.amax(bbox_3d (3, 8), axis=0) == max over x, y, z of each corner: an 8-vector.
    return _interval_iou(c1.min(-1), c1.max(-1), c2.min(-1), c2.max(-1))


def iou_aabb(RT1: np.ndarray, RT2: np.ndarray, ext1: np.ndarray, ext2: np.ndarray) -> np.ndarray:
    """IoU of the camera-frame axis-aligned bounds of the two transformed boxes (the corrected code)."""
    c1 = transformed_box_corners(RT1, ext1)
    c2 = transformed_box_corners(RT2, ext2)
    return _interval_iou(c1.min(-2), c1.max(-2), c2.min(-2), c2.max(-2))


def _box_planes(RT: np.ndarray, ext: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit face normals ``(..., 6, 3)`` and offsets ``(..., 6)`` (``n . p <= d`` inside).

    Faces are built from the transformed edge vectors themselves (cross products of the columns of
    ``RT[:3, :3]``), so they are exact for the parallelepiped that the corners span even when the
    stored matrix is not perfectly orthogonal (float32-rounded results files are not).
    """
    RT = np.asarray(RT, dtype=np.float64)
    M, centre = RT[..., :3, :3], RT[..., :3, 3]
    edge = np.swapaxes(M, -1, -2) * (np.asarray(ext, dtype=np.float64)[..., :, None] / 2.0)  # rows: half edges
    normals = []
    for i, (j, k) in enumerate(((1, 2), (2, 0), (0, 1))):
        n = np.cross(edge[..., j, :], edge[..., k, :])
        n = n / np.linalg.norm(n, axis=-1, keepdims=True)
        n = n * np.sign(np.einsum("...j,...j->...", n, edge[..., i, :]))[..., None]
        normals.append(n)
    nrm = np.stack(normals, axis=-2)  # (..., 3, 3)
    reach = np.abs(np.einsum("...ij,...ij->...i", nrm, edge))  # half thickness along each normal
    dc = np.einsum("...ij,...j->...i", nrm, centre)
    return np.concatenate([nrm, -nrm], axis=-2), np.concatenate([dc + reach, -dc + reach], axis=-1)


def obb_intersection_volume(
    RT1: np.ndarray, RT2: np.ndarray, ext1: np.ndarray, ext2: np.ndarray, tol: float = 1e-7
) -> np.ndarray:
    """Exact intersection volume (m^3, or NOCS units cubed) of pairs of oriented boxes.

    The intersection of two convex polytopes is the convex hull of (a) each polytope's vertices
    that lie inside the other and (b) the points where each polytope's edges cross the other's
    faces. Candidates are found for all pairs at once with numpy; the hull volume of the valid
    candidates (scipy's Qhull) is computed per pair with a non-trivial overlap. Written here
    because no maintained pip-installable library offers oriented-box overlap on the CPU
    (pytorch3d's ``box3d_overlap`` needs a compiled extension).

    Args:
        RT1, RT2: (P, 4, 4) similarity transforms (rotation times scale, translation).
        ext1, ext2: (P, 3) box extents in the object frame.
    Returns:
        (P,) intersection volumes.
    """
    from scipy.spatial import ConvexHull, QhullError  # only 'obb' needs scipy (a quarter second to import)

    RT1, RT2 = np.asarray(RT1, np.float64), np.asarray(RT2, np.float64)
    ext1, ext2 = np.asarray(ext1, np.float64), np.asarray(ext2, np.float64)
    P = RT1.shape[0]
    c1 = transformed_box_corners(RT1, ext1)  # (P, 8, 3)
    c2 = transformed_box_corners(RT2, ext2)
    n1, d1 = _box_planes(RT1, ext1)
    n2, d2 = _box_planes(RT2, ext2)
    scale_len = np.maximum(np.linalg.norm(c1[:, 0] - c1[:, 7], axis=-1), np.linalg.norm(c2[:, 0] - c2[:, 7], axis=-1))
    eps = tol * np.maximum(scale_len, 1e-12)

    def inside(pts: np.ndarray, n: np.ndarray, d: np.ndarray) -> np.ndarray:
        # pts (P, K, 3); n (P, 6, 3); d (P, 6) -> (P, K)
        return np.all(np.einsum("pkj,pfj->pkf", pts, n) <= d[:, None, :] + eps[:, None, None], axis=-1)

    def edge_face(corners: np.ndarray, n: np.ndarray, d: np.ndarray) -> np.ndarray:
        a = corners[:, BOX_EDGES[:, 0]]  # (P, 12, 3)
        b = corners[:, BOX_EDGES[:, 1]]
        na = np.einsum("pej,pfj->pef", a, n)  # (P, 12, 6)
        nb = np.einsum("pej,pfj->pef", b, n)
        denom = nb - na
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (d[:, None, :] - na) / denom
        ok = (np.abs(denom) > 1e-15) & (lam >= 0) & (lam <= 1)
        lam = np.where(ok, lam, np.nan)
        pts = a[:, :, None, :] + lam[..., None] * (b - a)[:, :, None, :]  # (P, 12, 6, 3)
        return pts.reshape(P, -1, 3)

    cand = np.concatenate([c1, c2, edge_face(c1, n2, d2), edge_face(c2, n1, d1)], axis=1)
    finite = np.all(np.isfinite(cand), axis=-1)
    cand0 = np.where(finite[..., None], cand, 0.0)
    valid = finite & inside(cand0, n1, d1) & inside(cand0, n2, d2)
    vol = np.zeros(P)
    for p in np.nonzero(valid.sum(-1) >= 4)[0]:
        pts = cand0[p][valid[p]]
        try:
            vol[p] = ConvexHull(pts).volume
        except QhullError:  # flat or degenerate intersection: zero volume
            vol[p] = 0.0
    return vol


def iou_obb(RT1: np.ndarray, RT2: np.ndarray, ext1: np.ndarray, ext2: np.ndarray) -> np.ndarray:
    """Exact oriented-box IoU for ``(..., 4, 4)`` sRT pairs with ``(..., 3)`` extents."""
    RT1, RT2 = np.asarray(RT1, np.float64), np.asarray(RT2, np.float64)
    ext1, ext2 = np.asarray(ext1, np.float64), np.asarray(ext2, np.float64)
    # One batch shape for all four inputs (transforms and extents broadcast against each other).
    batch = np.broadcast_shapes(RT1.shape[:-2], RT2.shape[:-2], ext1.shape[:-1], ext2.shape[:-1])
    RT1, RT2 = np.broadcast_to(RT1, (*batch, 4, 4)), np.broadcast_to(RT2, (*batch, 4, 4))
    ext1, ext2 = np.broadcast_to(ext1, (*batch, 3)), np.broadcast_to(ext2, (*batch, 3))
    r1, r2 = RT1.reshape(-1, 4, 4), RT2.reshape(-1, 4, 4)
    e1, e2 = ext1.reshape(-1, 3), ext2.reshape(-1, 3)
    inter = obb_intersection_volume(r1, r2, e1, e2)
    v1 = np.abs(np.linalg.det(r1[:, :3, :3])) * np.prod(e1, -1)
    v2 = np.abs(np.linalg.det(r2[:, :3, :3])) * np.prod(e2, -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = inter / (v1 + v2 - inter)
    return iou.reshape(batch)


_IOU_FUNCS = {"legacy": iou_legacy, "aabb": iou_aabb, "obb": iou_obb}

N_SYMMETRY_STEPS = 20  # rotations searched about y by the NOCS protocol


def iou_3d(variant: IoUVariant, RT1: np.ndarray, RT2: np.ndarray, ext1: np.ndarray, ext2: np.ndarray) -> np.ndarray:
    """Dispatch to one of the IoU variants (``legacy``, ``aabb``, ``obb``); shapes as there."""
    if variant not in _IOU_FUNCS:
        raise ValueError(f"iou variant: expected one of {IOU_VARIANTS}, got {variant!r}")
    return _IOU_FUNCS[variant](RT1, RT2, ext1, ext2)


def symmetric_iou_3d(
    variant: IoUVariant,
    RT_pred: np.ndarray,
    RT_gt: np.ndarray,
    ext_pred: np.ndarray,
    ext_gt: np.ndarray,
    symmetric: np.ndarray,
    n_steps: int = N_SYMMETRY_STEPS,
) -> np.ndarray:
    """3D IoU of prediction/GT pairs, maximised over ``n_steps`` y-rotations where ``symmetric``.

    Args:
        RT_pred, RT_gt: (P, 4, 4) sRT; ext_pred, ext_gt: (P, 3) normalised extents.
        symmetric: (P,) bool, the pair's object is y-symmetric (see ``geometry.symmetry``).
    Returns:
        (P,) IoU. For symmetric pairs ``max_k IoU(RT_pred @ Ry(2 pi k / n), RT_gt)``, with the
        published evaluator's handling of NaN (Python's ``max`` starting at 0 skips a NaN).
    """
    RT_pred = np.asarray(RT_pred, np.float64)
    out = iou_3d(variant, RT_pred, RT_gt, ext_pred, ext_gt)
    sym = np.nonzero(np.asarray(symmetric, bool))[0]
    if sym.size:
        Ry = np.zeros((n_steps, 4, 4))
        Ry[:, :3, :3] = rotation_about_y(2.0 * np.pi * np.arange(n_steps) / n_steps)
        Ry[:, 3, 3] = 1.0
        rot = RT_pred[sym, None] @ Ry  # (S, n, 4, 4)
        ious = iou_3d(
            variant,
            rot,
            np.asarray(RT_gt, np.float64)[sym, None],
            np.asarray(ext_pred, np.float64)[sym, None],
            np.asarray(ext_gt, np.float64)[sym, None],
        )
        # Python's max(max_iou, x) starting from 0 ignores NaN values that come after a number.
        out[sym] = np.maximum(np.nanmax(np.where(np.isnan(ious), -np.inf, ious), axis=1), 0.0)
    return out
