"""``monodiff9d evaluate``: a tiny model on generated frames and on the real REAL275 frame (its NOCS Mask R-CNN
masks, the published protocol), real files out (results pickles, report, metrics, gallery) parsed and checked."""

from __future__ import annotations

import json

import pytest
from PIL import Image

from monodiff9d.cli.main import main
from monodiff9d.data.synthetic import SynthConfig, generate
from monodiff9d.evaluation.results import load_results_dir


@pytest.fixture(scope="module")
def synth_val(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth_eval")
    generate(root, SynthConfig(split="val", scenes=1, frames_per_scene=3, seed=5, objects=(2, 3)), workers=1)
    return root


def check_outputs(out, n_frames):
    results = load_results_dir(out / "results")
    assert len(results) == n_frames
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics and (out / "ap_curves.png").is_file() and (out / "iou_legacy" / "metrics.json").is_file()
    report = (out / "report.md").read_text()
    assert "Table 1" in report and "| aabb |" in report and "| legacy |" in report
    settings = json.loads((out / "settings.json").read_text())
    gallery = sorted((out / "gallery").iterdir())
    assert gallery and all(Image.open(g).size == (640, 480) for g in gallery)
    for g in gallery:
        assert f"gallery/{g.name}" in report
    # the Table-1 layout: its eight columns, every mAP a percentage in [0, 100]
    assert "| 3D IoU | 3D25 | 3D50 | 3D75 | 5°2cm | 5°5cm | 10°2cm | 10°5cm | 10°10cm |" in report
    row = next(line for line in report.splitlines() if line.startswith("| aabb |"))
    cells = [c.strip() for c in row.strip("|").split("|")[1:]]
    assert len(cells) == 8 and all(0.0 <= float(c) <= 100.0 for c in cells), row
    return results, settings


def test_evaluate_generated_split(synth_val, tiny_weights, tmp_path, capsys):
    out = tmp_path / "eval"
    args = ["evaluate", "--data", str(synth_val), "--split", "synthetic_val", "--checkpoint", str(tiny_weights)]
    code = main([*args, "--gallery", "2", "--out", str(out), "--no-progress"])
    assert code == 0, capsys.readouterr().err
    results, settings = check_outputs(out, 3)
    assert settings["masks"] == "gt" and settings["depth"] == "sensor" and settings["predictions"] > 0
    assert sum(r.num_gt for r in results) == sum(r.num_pred for r in results)  # gt masks: one prediction each
    assert "frames, " in capsys.readouterr().out
    # a second run into the same folder is refused before predicting, naming the folder, the old output kept
    again = [*args, "--frames", "2", "--gallery", "1", "--out", str(out), "--no-progress"]
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    assert main(again) == 2
    assert f"--out {out}: exists and is not empty" in capsys.readouterr().err
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
    # with --force it holds exactly the new run's results and gallery, nothing of the old one
    assert main([*again, "--force"]) == 0
    assert len(list((out / "results").iterdir())) == 2 and len(list((out / "gallery").iterdir())) == 1
    assert json.loads((out / "settings.json").read_text())["frames"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eval"]  # no staging folder left beside it


def test_evaluate_uses_the_release_models_by_default(synth_val, release_weights, tmp_path, capsys):
    """No --checkpoint: the release pose model; --depth and --masks synthetic-trained without a checkpoint option:
    the release depth network and segmenter."""
    out = tmp_path / "eval"
    args = ["evaluate", "--data", str(synth_val), "--split", "synthetic_val", "--frames", "2", "--gallery", "0"]
    args += ["--depth", "synthetic-trained", "--masks", "synthetic-trained", "--out", str(out), "--no-progress"]
    assert main(args) == 0, capsys.readouterr().err
    settings = json.loads((out / "settings.json").read_text())
    assert settings["checkpoint"] == str(release_weights / "pose_model.pt")
    assert settings["depth_options"] == {"checkpoint": str(release_weights / "depth_net.pt")}
    assert settings["masks_options"] == {"checkpoint": str(release_weights / "segmenter.pt")}


def test_evaluate_real_frame_uses_the_published_masks(real275_dir, tiny_weights, tmp_path, capsys):
    out = tmp_path / "real"
    args = ["evaluate", "--data", str(real275_dir), "--split", "real_test", "--checkpoint", str(tiny_weights)]
    code = main([*args, "--out", str(out), "--no-progress"])
    assert code == 0, capsys.readouterr().err
    (res,), settings = check_outputs(out, 1)
    assert settings["masks"] == "mrcnn" and res.num_pred > 0 and res.num_gt > 0


def test_evaluate_bad_arguments(synth_val, tiny_weights, tmp_path, capsys):
    base = ["evaluate", "--data", str(synth_val), "--checkpoint", str(tiny_weights), "--out", str(tmp_path / "x")]
    assert main([*base, "--split", "real_test"]) == 2
    assert "Real" in capsys.readouterr().err
    # camera_val reads the same CAMERA/ folder; its published protocol needs the Mask R-CNN pickles
    assert main([*base, "--split", "camera_val", "--no-progress"]) == 2
    assert "mrcnn_results" in capsys.readouterr().err
    assert main([*base, "--split", "synthetic_val", "--frames", "0"]) == 2
    assert "--frames" in capsys.readouterr().err
    assert main([*base, "--split", "synthetic_val", "--masks", "nope"]) == 2
    assert "nope" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*base, "--split", "mars_test"])


def test_predict_on_a_generated_frame(synth_val, tiny_weights, tmp_path, capsys):
    """predict on a generated image with its own depth PNG and instance PNG: one pose per listed instance."""
    import numpy as np

    from monodiff9d.data.codecs import read_color, read_mask, read_meta

    color = sorted(synth_val.glob("CAMERA/val/*/*_color.png"))[0]
    stem = str(color).removesuffix("_color.png")
    imap = read_mask(f"{stem}_mask.png")
    cats = {str(i): int(c) for i, c, _ in read_meta(f"{stem}_meta.txt") if np.any(imap == i)}
    (tmp_path / "cats.json").write_text(json.dumps(cats))
    args = ["predict", str(color), "--camera", "camera25", "--checkpoint", str(tiny_weights)]
    args += [
        "--depth-file",
        f"{stem}_depth.png",
        "--masks",
        f"{stem}_mask.png",
        "--categories",
        str(tmp_path / "cats.json"),
    ]
    assert main([*args, "--out", str(tmp_path / "p")]) == 0, capsys.readouterr().err
    d = json.loads((tmp_path / "p" / f"{color.stem}.json").read_text())
    assert len(d["objects"]) == len(cats) and d["intrinsics"]["fx"] == 577.5
    drawn = read_color(tmp_path / "p" / f"{color.stem}_poses.png")
    assert drawn.shape == read_color(color).shape and (drawn != read_color(color)).any()


def test_a_split_resolves_its_root_once(synth_val, resolve_root_calls):
    """The frames and the model extents of a split come from one resolved root (resolve_root ran twice)."""
    from monodiff9d.cli.evaluate import split_frames

    frames, extents, dataset, sub = split_frames(str(synth_val), "synthetic_val")
    assert len(frames) == 3 and extents and (dataset, sub) == ("synthetic", "val")
    assert resolve_root_calls == [str(synth_val)]
