"""The generator's sim-to-real randomisation: every field has an effect, only where it should (shading never moves
the depth, mask or NOCS targets; distractors are never labelled), and stays deterministic by seed.

Rendered variants differ from one base config in one group of fields each (160 x 120 frames, the generator in its
worker processes as everywhere); the functions that need no GL are tested in process.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.spatial import ConvexHull

from monodiff9d.data.codecs import read_depth, read_mask
from monodiff9d.data.nocs import nocs_frames, read_frame_camera
from monodiff9d.data.synthetic import IDEAL_SENSOR, TEXTURE_KINDS, SynthConfig, coord_png_to_nocs, generate
from monodiff9d.data.synthetic.distractors import DISTRACTOR_KINDS, distractor_mesh, distractor_rotation
from monodiff9d.data.synthetic.generate import _rng
from monodiff9d.data.synthetic.materials import MaterialStyle, pattern, random_material
from monodiff9d.data.synthetic.scene import _polygons_overlap, build_scene, frame_intrinsics, kelvin_rgb, sample_view
from monodiff9d.data.synthetic.sensor import camera_image, depth_edges, sensor_depth
from monodiff9d.data.synthetic.writer import (
    FrameState,
    frame_paths,
    record_path,
    remove_partial_frames,
    verify_frame,
    write_frame,
)
from monodiff9d.geometry.camera import Intrinsics, backproject
from monodiff9d.io import load_pickle

SMALL_CAM = Intrinsics(144.375, 144.375, 79.5, 59.5, 160, 120)  # CAMERA25 / 4
BASE = {
    "scenes": 2,
    "frames_per_scene": 2,
    "seed": 3,
    "objects": (2, 4),
    "intrinsics": SMALL_CAM,
    "distractors": (3, 3),
    "room_probability": 1.0,
}
FIXED_CAMERA = {"focal_scale": (1.0, 1.0), "focal_aspect": 0.0, "principal_point_jitter": 0.0}
VARIANTS = {
    "ideal": {**IDEAL_SENSOR},
    "no_shadows": {**IDEAL_SENSOR, "shadows": False},
    "no_room": {**IDEAL_SENSOR, "room_probability": 0.0},
    "no_clutter": {**IDEAL_SENSOR, "room_probability": 0.0, "distractors": (0, 0)},
    "lights": {**IDEAL_SENSOR, "lights": (4, 4), "light_temperature_k": (2000.0, 2500.0), "light_intensity": (1.5, 2)},
    "materials": {**IDEAL_SENSOR, "texture_kinds": ("solid",), "specular": (0.0, 0.0), "shininess": (2.0, 2.0)},
    "sensor": {**FIXED_CAMERA},  # the defaults' depth and colour effects on, the camera fixed
    "camera": {**IDEAL_SENSOR, "focal_scale": (0.8, 1.25), "focal_aspect": 0.02, "principal_point_jitter": 0.05},
}
FRAMES = [(s, f) for s in range(2) for f in range(2)]


def config(name: str, **extra) -> SynthConfig:
    return SynthConfig(**{**BASE, **VARIANTS[name], **extra})


@pytest.fixture(scope="module")
def variants(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("variants")
    out = {}
    for name in VARIANTS:
        generate(base / name, config(name), workers=1)
        out[name] = base / name
    return out


def frame(root: Path, scene: int, f: int) -> dict:
    d = root / "CAMERA" / "train" / f"{scene:05d}"
    stem = f"{f:04d}_"
    clean = d / f"{stem}depth_clean.png"
    return {
        "color": np.array(Image.open(d / f"{stem}color.png")),
        "depth": np.array(Image.open(d / f"{stem}depth.png")).astype(np.int64),
        "clean": np.array(Image.open(clean)).astype(np.int64) if clean.is_file() else None,
        "mask": read_mask(d / f"{stem}mask.png"),
        "coord": np.array(Image.open(d / f"{stem}coord.png")),
        "label": (d / f"{stem}label.pkl").read_bytes(),
        "label_path": d / f"{stem}label.pkl",
        "record": json.loads((d / f"{stem}files.json").read_text()),
        "record_path": d / f"{stem}files.json",
    }


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


# ------------------------------------------------------------------------------------------------
# Rendered: each group of fields changes what it should and nothing else.
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("other", ["no_shadows", "lights", "materials"])
def test_shading_changes_the_colour_only(variants, other):
    changed = 0
    for s, f in FRAMES:
        a, b = frame(variants["ideal"], s, f), frame(variants[other], s, f)
        for k in ("depth", "mask", "coord"):
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{other}: {k} of {s}/{f}")
        assert a["label"] == b["label"]
        changed += int(not np.array_equal(a["color"], b["color"]))
    assert changed == len(FRAMES)


def test_shadows_only_darken_and_fall_on_the_table_and_the_objects(variants):
    on_background = on_objects = 0
    for s, f in FRAMES:
        lit, shadowed = frame(variants["no_shadows"], s, f)["color"], frame(variants["ideal"], s, f)["color"]
        assert np.all(shadowed <= lit)  # a shadow takes the key light away, nothing else
        darker = shadowed.astype(int).sum(-1) < lit.astype(int).sum(-1) - 30
        m = frame(variants["ideal"], s, f)["mask"]
        on_background += int((darker & (m == 255)).sum())  # the table (or the room, or a distractor)
        on_objects += int((darker & (m != 255)).sum())
    assert on_background > 0.01 * len(FRAMES) * 160 * 120 and on_objects > 0


def test_distractors_occlude_and_are_in_the_depth_but_never_labelled(variants):
    seen = 0
    for s, f in FRAMES:
        a, b = frame(variants["no_clutter"], s, f), frame(variants["no_room"], s, f)
        la, lb = load_pickle(a["label_path"]), load_pickle(b["label_path"])
        # the same objects, poses included (distractors come from their own stream); maybe fewer visible
        assert set(lb["instance_ids"]) <= set(la["instance_ids"])
        for k, iid in enumerate(lb["instance_ids"]):
            j = la["instance_ids"].index(iid)
            np.testing.assert_array_equal(lb["poses"][k], la["poses"][j])
            assert np.all(a["mask"][b["mask"] == iid] == iid)  # occlusion only takes pixels away
        clutter = (b["mask"] == 255) & (a["depth"] != b["depth"])  # background id, other depth: a distractor
        assert np.all(b["depth"][clutter] > 0) and np.all(b["coord"][clutter] == 0)
        seen += int(clutter.sum())
        assert set(np.unique(b["mask"]).tolist()) <= {255, *lb["instance_ids"]}
    assert seen > 50


def test_a_room_adds_depth_behind_the_table_and_changes_no_label(variants):
    more = 0
    for s, f in FRAMES:
        a, b = frame(variants["no_room"], s, f), frame(variants["ideal"], s, f)
        np.testing.assert_array_equal(a["mask"], b["mask"])
        assert a["label"] == b["label"]
        valid = a["depth"] > 0
        np.testing.assert_array_equal(a["depth"][valid], b["depth"][valid])
        more += int(((b["depth"] > 0) & ~valid).sum())
    assert more > 100


def test_sensor_depth_and_colour_effects_keep_the_exact_targets(variants):
    for s, f in FRAMES:
        exact, sensor = frame(variants["ideal"], s, f), frame(variants["sensor"], s, f)
        assert exact["clean"] is None and f"{f:04d}_depth_clean.png" not in exact["record"]["files"]
        np.testing.assert_array_equal(sensor["clean"], exact["depth"])  # the exact depth, kept
        for k in ("mask", "coord"):
            np.testing.assert_array_equal(sensor[k], exact[k])
        assert sensor["label"] == exact["label"]
        assert f"{f:04d}_depth_clean.png" in sensor["record"]["files"]
        assert not np.array_equal(sensor["color"], exact["color"])
        valid = exact["depth"] > 0
        holes = valid & (sensor["depth"] == 0)
        assert 0 < holes.mean() < 0.2
        assert np.all(sensor["depth"][~valid] == 0)  # no depth appears where there is none
        # the noise: sigma = depth_noise * z^2 (1.5 mm at 1 m); the median |N(0, 1)| is 0.67
        both = valid & (sensor["depth"] > 1000)
        z = exact["depth"][both] / 1000.0
        err = np.abs(sensor["depth"][both] - exact["depth"][both])  # millimetres
        assert 0.5 < np.median(err / z**2) < 1.6
    # the readers: the sensor depth is _depth.png, the exact depth _depth_clean.png
    ref = nocs_frames(variants["sensor"], "synthetic", "train")[0]
    np.testing.assert_array_equal(ref.read_clean_depth(), read_depth(ref.clean_depth_path))
    assert not np.array_equal(ref.read_clean_depth(), ref.read_sensor_depth())
    ideal = nocs_frames(variants["ideal"], "synthetic", "train")[0]
    np.testing.assert_array_equal(ideal.read_clean_depth(), ideal.read_sensor_depth())


def _nocs_error(fr: dict, intr: Intrinsics) -> float:
    """Median distance (metres) between the depth points mapped through the inverse label pose and the NOCS map."""
    label = load_pickle(fr["label_path"])
    depth = fr["depth"] / 1000.0
    nocs = coord_png_to_nocs(fr["coord"])
    errs = []
    for k, iid in enumerate(label["instance_ids"]):
        m = (fr["mask"] == iid) & (depth > 0)
        pts = backproject(depth, intr, m)
        s, R, t = float(label["scales"][k]), label["rotations"][k].astype(np.float64), label["translations"][k]
        errs.append(np.linalg.norm((pts - t) @ R / s - nocs[m], axis=1) * s)
    return float(np.median(np.concatenate(errs)))


def test_every_frame_has_its_own_camera_recorded_and_read(variants):
    root = variants["camera"]
    cams = {}
    for s, f in FRAMES:
        fr = frame(root, s, f)
        cam = read_frame_camera(fr["record_path"])
        assert (cam.width, cam.height) == (160, 120)
        assert 0.8 * SMALL_CAM.fx <= cam.fx <= 1.25 * SMALL_CAM.fx and abs(cam.fy / cam.fx - 1) <= 0.02 + 1e-12
        assert abs(cam.cx - SMALL_CAM.cx) <= 0.05 * 160 and abs(cam.cy - SMALL_CAM.cy) <= 0.05 * 120
        cams[(s, f)] = cam
        # the labels agree with the depth through this frame's camera, not through the base camera
        assert _nocs_error(fr, cam) < 0.002
        assert _nocs_error(fr, SMALL_CAM) > _nocs_error(fr, cam)
    assert len({c.fx for c in cams.values()}) == len(cams)
    refs = nocs_frames(root, "synthetic", "train")
    assert all(r.camera_per_frame for r in refs) and refs[0].intrinsics == SMALL_CAM
    assert all(r.read_intrinsics() == cams[(int(r.scene), int(r.frame))] for r in refs)
    # a caller's camera wins; a frame of such a split without its record is an error, not the base camera
    assert nocs_frames(root, "synthetic", "train", intrinsics=SMALL_CAM)[0].read_intrinsics() == SMALL_CAM
    refs[0].record_path.unlink()
    with pytest.raises(FileNotFoundError, match=r"_files\.json: no such file; the frames of this split have their own"):
        refs[0].read_intrinsics()
    # an ideal split: every frame has the base camera (and records it)
    ideal = nocs_frames(variants["ideal"], "synthetic", "train")
    assert not ideal[0].camera_per_frame and {r.read_intrinsics() for r in ideal} == {SMALL_CAM}
    assert read_frame_camera(ideal[0].record_path) == SMALL_CAM


def test_the_parameters_are_recorded_and_a_folder_of_others_refused(variants, tmp_path):
    params = json.loads((variants["sensor"] / "dataset.json").read_text())["splits"]["train"]["params"]
    cfg = config("sensor")
    assert params == cfg.content_params()
    assert SynthConfig(**{**params, "scenes": 2, "intrinsics": Intrinsics(**params["intrinsics"])}) == cfg
    for name in ("shadows", "lights", "texture_kinds", "distractors", "room_probability", "focal_scale", "depth_noise"):
        assert name in params
    with pytest.raises(ValueError, match="other parameters"):
        generate(variants["sensor"], config("sensor", depth_noise=0.003))
    # the same seed and parameters give the same bytes (the sensor and colour effects included)
    again = tmp_path / "again"
    generate(again, config("sensor"), workers=1)
    assert _digest(again) == _digest(variants["sensor"])


# ------------------------------------------------------------------------------------------------
# In process (no GL): the pieces behind each field.
# ------------------------------------------------------------------------------------------------


def test_frame_intrinsics_jitter_within_the_ranges_and_by_seed():
    cfg = SynthConfig()
    a = [frame_intrinsics(cfg, np.random.default_rng(k)) for k in range(20)]
    assert a == [frame_intrinsics(cfg, np.random.default_rng(k)) for k in range(20)]
    assert len({c.fx for c in a}) == 20 and all(0.85 * 577.5 <= c.fx <= 1.2 * 577.5 for c in a)
    assert all((c.width, c.height) == (640, 480) and abs(c.cx - 319.5) <= 0.03 * 640 for c in a)
    assert frame_intrinsics(SynthConfig.ideal_sensor(), np.random.default_rng(0)) == SynthConfig().intrinsics


def _plane(z: float, shape: tuple[int, int] = (120, 160)) -> np.ndarray:
    return np.full(shape, z, np.float32)


GREY = np.full((120, 160, 3), 128, np.uint8)
NO_HOLES = {"depth_edge_holes": 0.0, "depth_surface_holes": 0.0, "depth_hole_blobs": (0, 0)}


def test_sensor_depth_noise_grows_with_the_square_of_the_depth():
    cfg = SynthConfig(**{**NO_HOLES, "depth_noise": 0.002})
    near = sensor_depth(_plane(1.0), GREY, cfg, np.random.default_rng(4)) - 1.0
    far = sensor_depth(_plane(2.0), GREY, cfg, np.random.default_rng(4)) - 2.0
    assert near.std() == pytest.approx(0.002, rel=0.05) and far.std() == pytest.approx(4 * near.std(), rel=1e-3)
    np.testing.assert_array_equal(near, sensor_depth(_plane(1.0), GREY, cfg, np.random.default_rng(4)) - 1.0)
    assert not np.array_equal(near, sensor_depth(_plane(1.0), GREY, cfg, np.random.default_rng(5)) - 1.0)
    off = SynthConfig(**{**NO_HOLES, "depth_noise": 0.0})
    d = _plane(1.5)
    d[:, :10] = 0
    np.testing.assert_array_equal(sensor_depth(d, GREY, off, np.random.default_rng(0)), d)


def test_sensor_depth_holes_at_edges_on_dark_and_glaring_surfaces_and_blobs():
    step = _plane(2.0)
    step[:, 80:] = 1.0  # an occlusion boundary between columns 79 and 80
    edges = depth_edges(step)
    assert edges[:, 79:81].all() and edges.sum() == 2 * 120
    cfg = SynthConfig(**{**NO_HOLES, "depth_noise": 0.0, "depth_edge_holes": 0.5})
    holes = sensor_depth(step, GREY, cfg, np.random.default_rng(1)) == 0
    assert holes[:, 79:81].mean() == pytest.approx(0.5, abs=0.1) and not holes[:, :79].any()
    rgb = GREY.copy()
    rgb[:60] = 0  # a black (IR-absorbing) top half
    rgb[60:, :20] = 255  # a glare
    cfg = SynthConfig(**{**NO_HOLES, "depth_noise": 0.0, "depth_surface_holes": 0.5})
    holes = sensor_depth(_plane(1.0), rgb, cfg, np.random.default_rng(2)) == 0
    assert 0.2 < holes[:60].mean() < 0.8 and holes[60:, :20].any() and not holes[60:, 20:].any()
    cfg = SynthConfig(**{**NO_HOLES, "depth_noise": 0.0, "depth_hole_blobs": (3, 3)})
    holes = sensor_depth(_plane(1.0), GREY, cfg, np.random.default_rng(3)) == 0
    assert 0 < holes.mean() < 0.2
    np.testing.assert_array_equal(holes, sensor_depth(_plane(1.0), GREY, cfg, np.random.default_rng(3)) == 0)


def _texture_image() -> np.ndarray:
    return (pattern(np.random.default_rng(0), 128, ("checker",))[:120] * 255).astype(np.uint8)


OFF = {k: v for k, v in IDEAL_SENSOR.items() if k not in FIXED_CAMERA}


@pytest.mark.parametrize(
    ("fields", "check"),
    [
        ({"exposure_ev": (1.0, 1.0)}, lambda a, b: np.all(np.abs(b[a < 100] - 2 * a[a < 100]) <= 1)),
        ({"white_balance": 0.3}, lambda a, b: not np.allclose(b[..., 0], a[..., 0], atol=3)),
        (
            {"blur_probability": 1.0, "blur_sigma_px": (1.5, 1.5)},
            lambda a, b: (np.diff(b, axis=1) ** 2).mean() < 0.7 * (np.diff(a, axis=1) ** 2).mean(),
        ),
        ({"motion_blur_probability": 1.0, "motion_blur_px": (6.0, 6.0)}, lambda a, b: np.abs(b - a).mean() > 2),
        ({"image_noise": (0.03, 0.03)}, lambda a, b: 3 < (b - a).std() < 12),
        ({"saturation": (0.0, 0.0)}, lambda a, b: np.ptp(b, axis=-1).max() <= 1),
        ({"jpeg_probability": 1.0, "jpeg_quality": (20, 20)}, lambda a, b: 0 < np.abs(b - a).mean() < 20),
    ],
)
def test_each_colour_camera_effect_has_its_effect_by_seed(fields, check):
    img = _texture_image()
    cfg = SynthConfig(**{**OFF, **fields})
    out = camera_image(img, cfg, np.random.default_rng(7))
    assert out.dtype == np.uint8 and out.shape == img.shape
    assert check(img.astype(np.float64), out.astype(np.float64))
    np.testing.assert_array_equal(out, camera_image(img, cfg, np.random.default_rng(7)))
    assert camera_image(img, SynthConfig(**OFF), np.random.default_rng(7)) is img  # all off: the render itself


@pytest.mark.parametrize("kind", DISTRACTOR_KINDS)
def test_distractor_meshes(kind):
    tri, nrm = distractor_mesh(kind, np.random.default_rng(1))
    v = tri.reshape(-1, 3)
    assert tri.dtype == np.float32 and tri.shape == nrm.shape and tri.shape[1:] == (3, 3)
    np.testing.assert_allclose(np.linalg.norm(v.max(0) - v.min(0)), 1.0, atol=1e-5)
    np.testing.assert_allclose(v.max(0) + v.min(0), 0.0, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(nrm.reshape(-1, 3), axis=1), 1.0, atol=1e-3)
    again, _ = distractor_mesh(kind, np.random.default_rng(1))
    np.testing.assert_array_equal(tri, again)
    R = distractor_rotation(kind, np.random.default_rng(2))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    with pytest.raises(ValueError, match="distractor kind: expected one of"):
        distractor_mesh("teapot", np.random.default_rng(0))


def _scene(cfg: SynthConfig, i: int = 0):
    return build_scene(cfg, i, *[_rng(cfg, i, k) for k in (0, 3, 8, 7)])


def _hull(points_xz: np.ndarray) -> np.ndarray:
    return points_xz[ConvexHull(points_xz).vertices]


def test_scenes_distractors_rooms_and_materials_come_from_their_own_streams():
    cfg = SynthConfig(distractors=(4, 4), room_probability=1.0, objects=(3, 3))
    plain = SynthConfig(distractors=(0, 0), room_probability=0.0, objects=(3, 3), texture_kinds=("solid",))
    for i in range(3):
        a, b = _scene(cfg, i), _scene(plain, i)
        assert a.room is not None and b.room is None and b.distractors == ()
        assert 1 <= len(a.distractors) <= 4 and {d.kind for d in a.distractors} <= set(DISTRACTOR_KINDS)
        assert [o.model_name for o in a.objects] == [o.model_name for o in b.objects]
        for oa, ob in zip(a.objects, b.objects, strict=True):
            np.testing.assert_array_equal(oa.t_world, ob.t_world)  # the same layout and shapes
            np.testing.assert_array_equal(oa.model.all_triangles(), ob.model.all_triangles())
        for d in a.distractors:
            assert 0.04 <= d.scale <= 0.22
            v = d.scale * d.triangles.reshape(-1, 3).astype(np.float64) @ d.R_world.T + d.t_world
            assert v[:, 1].min() == pytest.approx(0.0, abs=1e-6)  # standing on the table
            for o in a.objects:  # never inside an object: their footprints do not overlap
                ov = o.scale * o.model.all_triangles().reshape(-1, 3).astype(np.float64) @ o.R_world.T + o.t_world
                assert not _polygons_overlap(_hull(v[:, [0, 2]]), _hull(ov[:, [0, 2]]), 0.0)


def test_patterns_of_every_kind_and_material_ranges():
    for kind in TEXTURE_KINDS:
        img = pattern(np.random.default_rng(3), 64, (kind,))
        assert img.shape == (64, 64, 3) and img.min() >= 0 and img.max() <= 1, kind
        np.testing.assert_array_equal(img, pattern(np.random.default_rng(3), 64, (kind,)))
    with pytest.raises(ValueError, match="unknown kind"):
        pattern(np.random.default_rng(0), 8, ("paisley",))
    style = MaterialStyle(specular=(0.2, 0.3), shininess=(50.0, 60.0), kinds=("fractal", "image"))
    for k in range(20):
        m = random_material(np.random.default_rng(k), "body", None, style)
        assert 0.2 <= m.specular <= 0.3 and 50.0 <= m.shininess <= 60.0


def test_lights_within_the_ranges_by_seed():
    cfg = SynthConfig(lights=(2, 4), light_temperature_k=(2700.0, 2700.0), shadow_softness_px=(1.0, 2.0))
    scene = _scene(cfg)
    views = [sample_view(cfg, scene, np.random.default_rng(k)) for k in range(10)]
    counts = {len(v.lighting.positions) for v in views}
    assert counts <= {2, 3, 4} and len(counts) > 1
    for v in views:
        L = v.lighting
        assert L.shadows and 1.0 <= L.shadow_softness <= 2.0
        col = np.array(L.colours)
        assert np.all(col[:, 0] > col[:, 2])  # 2700 K: warm
        assert np.linalg.norm(col[0]) > np.linalg.norm(col[1:], axis=1).max()  # light 0 is the key light
    again = sample_view(cfg, scene, np.random.default_rng(3)).lighting
    assert again == views[3].lighting
    warm, day, cool = kelvin_rgb(2700), kelvin_rgb(6600), kelvin_rgb(10000)
    assert warm[0] > warm[2] and cool[2] > cool[0] and np.allclose(day, 1.0, atol=0.05)
    assert not sample_view(SynthConfig(shadows=False), scene, np.random.default_rng(0)).lighting.shadows


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"lights": (0, 2)}, r"lights: expected \(min, max\) with 1 <= min <= max <= 4, got \(0, 2\)"),
        ({"lights": (1, 5)}, r"lights: expected \(min, max\) with 1 <= min <= max <= 4"),
        ({"light_intensity": (1.0, 0.5)}, r"light_intensity: expected \(min, max\) with 0.0 <= min <= max"),
        ({"light_temperature_k": (500.0, 6000.0)}, r"light_temperature_k: expected \(min, max\) with 1500.0"),
        ({"shadows": 1}, "shadows: expected true or false, got 1"),
        ({"shadow_map_px": 16}, "shadow_map_px: expected an integer in 64..8192, got 16"),
        ({"specular": (0.5, 1.5)}, r"specular: expected \(min, max\) with 0.0 <= min <= max <= 1.0"),
        ({"shininess": (0.5, 10.0)}, r"shininess: expected \(min, max\) with 1.0"),
        ({"texture_kinds": ("solid", "paisley")}, "texture_kinds: expected distinct names of solid, noise"),
        ({"texture_kinds": ()}, "texture_kinds: expected distinct names"),
        ({"texture_kinds": "solid"}, "texture_kinds: expected a list of texture kind names"),
        ({"room_probability": 1.5}, r"room_probability: expected a value in \[0.0, 1.0\], got 1.5"),
        ({"distractors": (3, 1)}, r"distractors: expected \(min, max\) with 0 <= min <= max <= 30"),
        ({"distractors": (0, 2.5)}, r"distractors: expected a \(min, max\) tuple of 2 integers"),
        ({"distractor_size_m": (0.0, 0.2)}, r"distractor_size_m: expected \(min, max\) with 0.01"),
        ({"focal_scale": (0.3, 1.0)}, r"focal_scale: expected \(min, max\) with 0.5 <= min <= max <= 2.0"),
        ({"focal_aspect": 0.5}, r"focal_aspect: expected a value in \[0.0, 0.2\], got 0.5"),
        ({"principal_point_jitter": -0.1}, r"principal_point_jitter: expected a value in \[0.0, 0.25\]"),
        ({"camera_roll_deg": 90.0}, r"camera_roll_deg: expected a value in \[0.0, 45.0\]"),
        ({"depth_noise": -0.001}, r"depth_noise: expected a value in \[0.0, 0.1\], got -0.001"),
        ({"depth_edge_holes": 2.0}, r"depth_edge_holes: expected a value in \[0.0, 1.0\]"),
        ({"depth_surface_holes": "0.5"}, "depth_surface_holes: expected a number, got '0.5'"),
        ({"depth_hole_blobs": (0, 51)}, r"depth_hole_blobs: expected \(min, max\) with 0 <= min <= max <= 50"),
        ({"exposure_ev": (-4.0, 0.0)}, r"exposure_ev: expected \(min, max\) with -3.0 <= min <= max <= 3.0"),
        ({"white_balance": 0.6}, r"white_balance: expected a value in \[0.0, 0.5\]"),
        ({"blur_probability": -0.1}, r"blur_probability: expected a value in \[0.0, 1.0\]"),
        ({"blur_sigma_px": (0.0, 11.0)}, r"blur_sigma_px: expected \(min, max\) with 0.0 <= min <= max <= 10.0"),
        ({"motion_blur_px": (0.5, 4.0)}, r"motion_blur_px: expected \(min, max\) with 1.0"),
        ({"image_noise": (0.0, 0.3)}, r"image_noise: expected \(min, max\) with 0.0 <= min <= max <= 0.2"),
        ({"saturation": (0.5, 2.5)}, r"saturation: expected \(min, max\) with 0.0 <= min <= max <= 2.0"),
        ({"jpeg_quality": (0, 90)}, r"jpeg_quality: expected \(min, max\) with 1 <= min <= max <= 100"),
        ({"jpeg_probability": None}, "jpeg_probability: expected a number, got None"),
    ],
)
def test_the_new_fields_are_validated_naming_the_field_and_the_range(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SynthConfig(**kwargs)


def test_a_camera_jitter_that_leaves_the_plausible_cameras_is_refused():
    tiny = Intrinsics(16.5, 16.5, 79.5, 59.5, 160, 120)  # about the shortest plausible focal length
    with pytest.raises(ValueError, match="focal_scale, focal_aspect, principal_point_jitter: make an invalid camera"):
        SynthConfig(intrinsics=tiny, focal_scale=(0.5, 1.0))


def test_lists_from_dataset_json_become_tuples_and_the_presets():
    d = json.loads(json.dumps(SynthConfig().to_dict()))
    cfg = SynthConfig(**{**d, "intrinsics": Intrinsics(**d["intrinsics"])})
    assert cfg == SynthConfig() and isinstance(cfg.texture_kinds, tuple) and isinstance(cfg.lights, tuple)
    assert SynthConfig().sensor_depth and SynthConfig().camera_varies
    ideal = SynthConfig.ideal_sensor(seed=4)
    assert not ideal.sensor_depth and not ideal.camera_varies and ideal.seed == 4 and ideal.shadows


def test_frame_record_with_the_optional_exact_depth_and_the_camera(tmp_path):
    files = {s: s.encode() for s in ("color.png", "depth.png", "mask.png", "coord.png", "meta.txt", "label.pkl")}
    write_frame(tmp_path, 0, {**files, "depth_clean.png": b"exact"}, (1,), intrinsics=SMALL_CAM)
    assert verify_frame(tmp_path, 0).state is FrameState.COMPLETE
    assert read_frame_camera(record_path(tmp_path, 0)) == SMALL_CAM
    (tmp_path / "0000_depth_clean.png").write_bytes(b"other")
    assert "0000_depth_clean.png: content differs" in verify_frame(tmp_path, 0).reason
    # rewritten without the optional file, the stale one goes (no record names it)
    write_frame(tmp_path, 0, files, (1,))
    assert not (tmp_path / "0000_depth_clean.png").exists() and read_frame_camera(record_path(tmp_path, 0)) is None
    assert verify_frame(tmp_path, 0).state is FrameState.COMPLETE
    with pytest.raises(ValueError, match="write_frame: expected the files"):
        write_frame(tmp_path, 1, {**files, "extra.bin": b""}, (1,))
    # an unrecorded frame's optional file is removed with the rest
    write_frame(tmp_path, 1, {**files, "depth_clean.png": b"exact"}, (1,))
    record_path(tmp_path, 1).unlink()
    assert remove_partial_frames(tmp_path, 2) == 1
    assert not any(p.exists() for p in frame_paths(tmp_path, 1, (*files, "depth_clean.png")).values())


def test_cli_ideal_sensor(tmp_path, capsys):
    import argparse

    from monodiff9d.cli import synth as synth_cli

    parser = argparse.ArgumentParser(prog="monodiff9d")
    synth_cli.add_parser(parser.add_subparsers(dest="command", required=True))
    out = tmp_path / "ideal"
    argv = [
        "synth",
        "--out",
        str(out),
        "--scenes",
        "1",
        "--frames",
        "1",
        "--intrinsics",
        "144.375,144.375,79.5,59.5,160,120",
    ]
    args = parser.parse_args([*argv, "--ideal-sensor", "--no-progress"])
    assert args.run(args) == 0, capsys.readouterr().err
    params = json.loads((out / "dataset.json").read_text())["splits"]["train"]["params"]
    assert params == SynthConfig.ideal_sensor(scenes=1, frames_per_scene=1, intrinsics=SMALL_CAM).content_params()
    assert not list(out.glob("CAMERA/train/*/*_depth_clean.png"))
    assert read_frame_camera(out / "CAMERA/train/00000/0000_files.json") == SMALL_CAM
    # the same folder without the flag: other parameters, refused
    args = parser.parse_args([*argv, "--no-progress"])
    assert args.run(args) == 2 and "other parameters" in capsys.readouterr().err


def test_data_check_decodes_the_exact_depth_and_the_record_camera(variants, tmp_path):
    import shutil

    from monodiff9d.data.check import check_root

    root = tmp_path / "sensor"
    shutil.copytree(variants["sensor"], root)
    assert check_root(root).ok
    scene = root / "CAMERA/train/00000"
    (scene / "0000_depth_clean.png").write_bytes(b"not a png")
    rec = json.loads((scene / "0001_files.json").read_text())
    rec["intrinsics"] = {**rec["intrinsics"], "width": 320, "cx": 159.5}  # another image size
    (scene / "0001_files.json").write_text(json.dumps(rec))
    report = check_root(root)
    text = report.format()
    assert not report.ok and "0000_depth_clean.png" in text and "0001_files.json: 320x120 but" in text, text
