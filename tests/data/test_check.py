"""``monodiff9d data check ROOT`` and the report behind it."""

from __future__ import annotations

import argparse
import shutil

import pytest

from monodiff9d.cli import data as data_cli
from monodiff9d.data.check import check_root
from monodiff9d.data.frames import DATA_ENV


def run_cli(argv):
    parser = argparse.ArgumentParser(prog="monodiff9d")
    data_cli.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.run(args)


def test_real_root_report(real275_dir):
    r = check_root(real275_dir)
    (s,) = r.splits
    assert s.name == "Real/test" and s.frames == 1 and s.ok
    assert dict(s.objects) == {"mug": 1, "bottle": 2, "camera": 1, "can": 2, "laptop": 1}
    assert s.detections == 1 and r.models == {"obj_models/real_test.pkl": 18}
    assert r.result_dirs == {"mrcnn_results/real_test": 1} and r.ok
    assert "no split list" in s.notes[0]


def test_synthetic_root_report(synth_root):
    r = check_root(synth_root)
    assert r.synthetic and [s.name for s in r.splits] == ["CAMERA/train", "CAMERA/val"]
    assert [s.frames for s in r.splits] == [4, 2] and r.ok
    assert sum(r.splits[0].objects.values()) >= 4 * 3 - 4  # 3..5 objects per scene, some may be hidden
    assert sorted(r.models) == ["obj_models/camera_train.pkl", "obj_models/camera_val.pkl"]
    assert all(isinstance(n, int) and n > 0 for n in r.models.values())


def test_wild6d_root_report(wild6d):
    r = check_root(wild6d["root"])
    (s,) = r.splits
    assert s.name == "Wild6D/bottle" and s.frames == 4 and dict(s.objects) == {"bottle": 3}
    assert s.error_count == 1 and "no annotation for frame 3" in s.errors[0] and not r.ok


def test_missing_and_corrupt_files_are_reported(real275_dir, tmp_path, capsys):
    shutil.copytree(real275_dir, tmp_path / "root")
    root = tmp_path / "root"
    (root / "Real/test/scene_4/0004_mask.png").unlink()
    (root / "Real/test/scene_4/0004_label.pkl").write_bytes(b"\x80\x04garbage")
    (root / "obj_models/real_test.pkl").unlink()
    r = check_root(root)
    (s,) = r.splits
    assert dict(s.missing) == {"mask": 1} and s.error_count == 1 and "not a readable pickle" in s.errors[0]
    assert r.models == {"obj_models/real_test.pkl": "missing"} and not r.ok
    assert run_cli(["data", "check", str(root)]) == 1
    out = capsys.readouterr().out
    assert "MISSING: mask in 1 frames" in out and "0004_mask.png" in out and "UNREADABLE: 1 files" in out
    assert "obj_models/real_test.pkl: missing" in out and out.rstrip().endswith("status: PROBLEMS FOUND")


def test_cli_ok_env_root_and_bad_arguments(real275_dir, monkeypatch, capsys, tmp_path):
    assert run_cli(["data", "check", str(real275_dir), "--max-frames", "1"]) == 0
    assert "objects: 7 (bottle 2, camera 1, can 2, laptop 1, mug 1)" in capsys.readouterr().out
    monkeypatch.setenv(DATA_ENV, str(real275_dir))
    assert run_cli(["data", "check"]) == 0
    with pytest.raises(ValueError, match="--max-frames must be at least 1"):
        run_cli(["data", "check", "--max-frames", "0"])
    monkeypatch.delenv(DATA_ENV)
    with pytest.raises(ValueError, match="MONODIFF9D_DATA"):
        run_cli(["data", "check"])
    assert run_cli(["data", "check", str(tmp_path), "--no-labels"]) == 1
    assert "no NOCS splits or Wild6D test lists found" in capsys.readouterr().out


def test_labels_without_sizes_are_completed_from_the_model_points(real275_dir, tmp_path):
    from monodiff9d.io import load_pickle, save_pickle

    shutil.copytree(real275_dir, tmp_path / "root")
    label = tmp_path / "root/Real/test/scene_4/0004_label.pkl"
    raw = dict(load_pickle(label))
    del raw["size"]  # as SPD's train labels
    save_pickle(label, raw)
    assert check_root(tmp_path / "root").ok
    (tmp_path / "root/obj_models/real_test.pkl").unlink()
    (s,) = check_root(tmp_path / "root").splits
    assert s.error_count == 1 and "no 'size' or 'sizes' key" in s.errors[0]
