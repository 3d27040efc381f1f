"""``data check`` decodes what it inspects: real REAL275 and synthetic frames copied and corrupted.

Every test copies the real frame (or the generated synthetic scenes) into ``tmp_path``, breaks one
thing in the copy, and checks that the report names the file and the problem and fails the status.
"""

from __future__ import annotations

import pickle
import shutil
import stat
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from monodiff9d.cli import data as data_cli
from monodiff9d.cli.main import main
from monodiff9d.data.check import QUICK_FRAMES, check_root, sample_indices
from monodiff9d.io import load_pickle, save_pickle

FRAME = "Real/test/scene_4/0004"
MRCNN = "mrcnn_results/real_test/results_test_scene_4_0004.pkl"


def writable_copy(src: Path, dst: Path) -> Path:
    """A copy of ``src`` whose files and folders can be changed (the shared data is read-only)."""
    shutil.copytree(src, dst, copy_function=shutil.copyfile)
    for p in [dst, *dst.rglob("*")]:
        p.chmod(p.stat().st_mode | stat.S_IWUSR | (stat.S_IXUSR if p.is_dir() else 0))
    return dst


@pytest.fixture
def real_root(real275_dir, tmp_path) -> Path:
    return writable_copy(real275_dir, tmp_path / "real")


@pytest.fixture
def synth_copy(synth_root, tmp_path) -> Path:
    return writable_copy(synth_root, tmp_path / "synth")


def only_split(root: Path):
    report = check_root(root)
    (s,) = report.splits
    return report, s


def assert_problem(report, text: str, *names: str) -> None:
    """The formatted report fails and shows a line with ``text`` and every one of ``names``."""
    out = report.format()
    assert not report.ok and out.rstrip().endswith("status: PROBLEMS FOUND"), out
    assert any(text in line and all(n in line for n in names) for line in out.splitlines()), out


# ----------------------------------------------------------------------------------------------
# Clean roots.
# ----------------------------------------------------------------------------------------------


def test_clean_real_frame_is_ok_and_fully_decoded(real_root):
    report, s = only_split(real_root)
    assert report.ok and s.checked == 1 and s.detections == 1
    assert (s.error_count, s.mismatch_count, s.warning_count, s.orphans) == (0, 0, 0, 0)
    assert "inspected in" in report.format() and "frames/s" in report.format()


def test_clean_synthetic_root_is_ok(synth_copy):
    report = check_root(synth_copy)
    assert report.ok and [s.checked for s in report.splits] == [4, 2]
    for s in report.splits:
        assert (s.error_count, s.mismatch_count, s.warning_count, s.orphans) == (0, 0, 0, 0), report.format()


# ----------------------------------------------------------------------------------------------
# Files that do not decode as what they should be.
# ----------------------------------------------------------------------------------------------


def test_truncated_colour_png(real_root):
    path = real_root / f"{FRAME}_color.png"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    report, s = only_split(real_root)
    assert s.error_count == 1
    assert_problem(report, "not a readable image", "0004_color.png", "8-bit RGB colour")


def test_eight_bit_depth_png(real_root):
    path = real_root / f"{FRAME}_depth.png"
    depth = np.asarray(Image.open(path))
    Image.fromarray((depth // 256).astype(np.uint8)).save(path)
    report, s = only_split(real_root)
    assert s.error_count == 1
    assert_problem(report, "image mode 'L' is not a depth encoding", "0004_depth.png", "16-bit grey")


def test_zero_byte_depth_png(real_root):
    (real_root / f"{FRAME}_depth.png").write_bytes(b"")
    report, s = only_split(real_root)
    assert s.error_count == 1 and not s.missing
    assert_problem(report, "not a readable image", "0004_depth.png", "expected a 16-bit depth PNG")


def test_coord_map_that_is_not_rgb(real_root):
    path = real_root / f"{FRAME}_coord.png"
    Image.open(path).convert("L").save(path)
    report, _ = only_split(real_root)
    assert_problem(report, "is not an RGB NOCS coordinate map", "0004_coord.png")


def test_corrupt_and_unsafe_mask_rcnn_results(real_root):
    path = real_root / MRCNN
    path.write_bytes(b"\x80\x04\x95garbage that is no pickle")
    report, s = only_split(real_root)
    assert s.error_count == 1 and s.detections == 1
    assert_problem(report, "not a readable pickle", "results_test_scene_4_0004.pkl")
    path.write_bytes(pickle.dumps({"rois": Path("/etc/passwd")}))  # a global outside the allow-list
    report, s = only_split(real_root)
    assert_problem(report, "refusing to unpickle global 'pathlib", "results_test_scene_4_0004.pkl")


def test_mask_rcnn_masks_of_another_size(real_root):
    path = real_root / MRCNN
    d = dict(load_pickle(path))
    d["masks"] = d["masks"][::2, ::2]
    save_pickle(path, d)
    report, s = only_split(real_root)
    assert s.mismatch_count == 1
    assert_problem(report, "320x240 but 0004_color.png is 640x480", "results_test_scene_4_0004.pkl")


def test_monocular_depth_side_files(real_root):
    ok = real_root / f"{FRAME}_dinov2_depth.npy"
    np.save(ok, np.full((1, 1, 480, 640), 0.8, np.float32))
    report, s = only_split(real_root)
    assert report.ok and s.side_files == {"dinov2_depth.npy": 1}
    bad = np.full((480, 640), 0.8, np.float32)
    bad[10, 20] = np.nan
    np.save(real_root / f"{FRAME}_dinov2_large_depth.npy", bad)
    np.save(real_root / f"{FRAME}_simulated_lvm_depth.npy", np.ones((240, 320), np.float32))
    report, s = only_split(real_root)
    assert s.side_files == {"dinov2_depth.npy": 1, "dinov2_large_depth.npy": 1, "simulated_lvm_depth.npy": 1}
    assert s.error_count == 1 and s.mismatch_count == 1
    assert_problem(report, "1 non-finite values", "0004_dinov2_large_depth.npy")
    assert_problem(report, "320x240 but 0004_color.png is 640x480", "0004_simulated_lvm_depth.npy")


# ----------------------------------------------------------------------------------------------
# Files that decode but disagree.
# ----------------------------------------------------------------------------------------------


def test_mask_of_the_wrong_size(real_root):
    path = real_root / f"{FRAME}_mask.png"
    Image.open(path).resize((320, 240), Image.NEAREST).save(path)
    report, s = only_split(real_root)
    assert s.error_count == 0 and s.mismatch_count == 1
    assert_problem(report, "0004_mask.png: 320x240 but 0004_color.png is 640x480")


def test_meta_listing_3_of_7_instances(real_root):
    path = real_root / f"{FRAME}_meta.txt"
    path.write_text("\n".join(path.read_text().splitlines()[:3]) + "\n")
    report, s = only_split(real_root)
    assert s.mismatch_count == 1
    assert_problem(report, "instances [4, 5, 6, 7] have no line in 0004_meta.txt", FRAME + "_label.pkl")
    # The mask's ids 4..7 are unlisted too: a warning, as the NOCS loaders skip such pixels.
    assert s.warning_count == 1 and "ids [4, 5, 6, 7] have no line in 0004_meta.txt" in s.warnings[0]


def test_meta_class_or_model_that_disagrees_with_the_label(real_root):
    path = real_root / f"{FRAME}_meta.txt"
    lines = path.read_text().splitlines()
    lines[1] = "2 4 bottle_red_stanford_norm"  # a bottle called a can
    lines[2] = "3 1 bottle_other_norm"
    path.write_text("\n".join(lines) + "\n")
    report, s = only_split(real_root)
    assert s.mismatch_count == 2
    assert_problem(report, "class ids disagree with 0004_meta.txt for instances 2 (label class 1, meta 4)")
    assert_problem(report, "models disagree with 0004_meta.txt for instances 3", "bottle_other_norm")


def test_meta_listing_more_than_is_visible_is_normal(real_root):
    path = real_root / f"{FRAME}_meta.txt"
    path.write_text(path.read_text() + "8 0 00000000 a_background_object\n9 3 camera_hidden_norm\n")
    report, s = only_split(real_root)
    assert report.ok and s.warning_count == 0, report.format()


def test_labelled_instance_missing_from_the_mask(real_root):
    path = real_root / f"{FRAME}_mask.png"
    mask = np.array(Image.open(path))
    mask[mask == 7] = 255
    Image.fromarray(mask).save(path)
    report, s = only_split(real_root)
    assert s.mismatch_count == 1
    assert_problem(report, "instances [7] have no pixel in 0004_mask.png", "0004_label.pkl")


def test_label_boxes_off_the_mask_and_lengths(real_root):
    path = real_root / f"{FRAME}_label.pkl"
    raw = dict(load_pickle(path))
    boxes = np.array(raw["bboxes"])
    boxes[0] = boxes[0] + 60  # another object's box
    boxes[1] = [0, 0, 500, 100]  # below the 480-row image
    save_pickle(path, {**raw, "bboxes": boxes})
    report, s = only_split(real_root)
    assert s.mismatch_count == 2
    assert_problem(report, "boxes off the mask's for instances 1", "0004_label.pkl")
    assert_problem(report, "outside the 640x480 image for instances 2 [0, 0, 500, 100]")
    save_pickle(path, {**raw, "instance_ids": list(raw["instance_ids"])[:5]})
    report, s = only_split(real_root)
    assert s.error_count == 1
    assert_problem(report, "instance_ids: 5 entries for 7 class_ids", "0004_label.pkl")


# ----------------------------------------------------------------------------------------------
# Frames that lose files, and files that belong to no frame.
# ----------------------------------------------------------------------------------------------


def test_frame_without_colour_png_is_reported_not_dropped(real_root):
    (real_root / f"{FRAME}_color.png").unlink()
    report, s = only_split(real_root)
    assert s.frames == 1 and s.checked == 1 and dict(s.missing) == {"color": 1}
    assert "1 without *_color.png" in s.notes[0]
    assert_problem(report, "0004_color.png")
    assert "MISSING: color in 1 frames" in report.format()


def test_synthetic_frame_without_colour_png_and_orphans(synth_copy):
    scene = synth_copy / "CAMERA/train/00001"
    (scene / "0001_color.png").unlink()
    report = check_root(synth_copy)
    train = report.splits[0]
    assert train.frames == 4 and dict(train.missing) == {"color": 1}
    assert_problem(report, "CAMERA/train/00001/0001_color.png")
    # A frame taken off the split list leaves its files as orphans: reported, not a failure.
    lst = synth_copy / "CAMERA/train_list.txt"
    lst.write_text("".join(line + "\n" for line in lst.read_text().split() if line != "train/00001/0001"))
    (scene / "notes").write_text("a stray file")
    report = check_root(synth_copy)
    train = report.splits[0]
    left = len(list(scene.glob("0001_*")))  # the frame's other files (and synth's record, 0001_files.json)
    assert report.ok and train.frames == 3 and train.orphans == left + 1, report.format()
    out = report.format()
    assert f"orphan files (in no frame of the split): {left + 1}" in out and "00001/0001_label.pkl" in out
    assert "1 frames in CAMERA/train/ are not in CAMERA/train_list.txt" in out


def test_orphans_without_a_split_list(real_root):
    (real_root / "Real/test/scene_4/README").write_text("notes")
    (real_root / "Real/test/scene_4/0005_dinov2_depth.npy").write_bytes(b"")
    report, s = only_split(real_root)
    assert report.ok and s.frames == 1 and s.orphans == 2
    assert "0005_dinov2_depth.npy" in report.format()


# ----------------------------------------------------------------------------------------------
# Sampling, workers, arguments and the command line.
# ----------------------------------------------------------------------------------------------


def test_quick_sample_is_seeded_spread_and_complete():
    idx = sample_indices(275_000, 20)
    assert idx == sample_indices(275_000, 20) and len(set(idx)) == 20 and idx == sorted(idx)
    assert [i // 13_750 for i in idx] == list(range(20))  # one per twentieth of the list
    assert sample_indices(21, 20) == sorted(set(sample_indices(21, 20))) and len(sample_indices(21, 20)) == 20
    assert sample_indices(5, 20) == [0, 1, 2, 3, 4]
    assert data_cli.QUICK_FRAMES == QUICK_FRAMES  # the CLI keeps its own copy (no numpy at --help)


def test_quick_and_workers(synth_copy):
    report = check_root(synth_copy, quick=2)
    assert [(s.frames, s.checked) for s in report.splits] == [(4, 2), (2, 2)] and report.ok
    assert "all 4 frames: ~" in report.format()

    def without_timing(r):
        return [line for line in r.format().splitlines() if "inspected in" not in line]

    (synth_copy / "CAMERA/train/00000/0001_depth.png").write_bytes(b"")
    one, two = check_root(synth_copy, workers=1), check_root(synth_copy, workers=2)
    assert not one.ok and without_timing(one) == without_timing(two)


def test_bad_arguments(real_root):
    for kwargs, match in (
        ({"quick": 0}, "quick must be"),
        ({"max_frames": -1}, "max_frames must be"),
        ({"workers": 0}, "workers must be"),
        ({"quick": 2, "max_frames": 2}, "not both"),
    ):
        with pytest.raises(ValueError, match=match):
            check_root(real_root, **kwargs)
    with pytest.raises(NotADirectoryError, match="dataset root is not a folder"):
        check_root(real_root / f"{FRAME}_meta.txt")


def test_command_line(real_root, capsys):
    assert main(["data", "check", str(real_root), "--quick"]) == 0
    assert capsys.readouterr().out.rstrip().endswith("status: OK")
    (real_root / f"{FRAME}_depth.png").write_bytes(b"")
    assert main(["data", "check", str(real_root), "--workers", "2"]) == 1
    out = capsys.readouterr().out
    assert "UNREADABLE: 1 files" in out and "0004_depth.png" in out and out.rstrip().endswith("PROBLEMS FOUND")
    assert main(["data", "check", str(real_root), "--quick", "0"]) == 2
    assert capsys.readouterr().err.strip() == "monodiff9d data check: error: --quick must be at least 1, got 0"
    assert main(["data", "check", str(real_root / f"{FRAME}_meta.txt")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("0004_meta.txt: dataset root is not a folder") and len(err.splitlines()) == 1
    with pytest.raises(SystemExit):
        main(["data", "check", str(real_root), "--quick", "3", "--max-frames", "3"])
    assert "not allowed with argument" in capsys.readouterr().err
