"""Headless OpenGL rendering (moderngl on EGL, e.g. Mesa llvmpipe on the CPU) of synthetic scenes.

One draw pass writes four pixel-aligned targets from the same rasterised fragments: RGB
(Blinn-Phong with textures, up to :data:`MAX_LIGHTS` point lights, the key light's shadows),
metric depth (camera-frame z, metres), NOCS coordinates (the model vertex interpolated, NOCS
units) and an instance/part code. Because depth and NOCS come from the same fragment,
``backproject(depth)`` mapped through the inverse pose equals the NOCS value up to float
round-off. There is no anti-aliasing: a blended edge pixel would carry no valid NOCS value.

Shadows: before the main pass, the items that cast shadows (objects, distractors) are drawn from
the key light (light 0) into a shadow map holding, per texel, the light-frame depth (metres) of
the nearest caster; its perspective frustum just covers the casters' bounding sphere, so every
shadowed point (on the table, the floor, another object) looks up a texel inside it. The main
pass darkens only light 0's diffuse and specular terms by the fraction of 12 filter taps (a
Poisson disc of the softness radius) that see a caster in front, so shadows change the colour
image only: depth, NOCS and codes come from the same geometry as without them.

Camera convention (OpenCV/NOCS): x right, y down, z forward, pixel centres at integer (u, v).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from monodiff9d.data.synthetic.config import MAX_LIGHTS  # the shaders' light arrays hold this many
from monodiff9d.geometry.camera import Intrinsics

_VERT = """
#version 330
uniform mat4 obj2cam;    // sRT: NOCS (or table) frame -> camera frame, metres
uniform mat3 rot;        // rotation part of obj2cam, for normals
uniform mat4 proj;       // camera frame -> clip
in vec3 in_pos;
in vec3 in_normal;
out vec3 v_cam;
out vec3 v_normal;
out vec3 v_local;
void main() {
    vec4 p = obj2cam * vec4(in_pos, 1.0);
    v_cam = p.xyz;
    v_normal = rot * in_normal;
    v_local = in_pos;
    gl_Position = proj * p;
}
"""

_FRAG = """
#version 330
uniform sampler2D tex;
uniform int mapping;        // 0 triplanar (NOCS), 1 cylindrical about y, 2 planar xz (table, metres)
uniform float tex_scale;
uniform float specular;
uniform float shininess;
uniform float code;         // instance code written to the id target (0 = not an object)
uniform int is_object;      // 1: write NOCS; 0: the table
uniform vec3 ambient;
uniform int n_lights;
uniform vec3 light_pos[4];  // camera frame, metres; light 0 is the key light (4: config.MAX_LIGHTS)
uniform vec3 light_col[4];
uniform int use_shadow;         // 1: light 0 is shadowed by the shadow map
uniform sampler2D shadow_map;   // light-frame z (metres) of the nearest caster, 1e9 where none
uniform mat4 light_view;        // camera frame -> key light frame (z towards the casters), metres
uniform float light_focal;      // the shadow map's projection: uv = 0.5 + 0.5 * light_focal * xy / z
uniform float shadow_radius;    // filter radius, texels
uniform float shadow_texel;     // 1 / shadow map side
in vec3 v_cam;
in vec3 v_normal;
in vec3 v_local;
layout(location = 0) out vec4 out_color;
layout(location = 1) out vec4 out_nocs;   // xyz = NOCS coordinate, w = code
layout(location = 2) out float out_depth; // metres along the optical axis
const float PI = 3.14159265358979;
const vec2 DISC[12] = vec2[](
    vec2(-0.326, -0.406), vec2(-0.840, -0.074), vec2(-0.696, 0.457), vec2(-0.203, 0.621),
    vec2(0.962, -0.195), vec2(0.473, -0.480), vec2(0.519, 0.767), vec2(0.185, -0.893),
    vec2(0.507, 0.064), vec2(0.896, 0.412), vec2(-0.322, -0.933), vec2(-0.792, -0.598));
// The fraction of the key light that reaches camera-frame point p (normal N, direction to the light L).
float key_light_visibility(vec3 p, vec3 N, vec3 L) {
    float ndl = max(dot(N, L), 0.0);
    float z0 = (light_view * vec4(p, 1.0)).z;
    float texel_m = 2.0 * z0 * shadow_texel / light_focal;  // a texel's footprint at p, metres
    vec4 pl = light_view * vec4(p + N * 1.5 * texel_m, 1.0);  // normal offset against self-shadowing
    if (pl.z <= 0.0) return 1.0;
    vec2 uv = 0.5 + 0.5 * light_focal * pl.xy / pl.z;
    if (any(lessThan(uv, vec2(0.0))) || any(greaterThan(uv, vec2(1.0)))) return 1.0;
    float slope = sqrt(max(1.0 - ndl * ndl, 0.0)) / max(ndl, 0.2);
    float bias = 0.002 + texel_m * (1.0 + 2.0 * slope + shadow_radius);
    float lit = 0.0;
    for (int k = 0; k < 12; ++k) {
        float z = texture(shadow_map, uv + DISC[k] * shadow_radius * shadow_texel).r;
        lit += (pl.z - bias > z) ? 0.0 : 1.0;
    }
    return lit / 12.0;
}
vec3 albedo() {
    if (mapping == 1) {
        float u = atan(v_local.z, v_local.x) / (2.0 * PI) + 0.5;
        return texture(tex, vec2(u * tex_scale, v_local.y + 0.5)).rgb;
    }
    if (mapping == 2) {
        return texture(tex, v_local.xz * tex_scale).rgb;
    }
    vec3 n = abs(normalize(v_normal));
    n = n / (n.x + n.y + n.z);
    vec3 q = (v_local + 0.5) * tex_scale;
    return n.x * texture(tex, q.zy).rgb + n.y * texture(tex, q.xz).rgb + n.z * texture(tex, q.xy).rgb;
}
void main() {
    vec3 N = normalize(v_normal);
    vec3 V = normalize(-v_cam);
    if (dot(N, V) < 0.0) N = -N;  // two-sided: open meshes (bowls, mugs) show their inside
    vec3 a = albedo();
    vec3 c = a * ambient;
    for (int i = 0; i < n_lights; ++i) {
        vec3 L = normalize(light_pos[i] - v_cam);
        vec3 H = normalize(L + V);
        float d = max(dot(N, L), 0.0);
        float s = d > 0.0 ? pow(max(dot(N, H), 0.0), shininess) : 0.0;
        float vis = (i == 0 && use_shadow == 1 && d > 0.0) ? key_light_visibility(v_cam, N, L) : 1.0;
        c += vis * light_col[i] * (a * d + specular * s);
    }
    out_color = vec4(clamp(c, 0.0, 1.0), 1.0);
    out_nocs = is_object == 1 ? vec4(v_local, code) : vec4(0.0);
    out_depth = v_cam.z;
}
"""

_SHADOW_VERT = """
#version 330
uniform mat4 obj2cam;
uniform mat4 light_view;
uniform mat4 light_proj;
in vec3 in_pos;
out float v_lz;
void main() {
    vec4 pl = light_view * (obj2cam * vec4(in_pos, 1.0));
    v_lz = pl.z;
    gl_Position = light_proj * pl;
}
"""

_SHADOW_FRAG = """
#version 330
in float v_lz;
layout(location = 0) out float out_z;
void main() { out_z = v_lz; }
"""

_BG_VERT = """
#version 330
in vec2 in_xy;
out vec2 uv;
void main() { uv = vec2(0.5 * (in_xy.x + 1.0), 0.5 * (1.0 - in_xy.y)); gl_Position = vec4(in_xy, 0.0, 1.0); }
"""

_BG_FRAG = """
#version 330
uniform sampler2D tex;
in vec2 uv;
layout(location = 0) out vec4 out_color;
layout(location = 1) out vec4 out_nocs;
layout(location = 2) out float out_depth;
void main() { out_color = vec4(texture(tex, uv).rgb, 1.0); out_nocs = vec4(0.0); out_depth = 0.0; }
"""


@dataclass(frozen=True)
class DrawItem:
    """One mesh to draw.

    Attributes:
        triangles: (T, 3, 3) float32 positions in the item's local frame (NOCS units or metres).
        normals: (T, 3, 3) float32 local-frame normals.
        obj2cam: (4, 4) float64 local -> camera sRT (``p_cam = s R p + t``).
        texture: (H, W, 3) uint8.
        mapping: 0 triplanar, 1 cylindrical, 2 planar table.
        tex_scale, specular, shininess: material parameters.
        code: id written to the code target (instance id, +0.5 for a mug handle); 0 for the table, the
            room and distractors (the background of the mask).
        is_object: whether the NOCS target is written.
        casts_shadow: whether it is drawn into the key light's shadow map (objects and distractors).
    """

    triangles: np.ndarray
    normals: np.ndarray
    obj2cam: np.ndarray
    texture: np.ndarray
    mapping: int
    tex_scale: float
    specular: float
    shininess: float
    code: float
    is_object: bool
    casts_shadow: bool = False


_NO_CASTER = 1.0e9  # the shadow map's clear value: no caster along that ray


@dataclass(frozen=True)
class Lighting:
    """Ambient RGB and 1 to :data:`MAX_LIGHTS` point lights (camera frame, metres; RGB intensities).

    Attributes:
        ambient: RGB ambient intensity.
        positions, colours: per light, camera-frame position (metres) and RGB intensity; light 0 is the key light.
        shadows: whether light 0 casts shadows.
        shadow_softness: the shadow filter's radius, shadow-map texels (0 = hard edges).
    """

    ambient: tuple[float, float, float]
    positions: tuple[tuple[float, float, float], ...]
    colours: tuple[tuple[float, float, float], ...]
    shadows: bool = False
    shadow_softness: float = 0.0


@dataclass(frozen=True)
class RenderOutput:
    """Pixel-aligned render targets, row 0 at the top of the image.

    Attributes:
        rgb: (H, W, 3) uint8.
        depth: (H, W) float32 metres (camera z); 0 where nothing but the background was drawn.
        nocs: (H, W, 3) float32 NOCS coordinates (object frame, unit box diagonal); 0 off objects.
        code: (H, W) float32 instance code (0 = background/table, k = instance k, k + 0.5 its handle).
    """

    rgb: np.ndarray
    depth: np.ndarray
    nocs: np.ndarray
    code: np.ndarray


def projection_matrix(intr: Intrinsics, near: float, far: float) -> np.ndarray:
    """OpenGL clip matrix (4, 4) for OpenCV-style camera points (y down), pixel centres at integers.

    A point projecting to pixel (u, v) lands at the centre of framebuffer column u and of row
    ``H - 1 - v`` (OpenGL rows count from the bottom); :meth:`Renderer.render` flips the rows back.
    """
    W, H = intr.width, intr.height
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * intr.fx / W
    P[0, 2] = 2.0 * (intr.cx + 0.5) / W - 1.0
    P[1, 1] = -2.0 * intr.fy / H
    P[1, 2] = 1.0 - 2.0 * (intr.cy + 0.5) / H
    P[2, 2] = (far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = 1.0
    return P


def _look_from(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4, 4) camera frame -> a frame at ``eye`` whose z points at ``target`` (metres)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    helper = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    M = np.eye(4)
    M[:3, :3] = np.stack([x, y, z])
    M[:3, 3] = -M[:3, :3] @ eye
    return M


def shadow_frustum(eye: np.ndarray, centre: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The key light's view (4, 4), projection (4, 4) and focal factor for casters within the sphere
    (``centre``, ``radius``; camera frame, metres): the narrowest perspective frustum from ``eye`` that holds it.

    A light within (or almost within) the sphere gets an 80-degree half-angle: casters beside or behind it then cast
    no shadow (rare: the default lights are 0.8-3 m from the scene, the casters within about 0.8 m of its centre)."""
    view = _look_from(eye, centre)
    d = float(np.linalg.norm(centre - eye))
    half = min(np.arcsin(min(radius / max(d, 1e-6), 0.95)) * 1.05 + 0.01, np.deg2rad(80.0))
    f = 1.0 / np.tan(half)
    near, far = max(0.02, d - radius - 0.05), d + radius + 0.1
    P = np.zeros((4, 4))
    P[0, 0] = P[1, 1] = f
    P[2, 2] = (far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = 1.0
    return view, P, f


def _caster_sphere(items: list[DrawItem]) -> tuple[np.ndarray, float] | None:
    """Bounding sphere (camera frame, metres) of the casters' local bounding boxes, or None without casters."""
    corners = []
    for it in items:
        if not it.casts_shadow:
            continue
        v = it.triangles.reshape(-1, 3)
        lo, hi = v.min(0).astype(np.float64), v.max(0).astype(np.float64)
        box = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        M = np.asarray(it.obj2cam, dtype=np.float64)
        corners.append(box @ M[:3, :3].T + M[:3, 3])
    if not corners:
        return None
    c = np.concatenate(corners)
    centre = 0.5 * (c.min(0) + c.max(0))
    return centre, float(np.linalg.norm(c - centre, axis=1).max())


class Renderer:
    """An offscreen moderngl context with framebuffers for one image size.

    Use as a context manager (``with Renderer(intr) as r: r.render(...)``) so the GL context is
    released. Raises ``RuntimeError`` with the backend's message when no headless GL context
    can be created (e.g. missing EGL/Mesa libraries).
    """

    def __init__(
        self,
        intrinsics: Intrinsics,
        near: float = 0.05,
        far: float = 20.0,
        backend: str = "egl",
        shadow_map_px: int = 1024,
    ) -> None:
        import moderngl  # imported here so the rest of the package does not need a GL stack

        try:
            self._ctx = moderngl.create_context(standalone=True, backend=backend, require=330)
        except Exception as e:  # the backends raise bare Exceptions with the loader's message
            raise RuntimeError(
                f"could not create a headless OpenGL context with backend {backend!r} ({e}); on Debian "
                "install the EGL/Mesa libraries: apt-get install -y libegl1 libgl1-mesa-dri libegl-mesa0"
            ) from e
        self.intrinsics = intrinsics
        self._near, self._far = near, far
        ctx = self._ctx
        W, H = intrinsics.width, intrinsics.height
        self._prog = ctx.program(vertex_shader=_VERT, fragment_shader=_FRAG)
        self._bg_prog = ctx.program(vertex_shader=_BG_VERT, fragment_shader=_BG_FRAG)
        quad = np.array([-1, -1, 1, -1, -1, 1, 1, 1], dtype="f4")
        self._bg_vbo = ctx.buffer(quad.tobytes())
        self._bg_vao = ctx.vertex_array(self._bg_prog, [(self._bg_vbo, "2f", "in_xy")])
        self._targets = [
            ctx.texture((W, H), 4, dtype="f1"),
            ctx.texture((W, H), 4, dtype="f4"),
            ctx.texture((W, H), 1, dtype="f4"),
        ]
        self._depth_rb = ctx.depth_renderbuffer((W, H))
        self._fbo = ctx.framebuffer(color_attachments=self._targets, depth_attachment=self._depth_rb)
        S = int(shadow_map_px)
        self._shadow_size = S
        self._shadow_prog = ctx.program(vertex_shader=_SHADOW_VERT, fragment_shader=_SHADOW_FRAG)
        self._shadow_tex = ctx.texture((S, S), 1, dtype="f4")
        self._shadow_tex.filter = (moderngl.NEAREST, moderngl.NEAREST)  # depths must not be blended
        self._shadow_tex.repeat_x = self._shadow_tex.repeat_y = False
        self._shadow_fbo = ctx.framebuffer(
            color_attachments=[self._shadow_tex], depth_attachment=ctx.depth_renderbuffer((S, S))
        )
        # Constant uniforms, set once (a program keeps its uniforms between draws).
        self._proj_for: Intrinsics | None = None
        self._set_camera(intrinsics)
        self._prog["tex"].value = 0
        self._prog["shadow_map"].value = 1
        self._prog["shadow_texel"].value = 1.0 / S
        self._bg_prog["tex"].value = 0

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def release(self) -> None:
        """Free the GL context and everything in it."""
        self._ctx.release()

    def _texture(self, img: np.ndarray, repeat: bool = True):
        img = np.ascontiguousarray(img, dtype=np.uint8)
        t = self._ctx.texture((img.shape[1], img.shape[0]), 3, img.tobytes(), alignment=1)
        t.repeat_x = t.repeat_y = repeat
        return t

    def _set_camera(self, intr: Intrinsics) -> None:
        if intr != self._proj_for:
            self._prog["proj"].write(projection_matrix(intr, self._near, self._far).T.astype("f4").tobytes())
            self._proj_for = intr

    def _shadow_pass(self, items: list[DrawItem], eye: np.ndarray, vaos: dict[int, Any]) -> bool:
        """Draw the casters' light-frame depth into the shadow map; False when there is none to draw."""
        import moderngl

        sphere = _caster_sphere(items)
        if sphere is None:
            return False
        view, P, f = shadow_frustum(eye, *sphere)
        ctx, prog = self._ctx, self._shadow_prog
        self._shadow_fbo.use()
        ctx.viewport = (0, 0, self._shadow_size, self._shadow_size)
        self._shadow_fbo.clear(_NO_CASTER, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable(moderngl.DEPTH_TEST)
        prog["light_view"].write(view.T.astype("f4").tobytes())
        prog["light_proj"].write(P.T.astype("f4").tobytes())
        for k, it in enumerate(items):
            if it.casts_shadow:
                prog["obj2cam"].write(np.asarray(it.obj2cam, dtype=np.float64).T.astype("f4").tobytes())
                vaos[k].render(moderngl.TRIANGLES)
        self._prog["light_view"].write(view.T.astype("f4").tobytes())
        self._prog["light_focal"].value = float(f)
        return True

    def render(
        self,
        items: list[DrawItem],
        lighting: Lighting,
        background: np.ndarray,
        intrinsics: Intrinsics | None = None,
    ) -> RenderOutput:
        """Draw ``background`` (an (h, w, 3) uint8 image stretched over the frame), then ``items``.

        ``intrinsics``: this frame's camera (None: the renderer's); its image size must be the renderer's.
        """
        import moderngl

        ctx = self._ctx
        W, H = self.intrinsics.width, self.intrinsics.height
        intr = intrinsics or self.intrinsics
        if (intr.width, intr.height) != (W, H):
            raise ValueError(
                f"Renderer.render: intrinsics for {intr.width}x{intr.height}, but the renderer draws {W}x{H}"
            )
        if not 1 <= len(lighting.positions) <= MAX_LIGHTS or len(lighting.colours) != len(lighting.positions):
            raise ValueError(f"Renderer.render: expected 1 to {MAX_LIGHTS} lights with one colour each")
        self._set_camera(intr)
        released: list[Any] = []
        vbos, vaos, shadow_vaos = [], [], {}
        prog = self._prog
        for k, it in enumerate(items):
            data = np.concatenate([it.triangles.reshape(-1, 3), it.normals.reshape(-1, 3)], axis=1).astype("f4")
            vbo = ctx.buffer(data.tobytes())
            vbos.append(vbo)
            vaos.append(ctx.vertex_array(prog, [(vbo, "3f 3f", "in_pos", "in_normal")]))
            if it.casts_shadow and lighting.shadows:
                shadow_vaos[k] = ctx.vertex_array(self._shadow_prog, [(vbo, "3f 12x", "in_pos")])
        released += vbos + vaos + list(shadow_vaos.values())
        shadowed = lighting.shadows and self._shadow_pass(items, np.asarray(lighting.positions[0], float), shadow_vaos)

        self._fbo.use()
        ctx.viewport = (0, 0, W, H)
        self._fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE | moderngl.BLEND)
        bg = self._texture(background, repeat=False)
        released.append(bg)
        bg.use(0)
        self._bg_vao.render(moderngl.TRIANGLE_STRIP)

        ctx.enable(moderngl.DEPTH_TEST)
        prog["ambient"].value = tuple(lighting.ambient)
        n = len(lighting.positions)
        prog["n_lights"].value = n
        pos = list(lighting.positions) + [(0.0, 0.0, 0.0)] * (MAX_LIGHTS - n)
        col = list(lighting.colours) + [(0.0, 0.0, 0.0)] * (MAX_LIGHTS - n)
        prog["light_pos"].write(np.asarray(pos, dtype="f4").tobytes())
        prog["light_col"].write(np.asarray(col, dtype="f4").tobytes())
        prog["use_shadow"].value = int(shadowed)
        prog["shadow_radius"].value = float(lighting.shadow_softness)
        self._shadow_tex.use(1)
        for it, vao in zip(items, vaos, strict=True):
            tex = self._texture(it.texture)
            released.append(tex)
            tex.use(0)
            M = np.asarray(it.obj2cam, dtype=np.float64)
            prog["obj2cam"].write(M.T.astype("f4").tobytes())
            Rn = M[:3, :3] / np.cbrt(np.linalg.det(M[:3, :3]))
            prog["rot"].write(Rn.T.astype("f4").tobytes())
            prog["mapping"].value = int(it.mapping)
            prog["tex_scale"].value = float(it.tex_scale)
            prog["specular"].value = float(it.specular)
            prog["shininess"].value = float(it.shininess)
            prog["code"].value = float(it.code)
            prog["is_object"].value = int(it.is_object)
            vao.render(moderngl.TRIANGLES)

        rgb = np.frombuffer(self._targets[0].read(), dtype=np.uint8).reshape(H, W, 4)[::-1, :, :3]
        nc = np.frombuffer(self._targets[1].read(), dtype=np.float32).reshape(H, W, 4)[::-1]
        depth = np.frombuffer(self._targets[2].read(), dtype=np.float32).reshape(H, W)[::-1]
        for r in released:
            r.release()
        return RenderOutput(rgb.copy(), depth.copy(), nc[..., :3].copy(), nc[..., 3].copy())
