"""monodiff9d.drawing: box projection, pose overlays, side views, PLY and PNG files."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
from PIL import Image

from monodiff9d.data.categories import category
from monodiff9d.drawing import (
    NEAR_PLANE,
    DrawnObject,
    box_edges,
    default_line_width,
    draw_poses,
    edge_shades,
    encode_png,
    project_box,
    save_png,
    side_view,
    write_ply,
)
from monodiff9d.geometry.boxes import BOX_EDGES, box_corners
from monodiff9d.geometry.camera import Intrinsics

MUG = category("mug").colour
K100 = Intrinsics(100.0, 100.0, 50.0, 50.0, 100, 100)
K640 = Intrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)
# Object +y up in the image: the object's y and z axes flipped (a proper rotation, det +1).
UPRIGHT = np.diag([1.0, -1.0, -1.0])


def rot_y(deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def black() -> np.ndarray:
    return np.zeros((480, 640, 3), np.uint8)


def upright_mug(**kw) -> DrawnObject:
    return DrawnObject(category=6, rotation=UPRIGHT, translation=np.array([0.0, 0.0, 1.0]), size=np.full(3, 0.2), **kw)


def pix(img: np.ndarray, uv) -> tuple[int, int, int]:
    u, v = round(float(uv[0])), round(float(uv[1]))
    return tuple(int(c) for c in img[v, u])


# ------------------------------------------------------------------------------------------ projection


def test_project_box_identity_by_hand():
    px, depth = project_box(np.eye(3), [0.0, 0.0, 1.0], [0.2, 0.2, 0.2], K100)
    assert px.shape == (8, 2) and depth.shape == (8,)
    # Corner signs (NOCS order) +-0.1 m; depth 1 +- 0.1: u = 50 + 100 * x / z.
    near, far = 100 * 0.1 / 0.9, 100 * 0.1 / 1.1  # 11.11 px, 9.09 px
    expected = np.array(
        [
            [50 + far, 50 + far],
            [50 + near, 50 + near],
            [50 - far, 50 + far],
            [50 - near, 50 + near],
            [50 + far, 50 - far],
            [50 + near, 50 - near],
            [50 - far, 50 - far],
            [50 - near, 50 - near],
        ]
    )
    np.testing.assert_allclose(px, expected, atol=1e-9)
    np.testing.assert_allclose(depth, [1.1, 0.9] * 4)


def test_project_box_applies_rotation_object_to_camera():
    # Rz(90) maps object +x to camera +y: corner 0 (+0.1, +0.1, +0.1) -> camera (-0.1, +0.1, 1.1).
    px, _ = project_box(rot_z(90.0), [0.0, 0.0, 1.0], [0.2, 0.2, 0.2], K100)
    np.testing.assert_allclose(px[0], [50 - 100 * 0.1 / 1.1, 50 + 100 * 0.1 / 1.1], atol=1e-9)
    # Extents follow the object axes: size (0.4, 0.2, 0.2) is 0.4 m along camera y after Rz(90).
    px, _ = project_box(rot_z(90.0), [0.0, 0.0, 1.0], [0.4, 0.2, 0.2], K100)
    np.testing.assert_allclose(np.ptp(px[:, 1]), 2 * 100 * 0.2 / 0.9, atol=1e-9)
    np.testing.assert_allclose(np.ptp(px[:, 0]), 2 * 100 * 0.1 / 0.9, atol=1e-9)


def test_project_box_behind_camera_is_nan_with_depth():
    px, depth = project_box(np.eye(3), [0.0, 0.0, -1.0], [0.2, 0.2, 0.2], K100)
    assert np.all(np.isnan(px))
    np.testing.assert_allclose(depth, [-0.9, -1.1] * 4)


def test_box_edges_are_the_twelve_edges_grouped_bottom_pillars_top():
    e = box_edges()
    assert e.shape == (12, 2)
    assert {frozenset(p) for p in e.tolist()} == {frozenset(p) for p in BOX_EDGES.tolist()}
    signs = np.sign(box_corners(np.ones(3)))
    assert np.all(signs[e[:4], 1] == -1)  # bottom: the -y face
    assert np.all(signs[e[8:], 1] == +1)  # top: the +y face
    assert np.all(signs[e[4:8, 0], 1] != signs[e[4:8, 1], 1])  # pillars join the faces
    np.testing.assert_array_equal(edge_shades(), [0.3] * 4 + [0.6] * 4 + [1.0] * 4)


# ------------------------------------------------------------------------------------------ draw_poses


def test_draw_poses_colours_edges_and_leaves_the_rest_black():
    img = black()
    out = draw_poses(img, [upright_mug()], K640, labels=False, axes=False)
    assert out.shape == img.shape and out.dtype == np.uint8
    R, t, s = UPRIGHT, np.array([0.0, 0.0, 1.0]), np.full(3, 0.2)
    corners = box_corners(s) @ R.T + t
    e = box_edges()
    mids = (corners[e[:, 0]] + corners[e[:, 1]]) / 2.0  # the projection of a 3D midpoint lies on the 2D edge
    uv = K640.fx * mids[:, :2] / mids[:, 2:] + [K640.cx, K640.cy]
    for k in range(8, 12):  # top edges: full category colour
        assert pix(out, uv[k]) == MUG
    for k in range(4):  # bottom edges: NOCS shading x0.3
        assert pix(out, uv[k]) == tuple(int(c * 0.3) for c in MUG)
    for k in range(4, 8):  # pillars x0.6
        assert pix(out, uv[k]) == tuple(int(c * 0.6) for c in MUG)
    # The top face is above the bottom face in the image (object +y up).
    assert uv[8:, 1].max() < uv[:4, 1].min()
    # Nothing outside the projected box (plus the line half-width) is drawn.
    px, _ = project_box(R, t, s, K640)
    lo, hi = np.floor(px.min(0)) - 3, np.ceil(px.max(0)) + 3
    drawn_v, drawn_u = np.nonzero(out.any(-1))
    assert drawn_u.size > 500
    assert drawn_u.min() >= lo[0] and drawn_u.max() <= hi[0] and drawn_v.min() >= lo[1] and drawn_v.max() <= hi[1]
    assert pix(out, (5, 5)) == (0, 0, 0) and pix(out, (630, 470)) == (0, 0, 0)


def test_draw_poses_does_not_modify_the_input_and_is_deterministic():
    rng = np.random.default_rng(3)
    img = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    before = img.copy()
    objs = [upright_mug(score=0.87), DrawnObject(1, rot_y(40) @ UPRIGHT, [0.2, 0.05, 1.3], [0.08, 0.25, 0.08])]
    a = draw_poses(img, objs, K640)
    b = draw_poses(img, objs, K640)
    np.testing.assert_array_equal(img, before)
    assert a is not img and not np.shares_memory(a, img)
    np.testing.assert_array_equal(a, b)
    assert np.any(a != img)


def test_draw_poses_accepts_dicts_and_attribute_records_alike():
    obj = upright_mug(score=0.5)
    as_dict = {"category": 6, "rotation": obj.rotation, "translation": obj.translation, "size": obj.size, "score": 0.5}
    as_ns = SimpleNamespace(**as_dict)
    ref = draw_poses(black(), [obj], K640)
    np.testing.assert_array_equal(draw_poses(black(), [as_dict], K640), ref)
    np.testing.assert_array_equal(draw_poses(black(), (as_ns,), K640), ref)


def test_default_line_width_is_three_pixels_at_640x480():
    assert default_line_width(640, 480) == 3
    assert default_line_width(1280, 960) == 6
    assert default_line_width(64, 48) == 1
    out = draw_poses(black(), [upright_mug()], K640, labels=False, axes=False)
    # The near top edge (corners 0 and 2, camera y = -0.1, z = 0.9) is a horizontal line at this row:
    row = K640.cy - K640.fx * 0.1 / 0.9
    col = out[int(row) - 5 : int(row) + 6, 320]  # the far top edge is 10 px lower
    assert sum(tuple(c) == MUG for c in col) == 3
    thick = draw_poses(black(), [upright_mug()], K640, labels=False, axes=False, line_width=7)
    assert sum(tuple(c) == MUG for c in thick[int(row) - 5 : int(row) + 6, 320]) == 7


def test_draw_poses_axes_are_red_green_blue_from_the_centre():
    R, t, s = rot_y(30.0) @ UPRIGHT, np.array([0.0, 0.0, 1.0]), np.array([0.2, 0.2, 0.2])
    out = draw_poses(black(), [DrawnObject(6, R, t, s)], K640, labels=False)
    for k, colour in enumerate([(255, 0, 0), (0, 255, 0), (0, 0, 255)]):
        p = t + R[:, k] * s[k] / 4.0  # halfway along the axis (which ends at the face centre)
        uv = K640.fx * p[:2] / p[2] + [K640.cx, K640.cy]
        assert pix(out, uv) == colour
    no_axes = draw_poses(black(), [DrawnObject(6, R, t, s)], K640, labels=False, axes=False)
    p = t + R[:, 1] * s[1] / 4.0
    assert pix(no_axes, K640.fx * p[:2] / p[2] + [K640.cx, K640.cy]) == (0, 0, 0)


def test_draw_poses_label_sits_above_the_box_on_a_dark_background():
    plain = draw_poses(black(), [upright_mug(score=0.9)], K640, labels=False, axes=False)
    labelled = draw_poses(black(), [upright_mug(score=0.9)], K640, labels=True, axes=False)
    diff_v, diff_u = np.nonzero(np.any(plain != labelled, axis=-1))
    assert diff_v.size > 50
    px, _ = project_box(UPRIGHT, [0.0, 0.0, 1.0], [0.2] * 3, K640)
    top = px[np.argmin(px[:, 1])]
    assert diff_v.max() <= top[1] + 1  # above the topmost corner
    assert abs(np.median(diff_u) - top[0]) < 40  # centred on it
    white = np.all(labelled == 255, axis=-1)
    assert white.sum() > 10  # the text
    # A different label text gives different pixels; a box out of view gets no label.
    other = draw_poses(black(), [upright_mug(score=0.9, label="cup")], K640, axes=False)
    assert np.any(other != labelled)
    away = DrawnObject(6, UPRIGHT, [5.0, 0.0, 1.0], [0.2] * 3, score=0.9)
    np.testing.assert_array_equal(draw_poses(black(), [away], K640), black())


def test_box_behind_the_camera_draws_nothing():
    behind = DrawnObject(6, UPRIGHT, [0.0, 0.0, -1.0], [0.2] * 3, score=0.9)
    np.testing.assert_array_equal(draw_poses(black(), [behind], K640), black())
    # Just behind the near plane, wholly: still nothing.
    at = DrawnObject(6, UPRIGHT, [0.0, 0.0, NEAR_PLANE - 0.06], [0.1] * 3, score=0.9)
    np.testing.assert_array_equal(draw_poses(black(), [at], K640), black())


def test_box_straddling_the_near_plane_draws_only_its_front():
    # x in [0.01, 0.11] m and z in [-0.05, 0.15] m: every point in front of the camera projects right of cx;
    # projecting the corners behind it naively (u = cx + f x / z, z < 0) would land on the left.
    obj = DrawnObject(6, np.eye(3), [0.06, 0.0, 0.05], [0.1, 0.1, 0.2], score=0.5)
    out = draw_poses(black(), [obj], K640, labels=False)
    assert np.any(out[:, 330:] != 0)
    assert not np.any(out[:, : int(K640.cx) - 2] != 0)
    # An edge crossing the near plane is cut there, not dropped: its front part is drawn.
    flat = DrawnObject(6, np.eye(3), [0.06, 0.0, 0.05], [0.1, 0.02, 0.2])
    out = draw_poses(black(), [flat], K640, labels=False, axes=False)
    p = np.array([0.01, 0.01, 0.1])  # on the edge from corner (-x, +y, +z) at z = 0.15 to (-x, +y, -z) at z = -0.05
    assert pix(out, K640.fx * p[:2] / p[2] + [K640.cx, K640.cy]) == MUG  # a top edge (corners 2-3)
    # Centred on the optical axis, crossing the camera: no crash, a valid image.
    centred = draw_poses(black(), [DrawnObject(6, np.eye(3), [0.0, 0.0, 0.0], [0.2] * 3, score=0.5)], K640)
    assert centred.shape == (480, 640, 3) and centred.dtype == np.uint8


def test_draw_poses_far_off_image_and_tiny_depth_do_not_hang_or_crash():
    objs = [
        DrawnObject(2, np.eye(3), [1e6, -1e6, 1.0], [0.2] * 3),
        DrawnObject(3, np.eye(3), [0.0, 0.0, NEAR_PLANE + 1e-9], [5.0, 5.0, 1e-6]),
    ]
    out = draw_poses(black(), objs, K640)
    assert out.shape == (480, 640, 3)


def good_obj(**over):
    d = {"category": 6, "rotation": np.eye(3), "translation": [0.0, 0.0, 1.0], "size": [0.2, 0.2, 0.2]}
    d.update(over)
    return d


@pytest.mark.parametrize(
    ("image", "match"),
    [
        (np.zeros((480, 640, 3), np.float32), "image: expected dtype uint8"),
        (np.zeros((480, 640), np.uint8), r"image: expected shape \(H, W, 3\)"),
        (np.zeros((480, 640, 4), np.uint8), r"image: expected shape \(H, W, 3\)"),
        ([[0, 0, 0]], "image: expected an"),
        (np.zeros((240, 320, 3), np.uint8), "image: is 320x240 but the intrinsics are for 640x480"),
    ],
)
def test_draw_poses_rejects_bad_images(image, match):
    with pytest.raises(ValueError, match=match):
        draw_poses(image, [good_obj()], K640)


@pytest.mark.parametrize(
    ("obj", "match"),
    [
        (good_obj(category=0), r"objects\[0\]\.category"),
        (good_obj(category=7), r"objects\[0\]\.category"),
        (good_obj(category=True), r"objects\[0\]\.category"),
        (good_obj(category=6.0), r"objects\[0\]\.category"),
        (good_obj(rotation=np.eye(4)), r"objects\[0\]\.rotation: expected shape \(3, 3\)"),
        (good_obj(rotation=np.full((3, 3), np.nan)), r"objects\[0\]\.rotation: contains NaN"),
        (good_obj(rotation=0.3 * np.eye(3)), r"objects\[0\]\.rotation: not a rotation.*scale"),
        (good_obj(rotation=np.diag([1.0, 1.0, -1.0])), r"objects\[0\]\.rotation: not a rotation"),
        (good_obj(translation=[0.0, np.nan, 1.0]), r"objects\[0\]\.translation: contains NaN"),
        (good_obj(translation=[0.0, 1.0]), r"objects\[0\]\.translation: expected shape \(3,\)"),
        (good_obj(size=[0.2, 0.0, 0.2]), r"objects\[0\]\.size: box extents must be positive"),
        (good_obj(size=[np.inf, 0.2, 0.2]), r"objects\[0\]\.size: contains NaN"),
        (good_obj(score=float("nan")), r"objects\[0\]\.score"),
        (good_obj(label=3), r"objects\[0\]\.label"),
        ({"category": 6, "rotation": np.eye(3), "size": [0.2] * 3}, r"objects\[0\]: missing field 'translation'"),
    ],
)
def test_draw_poses_rejects_bad_objects(obj, match):
    with pytest.raises(ValueError, match=match):
        draw_poses(black(), [obj], K640)


def test_draw_poses_rejects_bad_arguments():
    with pytest.raises(ValueError, match="objects: expected a sequence"):
        draw_poses(black(), good_obj(), K640)
    with pytest.raises(ValueError, match="intrinsics"):
        draw_poses(black(), [good_obj()], K640.K)
    with pytest.raises(ValueError, match="line_width"):
        draw_poses(black(), [good_obj()], K640, line_width=0)
    with pytest.raises(ValueError, match=r"objects\[1\]\.category"):
        draw_poses(black(), [good_obj(), good_obj(category=9)], K640)


def test_project_box_rejects_bad_inputs():
    with pytest.raises(ValueError, match=r"R: expected shape \(3, 3\)"):
        project_box(np.eye(3)[:2], [0, 0, 1], [0.2] * 3, K100)
    with pytest.raises(ValueError, match="t: contains NaN"):
        project_box(np.eye(3), [0, np.nan, 1], [0.2] * 3, K100)
    with pytest.raises(ValueError, match="size"):
        project_box(np.eye(3), [0, 0, 1], [0.2, -0.1, 0.2], K100)


# ------------------------------------------------------------------------------------------- side view


def colour_mask(img: np.ndarray, colour) -> np.ndarray:
    return np.all(img == np.asarray(colour, np.uint8), axis=-1)


def test_side_view_size_colour_and_determinism():
    rng = np.random.default_rng(0)
    pts = rng.normal([0.0, 0.0, 1.0], 0.05, (500, 3))
    objs = [upright_mug()]
    img = side_view(pts, objs)
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    assert colour_mask(img, MUG).sum() > 50
    small = side_view(pts, objs, size=(300, 200), view="top")
    assert small.shape == (200, 300, 3)
    assert colour_mask(small, MUG).sum() > 20
    np.testing.assert_array_equal(side_view(pts, objs), img)
    assert side_view(None, ()).shape == (480, 640, 3)  # empty scene: axes and the camera only


def test_side_view_axes_show_depth_to_the_right_and_up_upwards():
    near = DrawnObject(1, UPRIGHT, [0.0, 0.3, 0.5], [0.1] * 3)  # bottle: near, low (camera y down)
    far = DrawnObject(4, UPRIGHT, [0.0, -0.3, 1.5], [0.1] * 3)  # can: far, high
    side = side_view(None, [near, far], view="side", legend=False)
    bv, bu = np.nonzero(colour_mask(side, category("bottle").colour))
    cv, cu = np.nonzero(colour_mask(side, category("can").colour))
    assert np.median(bu) < np.median(cu)  # depth increases to the right
    assert np.median(bv) > np.median(cv)  # the higher object (smaller camera y) is higher in the picture
    left = DrawnObject(1, UPRIGHT, [-0.4, 0.0, 1.5], [0.1] * 3)
    right = DrawnObject(4, UPRIGHT, [0.4, 0.0, 0.5], [0.1] * 3)
    top = side_view(None, [left, right], view="top", legend=False)
    bv, bu = np.nonzero(colour_mask(top, category("bottle").colour))
    cv, cu = np.nonzero(colour_mask(top, category("can").colour))
    assert np.median(bu) < np.median(cu)  # camera x to the right
    assert np.median(bv) < np.median(cv)  # depth upwards: the far bottle is higher


def test_side_view_point_colours_and_bad_inputs():
    pts = np.random.default_rng(1).normal([0.0, 0.0, 1.0], 0.05, (400, 3))
    red = np.tile(np.array([[250, 10, 10]], np.uint8), (400, 1))
    grey = side_view(pts, ())
    coloured = side_view(pts, (), point_colors=red)
    assert np.any(grey != coloured)
    with pytest.raises(ValueError, match="view"):
        side_view(pts, (), view="front")
    with pytest.raises(ValueError, match=r"points: expected shape \(N, 3\)"):
        side_view(pts[:, :2], ())
    with pytest.raises(ValueError, match=r"point_colors: expected shape \(400, 3\)"):
        side_view(pts, (), point_colors=red[:10])
    with pytest.raises(ValueError, match=r"objects\[0\]\.category"):
        side_view(pts, [good_obj(category=0)])
    with pytest.raises(ValueError, match="size"):
        side_view(pts, (), size=(5, 5))


# ------------------------------------------------------------------------------------------------ files


def read_ply(path: Path) -> tuple[str, dict[str, np.ndarray]]:
    """A small reader of the two layouts write_ply produces (vertex x y z r g b, edge v1 v2 r g b)."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii")
    counts = {ln.split()[1]: int(ln.split()[2]) for ln in header.splitlines() if ln.startswith("element")}
    nv, ne = counts["vertex"], counts.get("edge", 0)
    out = {}
    if "binary_little_endian" in header:
        vdt = np.dtype([("xyz", "<f4", (3,)), ("rgb", "u1", (3,))])
        edt = np.dtype([("v", "<i4", (2,)), ("rgb", "u1", (3,))])
        v = np.frombuffer(data, vdt, nv, end)
        e = np.frombuffer(data, edt, ne, end + nv * vdt.itemsize)
        assert end + nv * vdt.itemsize + ne * edt.itemsize == len(data)
        out = {"xyz": v["xyz"], "rgb": v["rgb"], "edges": e["v"], "edge_rgb": e["rgb"]}
    else:
        rows = [ln.split() for ln in data[end:].decode("ascii").splitlines()]
        assert len(rows) == nv + ne
        v = np.array(rows[:nv], dtype=np.float64).reshape(nv, 6)
        e = np.array(rows[nv:], dtype=np.int64).reshape(ne, 5)
        out = {"xyz": v[:, :3], "rgb": v[:, 3:], "edges": e[:, :2], "edge_rgb": e[:, 2:]}
    return header, out


@pytest.mark.parametrize("binary", [False, True])
def test_write_ply_round_trip(tmp_path, binary):
    rng = np.random.default_rng(2)
    pts = rng.normal([0.0, 0.0, 1.0], 0.1, (50, 3))
    cols = rng.integers(0, 256, (50, 3)).astype(np.uint8)
    R, t, s = rot_y(25.0) @ UPRIGHT, np.array([0.05, 0.02, 0.9]), np.array([0.1, 0.15, 0.12])
    objs = [DrawnObject(6, R, t, s), {"category": 1, "rotation": np.eye(3), "translation": t, "size": s}]
    path = write_ply(tmp_path / "sub" / "scene.ply", pts, cols, objs, binary=binary)
    assert path == tmp_path / "sub" / "scene.ply"
    assert sorted(p.name for p in path.parent.iterdir()) == ["scene.ply"]  # no temporary left
    header, d = read_ply(path)
    assert ("binary_little_endian" in header) == binary
    assert len(d["xyz"]) == 50 + 16 and len(d["edges"]) == 24
    np.testing.assert_allclose(d["xyz"][:50], pts, atol=1e-6)
    np.testing.assert_array_equal(d["rgb"][:50], cols)
    np.testing.assert_allclose(d["xyz"][50:58], box_corners(s) @ R.T + t, atol=1e-6)
    np.testing.assert_array_equal(d["rgb"][50:58], np.tile(MUG, (8, 1)))
    np.testing.assert_array_equal(d["edges"][:12], box_edges() + 50)
    np.testing.assert_array_equal(d["edges"][12:], box_edges() + 58)
    np.testing.assert_array_equal(d["edge_rgb"][12:], np.tile(category("bottle").colour, (12, 1)))
    if not binary:  # trimesh reads the ASCII file with boxes as a path over all vertices
        m = trimesh.load(path)
        assert len(m.vertices) == 66
        np.testing.assert_allclose(np.asarray(m.vertices)[:50], pts, atol=1e-6)
    again = write_ply(tmp_path / "again.ply", pts, cols, objs, binary=binary)
    assert again.read_bytes() == path.read_bytes()


@pytest.mark.parametrize("binary", [False, True])
def test_write_ply_points_only_is_a_plain_point_cloud(tmp_path, binary):
    pts = np.random.default_rng(4).normal(size=(20, 3))
    cols = np.arange(60).reshape(20, 3).astype(np.uint8)
    path = write_ply(tmp_path / "pts.ply", pts, cols, binary=binary)
    m = trimesh.load(path)
    assert isinstance(m, trimesh.PointCloud)
    np.testing.assert_allclose(m.vertices, pts, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(m.colors)[:, :3], cols)
    grey = write_ply(tmp_path / "grey.ply", pts)
    assert np.all(read_ply(grey)[1]["rgb"] == 128)
    boxes_only = write_ply(tmp_path / "boxes.ply", None, objects=[upright_mug()])
    assert len(read_ply(boxes_only)[1]["xyz"]) == 8


def test_write_ply_rejects_bad_inputs(tmp_path):
    pts = np.zeros((4, 3))
    with pytest.raises(ValueError, match="points: contains NaN"):
        write_ply(tmp_path / "a.ply", np.full((4, 3), np.nan))
    with pytest.raises(ValueError, match=r"points: expected shape \(N, 3\)"):
        write_ply(tmp_path / "a.ply", np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"colors: expected shape \(4, 3\)"):
        write_ply(tmp_path / "a.ply", pts, np.zeros((3, 3), np.uint8))
    with pytest.raises(ValueError, match=r"colors: RGB values must lie in 0\.\.255"):
        write_ply(tmp_path / "a.ply", pts, np.full((4, 3), 300))
    with pytest.raises(ValueError, match=r"objects\[0\]\.category"):
        write_ply(tmp_path / "a.ply", pts, objects=[good_obj(category=7)])
    assert not list(tmp_path.iterdir())


def test_save_png_round_trip_and_bytes(tmp_path):
    img = np.random.default_rng(5).integers(0, 256, (31, 47, 3), dtype=np.uint8)
    path = save_png(tmp_path / "out" / "x.png", img)
    assert path == tmp_path / "out" / "x.png"
    np.testing.assert_array_equal(np.asarray(Image.open(path).convert("RGB")), img)
    assert path.read_bytes() == encode_png(img) == save_png(tmp_path / "y.png", img.copy()).read_bytes()
    assert sorted(p.name for p in path.parent.iterdir()) == ["x.png"]
    with pytest.raises(ValueError, match="image: expected dtype uint8"):
        save_png(tmp_path / "z.png", img.astype(np.float32))
    with pytest.raises(ValueError, match=r"image: expected shape \(H, W, 3\)"):
        save_png(tmp_path / "z.png", img[..., 0])
    assert not (tmp_path / "z.png").exists()


# --- draw_masks --------------------------------------------------------------------------------------------------


def test_draw_masks_blends_inside_outlines_the_edge_and_leaves_the_rest():
    from monodiff9d.data.categories import category
    from monodiff9d.drawing import draw_masks

    img = np.full((60, 80, 3), 100, np.uint8)
    m = np.zeros((1, 60, 80), bool)
    m[0, 30:50, 20:40] = True
    out = draw_masks(img, m, [2], alpha=0.5, scores=None)
    colour = np.array(category(2).colour, float)
    np.testing.assert_array_equal(out[40, 30], np.rint(0.5 * 100 + 0.5 * colour).astype(np.uint8))  # inside
    np.testing.assert_array_equal(out[49, 30], colour.astype(np.uint8))  # the outline, in the category colour
    np.testing.assert_array_equal(out[58, 78], [100, 100, 100])  # far away: untouched
    assert out[25:30, 20:40].any() and not np.array_equal(out[20:30, 15:45], img[20:30, 15:45])  # the label above
    np.testing.assert_array_equal(img, 100)  # the input is not modified
    # alpha 0 leaves the inside as it was; a later mask covers an earlier one
    two = np.zeros((2, 60, 80), bool)
    two[0, 10:40, 10:40] = two[1, 20:30, 20:30] = True
    over = draw_masks(img, two, [1, 5], alpha=1.0)
    np.testing.assert_array_equal(over[25, 25], category(5).colour)
    np.testing.assert_array_equal(draw_masks(img, m, [2], alpha=0.0)[40, 30], [100, 100, 100])
    assert np.array_equal(draw_masks(img, np.zeros((1, 60, 80), bool), [3]), img)  # an empty mask draws nothing


@pytest.mark.parametrize(
    ("masks", "cats", "scores", "alpha", "match"),
    [
        (np.zeros((1, 59, 80), bool), [1], None, 0.5, r"masks: expected \(K, 60, 80\)"),
        (np.full((1, 60, 80), 2), [1], None, 0.5, "0/1"),
        (np.zeros((2, 60, 80), bool), [1], None, 0.5, "categories: expected 2"),
        (np.zeros((1, 60, 80), bool), [7], None, 0.5, "1..6"),
        (np.zeros((1, 60, 80), bool), [1], [float("nan")], 0.5, "scores"),
        (np.zeros((1, 60, 80), bool), [1], None, 1.5, "alpha"),
    ],
)
def test_draw_masks_refuses_bad_input(masks, cats, scores, alpha, match):
    from monodiff9d.drawing import draw_masks

    with pytest.raises(ValueError, match=match):
        draw_masks(np.zeros((60, 80, 3), np.uint8), masks, cats, scores=scores, alpha=alpha)
