"""Pictures and files of 9D poses: boxes drawn over the image, instance masks, a side view, PLY point clouds, PNGs.

Conventions (those of :mod:`monodiff9d.geometry`):

* A pose is ``R (3, 3)`` (object to camera rotation), ``t (3,)`` (metres, camera frame) and a
  metric ``size (3,)`` (metres, the box extents along the object's x, y, z axes). The NOCS
  results files store ``RT[:3, :3] = scale * R`` with ``scale = ||size||``: pass ``R``, not that
  block (a scaled matrix is refused as "not a rotation").
* Camera frame x right, y down, z forward (metres); pixels ``(x, y) = (column, row)`` with pixel
  centres at integer coordinates.
* Box corners in the NOCS order of :func:`monodiff9d.geometry.boxes.box_corners`: corners 0..3
  are the object's +y face (its top, for an upright object), 4..7 the -y face (its bottom).

Drawn objects are any records with the attributes (or mapping keys) ``category`` (NOCS class id
1..6), ``rotation``, ``translation``, ``size`` and optionally ``score`` (float) and ``label``
(str): :class:`DrawnObject` is such a record, a dict with those keys is another.

Everything here is deterministic: the same inputs give the same pixels and the same file bytes.
Pillow draws the images; matplotlib (Agg, no pyplot state) draws :func:`side_view` and is
imported only there.
"""

from __future__ import annotations

import functools
import io
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from monodiff9d.data.categories import CATEGORIES, category
from monodiff9d.data.codecs import encode_png as _encode_png
from monodiff9d.geometry.boxes import box_corners
from monodiff9d.geometry.camera import Intrinsics
from monodiff9d.io import atomic_write_bytes

# Edges whose both ends are nearer than this (metres along the optical axis) are not drawn; an edge
# crossing it is cut where it crosses. Keeps projections finite and on the right side of the camera.
NEAR_PLANE = 0.01

# The 12 box edges as corner index pairs, grouped as the NOCS/SPD ``draw_bboxes`` draws them:
# the bottom (-y) face, the four pillars joining the faces, the top (+y) face.
_BOTTOM = ((4, 5), (5, 7), (7, 6), (6, 4))
_PILLARS = ((0, 4), (1, 5), (2, 6), (3, 7))
_TOP = ((0, 1), (1, 3), (3, 2), (2, 0))
EDGE_GROUPS: tuple[str, ...] = ("bottom", "pillars", "top")
# Colour factor per group, as the NOCS code shades them: bottom darkest, pillars medium, top full.
EDGE_GROUP_SHADE: Mapping[str, float] = {"bottom": 0.3, "pillars": 0.6, "top": 1.0}

AXIS_COLOURS: tuple[tuple[int, int, int], ...] = ((255, 0, 0), (0, 255, 0), (0, 0, 255))  # x, y, z
LABEL_BACKGROUND = (0, 0, 0)
LABEL_TEXT = (255, 255, 255)
POINT_GREY = (128, 128, 128)  # PLY/side-view colour of points given without colours

_REFERENCE_SIDE = 480  # the line width and font size are defined for the short side of a 640x480 image
_REFERENCE_LINE_WIDTH = 3
_REFERENCE_FONT_SIZE = 15


def box_edges() -> np.ndarray:
    """The 12 edges of a box as ``(12, 2)`` int corner-index pairs for the NOCS corner order.

    Rows 0..3 are the bottom (-y) face, 4..7 the pillars (top corner first), 8..11 the top (+y)
    face; :data:`EDGE_GROUPS` names the groups and :func:`edge_shades` gives their NOCS shading.
    """
    return np.array((*_BOTTOM, *_PILLARS, *_TOP), dtype=np.int64)


def edge_shades() -> np.ndarray:
    """``(12,)`` colour factors of the rows of :func:`box_edges` (0.3 bottom, 0.6 pillars, 1.0 top)."""
    return np.repeat([EDGE_GROUP_SHADE[g] for g in EDGE_GROUPS], 4)


@dataclass(frozen=True)
class DrawnObject:
    """One object to draw: a NOCS class id and a 9D pose.

    Attributes:
        category: NOCS class id, 1..6 (bottle, bowl, camera, can, laptop, mug).
        rotation: (3, 3) object-to-camera rotation (orthonormal, det +1; not scaled).
        translation: (3,) box centre, metres, camera frame.
        size: (3,) metric box extents along the object axes, metres, all > 0.
        score: optional confidence, printed with two decimals in the label.
        label: optional text shown instead of the category name.
    """

    category: int
    rotation: Any
    translation: Any
    size: Any
    score: float | None = None
    label: str | None = None


# ----------------------------------------------------------------------------------------- validation


def _finite_array(value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a numeric array of shape {shape}, got {type(value).__name__}") from None
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return a


def _rotation(value: Any, name: str) -> np.ndarray:
    R = _finite_array(value, name, (3, 3))
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > 1e-2 or np.linalg.det(R) <= 0:
        det = np.linalg.det(R)
        hint = ""
        if det > 0 and abs(det ** (1 / 3) - 1.0) > 1e-2:
            hint = f" (det {det:.4g}: a scaled block scale * R from an sRT matrix? divide it by the scale)"
        raise ValueError(f"{name}: not a rotation matrix (|R^T R - I| = {err:.3g}, det = {det:.4g}){hint}")
    return R


def _size(value: Any, name: str) -> np.ndarray:
    s = _finite_array(value, name, (3,))
    if np.any(s <= 0):
        raise ValueError(f"{name}: box extents must be positive metres, got {s.tolist()}")
    return s


def _intrinsics(value: Any) -> Intrinsics:
    if not isinstance(value, Intrinsics):
        raise ValueError(f"intrinsics: expected a monodiff9d.geometry.camera.Intrinsics, got {type(value).__name__}")
    return value


def _image(value: Any, name: str = "image") -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise ValueError(f"{name}: expected an (H, W, 3) uint8 RGB numpy array, got {type(value).__name__}")
    if value.dtype != np.uint8:
        raise ValueError(f"{name}: expected dtype uint8, got {value.dtype}")
    if value.ndim != 3 or value.shape[2] != 3 or value.shape[0] == 0 or value.shape[1] == 0:
        raise ValueError(f"{name}: expected shape (H, W, 3), got {value.shape}")
    return value


def _field(obj: Any, key: str, where: str, required: bool = True) -> Any:
    if isinstance(obj, Mapping):
        if key in obj:
            return obj[key]
    elif hasattr(obj, key):
        return getattr(obj, key)
    if required:
        raise ValueError(f"{where}: missing field {key!r} (expected category, rotation, translation, size)")
    return None


def _drawn_object(obj: Any, where: str) -> DrawnObject:
    """Validate one object record (attributes or mapping keys) into a :class:`DrawnObject` of arrays."""
    cid = _field(obj, "category", where)
    if isinstance(cid, (bool, np.bool_)) or not isinstance(cid, (int, np.integer)):
        raise ValueError(f"{where}.category: expected an integer NOCS class id 1..6, got {cid!r}")
    if not 1 <= int(cid) <= len(CATEGORIES):
        raise ValueError(f"{where}.category: expected a NOCS class id 1..{len(CATEGORIES)}, got {int(cid)}")
    score = _field(obj, "score", where, required=False)
    if score is not None:
        try:
            score = float(score)
        except (TypeError, ValueError):
            raise ValueError(f"{where}.score: expected a number or None, got {score!r}") from None
        if not math.isfinite(score):
            raise ValueError(f"{where}.score: expected a finite number, got {score}")
    label = _field(obj, "label", where, required=False)
    if label is not None and not isinstance(label, str):
        raise ValueError(f"{where}.label: expected a string or None, got {type(label).__name__}")
    return DrawnObject(
        category=int(cid),
        rotation=_rotation(_field(obj, "rotation", where), f"{where}.rotation"),
        translation=_finite_array(_field(obj, "translation", where), f"{where}.translation", (3,)),
        size=_size(_field(obj, "size", where), f"{where}.size"),
        score=score,
        label=label,
    )


def _drawn_objects(objects: Any) -> list[DrawnObject]:
    if objects is None:
        return []
    if isinstance(objects, (Mapping, DrawnObject, str)) or not isinstance(objects, Iterable):
        raise ValueError(f"objects: expected a sequence of object records, got {type(objects).__name__}")
    return [_drawn_object(o, f"objects[{i}]") for i, o in enumerate(objects)]


def _colours(value: Any, n: int, name: str) -> np.ndarray:
    """``(n, 3)`` integer colours 0..255 -> uint8."""
    a = np.asarray(value)
    if a.shape != (n, 3):
        raise ValueError(f"{name}: expected shape ({n}, 3) (one RGB colour per point), got {a.shape}")
    if not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{name}: expected integer RGB values 0..255 (uint8), got dtype {a.dtype}")
    if a.size and (a.min() < 0 or a.max() > 255):
        raise ValueError(f"{name}: RGB values must lie in 0..255, got {a.min()}..{a.max()}")
    return a.astype(np.uint8)


def _points(value: Any, name: str = "points") -> np.ndarray:
    if value is None:
        return np.zeros((0, 3))
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected an (N, 3) numeric array, got {type(value).__name__}") from None
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3), got {a.shape}")
    return a


# ------------------------------------------------------------------------------------------- geometry


def _corners_camera(R: np.ndarray, t: np.ndarray, size: np.ndarray) -> np.ndarray:
    """``(8, 3)`` camera-frame corners, metres: ``R @ corner + t`` for the NOCS-ordered box of ``size``."""
    return box_corners(size) @ R.T + t


def _project(points: np.ndarray, K: Intrinsics) -> np.ndarray:
    z = points[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K.fx * points[..., 0] / z + K.cx
        v = K.fy * points[..., 1] / z + K.cy
    uv = np.stack([u, v], axis=-1)
    uv[~(z > 0)] = np.nan
    return uv


def project_box(R: Any, t: Any, size: Any, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Project the 8 corners of a posed box to pixels.

    Args:
        R: (3, 3) object-to-camera rotation (orthonormal; not ``scale * R``).
        t: (3,) box centre, metres, camera frame.
        size: (3,) metric box extents along the object axes, metres.
        intrinsics: the pinhole camera.
    Returns:
        ``pixels (8, 2)`` float64 ``(x, y)`` = (column, row) in the NOCS corner order
        (:func:`~monodiff9d.geometry.boxes.box_corners`), NaN for corners with depth <= 0 (no
        projection exists), and ``depth (8,)`` the corners' camera z, metres (may be <= 0).
    Raises:
        ValueError: a wrong shape, a non-finite value, a matrix that is not a rotation, a
            non-positive size, or ``intrinsics`` not an :class:`Intrinsics`.
    """
    corners = _corners_camera(_rotation(R, "R"), _finite_array(t, "t", (3,)), _size(size, "size"))
    return _project(corners, _intrinsics(intrinsics)), corners[:, 2].copy()


def _clip_near(a: np.ndarray, b: np.ndarray, near: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut segments ``a -> b`` ``(E, 3)`` to the half-space ``z >= near``; returns (a', b', keep)."""
    za, zb = a[:, 2], b[:, 2]
    keep = (za >= near) | (zb >= near)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (near - za) / (zb - za)
        cut = a + lam[:, None] * (b - a)
    a2 = np.where((za < near)[:, None] & keep[:, None], cut, a)
    b2 = np.where((zb < near)[:, None] & keep[:, None], cut, b)
    return a2, b2, keep


def _clip_rect(p: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Liang-Barsky: the part of the 2D segment ``p -> q`` inside the box ``[lo, hi]``, or None."""
    d = q - p
    t0, t1 = 0.0, 1.0
    for pk, qk in ((-d[0], p[0] - lo[0]), (d[0], hi[0] - p[0]), (-d[1], p[1] - lo[1]), (d[1], hi[1] - p[1])):
        if pk == 0:
            if qk < 0:
                return None
            continue
        r = qk / pk
        if pk < 0:
            t0 = max(t0, r)
        else:
            t1 = min(t1, r)
        if t0 > t1:
            return None
    return p + t0 * d, p + t1 * d


# -------------------------------------------------------------------------------------------- drawing


def default_line_width(width: int, height: int) -> int:
    """Line width in pixels for an image: 3 px for 640x480, proportional to the short side, >= 1."""
    return max(1, round(_REFERENCE_LINE_WIDTH * min(width, height) / _REFERENCE_SIDE))


@functools.lru_cache(maxsize=16)
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


class _Canvas:
    """Pillow drawing with segments cut to the image (plus a margin) before they reach Pillow."""

    def __init__(self, image: Image.Image, width: int) -> None:
        self.draw = ImageDraw.Draw(image)
        self.width = width
        W, H = image.size
        m = float(width + 2)
        self.lo, self.hi = np.array([-m, -m]), np.array([W - 1 + m, H - 1 + m])
        self.inside_lo, self.inside_hi = np.array([-0.5, -0.5]), np.array([W - 0.5, H - 0.5])

    def segment(self, p: np.ndarray, q: np.ndarray, colour: tuple[int, int, int]) -> bool:
        """Draw ``p -> q`` (pixels); returns whether any of it lies on the image."""
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            return False
        visible = _clip_rect(p, q, self.inside_lo, self.inside_hi) is not None
        seg = _clip_rect(p, q, self.lo, self.hi)
        if seg is None:
            return visible
        a, b = seg
        self.draw.line([(float(a[0]), float(a[1])), (float(b[0]), float(b[1]))], fill=colour, width=self.width)
        if self.width > 2:  # round the joints, as OpenCV's thick lines are
            r = (self.width - 1) / 2.0
            for c in (a, b):
                self.draw.ellipse([c[0] - r, c[1] - r, c[0] + r, c[1] + r], fill=colour)
        return visible


def _shade(colour: tuple[int, int, int], f: float) -> tuple[int, int, int]:
    return (int(colour[0] * f), int(colour[1] * f), int(colour[2] * f))


def _draw_segments_3d(
    canvas: _Canvas, a: np.ndarray, b: np.ndarray, colours: Sequence[tuple[int, int, int]], K: Intrinsics
) -> bool:
    a, b, keep = _clip_near(a, b, NEAR_PLANE)
    pa, pb = _project(a, K), _project(b, K)
    visible = False
    for i in np.nonzero(keep)[0]:
        visible |= canvas.segment(pa[i], pb[i], colours[i])
    return visible


def _label_text(obj: DrawnObject) -> str:
    text = obj.label if obj.label is not None else category(obj.category).name
    return text if obj.score is None else f"{text} {obj.score:.2f}"


def _draw_label(
    draw: ImageDraw.ImageDraw, anchor: np.ndarray, text: str, colour: tuple[int, int, int], font: Any, size: tuple
) -> None:
    """Text on a dark rectangle just above ``anchor`` (pixels), shifted to stay inside the image."""
    W, H = size
    pad = max(1, font.size // 5) if hasattr(font, "size") else 2
    x0, y0, x1, y1 = draw.textbbox((0, 0), text, font=font, anchor="lb")
    w, h = x1 - x0 + 2 * pad, y1 - y0 + 2 * pad
    left = min(max(0.0, float(anchor[0]) - w / 2.0), max(0.0, W - w))
    top = min(max(0.0, float(anchor[1]) - h - pad), max(0.0, H - h))
    left, top = round(left), round(top)
    draw.rectangle([left, top, left + w - 1, top + h - 1], fill=LABEL_BACKGROUND, outline=colour, width=1)
    draw.text((left + pad - x0, top + pad - y0), text, fill=LABEL_TEXT, font=font, anchor="lb")


def draw_poses(
    image: np.ndarray,
    objects: Iterable[Any],
    intrinsics: Intrinsics,
    *,
    labels: bool = True,
    axes: bool = True,
    line_width: int | None = None,
) -> np.ndarray:
    """Draw the 3D boxes (and axes and labels) of posed objects over an image.

    Each object's 12 box edges are drawn in its category colour, shaded as the NOCS code does
    (bottom face x0.3, pillars x0.6, top face full colour); its axes go from the box centre to
    the centres of its +x, +y, +z faces (half of each extent) in red, green, blue; its label
    (``label`` or the category name, then the score) sits above its topmost projected corner on a
    dark rectangle outlined in the category colour. Objects are drawn far to near (by centre
    depth) and labels last, so nearer boxes cover farther ones and every label stays readable.

    Edges are cut at the near plane ``z = NEAR_PLANE`` (1 cm): a box wholly behind it draws
    nothing, a box straddling it draws only its part in front. Segments are cut to the image
    before drawing; an object none of whose edges reaches the image gets no label.

    Args:
        image: (H, W, 3) uint8 RGB; not modified.
        objects: sequence of records with ``category`` (1..6), ``rotation (3, 3)``,
            ``translation (3,)`` metres, ``size (3,)`` metres, optional ``score`` and ``label``
            (attributes, e.g. :class:`DrawnObject`, or mapping keys).
        intrinsics: the camera; its width and height must be the image's.
        labels, axes: draw the labels, the axes.
        line_width: pixels; default :func:`default_line_width` (3 px at 640x480).
    Returns:
        A new (H, W, 3) uint8 RGB array.
    Raises:
        ValueError: the image is not (H, W, 3) uint8 or not the intrinsics' size, an object has a
            missing field, a category outside 1..6, a non-rotation, a non-finite value or a
            non-positive size (the message names the argument), or ``line_width`` < 1.
    """
    image = _image(image)
    K = _intrinsics(intrinsics)
    H, W = image.shape[:2]
    if (K.width, K.height) != (W, H):
        raise ValueError(f"image: is {W}x{H} but the intrinsics are for {K.width}x{K.height}")
    objs = _drawn_objects(objects)
    if line_width is None:
        line_width = default_line_width(W, H)
    elif isinstance(line_width, bool) or not isinstance(line_width, (int, np.integer)) or line_width < 1:
        raise ValueError(f"line_width: expected a positive integer number of pixels, got {line_width!r}")

    canvas_image = Image.fromarray(np.ascontiguousarray(image))
    canvas = _Canvas(canvas_image, int(line_width))
    edges, shades = box_edges(), edge_shades()
    pending_labels = []
    order = sorted(range(len(objs)), key=lambda i: (-objs[i].translation[2], i))
    for i in order:
        o = objs[i]
        colour = category(o.category).colour
        corners = _corners_camera(o.rotation, o.translation, o.size)
        visible = _draw_segments_3d(
            canvas, corners[edges[:, 0]], corners[edges[:, 1]], [_shade(colour, f) for f in shades], K
        )
        if axes:
            ends = o.translation + (o.rotation * (o.size / 2.0)).T  # row k: centre + R[:, k] * size[k] / 2
            starts = np.repeat(o.translation[None], 3, axis=0)
            visible |= _draw_segments_3d(canvas, starts, ends, AXIS_COLOURS, K)
        if labels and visible:
            front = corners[:, 2] >= NEAR_PLANE
            if np.any(front):
                uv = _project(corners[front], K)
                pending_labels.append((uv[np.argmin(uv[:, 1])], _label_text(o), colour))
    if pending_labels:
        font = _font(max(8, round(_REFERENCE_FONT_SIZE * min(W, H) / _REFERENCE_SIDE)))
        for anchor, text, colour in pending_labels:
            _draw_label(canvas.draw, anchor, text, colour, font, (W, H))
    return np.asarray(canvas_image, dtype=np.uint8).copy()


# ------------------------------------------------------------------------------------------ side view

_VIEWS: Mapping[str, tuple[tuple[int, float], tuple[int, float], str, str]] = {
    # view -> ((camera axis, sign) horizontal, (camera axis, sign) vertical, x label, y label)
    "side": ((2, 1.0), (1, -1.0), "camera z: depth (m)", "camera −y: up (m)"),
    "top": ((0, 1.0), (2, 1.0), "camera x: right (m)", "camera z: depth (m)"),
}


def side_view(
    points: Any,
    objects: Iterable[Any] = (),
    *,
    size: tuple[int, int] = (640, 480),
    view: str = "side",
    point_colors: Any = None,
    max_points: int = 20000,
    legend: bool = True,
    dpi: int = 100,
) -> np.ndarray:
    """A plot of a camera-frame point cloud and the posed boxes, seen from the side or from above.

    ``view="side"`` looks along the camera's x axis from its right: depth (camera z) to the right,
    up (camera -y) upwards. ``view="top"`` looks down from above: camera x to the right, depth
    upwards. The camera is the black triangle at the origin. Both axes are in metres with equal
    aspect. Points are small dots (grey, or ``point_colors``), every ``ceil(N / max_points)``-th
    one when there are more than ``max_points``; non-finite points are skipped. Each box is a
    wireframe of its 12 edges in its category colour, with a legend of the categories shown.

    Args:
        points: (N, 3) metres, camera frame, or None (boxes only).
        objects: records as for :func:`draw_poses`.
        size: (width, height) of the result in pixels.
        view: ``"side"`` or ``"top"``.
        point_colors: optional (N, 3) integer RGB 0..255, one colour per point.
        max_points: the most points plotted.
        legend: show the legend of the categories drawn.
        dpi: matplotlib resolution (font and line sizes scale with it).
    Returns:
        (height, width, 3) uint8 RGB.
    Raises:
        ValueError: bad ``points``, ``point_colors``, objects, ``size`` or ``view``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    if view not in _VIEWS:
        raise ValueError(f"view: expected one of {sorted(_VIEWS)}, got {view!r}")
    try:
        W, H = (int(s) for s in size)
    except (TypeError, ValueError):
        raise ValueError(f"size: expected (width, height) in pixels, got {size!r}") from None
    if W < 16 or H < 16:
        raise ValueError(f"size: expected at least 16x16 pixels, got {W}x{H}")
    if isinstance(max_points, bool) or not isinstance(max_points, (int, np.integer)) or max_points < 1:
        raise ValueError(f"max_points: expected a positive integer, got {max_points!r}")
    pts = _points(points)
    cols = None if point_colors is None else _colours(point_colors, len(pts), "point_colors")
    objs = _drawn_objects(objects)

    finite = np.all(np.isfinite(pts), axis=1)
    pts = pts[finite]
    cols = None if cols is None else cols[finite]
    step = max(1, math.ceil(len(pts) / max_points))
    pts = pts[::step]
    cols = None if cols is None else cols[::step]

    (ih, sh), (iv, sv), xlabel, ylabel = _VIEWS[view]

    def plane(p: np.ndarray) -> np.ndarray:
        return np.stack([sh * p[..., ih], sv * p[..., iv]], axis=-1)

    fig = Figure(figsize=(W / dpi, H / dpi), dpi=dpi, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    if len(pts):
        xy = plane(pts)
        c = np.asarray(POINT_GREY) / 255.0 if cols is None else cols / 255.0
        ax.scatter(xy[:, 0], xy[:, 1], s=1.0, c=c if cols is not None else [c], marker=".", linewidths=0)
    edges = box_edges()
    shown: dict[int, None] = {}
    for o in objs:
        xy = plane(_corners_camera(o.rotation, o.translation, o.size))
        colour = np.asarray(category(o.category).colour) / 255.0
        ax.add_collection(LineCollection(xy[edges], colors=[colour], linewidths=2.0))
        ax.update_datalim(xy)
        shown.setdefault(o.category)
    ax.plot([0.0], [0.0], marker="^" if view == "top" else ">", color="black", markersize=7, linestyle="none")
    ax.update_datalim(np.zeros((1, 2)))
    ax.autoscale_view()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if legend and shown:
        handles = [
            Line2D([], [], color=np.asarray(category(c).colour) / 255.0, lw=2.0, label=category(c).name)
            for c in sorted(shown)
        ]
        ax.legend(handles=handles, loc="best", fontsize="small")
    canvas.draw()
    rgb = np.asarray(canvas.buffer_rgba())[..., :3]
    out = np.full((H, W, 3), 255, dtype=np.uint8)  # guard against a one-pixel rounding of the figure size
    h, w = min(H, rgb.shape[0]), min(W, rgb.shape[1])
    out[:h, :w] = rgb[:h, :w]
    return out


# ---------------------------------------------------------------------------------------------- files


def write_ply(
    path: str | os.PathLike[str],
    points: Any,
    colors: Any = None,
    objects: Iterable[Any] = (),
    *,
    binary: bool = False,
) -> Path:
    """Write points and posed boxes as a PLY file for MeshLab / CloudCompare, atomically.

    Vertices are the ``N`` points (``colors`` or grey), then the 8 corners of each object's box
    (NOCS corner order, category colour), ``N + 8 k`` onwards for the k-th object. An
    ``element edge`` (``vertex1``, ``vertex2``, ``red``, ``green``, ``blue``) lists each box's 12
    edges in its category colour. Coordinates are float32 metres in the camera frame.

    ASCII by default (coordinates printed with 9 significant digits, the float32 round trip);
    ``binary=True`` writes ``binary_little_endian``, about 4x smaller and faster for large clouds.
    Without objects there is no edge element (a plain coloured point cloud). trimesh 5.2 reads the
    ASCII file with boxes as a ``Path3D`` (all vertices kept) but not the binary one with boxes (it
    takes the edge colours for indices); both are standard PLY (MeshLab, CloudCompare: not tested here).
    The file is written to a temporary name beside ``path`` and renamed into place.

    Args:
        path: the file to write (folders are created).
        points: (N, 3) metres, camera frame, finite; None or (0, 3) for boxes only.
        colors: optional (N, 3) integer RGB 0..255 (uint8).
        objects: records as for :func:`draw_poses`.
        binary: binary little-endian instead of ASCII.
    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    Raises:
        ValueError: bad points (wrong shape or non-finite), colours or objects.
    """
    pts = _points(points)
    if not np.all(np.isfinite(pts)):
        raise ValueError("points: contains NaN or infinite values (PLY readers would choke on them)")
    n = len(pts)
    cols = np.tile(np.asarray(POINT_GREY, np.uint8), (n, 1)) if colors is None else _colours(colors, n, "colors")
    objs = _drawn_objects(objects)
    edges = box_edges()
    box_xyz = [_corners_camera(o.rotation, o.translation, o.size) for o in objs]
    box_rgb = [np.tile(np.asarray(category(o.category).colour, np.uint8), (8, 1)) for o in objs]
    xyz = np.concatenate([pts, *box_xyz]).astype(np.float32) if objs else pts.astype(np.float32)
    rgb = np.concatenate([cols, *box_rgb]) if objs else cols
    e_idx = np.concatenate([edges + n + 8 * k for k in range(len(objs))]) if objs else np.zeros((0, 2), np.int64)
    e_rgb = np.concatenate([np.tile(box_rgb[k][0], (12, 1)) for k in range(len(objs))]) if objs else rgb[:0]

    fmt = "binary_little_endian" if binary else "ascii"
    header = (
        "ply\n"
        f"format {fmt} 1.0\n"
        f"comment monodiff9d: {n} points, then 8 box corners per object for {len(objs)} objects; metres, camera frame\n"
        f"element vertex {len(xyz)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
    )
    if len(e_idx):  # no edge element without boxes: a plain coloured point cloud, which every reader takes
        header += (
            f"element edge {len(e_idx)}\n"
            "property int vertex1\nproperty int vertex2\n"
            "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        )
    header += "end_header\n"
    buf = io.BytesIO()
    buf.write(header.encode("ascii"))
    if binary:
        v = np.empty(len(xyz), dtype=[("xyz", "<f4", (3,)), ("rgb", "u1", (3,))])
        v["xyz"], v["rgb"] = xyz, rgb
        e = np.empty(len(e_idx), dtype=[("v", "<i4", (2,)), ("rgb", "u1", (3,))])
        e["v"], e["rgb"] = e_idx, e_rgb
        buf.write(v.tobytes())
        buf.write(e.tobytes())
    else:
        text = io.StringIO()
        if len(xyz):
            np.savetxt(text, np.column_stack([xyz.astype(np.float64), rgb]), fmt=["%.9g"] * 3 + ["%d"] * 3)
        if len(e_idx):
            np.savetxt(text, np.column_stack([e_idx, e_rgb]), fmt="%d")
        buf.write(text.getvalue().encode("ascii"))
    path = Path(path)
    atomic_write_bytes(path, buf.getvalue())
    return path


def draw_masks(
    image: np.ndarray,
    masks: Any,
    categories: Sequence[int],
    *,
    scores: Sequence[float] | None = None,
    alpha: float = 0.45,
) -> np.ndarray:
    """Instance masks over an image: each filled in its category colour at ``alpha``, outlined, and labelled.

    Masks are blended in the order given, so a later mask covers an earlier one where they overlap (pass them far
    to near, or by ascending score, to keep the nearest or best on top). Each label (the category name, then the
    score) sits above the mask's topmost pixel on a dark rectangle outlined in the category colour; labels are
    drawn last. An empty mask draws nothing.

    Args:
        image: (H, W, 3) uint8 RGB; not modified.
        masks: (K, H, W) boolean (or 0/1) masks, the image's size.
        categories: K NOCS class ids 1..6.
        scores: K confidences (None: no score in the labels).
        alpha: the fill's opacity, 0..1.
    Returns:
        A new (H, W, 3) uint8 RGB array.
    Raises:
        ValueError: the image is not (H, W, 3) uint8, the masks not (K, H, W) of the image's size or not 0/1, the
            categories or scores not K long, a category not 1..6, a score not finite, or ``alpha`` not in [0, 1].
    """
    img = _image(image)
    H, W = img.shape[:2]
    m = np.asarray(masks)
    if m.ndim != 3 or m.shape[1:] != (H, W):
        raise ValueError(f"masks: expected (K, {H}, {W}) to match the image, got {m.shape}")
    if m.dtype != bool:
        if not np.isin(m, (0, 1)).all():
            raise ValueError("masks: expected boolean or 0/1 values")
        m = m.astype(bool)
    k = m.shape[0]
    cats = [int(c) for c in categories]
    if len(cats) != k:
        raise ValueError(f"categories: expected {k} class ids (one per mask), got {len(cats)}")
    bad = [c for c in cats if c not in {x.id for x in CATEGORIES}]
    if bad:
        raise ValueError(f"categories: expected NOCS class ids 1..6, got {bad}")
    if scores is not None:
        sc = [float(x) for x in scores]
        if len(sc) != k or not all(math.isfinite(x) for x in sc):
            raise ValueError(f"scores: expected {k} finite numbers (one per mask), got {scores!r}")
    if not (0.0 <= float(alpha) <= 1.0):
        raise ValueError(f"alpha: expected a number in [0, 1], got {alpha!r}")
    out = img.astype(np.float32)
    for mask, c in zip(m, cats, strict=True):
        colour = np.asarray(category(c).colour, np.float32)
        out[mask] = (1.0 - alpha) * out[mask] + alpha * colour
        # the outline: mask pixels with a 4-neighbour outside the mask (or on the image border)
        inner = np.zeros_like(mask)
        inner[1:-1, 1:-1] = mask[1:-1, 1:-1] & mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
        out[mask & ~inner] = colour
    pil = Image.fromarray(np.clip(np.rint(out), 0, 255).astype(np.uint8))
    draw = ImageDraw.Draw(pil)
    font = _font(max(8, round(_REFERENCE_FONT_SIZE * min(W, H) / _REFERENCE_SIDE)))
    for i, (mask, c) in enumerate(zip(m, cats, strict=True)):
        ys, xs = np.nonzero(mask)
        if ys.size == 0:
            continue
        top = int(ys.min())
        anchor = np.array([float(xs[ys == top].mean()), float(top)])
        text = category(c).name if scores is None else f"{category(c).name} {sc[i]:.2f}"
        _draw_label(draw, anchor, text, category(c).colour, font, (W, H))
    return np.asarray(pil, dtype=np.uint8).copy()


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an (H, W, 3) uint8 RGB array: fixed compression, no metadata, so deterministic."""
    return _encode_png(_image(image), compress_level=6)


def save_png(path: str | os.PathLike[str], image: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB array as a PNG atomically (:func:`~monodiff9d.io.atomic_write_bytes`).

    Equal arrays give byte-identical files. Returns ``path`` as a :class:`~pathlib.Path`; raises
    ``ValueError`` if ``image`` is not (H, W, 3) uint8.
    """
    data = encode_png(image)
    path = Path(path)
    atomic_write_bytes(path, data)
    return path
