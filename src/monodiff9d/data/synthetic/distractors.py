"""Distractor meshes: clutter on the table that is none of the six NOCS categories.

Boxes, cylinders, spheres, tori, capsules, cones and irregular blobs, built from trimesh primitives with
random proportions. A distractor is unlabelled: the renderer draws it with the background's code, so it is in
neither the mask nor the NOCS map, but it occludes the objects behind it, casts shadows and is in the depth.

Meshes are centred on their bounding box with a unit bounding-box diagonal (like the NOCS models) and
scaled to metres by their :attr:`Distractor.scale`; :func:`monodiff9d.data.synthetic.scene.build_scene`
places them on the table (standing on their lowest point, without touching the objects). Randomness only
from the passed generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from monodiff9d.data.synthetic.materials import Material

DISTRACTOR_KINDS: tuple[str, ...] = ("box", "cylinder", "sphere", "torus", "capsule", "cone", "blob")
# Kinds that may lie on their side (a sphere or a blob is turned anyway; a box lies on a face already).
_CAN_LIE = ("cylinder", "torus", "capsule", "cone")


@dataclass(frozen=True)
class Distractor:
    """A distractor placed in a scene.

    Attributes:
        kind: one of :data:`DISTRACTOR_KINDS`.
        triangles: (T, 3, 3) float32 vertex positions, the mesh's own frame, unit bounding-box diagonal.
        normals: (T, 3, 3) float32 unit vertex normals, the mesh's own frame.
        material: its surface (textures mapped triplanar in the mesh frame, as on the objects).
        scale: bounding-box diagonal, metres (``p_world = scale * R_world @ v + t_world``).
        R_world: (3, 3) mesh -> world rotation.
        t_world: (3,) metres, the mesh origin in the world (the table top is y = 0).
    """

    kind: str
    triangles: np.ndarray
    normals: np.ndarray
    material: Material
    scale: float
    R_world: np.ndarray
    t_world: np.ndarray


def _blob(rng: np.random.Generator) -> trimesh.Trimesh:
    """An icosphere pushed in and out by a few smooth random waves: a pebble or potato-like lump."""
    m = trimesh.creation.icosphere(subdivisions=3)
    v = m.vertices
    r = np.ones(len(v))
    for _ in range(int(rng.integers(3, 7))):
        w = rng.normal(size=3)
        w /= np.linalg.norm(w)
        r += rng.uniform(0.05, 0.2) * np.sin(rng.uniform(1.0, 3.5) * (v @ w) + rng.uniform(0, 2 * np.pi))
    return trimesh.Trimesh(v * r[:, None], m.faces, process=False)


def distractor_mesh(kind: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A mesh of ``kind`` with random proportions: (T, 3, 3) triangles and normals, float32, centred on its
    bounding box, whose diagonal is 1.

    Normals are smooth within a surface and split at creases (trimesh's ``smooth_shaded``), so a cylinder's
    caps stay flat.

    Raises:
        ValueError: unknown kind.
    """
    if kind not in DISTRACTOR_KINDS:
        raise ValueError(f"distractor kind: expected one of {DISTRACTOR_KINDS}, got {kind!r}")
    if kind == "box":
        m = trimesh.creation.box(extents=rng.uniform(0.2, 1.0, 3))
    elif kind == "cylinder":
        m = trimesh.creation.cylinder(radius=rng.uniform(0.1, 0.6), height=1.0, sections=32)
    elif kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=2)
        m.apply_scale(rng.uniform(0.6, 1.0, 3))  # an ellipsoid, sometimes a ball
    elif kind == "torus":
        m = trimesh.creation.torus(
            major_radius=1.0, minor_radius=rng.uniform(0.15, 0.5), major_sections=32, minor_sections=12
        )
    elif kind == "capsule":
        m = trimesh.creation.capsule(height=rng.uniform(0.2, 1.5), radius=0.3, count=[16, 12])
    elif kind == "cone":
        m = trimesh.creation.cone(radius=rng.uniform(0.2, 0.7), height=1.0, sections=32)
    else:
        m = _blob(rng)
        m.apply_scale(rng.uniform(0.5, 1.0, 3))
    m = m.smooth_shaded
    lo, hi = m.bounds
    tri = (m.vertices[m.faces] - 0.5 * (lo + hi)) / float(np.linalg.norm(hi - lo))
    nrm = m.vertex_normals[m.faces]
    return tri.astype(np.float32), nrm.astype(np.float32)


def distractor_rotation(kind: str, rng: np.random.Generator) -> np.ndarray:
    """Mesh -> world rotation (3, 3): a cylinder, torus, capsule or cone stands (its axis up) or lies on its side
    (half the time); a sphere or blob is turned at random; a box gets a random yaw on one of its faces."""
    if kind in ("sphere", "blob"):
        return Rotation.from_quat(rng.normal(size=4)).as_matrix()
    # trimesh builds these along z: z -> world y stands them up.
    up = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    if kind in _CAN_LIE and rng.random() < 0.5:
        up = np.eye(3)  # the axis stays horizontal (along world z before the yaw)
    a = rng.uniform(0, 2 * np.pi)
    yaw = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    return yaw @ up
