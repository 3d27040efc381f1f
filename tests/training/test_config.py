"""The one config base (:mod:`monodiff9d.training.config`) under the three training configs: the same reading of a
file with ``--set`` overrides, the same unknown-key and type errors naming the key (and the file), the same round trip
through a checkpoint's plain dicts, the same shared checks, and the data roots resolved from ``$MONODIFF9D_DATA``."""

from __future__ import annotations

from pathlib import Path

import pytest

from monodiff9d.training.config import FrameSetConfig, RunConfig
from monodiff9d.training.depth import DepthTrainConfig
from monodiff9d.training.pose import PoseTrainConfig
from monodiff9d.training.segmenter import SegmenterTrainConfig

REPO = Path(__file__).resolve().parents[2]
SHIPPED = {
    PoseTrainConfig: REPO / "configs" / "compact.yaml",
    DepthTrainConfig: REPO / "configs" / "depth.yaml",
    SegmenterTrainConfig: REPO / "configs" / "segmenter.yaml",
}
CONFIGS = list(SHIPPED)


def test_every_training_config_is_a_run_config():
    assert all(issubclass(c, RunConfig) for c in CONFIGS)
    assert issubclass(DepthTrainConfig, FrameSetConfig) and issubclass(SegmenterTrainConfig, FrameSetConfig)


def test_the_shipped_configs_load_with_overrides():
    assert DepthTrainConfig.load(SHIPPED[DepthTrainConfig]).max_steps == 6000
    assert SegmenterTrainConfig.load(SHIPPED[SegmenterTrainConfig]).max_steps == 4000
    assert PoseTrainConfig.load(SHIPPED[PoseTrainConfig]).max_steps == 600
    seg = SegmenterTrainConfig.load(SHIPPED[SegmenterTrainConfig], {"net.min_size": 256, "seed": 4})
    assert seg.net.min_size == 256 and seg.seed == 4
    assert SegmenterTrainConfig(train_min_sizes=[256, 320]).train_min_sizes == (256, 320)


@pytest.mark.parametrize("cls", CONFIGS)
def test_round_trip_through_plain_dicts(cls):
    cfg = cls.load(SHIPPED[cls])
    assert cls.from_dict(cfg.to_dict()) == cfg
    assert cfg.replace(seed=7).seed == 7 and cfg.seed != 7


@pytest.mark.parametrize("cls", CONFIGS)
def test_unknown_keys_and_sections_name_the_key_and_the_file(cls, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(SHIPPED[cls].read_text() + "\nbatch_sise: 4\n")
    with pytest.raises(ValueError, match=rf"{bad}: unknown top-level key\(s\) \['batch_sise'\]; expected some of"):
        cls.load(bad)
    section = next(iter(cls.SECTIONS))
    with pytest.raises(ValueError, match=rf"{section}: expected a section \(a mapping\), got 3"):
        cls.from_dict({section: 3})


@pytest.mark.parametrize("cls", CONFIGS)
@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"seed": "x"}, "seed: expected an integer, got 'x'"),
        ({"seed": -1}, "seed: expected a non-negative integer, got -1"),
        ({"max_steps": 2.7}, "max_steps: expected an integer, got 2.7"),
        ({"max_steps": 0}, "max_steps: expected a positive integer, got 0"),
        ({"log_every": True}, "log_every: expected an integer, got True"),
        ({"val_every": 0}, "val_every: expected a positive integer or null, got 0"),
        ({"threads": 0}, "threads: expected a positive integer or null, got 0"),
        (
            {"device": "meta"},
            "device: expected null (CUDA when available), 'cpu', 'cuda', 'cuda:N' or 'mps', got 'meta'",
        ),
        ({"device": 3}, "device: expected a string or null, got 3"),
        ({"tensorboard": "yes"}, "tensorboard: expected true or false, got 'yes'"),
        ({"out_dir": 3}, "out_dir: expected a string, got 3"),
    ],
)
def test_the_shared_checks_name_the_key(cls, kw, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        cls(**kw)


@pytest.mark.parametrize(
    ("cls", "kw", "message"),
    [
        (DepthTrainConfig, {"lr": "1e-3"}, "lr: expected a number, got '1e-3' (YAML"),
        (DepthTrainConfig, {"hflip": 1}, "hflip: expected true or false"),
        (DepthTrainConfig, {"max_frames": 0}, "max_frames: expected a positive integer or null, got 0"),
        (SegmenterTrainConfig, {"train_min_sizes": [2.5]}, "train_min_sizes: expected a list of integers"),
        (SegmenterTrainConfig, {"lr": float("nan")}, "lr: expected a number"),
        (SegmenterTrainConfig, {"val_frames": 0}, "val_frames: expected a positive integer or null, got 0"),
    ],
)
def test_each_configs_own_checks(cls, kw, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        cls(**kw)


def test_a_bad_value_in_a_file_names_the_file(tmp_path):
    bad = tmp_path / "depth.yaml"
    bad.write_text(SHIPPED[DepthTrainConfig].read_text() + "\nseed: x\n")
    with pytest.raises(ValueError, match=r"depth\.yaml.*seed: expected an integer"):
        DepthTrainConfig.load(bad)


@pytest.mark.parametrize("cls", [DepthTrainConfig, SegmenterTrainConfig])
def test_frame_set_roots_come_from_the_environment_and_are_absolute(cls, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    got = cls(data_root=None).resolved({"MONODIFF9D_DATA": "nocs"})
    assert got.data_root == got.val_root == str(tmp_path / "nocs")
    got = cls(data_root="a", val_root="b").resolved({})
    assert (got.data_root, got.val_root) == (str(tmp_path / "a"), str(tmp_path / "b"))
    assert cls(data_root=None).resolved({}).data_root is None
    assert not cls(val_every=None).has_validation and not cls(val_every=5, val_split=None).has_validation
    assert cls(val_every=5).has_validation


def test_a_run_without_data_names_the_missing_root(monkeypatch):
    from monodiff9d.training.depth import DepthTraining
    from monodiff9d.training.segmenter import SegmenterTraining

    monkeypatch.delenv("MONODIFF9D_DATA", raising=False)
    for task, cls in ((DepthTraining, DepthTrainConfig), (SegmenterTraining, SegmenterTrainConfig)):
        with pytest.raises(ValueError, match=r"data_root: no dataset root; set data_root \(or \$MONODIFF9D_DATA\)"):
            task(cls())


@pytest.mark.parametrize("command", ["train", "train-depth", "train-segmenter"])
@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("net.encoder=[", "the value is not valid YAML (while parsing a flow node)"),
        ('seed=!!python/object/apply:os.system ["echo pwned"]', "could not determine a constructor for the tag"),
        ("seed", "expected KEY=VALUE"),
    ],
)
def test_a_bad_set_is_one_usage_line(command, value, message, capsys):
    from monodiff9d.cli.main import main

    with pytest.raises(SystemExit) as e:
        main([command, "--config", str(SHIPPED[DepthTrainConfig]), "--set", value])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"monodiff9d {command}: error: argument --set: " in err and message in err and "Traceback" not in err


# The masks the pose network trains on (data.train_masks).


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"train_masks": "noisy"}, r"data\.train_masks: expected one of \['gt', 'gt_noisy'\] or a mask backend \("),
        ({"train_masks": "mrcnn"}, r"data\.train_masks: .*synthetic-trained\), got 'mrcnn'"),
        ({"train_masks": 3}, r"data\.train_masks: expected a string, got 3"),
        ({"train_masks_options": {"mask_noise_p": 0.5}}, r"data\.train_masks_options: 'gt' takes no options"),
        (
            {"train_masks": "gt_noisy", "train_masks_options": {"brightness": 0.1}},
            r"data\.train_masks_options: 'gt_noisy' takes the mask-noise fields \['mask_noise_p', .*\['brightness'\]",
        ),
        (
            {"train_masks": "gt_noisy", "train_masks_options": {"mask_noise_p": 1.5}},
            r"data\.train_masks_options\.mask_noise_p: expected a probability in \[0, 1\], got 1\.5",
        ),
        (
            {"train_masks": "gt_noisy", "train_masks_options": {"mask_offset_range": 0.1}},
            r"data\.train_masks_options\.mask_offset_range: expected a pair of numbers \[min, max\], got 0\.1",
        ),
        (
            {"train_masks": "gt_noisy", "train_masks_options": {"mask_jitter": "big"}},
            r"data\.train_masks_options\.mask_jitter: expected a number, got 'big'",
        ),
        (
            {"train_masks_unmatched": "keep"},
            r"data\.train_masks_unmatched: expected one of \['gt', 'drop'\], got 'keep'",
        ),
    ],
)
def test_train_masks_choices_are_checked(kw, message):
    from monodiff9d.training.pose import DataConfig

    with pytest.raises(ValueError, match=message):
        DataConfig(**kw)


def test_train_masks_reach_the_training_datasets(tiny_synth):
    from dataclasses import replace

    import numpy as np

    from monodiff9d.data.loaders import SampleKey
    from monodiff9d.data.sources import GroundTruthMasks
    from monodiff9d.training.pose import DataConfig, build_training_datasets

    base = DataConfig(synthetic_root=str(tiny_synth), real_dataset=None, batch_sizes=(4,), num_workers=0)
    assert base.train_masks == "gt" and not base.train_augment().mask_noise  # the default is unchanged
    (gt,), _ = build_training_datasets(base, 0)
    assert gt.masks is None and not gt.augment.mask_noise
    options = {"mask_noise_p": 0.5, "mask_offset_range": [-0.1, 0.0]}
    noisy_cfg = PoseTrainConfig.from_dict(
        {"data": {**base.__dict__, "train_masks": "gt_noisy", "train_masks_options": options}}
    ).data
    (noisy,), _ = build_training_datasets(noisy_cfg, 0)
    assert noisy.augment == replace(gt.augment, mask_noise=True, mask_noise_p=0.5, mask_offset_range=(-0.1, 0.0))
    (bare,), _ = build_training_datasets(replace(noisy_cfg, augment="none"), 0)
    assert bare.augment.mask_noise and not (bare.augment.color_jitter or bare.augment.rigid)
    changed = 0
    for slot in range(6):
        a, b = gt[SampleKey(0, slot % len(gt), 0, slot)], noisy[SampleKey(0, slot % len(gt), 0, slot)]
        assert a.index == b.index and a.frame_key == b.frame_key
        for f in ("rotation", "translation", "size"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        changed += not np.array_equal(a.points, b.points)
    assert changed > 0
    # A mask backend: here the ground truth's own masks, every object matched to itself: the samples of 'gt'.
    (by_name,), _ = build_training_datasets(replace(base, train_masks="ground-truth"), 0)
    assert isinstance(by_name.masks, GroundTruthMasks) and by_name.unmatched == "gt"
    for slot in range(3):
        key = SampleKey(0, slot, 0, slot)
        np.testing.assert_array_equal(by_name[key].points, gt[key].points)


def test_a_run_trains_on_noisy_masks(tiny_synth, tmp_path):
    import torch
    from test_pose import pose_trainer, tiny_config

    from monodiff9d.training.pose import DataConfig

    data = DataConfig(
        synthetic_root=str(tiny_synth), real_dataset=None, batch_sizes=(4,), num_workers=0, train_masks="gt_noisy"
    )
    logs = pose_trainer(tiny_config(tiny_synth, tmp_path / "r", data=data, max_steps=2)).fit()
    assert len(logs) == 2 and all(torch.isfinite(torch.tensor(s.loss)) for s in logs)
