"""Training config values are type-checked, each error naming the dotted key; ``--set`` never descends into a value."""

from __future__ import annotations

from pathlib import Path

import pytest

from monodiff9d.training.pose import DataConfig, OptimConfig, PoseTrainConfig


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "device: tpu9\n",
            r"device: expected null \(CUDA when available\), 'cpu', 'cuda', 'cuda:N' or 'mps', got 'tpu9'",
        ),
        ("device: 3\n", r"device: expected a string or null, got 3"),
        ("seed: x\n", r"seed: expected an integer, got 'x'"),
        ("max_steps: 2.7\n", r"max_steps: expected an integer, got 2.7"),
        ("max_steps: true\n", r"max_steps: expected an integer, got True"),
        ("val_every: 1.5\n", r"val_every: expected an integer or null, got 1.5"),
        ("amp: 'yes'\n", r"amp: expected true or false, got 'yes'"),
        ("out_dir: 3\n", r"out_dir: expected a string, got 3"),
        ("data: {batch_sizes: [2.5]}\n", r"data.batch_sizes: expected a list of non-negative integers .*got \[2.5\]"),
        ("data: {batch_sizes: abc}\n", r"data.batch_sizes: expected a list of non-negative integers .*got 'abc'"),
        (
            "data: {batch_sizes: [-1, 4]}\n",
            r"data.batch_sizes: expected a list of non-negative integers .*got \[-1, 4\]",
        ),
        ("data: {num_workers: 1.5}\n", r"data.num_workers: expected an integer, got 1.5"),
        ("data: {val_frames: ten}\n", r"data.val_frames: expected an integer or null, got 'ten'"),
        ("data: {synthetic_root: 5}\n", r"data.synthetic_root: expected a string or null, got 5"),
        ("optim: {lr_max: 1e-3}\n", r"optim.lr_max: expected a number, got '1e-3' \(YAML reads .* write 1.0e-4\)"),
        ("optim: {lr_max: .nan}\n", r"optim.lr_max: expected a number, got nan"),
        ("optim: {step_size: 10.0}\n", r"optim.step_size: expected an integer, got 10.0"),
        ("optim: {betas: 3}\n", r"optim.betas: expected a list of 2 numbers, got 3"),
        ("optim: {betas: [0.9]}\n", r"optim.betas: expected a list of 2 numbers, got \[0.9\]"),
        ("optim: {fused: 1}\n", r"optim.fused: expected true or false, got 1"),
        ("optim: {grad_clip_norm: big}\n", r"optim.grad_clip_norm: expected a number or null, got 'big'"),
    ],
)
def test_wrong_types_name_the_file_and_the_key(tmp_path, text, message):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ValueError, match=r"^" + str(f).replace(".", r"\.") + ": " + message):
        PoseTrainConfig.load(f)


@pytest.mark.parametrize("device", [None, "cpu", "cuda", "cuda:1", "mps", "cpu:0"])
def test_known_devices_pass(device):
    assert PoseTrainConfig(device=device).device == device


def test_right_types_pass_and_paths_become_strings(tmp_path):
    assert OptimConfig(lr_min=1, lr_max=2, betas=(0.9, 1)).lr_max == 2  # an int is a number
    data = DataConfig(synthetic_root=tmp_path, batch_sizes=(0, 3))
    assert data.synthetic_root == str(tmp_path) and isinstance(data.synthetic_root, str)
    assert PoseTrainConfig(out_dir=Path("runs/x")).out_dir == "runs/x"


@pytest.mark.parametrize(
    ("file", "key", "message"),
    [
        ("seed: 1\n", "seed.b", r"override 'seed\.b': 'seed' is not a section"),
        ("{}\n", "seed.b", r"override 'seed\.b': 'seed' is not a section"),  # a default value, not in the file
        ("{}\n", "optim.lr_max.x", r"override 'optim\.lr_max\.x': 'optim\.lr_max' is not a section"),
        ("data: {batch_sizes: [4]}\n", "data.batch_sizes.x", r"override .*'data\.batch_sizes' is not a section"),
        ("data: 3\n", "data.num_workers", r"override 'data\.num_workers': 'data' is not a section \(it holds 3\)"),
        ("{}\n", "nothing.b", r"unknown top-level key\(s\) \['nothing'\]"),
    ],
)
def test_set_into_a_value_names_the_key(tmp_path, file, key, message):
    f = tmp_path / "c.yaml"
    f.write_text(file)
    with pytest.raises(ValueError, match=r"c\.yaml: " + message):
        PoseTrainConfig.load(f, {key: 1})


def test_set_into_sections_still_works(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("data: null\n")
    cfg = PoseTrainConfig.load(
        f, {"data.num_workers": 0, "data.depth_options.suffix": "_d.npy", "data.depth": "precomputed"}
    )
    assert cfg.data.num_workers == 0 and cfg.data.depth_options == {"suffix": "_d.npy"}


def test_train_command_prints_one_line(tmp_path, capsys):
    from monodiff9d.cli.main import main

    f = tmp_path / "c.yaml"
    f.write_text("device: tpu9\n")
    assert main(["train", "--config", str(f), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "device: expected null" in err and "c.yaml" in err
    assert main(["train", "--config", str(f), "--set", "device=cpu", "--set", "seed.b=1"]) == 2
    assert "override 'seed.b': 'seed' is not a section" in capsys.readouterr().err
