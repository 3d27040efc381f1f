"""Scene layout: objects and distractors on a table without interpenetration, an optional room,
per-frame cameras (pose and intrinsics) looking down, and lights.

World frame: the table top is the plane y = 0, y up, metres. An object's world pose is
``p_world = s Rw v + tw`` for NOCS vertices ``v``; a camera's extrinsics map world to the
OpenCV camera frame, ``p_cam = Rc p_world + tc``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from monodiff9d.data.categories import category as category_info
from monodiff9d.data.synthetic.config import SynthConfig
from monodiff9d.data.synthetic.distractors import DISTRACTOR_KINDS, Distractor, distractor_mesh, distractor_rotation
from monodiff9d.data.synthetic.materials import (
    Material,
    MaterialStyle,
    background_image,
    random_material,
    table_texture,
    wall_texture,
)
from monodiff9d.data.synthetic.meshes import CATEGORY_NAMES, ObjectModel, make_object
from monodiff9d.data.synthetic.render import DrawItem, Lighting
from monodiff9d.geometry.camera import Intrinsics, project
from monodiff9d.geometry.rotations import rotation_about_axis, rotation_about_y
from monodiff9d.geometry.transforms import compose_srt

_FOOTPRINT_MARGIN_M = 0.005  # gap kept between footprints so rounding never makes objects touch
_PLACEMENT_TRIES = 40
_CAMERA_TRIES = 50


@dataclass(frozen=True)
class PlacedObject:
    """An object of a scene.

    Attributes:
        instance_id: 1-based id, the value in the mask.
        model_name: unique within the split (the key in ``obj_models``).
        model: the normalised mesh.
        materials: role -> material.
        scale: metric box diagonal, metres.
        R_world: (3, 3) NOCS -> world rotation.
        t_world: (3,) metres, the NOCS origin in the world.
    """

    instance_id: int
    model_name: str
    model: ObjectModel
    materials: dict[str, Material]
    scale: float
    R_world: np.ndarray
    t_world: np.ndarray

    @property
    def class_id(self) -> int:
        return category_info(self.model.category).id


@dataclass(frozen=True)
class Room:
    """A floor below the table and four walls around it (world frame, metres).

    Attributes:
        floor_y: the floor's height (negative: below the table top).
        half_x, half_z: the walls' distances from the room's centre along its own x and z.
        yaw: the room's rotation about y, radians; its centre is the world origin.
        height: the walls' height above the floor.
        floor_texture, wall_texture: (H, W, 3) uint8; ``*_tex_scale`` their repeats per metre.
    """

    floor_y: float
    half_x: float
    half_z: float
    yaw: float
    height: float
    floor_texture: np.ndarray
    floor_tex_scale: float
    wall_texture: np.ndarray
    wall_tex_scale: float


@dataclass(frozen=True)
class Scene:
    """A table arrangement shared by all frames of a scene folder."""

    objects: tuple[PlacedObject, ...]
    table_half_size: float  # metres
    table_texture: np.ndarray  # (H, W, 3) uint8
    table_tex_scale: float  # texture repeats per metre
    background: np.ndarray  # (h, w, 3) uint8
    distractors: tuple[Distractor, ...] = ()
    room: Room | None = None


@dataclass(frozen=True)
class View:
    """A frame's camera (world -> camera ``R (3, 3)``, ``t (3,)`` metres; ``intrinsics``) and lighting."""

    R: np.ndarray
    t: np.ndarray
    lighting: Lighting
    intrinsics: Intrinsics


def _footprint(points_xz: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (K, 2) of table-plane points."""
    hull = ConvexHull(points_xz)
    return points_xz[hull.vertices]


def _polygons_overlap(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    """Separating-axis test for two convex polygons (K, 2), grown by ``margin``."""
    for poly in (a, b):
        e = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([e[:, 1], -e[:, 0]], axis=1)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        pa, pb = a @ normals.T, b @ normals.T  # (Ka, E), (Kb, E)
        sep = (pa.max(0) + margin < pb.min(0)) | (pb.max(0) + margin < pa.min(0))
        if np.any(sep):
            return False
    return True


def _upright_rotation(category: str, rng: np.random.Generator, lying_p: float) -> np.ndarray:
    """NOCS -> world rotation: a random yaw, and for bottles/cans sometimes lying on the side."""
    yaw = rotation_about_y(rng.uniform(0, 2 * np.pi))
    if category in ("bottle", "can") and rng.random() < lying_p:
        return yaw @ rotation_about_axis(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    return yaw


def material_style(config: SynthConfig) -> MaterialStyle:
    """The materials the config asks for."""
    return MaterialStyle(config.specular, config.shininess, config.texture_kinds)


def _place(foot: np.ndarray, radius: float, prints: list[np.ndarray], rng: np.random.Generator) -> np.ndarray | None:
    """A table position (2,) in the disc of ``radius`` where the footprint touches none of ``prints``, or None."""
    for _ in range(_PLACEMENT_TRIES):
        r, a = radius * np.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
        xz = np.array([r * np.cos(a), r * np.sin(a)])
        if not any(_polygons_overlap(foot + xz, f, _FOOTPRINT_MARGIN_M) for f in prints):
            return xz
    return None


def build_scene(
    config: SynthConfig,
    scene_index: int,
    rng: np.random.Generator,
    room_rng: np.random.Generator,
    clutter_rng: np.random.Generator,
    material_rng: np.random.Generator,
) -> Scene:
    """Draw the objects and their poses, the table and the background of a scene (from ``rng``), its room (from
    ``room_rng``), its distractors (from ``clutter_rng``) and every object's and distractor's material (from
    ``material_rng``), so that none of the room, clutter and material fields changes anything else.

    Objects are placed one by one at random table positions; a draw whose footprint (convex
    hull of the posed mesh in the table plane) overlaps an earlier one is retried, and an object
    that finds no free place is dropped, so objects never interpenetrate. Each stands on its
    lowest point. Distractors are placed the same way after the objects, in a slightly larger disc.
    """
    style = material_style(config)
    n = int(rng.integers(config.objects[0], config.objects[1] + 1))
    radius = 0.12 + 0.08 * n  # the placement disc grows with the number of objects
    placed: list[PlacedObject] = []
    prints: list[np.ndarray] = []
    for _k in range(n):
        cat = CATEGORY_NAMES[int(rng.integers(len(CATEGORY_NAMES)))]
        model = make_object(cat, rng)
        lo, hi = config.scale_ranges[cat]
        s = float(rng.uniform(lo, hi))
        Rw = _upright_rotation(cat, rng, config.lying_probability)
        V = s * model.all_triangles().reshape(-1, 3).astype(np.float64) @ Rw.T
        y0 = -V[:, 1].min()
        foot = _footprint(V[:, [0, 2]])
        xz = _place(foot, radius, prints, rng)
        if xz is None:
            continue
        prints.append(foot + xz)
        roles = sorted({p.role for p in model.parts})
        band = next((p.label_band for p in model.parts if p.label_band is not None), None)
        mats = {role: random_material(material_rng, role, band, style) for role in roles}
        iid = len(placed) + 1
        placed.append(
            PlacedObject(
                instance_id=iid,
                model_name=f"synth_{cat}_{config.split}_{scene_index:05d}_{iid:02d}",
                model=model,
                materials=mats,
                scale=s,
                R_world=Rw,
                t_world=np.array([xz[0], y0, xz[1]]),
            )
        )
    table_half = float(rng.uniform(0.8, 2.0))
    table_tex = table_texture(rng)
    table_scale = float(rng.uniform(0.4, 2.0))
    background = background_image(rng)

    room = None
    if room_rng.random() < config.room_probability:
        room = Room(
            floor_y=-float(room_rng.uniform(0.65, 0.9)),
            # beyond the table's corners whatever the room's yaw (a corner through a wall would cover the table)
            half_x=table_half * np.sqrt(2.0) + float(room_rng.uniform(0.3, 2.5)),
            half_z=table_half * np.sqrt(2.0) + float(room_rng.uniform(0.3, 2.5)),
            yaw=float(room_rng.uniform(0, 2 * np.pi)),
            height=float(room_rng.uniform(2.3, 3.2)),
            floor_texture=table_texture(room_rng),
            floor_tex_scale=float(room_rng.uniform(0.3, 1.5)),
            wall_texture=wall_texture(room_rng),
            wall_tex_scale=float(room_rng.uniform(0.3, 1.5)),
        )
    clutter = []
    lo_d, hi_d = config.distractors
    for _ in range(int(clutter_rng.integers(lo_d, hi_d + 1))):
        kind = DISTRACTOR_KINDS[int(clutter_rng.integers(len(DISTRACTOR_KINDS)))]
        tri, nrm = distractor_mesh(kind, clutter_rng)
        size = float(clutter_rng.uniform(*config.distractor_size_m))
        Rw = distractor_rotation(kind, clutter_rng)
        mat = random_material(material_rng, "body", None, style)
        V = size * tri.reshape(-1, 3).astype(np.float64) @ Rw.T
        foot = _footprint(V[:, [0, 2]])
        xz = _place(foot, radius + 0.15, prints, clutter_rng)
        if xz is None:
            continue
        prints.append(foot + xz)
        clutter.append(Distractor(kind, tri, nrm, mat, size, Rw, np.array([xz[0], -V[:, 1].min(), xz[1]])))
    return Scene(
        objects=tuple(placed),
        table_half_size=table_half,
        table_texture=table_tex,
        table_tex_scale=table_scale,
        background=background,
        distractors=tuple(clutter),
        room=room,
    )


def frame_intrinsics(config: SynthConfig, rng: np.random.Generator) -> Intrinsics:
    """A frame's camera: ``config.intrinsics`` with its focal length scaled by ``focal_scale``, fy / fx off by up to
    ``focal_aspect`` and the principal point moved by up to ``principal_point_jitter`` of the image size; the size
    is the config's. The config itself when it asks for no jitter."""
    base = config.intrinsics
    if not config.camera_varies:
        return base
    fs = float(rng.uniform(*config.focal_scale))
    aspect = float(rng.uniform(-config.focal_aspect, config.focal_aspect))
    dx, dy = rng.uniform(-config.principal_point_jitter, config.principal_point_jitter, 2)
    fx = base.fx * fs
    return Intrinsics(
        fx, fx * (1.0 + aspect), base.cx + dx * base.width, base.cy + dy * base.height, base.width, base.height
    )


def kelvin_rgb(kelvin: float) -> np.ndarray:
    """The RGB colour (max channel 1) of a black body at ``kelvin`` (Tanner Helland's fit to the CIE data, valid
    1000-40000 K): 2700 K is a warm bulb, 6500 K daylight."""
    t = kelvin / 100.0
    r = 1.0 if t <= 66 else 1.292936 * (t - 60) ** -0.1332047592
    g = 0.390081579 * np.log(t) - 0.631841444 if t <= 66 else 1.129890861 * (t - 60) ** -0.0755148492
    b = 1.0 if t >= 66 else (0.0 if t <= 19 else 0.543206789 * np.log(t - 10) - 1.196254089)
    c = np.clip(np.array([r, g, b], dtype=np.float64), 0.0, 1.0)
    return c / c.max()


def _look_at(eye: np.ndarray, target: np.ndarray, roll: float) -> tuple[np.ndarray, np.ndarray]:
    """World -> OpenCV camera (x right, y down, z forward) looking from ``eye`` at ``target``."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    R = rotation_about_axis(np.array([0.0, 0.0, 1.0]), roll) @ R
    return R, -R @ eye


def _direction(elevation: float, azimuth: float) -> np.ndarray:
    """Unit vector at ``elevation`` above the table plane (y up), ``azimuth`` about y, radians."""
    return np.array([np.cos(elevation) * np.sin(azimuth), np.sin(elevation), np.cos(elevation) * np.cos(azimuth)])


def sample_view(
    config: SynthConfig, scene: Scene, rng: np.random.Generator, intrinsics: Intrinsics | None = None
) -> View:
    """A camera at the configured distance and elevation looking at the objects, and lights.

    Views are redrawn (up to a fixed number of times) until every object centre projects into
    the image of ``intrinsics`` (None: the config's) at least 16 px from its border and is in front
    of the camera. Light 0, the key light, has an intensity in ``light_intensity``; fills a quarter to
    three quarters of a key light's; all are divided by sqrt(number of lights) so that more lights do
    not mean a brighter frame on average.
    """
    intr = intrinsics or config.intrinsics
    centres = np.array([o.t_world for o in scene.objects]).reshape(-1, 3)
    focus = centres.mean(0) if len(centres) else np.zeros(3)
    for _ in range(_CAMERA_TRIES):
        target = focus + rng.normal(0.0, 0.03, 3)
        d = rng.uniform(*config.camera_distance_m)
        el = np.deg2rad(rng.uniform(*config.camera_elevation_deg))
        az = rng.uniform(0, 2 * np.pi)
        eye = target + d * _direction(el, az)
        R, t = _look_at(eye, target, np.deg2rad(rng.normal(0.0, config.camera_roll_deg)))
        pc = centres @ R.T + t
        if len(pc) == 0:
            break
        uv = project(pc, intr)
        m = 16
        if np.all(pc[:, 2] > 0.1) and np.all(
            (uv[:, 0] > m) & (uv[:, 0] < intr.width - 1 - m) & (uv[:, 1] > m) & (uv[:, 1] < intr.height - 1 - m)
        ):
            break
    n_lights = int(rng.integers(config.lights[0], config.lights[1] + 1))
    tint = rng.uniform(0.85, 1.0, 3)
    amb = tuple(float(x) for x in rng.uniform(*config.ambient) * tint)
    pos, col = [], []
    key = rng.uniform(*config.light_intensity)
    for k in range(n_lights):
        lel = np.deg2rad(rng.uniform(*config.light_elevation_deg))
        laz, ld = rng.uniform(0, 2 * np.pi), rng.uniform(*config.light_distance_m)
        pw = focus + ld * _direction(lel, laz)
        pos.append(tuple(float(x) for x in R @ pw + t))
        power = key * (1.0 if k == 0 else rng.uniform(0.25, 0.75))
        colour = kelvin_rgb(rng.uniform(*config.light_temperature_k)) * rng.uniform(0.9, 1.0, 3)
        col.append(tuple(float(x) for x in power * colour / n_lights**0.5))
    softness = float(rng.uniform(*config.shadow_softness_px))
    lighting = Lighting(amb, tuple(pos), tuple(col), shadows=config.shadows, shadow_softness=softness)
    return View(R, t, lighting, intr)


def object_pose(obj: PlacedObject, view: View) -> tuple[np.ndarray, np.ndarray]:
    """Object -> camera rotation (3, 3) and translation (3,) metres for a view."""
    return view.R @ obj.R_world, view.R @ obj.t_world + view.t


def _plane(hx: float, hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Two triangles of the rectangle |x| <= hx, |z| <= hz in the y = 0 plane, normal +y."""
    quad = np.array([[-hx, 0, -hz], [hx, 0, -hz], [hx, 0, hz], [-hx, 0, -hz], [hx, 0, hz], [-hx, 0, hz]], np.float32)
    return quad.reshape(2, 3, 3), np.tile(np.array([0, 1, 0], np.float32), (2, 3, 1))


def _surface(tri: np.ndarray, nrm: np.ndarray, M: np.ndarray, texture: np.ndarray, scale: float) -> DrawItem:
    """A matte planar-mapped surface of the background (table, floor, wall): code 0, no NOCS."""
    return DrawItem(tri, nrm, M, texture, 2, scale, 0.1, 10.0, 0.0, False)


def _room_items(room: Room, view: View) -> list[DrawItem]:
    """The floor and the walls that face the camera (a wall whose back is to the camera stands between it and the
    table: it is left out of this view, as a photographer would stand in front of it)."""
    Ry = rotation_about_y(room.yaw)
    eye = -view.R.T @ view.t  # the camera centre, world frame
    tri, nrm = _plane(room.half_x, room.half_z)
    items = [
        _surface(
            tri,
            nrm,
            compose_srt(view.R @ Ry, view.R @ np.array([0, room.floor_y, 0]) + view.t, 1.0),
            room.floor_texture,
            room.floor_tex_scale,
        )
    ]
    half_h = room.height / 2
    up = np.array([0.0, room.floor_y + half_h, 0.0])
    # Each wall: a plane whose local y (its normal) points into the room; local x along the wall, z vertical.
    for normal, along, dist, width in (
        (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), room.half_z, room.half_x),
        (np.array([0.0, 0.0, -1.0]), np.array([-1.0, 0.0, 0.0]), room.half_z, room.half_x),
        (np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0]), room.half_x, room.half_z),
        (np.array([-1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), room.half_x, room.half_z),
    ):
        n_w, a_w = Ry @ normal, Ry @ along
        centre = up - dist * n_w
        if np.dot(eye - centre, n_w) <= 0:
            continue
        Rw = np.stack([a_w, n_w, np.cross(a_w, n_w)], axis=1)  # local x, y, z -> world
        tri, nrm = _plane(width, half_h)
        M = compose_srt(view.R @ Rw, view.R @ centre + view.t, 1.0)
        items.append(_surface(tri, nrm, M, room.wall_texture, room.wall_tex_scale))
    return items


def draw_items(scene: Scene, view: View) -> list[DrawItem]:
    """The room, the table, the distractors and every part of every object, posed in the view's camera frame."""
    tri, nrm = _plane(scene.table_half_size, scene.table_half_size)
    items = [_surface(tri, nrm, compose_srt(view.R, view.t, 1.0), scene.table_texture, scene.table_tex_scale)]
    if scene.room is not None:
        items += _room_items(scene.room, view)
    for d in scene.distractors:
        m = d.material
        M = compose_srt(view.R @ d.R_world, view.R @ d.t_world + view.t, d.scale)
        items.append(
            DrawItem(d.triangles, d.normals, M, m.texture, 0, m.tex_scale, m.specular, m.shininess, 0.0, False, True)
        )
    for o in scene.objects:
        R, t = object_pose(o, view)
        M = compose_srt(R, t, o.scale)
        for p in o.model.parts:
            mat = o.materials[p.role]
            items.append(
                DrawItem(
                    triangles=p.triangles,
                    normals=p.normals,
                    obj2cam=M,
                    texture=mat.texture,
                    mapping=p.mapping,
                    tex_scale=mat.tex_scale,
                    specular=mat.specular,
                    shininess=mat.shininess,
                    code=o.instance_id + (0.5 if p.is_handle else 0.0),
                    is_object=True,
                    casts_shadow=True,
                )
            )
    return items
