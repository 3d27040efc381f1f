"""The synthetic generator: frame consistency (checked the same way on the real REAL275 frame),
file formats, determinism, resuming, the CLI, and the models' alignment with the real ones."""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from monodiff9d.cli import synth as synth_cli
from monodiff9d.data.codecs import read_mask, read_meta
from monodiff9d.data.nocs import read_frame_camera
from monodiff9d.data.synthetic import SynthConfig, coord_png_to_nocs, generate
from monodiff9d.geometry.camera import CAMERA25, REAL275, Intrinsics, backproject
from monodiff9d.io import load_pickle

SMALL = {"scenes": 2, "frames_per_scene": 3, "objects": (3, 6), "seed": 7}


def check_frame(scene_dir: Path, frame: str, intr: Intrinsics) -> dict[int, dict[str, float]]:
    """The frame checks; returns per instance id the errors for the caller's tolerances (``intr``: the camera unless
    the frame records its own).

    Asserts that the mask ids, the meta lines and the label agree and that each label box is the
    mask's bounding box. Returns per instance: the median and 95th percentile distance (metres)
    between the depth point mapped through the inverse label pose and the NOCS map, and the
    fraction of those points inside the normalised box grown by 1 cm.
    """
    label = load_pickle(scene_dir / f"{frame}_label.pkl")
    meta = read_meta(scene_dir / f"{frame}_meta.txt")
    mask = read_mask(scene_dir / f"{frame}_mask.png")
    # A generated frame's exact depth and its own camera, where the generator wrote them (sensor effects, jitter).
    clean = scene_dir / f"{frame}_depth_clean.png"
    depth_png = Image.open(clean if clean.is_file() else scene_dir / f"{frame}_depth.png")
    record = scene_dir / f"{frame}_files.json"
    intr = (read_frame_camera(record) if record.is_file() else None) or intr
    coord_png = Image.open(scene_dir / f"{frame}_coord.png")
    assert mask.dtype == np.uint8 and depth_png.mode == "I;16" and coord_png.mode == "RGB"
    depth = np.array(depth_png).astype(np.float64) / 1000.0
    nocs = coord_png_to_nocs(np.array(coord_png))

    ids_in_mask = sorted(int(i) for i in np.unique(mask) if i != 255)
    assert ids_in_mask == sorted(label["instance_ids"])
    assert [int(m[0]) for m in meta] == list(label["instance_ids"])
    assert [int(m[1]) for m in meta] == [int(c) for c in label["class_ids"]]
    assert [m[2] for m in meta] == list(label["model_list"])
    out = {}
    for k, iid in enumerate(label["instance_ids"]):
        m = mask == iid
        ys, xs = np.nonzero(m)
        np.testing.assert_array_equal(label["bboxes"][k], [ys.min(), xs.min(), ys.max() + 1, xs.max() + 1])
        P = label["poses"][k].astype(np.float64)
        s, R, t = float(label["scales"][k]), label["rotations"][k].astype(np.float64), label["translations"][k]
        np.testing.assert_allclose(P[:3, :3], s * R, atol=1e-5)
        np.testing.assert_allclose(P[:3, 3], t, atol=1e-6)
        assert abs(np.linalg.norm(label["size"][k]) - 1.0) < 0.01
        valid = m & (depth > 0)
        pts = backproject(depth, intr, valid)
        mapped = (pts - t) @ R / s  # inverse sRT, NOCS units
        err = np.linalg.norm(mapped - nocs[valid], axis=1) * s
        half = label["size"][k] / 2 + 0.01 / s
        inside = np.all(np.abs(mapped) <= half, axis=1)
        out[iid] = {
            "median": float(np.median(err)),
            "p95": float(np.percentile(err, 95)),
            "inside": float(inside.mean()),
            "class_id": int(label["class_ids"][k]),
        }
    return out


def test_real_frame_follows_the_same_conventions(real275_dir):
    res = check_frame(real275_dir / "Real" / "test" / "scene_4", "0004", REAL275)
    # Sensor depth against the annotated pose: ~0.5 cm for the bottles, cans and camera, ~2 cm for
    # the mug and ~4 cm for the laptop (as measured on this frame).
    limits = {1: 0.01, 3: 0.01, 4: 0.01, 6: 0.03, 5: 0.06}
    for r in res.values():
        assert r["median"] < limits[r["class_id"]], r
        assert r["inside"] > 0.6, r


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    summary = generate(out, SynthConfig(**SMALL), workers=1)
    return out, summary


def _frames(out: Path, split: str = "train"):
    return [ln.split("/") for ln in (out / "CAMERA" / f"{split}_list.txt").read_text().splitlines()]


def test_generated_frames_are_consistent(small_dataset):
    out, summary = small_dataset
    frames = _frames(out)
    assert summary.frames == 6 and len(frames) >= 5
    models = load_pickle(out / "obj_models" / "camera_train.pkl")
    cats = set()
    for split, scene, frame in frames:
        sdir = out / "CAMERA" / split / scene
        res = check_frame(sdir, frame, CAMERA25)
        label = load_pickle(sdir / f"{frame}_label.pkl")
        for k, r in enumerate(res.values()):
            # Exact poses: only depth (1 mm) and NOCS (1/255) quantisation remain.
            assert r["median"] < 0.002, r
            assert r["p95"] < 0.004, r
            assert r["inside"] == 1.0, r
            pts = models[label["model_list"][k]]
            assert pts.shape == (1024, 3) and pts.dtype == np.float64
            assert np.all(np.abs(pts) <= label["size"][k] / 2 + 1e-6)
            cats.add(r["class_id"])
        rgb = Image.open(sdir / f"{frame}_color.png")
        assert rgb.mode == "RGB" and rgb.size == (640, 480)
    assert len(cats) >= 3


def test_label_matches_the_real_layout(small_dataset, real275_dir):
    out, _ = small_dataset
    real = load_pickle(real275_dir / "Real" / "test" / "scene_4" / "0004_label.pkl")
    split, scene, frame = _frames(out)[0]
    ours = load_pickle(out / "CAMERA" / split / scene / f"{frame}_label.pkl")
    assert list(ours) == list(real)
    for k, v in real.items():
        assert type(ours[k]) is type(v), k
        if isinstance(v, np.ndarray):
            assert ours[k].dtype == v.dtype and ours[k].ndim == v.ndim, k
        else:
            assert all(type(a) is type(b) for a, b in zip(ours[k], v, strict=False)), k


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_deterministic_across_workers_and_resumable(small_dataset, tmp_path):
    out, _ = small_dataset
    other = tmp_path / "two_workers"
    generate(other, SynthConfig(**SMALL), workers=2)
    assert _digest(other) == _digest(out)
    # Resume: a frame without its label (a crash before the last rename) is redone, the rest skipped.
    victim = other / "CAMERA" / "train" / "00001" / "0002_label.pkl"
    victim.unlink()
    (other / "CAMERA" / "train" / "00001" / "0002_color.png").write_bytes(b"half")
    summary = generate(other, SynthConfig(**SMALL), workers=1)
    assert summary.frames_written == 1
    assert _digest(other) == _digest(out)


def test_other_parameters_in_the_same_folder_are_refused(small_dataset):
    out, _ = small_dataset
    with pytest.raises(ValueError, match="other parameters"):
        generate(out, SynthConfig(**{**SMALL, "seed": 8}))


def test_bad_parameters_and_unwritable_folder(tmp_path):
    with pytest.raises(ValueError, match="scenes"):
        SynthConfig(scenes=0)
    with pytest.raises(ValueError, match="split"):
        SynthConfig(split="test")
    with pytest.raises(ValueError, match="objects"):
        SynthConfig(objects=(3, 2))
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(PermissionError, match="a_file"):
        generate(blocker / "sub", SynthConfig(scenes=1, frames_per_scene=1))


def _cli(argv):
    parser = argparse.ArgumentParser(prog="monodiff9d")
    synth_cli.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.run(args)


def test_cli(tmp_path, capsys):
    out = tmp_path / "cli"
    assert _cli(["synth", "--out", str(out), "--scenes", "1", "--frames", "1", "--seed", "3", "--no-progress"]) == 0
    assert (out / "CAMERA" / "train" / "00000" / "0000_label.pkl").is_file()
    assert "1 frames" in capsys.readouterr().out
    assert _cli(["synth", "--out", str(out), "--scenes", "0", "--no-progress"]) == 2
    assert "scenes" in capsys.readouterr().err
    assert _cli(["synth", "--out", str(out), "--scenes", "1", "--workers", "0", "--no-progress"]) == 2
    assert "workers" in capsys.readouterr().err
    blocker = tmp_path / "f"
    blocker.write_text("")
    assert _cli(["synth", "--out", str(blocker / "x"), "--scenes", "1", "--no-progress"]) == 2
    assert "cannot write" in capsys.readouterr().err
