"""``monodiff9d predict``: real files in (the REAL275 frame, its RealSense depth, the NOCS Mask R-CNN pickle; an
instance-id PNG with a categories JSON), real files out (JSON parsed, PNG decoded), and the one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from monodiff9d.cli.main import main
from monodiff9d.data.codecs import read_color, read_mask, read_meta

FRAME = "Real/test/scene_4/0004"


@pytest.fixture(scope="module")
def frame_files(real275_dir):
    stem = real275_dir / FRAME
    return {
        "color": stem.parent / "0004_color.png",
        "depth": stem.parent / "0004_depth.png",
        "mrcnn": real275_dir / "mrcnn_results/real_test/results_test_scene_4_0004.pkl",
        "mask": stem.parent / "0004_mask.png",
        "meta": stem.parent / "0004_meta.txt",
    }


def run_cli(args, capsys):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_predict_real_frame_with_sensor_depth_and_mrcnn_masks(frame_files, tiny_weights, tmp_path, capsys):
    out = tmp_path / "out"
    code, stdout, err = run_cli(
        [
            "predict",
            frame_files["color"],
            "--camera",
            "real275",
            "--checkpoint",
            tiny_weights,
            "--depth-file",
            frame_files["depth"],
            "--masks",
            frame_files["mrcnn"],
            "--ply",
            "--side-view",
            "--out",
            out,
        ],
        capsys,
    )
    assert code == 0, err
    d = json.loads((out / "0004_color.json").read_text())
    assert d["intrinsics"]["fx"] == pytest.approx(591.0125) and d["num_detections"] > 0
    assert len(d["objects"]) > 0 and d["depth"].startswith("file ") and d["segmenter"].startswith("file ")
    names = {"bottle", "bowl", "camera", "can", "laptop", "mug"}
    for o in d["objects"]:
        R, t, s, srt = (np.asarray(o[k]) for k in ("rotation", "translation_m", "size_m", "sRT"))
        assert R.shape == (3, 3) and t.shape == (3,) and s.shape == (3,) and srt.shape == (4, 4)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
        assert o["category"] in names and 0 <= o["score"] <= 1 and len(o["corners_m"]) == 8
    drawn = read_color(out / "0004_color_poses.png")
    image = read_color(frame_files["color"])
    assert drawn.shape == image.shape and (drawn != image).any(axis=2).sum() > 100  # boxes were drawn
    assert (out / "0004_color.ply").read_bytes().startswith(b"ply")
    assert Image.open(out / "0004_color_side.png").size == (640, 480)
    assert "object(s)" in stdout


def test_predict_instance_png_with_categories(frame_files, tiny_weights, tmp_path, capsys):
    imap = read_mask(frame_files["mask"])
    cats = {str(i): int(c) for i, c, _ in read_meta(frame_files["meta"]) if np.any(imap == i)}
    (tmp_path / "cats.json").write_text(json.dumps(cats))
    intr = tmp_path / "K.txt"
    intr.write_text("591.0125 0 322.525\n0 590.16775 244.11084\n0 0 1\n")
    code, _, err = run_cli(
        [
            "predict",
            frame_files["color"],
            "--intrinsics-file",
            intr,
            "--checkpoint",
            tiny_weights,
            "--depth-file",
            frame_files["depth"],
            "--masks",
            frame_files["mask"],
            "--categories",
            tmp_path / "cats.json",
            "--hypotheses",
            "3",
            "--out",
            tmp_path / "o",
        ],
        capsys,
    )
    assert code == 0, err
    d = json.loads((tmp_path / "o/0004_color.json").read_text())
    assert d["num_detections"] == len(cats) and all("spread" in o for o in d["objects"])


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--camera", "real275", "--masks", "MISSING.pkl"], "MISSING.pkl: no such file"),
        (["--camera", "real275", "--steps", "0"], "--steps: expected a positive integer"),
        (["--camera", "real275", "--categories", "x.json"], "--categories: only with --masks"),
        (["--intrinsics-file", "NOPE.json", "--masks", "MISSING.pkl"], "NOPE.json: no such file"),
    ],
)
def test_predict_errors_are_one_line(frame_files, tiny_weights, tmp_path, capsys, extra, message):
    args = ["predict", frame_files["color"], "--checkpoint", tiny_weights, "--depth-file", frame_files["depth"]]
    code, _, err = run_cli([*args, *extra, "--out", tmp_path / "o"], capsys)
    assert code == 2 and message in err and "Traceback" not in err and err.count("\n") == 1, err


def test_predict_bad_intrinsics_is_an_argument_error(frame_files, tiny_weights, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["predict", str(frame_files["color"]), "--intrinsics", "1,2,3", "--checkpoint", str(tiny_weights)])
    assert e.value.code == 2 and "fx,fy,cx,cy" in capsys.readouterr().err


def test_predict_refuses_a_camera_of_another_size(frame_files, tiny_weights, tmp_path, capsys):
    small = tmp_path / "small.png"
    Image.open(frame_files["color"]).resize((320, 240)).save(small)
    args = ["predict", small, "--camera", "real275", "--checkpoint", tiny_weights, "--masks", frame_files["mrcnn"]]
    args += ["--depth-file", frame_files["depth"]]
    code, _, err = run_cli([*args, "--out", tmp_path / "o"], capsys)
    assert code == 2 and "320x240" in err and "--resize-intrinsics" in err
    # several images cannot share one --masks file
    both = ["predict", small, frame_files["color"], "--camera", "real275", "--checkpoint", tiny_weights]
    code, _, err = run_cli(
        [*both, "--masks", frame_files["mrcnn"], "--depth-option", "checkpoint=x", "--out", "o"], capsys
    )
    assert code == 2 and "--masks: the masks of one image" in err


def test_a_long_legal_output_name_works_and_is_replaced_with_force(frame_files, tiny_weights, tmp_path, capsys):
    """A 250-character --out is a legal folder name: the hidden staging folder beside it must not make it illegal
    (``.<name>.partial`` would be 259 characters), and an earlier output there is replaced with --force."""
    out = tmp_path / ("p" * 250)
    argv = ["predict", frame_files["color"], "--camera", "real275", "--checkpoint", tiny_weights]
    argv += ["--depth-file", frame_files["depth"], "--masks", frame_files["mrcnn"], "--out", out]
    for extra in ([], ["--force"]):
        code, _, err = run_cli([*argv, *extra], capsys)
        assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == [".monodiff9d-output", "0004_color.json", "0004_color_poses.png"]
    assert [p.name for p in tmp_path.iterdir()] == [out.name]  # no staging or old folder left beside it


def test_predict_needs_no_flag_but_the_camera(frame_files, release_weights, tmp_path, monkeypatch, capsys):
    """``predict photo.png --camera real275``: the release pose model, depth network and segmenter, into
    ./predictions; a second run there is refused (its output kept) until --force."""
    monkeypatch.chdir(tmp_path)
    code, stdout, err = run_cli(["predict", frame_files["color"], "--camera", "real275"], capsys)
    assert code == 0, err
    d = json.loads((tmp_path / "predictions" / "0004_color.json").read_text())
    assert d["checkpoint"] == str(release_weights / "pose_model.pt")
    assert d["depth"].startswith("synthetic-trained") and str(release_weights / "depth_net.pt") in d["depth"]
    assert d["segmenter"].startswith("synthetic-trained") and str(release_weights / "segmenter.pt") in d["segmenter"]
    assert d["num_detections"] > 0 and "object(s)" in stdout
    code, _, err = run_cli(["predict", frame_files["color"], "--camera", "real275"], capsys)
    assert code == 2 and "--out predictions: exists" in err


def test_predict_without_a_release_model_names_it_and_writes_nothing(frame_files, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MONODIFF9D_WEIGHTS", str(tmp_path / "none"))
    code, _, err = run_cli(["predict", frame_files["color"], "--camera", "real275"], capsys)
    assert code == 2 and "pose_model.pt: the release pose weights are missing (run `make weights`" in err
    assert list(tmp_path.iterdir()) == []
