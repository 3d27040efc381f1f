"""Procedural meshes of the six NOCS categories, in their canonical NOCS frame and normalisation.

Every model is built from parts (trimesh meshes) in a category-local frame, then centred and
scaled the way the NOCS model files are (checked against ``obj_models/real_test.pkl``):

* y up; the object stands on its lowest y.
* ``size = 2 max |v|`` per axis (a box symmetric about the origin) has a diagonal of 1. For
  every category but the mug the origin is the tight box centre, so this is the tight box. The
  mug's origin is on its body axis and the handle points along +x (as in the REAL275 mugs,
  whose tight box is off-centre along x with a symmetric-box diagonal of 1).
* laptop: the hinge runs along z, the base extends along +x from it and the lid rises towards
  -x (opening angle between base and lid 115-145 degrees; the REAL275 laptops open 125-139).
* camera: the lens (or a bare lens mount) points along +x, the body's width runs along z with the grip on
  the +z side, y up: as all three REAL275 cameras (the module ``_camera`` says what their extents are).

Vertices are in NOCS units (unit box diagonal), object frame; ``p_cam = s R v + t``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import trimesh

# The revolve axis of trimesh is its z; this maps (x, y, z) -> (x, z, -y) so it becomes our y.
_Z_TO_Y = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]])
# And (x, y, z) -> (z, y, -x): trimesh's cylinder axis (z) becomes x.
_Z_TO_X = np.array([[0, 0, 1.0, 0], [0, 1.0, 0, 0], [-1.0, 0, 0, 0], [0, 0, 0, 1.0]])

MAPPING_TRIPLANAR = 0  # texture projected along the object axes (boxes, bowls)
MAPPING_CYLINDRICAL = 1  # u = angle about y, v = height (labels on bottles and cans)


@dataclass(frozen=True)
class Part:
    """One renderable piece of a model.

    Attributes:
        triangles: (T, 3, 3) float32 vertex positions, NOCS units, object frame.
        normals: (T, 3, 3) float32 unit vertex normals (object frame); shading is two-sided.
        role: material role ('body', 'cap', 'label', 'handle', 'lens', 'screen', 'keys', 'metal', ...).
        mapping: texture mapping (``MAPPING_TRIPLANAR`` or ``MAPPING_CYLINDRICAL``).
        is_handle: the mug handle (its visibility sets the label's ``handle_visibility``).
        label_band: for cylindrical labels, the (v0, v1) height range (NOCS y + 0.5) the label covers.
    """

    triangles: np.ndarray
    normals: np.ndarray
    role: str
    mapping: int = MAPPING_TRIPLANAR
    is_handle: bool = False
    label_band: tuple[float, float] | None = None


@dataclass(frozen=True)
class ObjectModel:
    """A normalised procedural model.

    Attributes:
        category: NOCS category name.
        parts: the renderable parts.
        size: (3,) NOCS-normalised extents ``2 max |v|`` (unit norm), as the labels' ``size``.
        params: the shape parameters drawn for this instance (plain floats, for the record).
    """

    category: str
    parts: tuple[Part, ...]
    size: np.ndarray
    params: dict[str, float] = field(default_factory=dict)

    def all_triangles(self) -> np.ndarray:
        """(T, 3, 3) every triangle of every part, NOCS units."""
        return np.concatenate([p.triangles for p in self.parts], axis=0)

    def sample_points(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` points uniform on the surface (area-weighted), (n, 3) float64, NOCS units."""
        tri = self.all_triangles().astype(np.float64)
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=-1)
        idx = rng.choice(len(tri), size=n, p=area / area.sum())
        r1, r2 = rng.random(n), rng.random(n)
        s = np.sqrt(r1)
        a, b, c = tri[idx, 0], tri[idx, 1], tri[idx, 2]
        return (1 - s)[:, None] * a + (s * (1 - r2))[:, None] * b + (s * r2)[:, None] * c


@dataclass(frozen=True)
class _RawPart:
    mesh: trimesh.Trimesh
    role: str
    smooth: bool
    mapping: int = MAPPING_TRIPLANAR
    is_handle: bool = False
    label_y: tuple[float, float] | None = None  # raw-frame height range of a label


def _revolve(profile: list[tuple[float, float]], sections: int = 48) -> trimesh.Trimesh:
    """Revolve an (r, y) polyline about y (r >= 0)."""
    return trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=sections, transform=_Z_TO_Y)


def _box(
    ext: tuple[float, float, float],
    centre: tuple[float, float, float],
    R: np.ndarray | None = None,
    pivot: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> trimesh.Trimesh:
    """A box of extents ``ext`` centred at ``centre``, optionally rotated by ``R`` about ``pivot``."""
    m = trimesh.creation.box(extents=ext)
    m.apply_translation(centre)
    if R is not None:
        T = np.eye(4)
        T[:3, :3] = R
        p = np.asarray(pivot)
        T[:3, 3] = p - R @ p
        m.apply_transform(T)
    return m


def _cylinder_z(
    radius: float, length: float, centre: tuple[float, float, float], sections: int = 40
) -> trimesh.Trimesh:
    """A capped cylinder along z."""
    m = trimesh.creation.cylinder(radius=radius, height=length, sections=sections)
    m.apply_translation(centre)
    return m


def _tube(path: np.ndarray, radius: float, aspect: float = 1.0, sections: int = 16) -> trimesh.Trimesh:
    """A tube of elliptical section swept along a polyline ``path (N, 3)`` lying in the xy plane."""
    tang = np.gradient(path, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    binorm = np.array([0.0, 0.0, 1.0])
    nrm = np.cross(binorm, tang)
    ang = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    ring = (
        np.cos(ang)[None, :, None] * nrm[:, None, :] * radius
        + np.sin(ang)[None, :, None] * binorm[None, None, :] * radius * aspect
    )
    verts = (path[:, None, :] + ring).reshape(-1, 3)
    n = len(path)
    faces = []
    for i in range(n - 1):
        for j in range(sections):
            a, b = i * sections + j, i * sections + (j + 1) % sections
            c, d = a + sections, b + sections
            faces += [(a, b, d), (a, d, c)]
    return trimesh.Trimesh(verts, np.asarray(faces), process=False)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _bottle(rng: np.random.Generator) -> tuple[list[_RawPart], dict[str, float]]:
    r = _u(rng, 0.13, 0.27)  # body radius relative to a roughly unit height
    h_body = _u(rng, 0.45, 0.65)
    h_sh = _u(rng, 0.08, 0.2)
    r_neck = r * _u(rng, 0.25, 0.5)
    r_foot = r
    if rng.random() < 0.2:
        # A jar or flask without a neck, slightly wider at the top (as the REAL275 bottle_shengjun).
        r_neck, h_sh, r_foot = r * _u(rng, 0.8, 1.0), _u(rng, 0.02, 0.06), r * _u(rng, 0.85, 1.0)
    h_neck = _u(rng, 0.05, 0.2)
    r_cap = min(r_neck * _u(rng, 1.0, 1.25), 1.05 * r)
    h_cap = _u(rng, 0.04, 0.1)
    shoulder_pow = _u(rng, 0.5, 2.0)  # rounded (<1) to conical (>1) shoulders
    bev = 0.03 * r
    prof = [(0.0, 0.0), (r_foot - bev, 0.0), (r_foot, bev), (r, h_body)]
    for k in range(1, 9):
        f = k / 8
        prof.append((r - (r - r_neck) * f**shoulder_pow, h_body + h_sh * np.sin(0.5 * np.pi * f)))
    y_top = h_body + h_sh + h_neck
    prof += [(r_neck, y_top), (0.0, y_top)]
    cap = [(0.0, y_top - 0.01), (r_cap, y_top - 0.01), (r_cap, y_top + h_cap), (0.0, y_top + h_cap)]
    lo, hi = sorted((_u(rng, 0.1, 0.3) * h_body, _u(rng, 0.6, 0.95) * h_body))
    parts = [
        _RawPart(_revolve(prof), "label", True, MAPPING_CYLINDRICAL, label_y=(lo, hi)),
        _RawPart(_revolve(cap), "cap", True, MAPPING_CYLINDRICAL),
    ]
    return parts, {"radius": r, "body_height": h_body, "shoulder": h_sh, "neck_radius": r_neck, "neck": h_neck}


def _bowl(rng: np.random.Generator) -> tuple[list[_RawPart], dict[str, float]]:
    R = 1.0
    depth = _u(rng, 0.6, 1.05)  # outer height over rim radius
    r_foot = _u(rng, 0.3, 0.55)
    h_foot = _u(rng, 0.0, 0.06)
    wall = _u(rng, 0.02, 0.06)
    p = _u(rng, 1.5, 3.0)  # wall curvature
    out = [(0.0, 0.0), (r_foot, 0.0), (r_foot, h_foot)]
    for k in range(1, 13):
        f = k / 12
        out.append((r_foot + (R - r_foot) * f ** (1.0 / p), h_foot + (depth - h_foot) * f))
    inner = []
    for k in range(12, -1, -1):
        f = k / 12
        inner.append(((R - wall) * f ** (1.0 / p), depth - (depth - h_foot - wall) * (1 - f**1.2)))
    prof = [*out, (R - wall * 0.5, depth + wall * 0.3), *inner]
    prof[-1] = (0.0, prof[-1][1])
    return [_RawPart(_revolve(prof, 56), "body", True)], {"depth": depth, "foot": r_foot, "wall": wall}


def _can(rng: np.random.Generator) -> tuple[list[_RawPart], dict[str, float]]:
    r = _u(rng, 0.18, 0.32)  # radius over height: tall thin to stocky cans
    rim = _u(rng, 0.02, 0.05)
    inset = r * _u(rng, 0.06, 0.14)
    body = [(r - inset, rim), (r, 2.5 * rim), (r, 1.0 - 2.5 * rim), (r - inset, 1.0 - rim)]
    bottom = [(0.0, 0.03), (r - inset * 1.3, 0.0), (r - inset, rim)]
    top = [
        (r - inset, 1.0 - rim),
        (r - inset * 0.9, 1.0),
        (r - inset * 1.4, 1.0),
        (r - inset * 1.5, 0.985),
        (0.0, 0.985),
    ]
    parts = [
        _RawPart(_revolve(body), "label", True, MAPPING_CYLINDRICAL, label_y=(2.5 * rim, 1.0 - 2.5 * rim)),
        _RawPart(_revolve(bottom), "metal", True),
        _RawPart(_revolve(top), "metal", True),
    ]
    return parts, {"radius": r, "rim": rim}


def _mug(rng: np.random.Generator) -> tuple[list[_RawPart], dict[str, float]]:
    r = _u(rng, 0.35, 0.5)  # body radius over height
    taper = _u(rng, 0.85, 1.05)  # bottom radius factor
    wall = _u(rng, 0.03, 0.06)
    prof = [(0.0, 0.0), (r * taper, 0.0), (r, 1.0), (r - wall, 1.0), (r * taper - wall, wall * 1.5), (0.0, wall * 1.5)]
    body = _revolve(prof, 48)
    # Handle: a tube from the upper to the lower attachment, bulging along +x.
    y_top, y_bot = _u(rng, 0.72, 0.9), _u(rng, 0.12, 0.35)
    reach = _u(rng, 0.22, 0.42)
    squareness = _u(rng, 2.0, 5.0)  # 2 = elliptic C, larger = squared D shape
    tube_r = _u(rng, 0.03, 0.06)
    t = np.linspace(-0.5 * np.pi, 0.5 * np.pi, 25)
    c, s = np.cos(t), np.sin(t)
    ex = np.sign(c) * np.abs(c) ** (2.0 / squareness)
    ey = np.sign(s) * np.abs(s) ** (2.0 / squareness)
    cy, hy = 0.5 * (y_top + y_bot), 0.5 * (y_top - y_bot)
    x0 = r - tube_r  # start inside the wall so there is no gap
    path = np.stack([x0 + (reach + tube_r) * ex, cy + hy * ey, np.zeros_like(t)], axis=1)[::-1]
    handle = _tube(path, tube_r, aspect=_u(rng, 0.8, 1.6))
    parts = [_RawPart(body, "body", True), _RawPart(handle, "body", True, is_handle=True)]
    return parts, {"radius": r, "taper": taper, "handle_reach": reach, "handle_squareness": squareness}


def _laptop(rng: np.random.Generator) -> tuple[list[_RawPart], dict[str, float]]:
    D = 1.0  # base depth along x
    W = _u(rng, 1.2, 1.45)  # hinge length along z
    tb = _u(rng, 0.03, 0.07)
    tl = _u(rng, 0.02, 0.04)
    Dl = D * _u(rng, 0.9, 1.0)
    theta = np.deg2rad(_u(rng, 115.0, 145.0))  # angle between base and lid (REAL275: 125, 132, 139 degrees)
    base = _box((D, tb, W), (D / 2, tb / 2, 0.0))
    keys = _box((D * 0.45, 0.004, W * 0.85), (D * 0.6, tb + 0.002, 0.0))
    # Closed, the lid lies on the base pointing along +x from the hinge line (x=0, y=tb, along z).
    # Opening rotates it about +z by theta, so it points along (cos theta, sin theta): up and
    # towards -x; the screen, on the face that lay on the keyboard, then faces +x and up.
    Rz = trimesh.transformations.rotation_matrix(theta, [0, 0, 1])[:3, :3]
    lid = _box((Dl, tl, W), (Dl / 2, tb + tl / 2, 0.0), R=Rz, pivot=(0.0, tb, 0.0))
    screen = _box((Dl * 0.88, 0.004, W * 0.9), (Dl * 0.5, tb - 0.002, 0.0), R=Rz, pivot=(0.0, tb, 0.0))
    parts = [
        _RawPart(base, "body", False),
        _RawPart(lid, "body", False),
        _RawPart(keys, "keys", False),
        _RawPart(screen, "screen", False),
    ]
    return parts, {"width": W, "base_thickness": tb, "opening_deg": float(np.rad2deg(theta))}


def _cylinder_x(
    radius: float, length: float, centre: tuple[float, float, float], sections: int = 40
) -> trimesh.Trimesh:
    """A capped cylinder along x."""
    m = trimesh.creation.cylinder(radius=radius, height=length, sections=sections)
    m.apply_transform(_Z_TO_X)
    m.apply_translation(centre)
    return m


def _camera(rng: np.random.Generator) -> tuple[list[_RawPart], dict[str, float]]:
    # The REAL275 cameras (obj_models/real_test.pkl) all have y up, the lens (or the lens mount) along +x and the
    # body's width along z, the grip on the +z side (the photographer's right, looking along +x): the normalised
    # extents (x, y, z) are 0.69/0.41/0.58 with a long lens (x is the body's depth plus the lens), 0.42/0.51/0.74
    # without one, and 0.40/0.67/0.62 for a tall boxy body. The ranges below span the three.
    W = 1.0  # body width along z
    H = _u(rng, 0.5, 1.05)  # body height along y
    Db = _u(rng, 0.35, 0.7)  # body depth along x
    L = _u(rng, 0.04, 0.12) if rng.random() < 0.25 else _u(rng, 0.15, 0.65)  # a bare mount, or a lens
    rl = min(_u(rng, 0.3, 0.42) * H, _u(rng, 0.22, 0.3) * W)
    zl = _u(rng, -0.2, 0.0) * W  # lens (and prism) offset away from the grip
    yl = H * 0.47
    body = _box((Db, H, W), (0.0, H / 2, 0.0))
    lens = _cylinder_x(rl, L, (Db / 2 + L / 2 - 0.01, yl, zl))
    ring = _cylinder_x(rl * 1.08, L * 0.25, (Db / 2 + L * 0.55, yl, zl))
    glass = _cylinder_x(rl * 0.75, 0.01, (Db / 2 + L, yl, zl))
    grip_d = _u(rng, 0.06, 0.16)
    z_grip = W / 2 - W * 0.11
    grip = _box((grip_d, H * 0.95, W * 0.22), (Db / 2 + grip_d / 2 - 0.01, H * 0.48, z_grip))
    button = trimesh.creation.cylinder(radius=0.035, height=0.03, sections=20)
    button.apply_transform(_Z_TO_Y.T)
    button.apply_translation((Db * 0.2, H + 0.01, z_grip))
    parts = [
        _RawPart(body, "body", False),
        _RawPart(grip, "grip", False),
        _RawPart(lens, "lens", True),
        _RawPart(ring, "metal", True),
        _RawPart(glass, "screen", True),
        _RawPart(button, "metal", True),
    ]
    hump_h = _u(rng, 0.05, 0.12) if rng.random() < 0.7 else 0.0  # an SLR's prism; compact bodies have none
    if hump_h > 0:
        hump = _box((Db * 0.7, hump_h, W * 0.32), (0.0, H + hump_h / 2 - 0.005, zl))
        parts.insert(1, _RawPart(hump, "body", False))
    return parts, {"height": H, "body_depth": Db, "lens_length": L, "lens_radius": rl, "prism": hump_h}


_BUILDERS: dict[str, Callable[[np.random.Generator], tuple[list[_RawPart], dict[str, float]]]] = {
    "bottle": _bottle,
    "bowl": _bowl,
    "camera": _camera,
    "can": _can,
    "laptop": _laptop,
    "mug": _mug,
}
CATEGORY_NAMES: tuple[str, ...] = tuple(sorted(_BUILDERS))


def _soup(mesh: trimesh.Trimesh, smooth: bool) -> tuple[np.ndarray, np.ndarray]:
    tri = mesh.vertices[mesh.faces]
    nrm = mesh.vertex_normals[mesh.faces] if smooth else np.repeat(mesh.face_normals[:, None, :], 3, axis=1)
    return tri, nrm


def make_object(category: str, rng: np.random.Generator) -> ObjectModel:
    """Draw a procedural instance of ``category`` with shape parameters from ``rng``.

    Returns:
        The model in the NOCS frame and normalisation described in the module docstring.
    Raises:
        ValueError: unknown category.
    """
    if category not in _BUILDERS:
        raise ValueError(f"category: expected one of {CATEGORY_NAMES}, got {category!r}")
    raw, params = _BUILDERS[category](rng)
    soups = [_soup(p.mesh, p.smooth) for p in raw]
    allv = np.concatenate([t.reshape(-1, 3) for t, _ in soups])
    lo, hi = allv.min(0), allv.max(0)
    centre = 0.5 * (lo + hi)
    if category == "mug":
        centre[0] = 0.0  # the body axis, not the tight box centre (see the module docstring)
    size = 2.0 * np.abs(allv - centre).max(0)
    norm = float(np.linalg.norm(size))
    parts = []
    for p, (tri, nrm) in zip(raw, soups, strict=True):
        band = None
        if p.label_y is not None:
            band = tuple(float((y - centre[1]) / norm + 0.5) for y in p.label_y)
        parts.append(
            Part(
                triangles=((tri - centre) / norm).astype(np.float32),
                normals=nrm.astype(np.float32),
                role=p.role,
                mapping=p.mapping,
                is_handle=p.is_handle,
                label_band=band,
            )
        )
    return ObjectModel(category, tuple(parts), size / norm, {k: float(v) for k, v in params.items()})
