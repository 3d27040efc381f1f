"""The paper's recipe runs as shipped: ``configs/paper.yaml`` on a tiny dataset root in the official layout.

The root is what a user who followed the MonoDiff9D/SPD READMEs has: ``CAMERA/train`` and ``Real/train``
frames with ``<frame>_dinov2_depth.npy`` next to each image, SPD-style train labels that carry no
sizes (the sizes come from ``obj_models/*.pkl``), split lists, and REAL275 test with its NOCS Mask
R-CNN results (here the real frame of ``../shared/data/real275``). Only the network and the number of
steps are shrunk on the command line; the roots come from ``$MONODIFF9D_DATA``.
"""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from test_pose import TINY, pose_trainer, tiny_config

from monodiff9d.cli.main import main
from monodiff9d.data.codecs import read_depth
from monodiff9d.data.sources import DepthFile
from monodiff9d.data.subsets import spread_subset
from monodiff9d.io import load_pickle, save_pickle
from monodiff9d.training.checkpoint import rng_state, set_rng_state
from monodiff9d.training.pose import DataConfig, PoseTrainConfig, build_training_datasets, build_validation_loader

PAPER_YAML = Path(__file__).resolve().parents[2] / "configs" / "paper.yaml"


def _fake_monocular_depth(depth_png, out_npy) -> None:
    # A stand-in for a DINOv2 estimate: the sensor depth, 5 % too far (metres, float32).
    np.save(out_npy, (read_depth(depth_png) * 1.05).astype(np.float32))


def _strip_sizes(label) -> None:
    d = load_pickle(label)
    d.pop("size", None)
    d.pop("sizes", None)
    save_pickle(label, d)


@pytest.fixture(scope="module")
def official_root(tiny_synth, real275_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("nocs")
    for folder in ("CAMERA", "Real"):
        shutil.copytree(tiny_synth / "CAMERA" / "train", root / folder / "train")
        shutil.copy(tiny_synth / "CAMERA" / "train_list.txt", root / folder / "train_list.txt")
    (root / "obj_models").mkdir()
    shutil.copy(tiny_synth / "obj_models" / "camera_train.pkl", root / "obj_models" / "camera_train.pkl")
    shutil.copy(tiny_synth / "obj_models" / "camera_train.pkl", root / "obj_models" / "real_train.pkl")
    for label in root.glob("*/train/*/*_label.pkl"):
        _strip_sizes(label)  # SPD's train labels: no 'size', no 'sizes'
    # REAL275 test: the real frame, its Mask R-CNN results and model points.
    shutil.copytree(real275_dir / "Real" / "test", root / "Real" / "test")
    (root / "Real" / "test_list.txt").write_text("test/scene_4/0004\n")
    shutil.copytree(real275_dir / "mrcnn_results", root / "mrcnn_results")
    shutil.copy(real275_dir / "obj_models" / "real_test.pkl", root / "obj_models" / "real_test.pkl")
    for png in root.glob("*/*/*/*_depth.png"):
        _fake_monocular_depth(png, png.with_name(png.name.replace("_depth.png", "_dinov2_depth.npy")))
    return root


def _overrides(out_dir, max_steps) -> list[str]:
    model = [f"model.{k}={list(v) if isinstance(v, tuple) else v}" for k, v in TINY.items()]
    sets = [
        "model.preset=compact",
        *model,
        f"out_dir={out_dir}",
        f"max_steps={max_steps}",
        "data.num_workers=0",
        "data.batch_sizes=[2, 2]",
        "log_every=1",
        "ckpt_every=2",
        "val_every=4",
        "tensorboard=false",
    ]
    return [a for s in sets for a in ("--set", s)]


def _losses(path) -> list[tuple[int, str]]:
    return [(int(r["step"]), r["loss"]) for r in csv.DictReader(path.open())]


def test_paper_yaml_trains_and_resumes_exactly_on_the_official_layout(official_root, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MONODIFF9D_DATA", str(official_root))
    train = ["train", "--config", str(PAPER_YAML), "--no-progress"]
    assert main([*train, *_overrides(tmp_path / "full", 4)]) == 0, capsys.readouterr().err
    assert main([*train, *_overrides(tmp_path / "part", 2)]) == 0
    assert main([*train, "--resume", *_overrides(tmp_path / "part", 4)]) == 0
    assert "from step 2 to 4" in capsys.readouterr().out
    full, part = _losses(tmp_path / "full/train_log.csv"), _losses(tmp_path / "part/train_log.csv")
    assert [s for s, _ in full] == [1, 2, 3, 4]
    assert part == full  # the resumed curve continues exactly
    # Both sources fed the batches, and validation ran on REAL275 test with the Mask R-CNN masks.
    ck = torch.load(tmp_path / "full/checkpoints/last.pt", weights_only=True)
    assert ck["config"]["data"]["real_root"] == str(official_root)
    rows = list(csv.DictReader((tmp_path / "full/val_log.csv").open()))
    assert [r["step"] for r in rows] == ["4"]


def test_labels_without_sizes_take_them_from_the_model_points(official_root, monkeypatch):
    monkeypatch.setenv("MONODIFF9D_DATA", str(official_root))
    cfg = PoseTrainConfig.load(PAPER_YAML)
    sources, sizes = build_training_datasets(cfg.data, cfg.seed)
    assert sizes == [24, 24] and [s.frames[0].dataset for s in sources] == ["CAMERA", "Real"]
    sample = sources[1][0]
    assert sample.size is not None and np.all(sample.size > 0)
    # Without the model points the error says what is missing.
    (official_root / "obj_models" / "real_train.pkl").rename(official_root / "real_train.bak")
    try:
        sources, _ = build_training_datasets(cfg.data, cfg.seed)
        with pytest.raises(ValueError, match="no 'size' or 'sizes'"):
            sources[1][0]
    finally:
        (official_root / "real_train.bak").rename(official_root / "obj_models" / "real_train.pkl")


def test_validation_uses_the_mask_rcnn_masks_for_real275_test(official_root, monkeypatch):
    monkeypatch.setenv("MONODIFF9D_DATA", str(official_root))
    data = PoseTrainConfig.load(PAPER_YAML).data
    assert data.validation_masks() == "mrcnn"
    loader = build_validation_loader(data)
    assert loader.dataset.masks.name == "mrcnn"
    (fb,) = list(loader)
    # The frame's Mask R-CNN detections (with their scores), not its 5 labelled objects.
    scores = sorted(d.score for d in fb.frames[0].detections)
    assert len(scores) > 0 and scores[0] < 1.0
    gt = build_validation_loader(DataConfig(**{**data.__dict__, "val_masks": "gt"}))
    assert gt.dataset.masks.name == "gt"


def test_perception_backends_by_name_in_the_config(official_root, monkeypatch):
    """data.depth / data.val_masks take the registry's names, with their options, through the same loaders."""
    import dataclasses

    from monodiff9d.data.sources import MrcnnMasks
    from monodiff9d.perception.selection import depth_for_frames

    monkeypatch.setenv("MONODIFF9D_DATA", str(official_root))
    data = PoseTrainConfig.load(
        PAPER_YAML, {"data.val_masks": "nocs-results", "data.val_masks_options": {"min_score": 0.98}}
    )
    loader = build_validation_loader(data.data)
    assert isinstance(loader.dataset.masks, MrcnnMasks) and loader.dataset.masks.min_score == 0.98
    (fb,) = list(loader)
    assert min(d.score for d in fb.frames[0].detections) >= 0.98
    by_name = dataclasses.replace(data.data, depth="precomputed", depth_options={"suffix": "_dinov2_depth.npy"})
    a = depth_for_frames(data.data.depth, data.data.depth_options)
    b = depth_for_frames(by_name.depth, by_name.depth_options)
    assert isinstance(a, DepthFile) and isinstance(b, DepthFile) and a.suffix == b.suffix == "dinov2_depth.npy"
    with pytest.raises(ValueError, match=r"data\.depth: .*a depth backend \(.*dinov2-dpt.*\), got 'dinov3'"):
        DataConfig(depth="dinov3")
    with pytest.raises(ValueError, match=r"data\.val_masks: .*a mask backend \(.*maskrcnn.*\), got 'yolo'"):
        DataConfig(val_masks="yolo")
    with pytest.raises(ValueError, match=r"data\.depth_options: 'sensor' takes no options"):
        DataConfig(depth="sensor", depth_options={"model": "x"})
    with pytest.raises(ValueError, match=r"depth backend 'precomputed': .*its options are \['suffix'\]"):
        depth_for_frames("precomputed", {"model": "x"})


def test_depth_suffix_with_or_without_underscore(official_root):
    from monodiff9d.data.nocs import nocs_frames

    ref = nocs_frames(official_root, "Real", "test")[0]
    rgb = ref.read_color()
    a = DepthFile("dinov2_depth.npy")(ref, rgb, ref.read_intrinsics())
    b = DepthFile("_dinov2_depth.npy")(ref, rgb, ref.read_intrinsics())
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match=r"data\.depth"):
        DataConfig(depth="dinov2_depth.png")
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match=r"data\.frame_cache_mb"):
            DataConfig(frame_cache_mb=bad)


def test_null_roots_fall_back_to_the_environment(tmp_path):
    cfg = DataConfig(synthetic_root="syn", real_root=None, val_root=None)
    got = cfg.resolved({"MONODIFF9D_DATA": str(tmp_path)})
    assert (got.synthetic_root, got.real_root, got.val_root) == ("syn", str(tmp_path), str(tmp_path))
    assert cfg.resolved({}) == cfg
    off = DataConfig(real_dataset=None, val_dataset=None).resolved({"MONODIFF9D_DATA": str(tmp_path)})
    assert off.real_root is None and off.val_root is None and off.synthetic_root == str(tmp_path)


def test_default_config_is_the_paper_config():
    assert PoseTrainConfig() == PoseTrainConfig.from_dict({})
    assert PoseTrainConfig().diffusion.project_rotation is False  # the paper preset, as from_dict gives


def test_spread_subset_is_seeded_and_covers_the_list():
    idx = spread_subset(1000, 10, seed=3)
    assert idx == spread_subset(1000, 10, seed=3) and idx != spread_subset(1000, 10, seed=4)
    assert len(set(idx)) == 10 and idx == sorted(idx)
    assert all(100 * k <= i < 100 * (k + 1) for k, i in enumerate(idx))  # one from each tenth
    assert spread_subset(5, 10, 0) == [0, 1, 2, 3, 4] and spread_subset(5, None, 0) == [0, 1, 2, 3, 4]
    assert len(set(spread_subset(7, 6, 1))) == 6


def test_rng_states_are_restored_from_any_tensor_form():
    # A checkpoint mapped to another device or dtype hands over states torch's setter would reject;
    # set_rng_state always passes CPU uint8 tensors.
    state = rng_state()
    expected = torch.rand(3)
    torch.rand(5)
    set_rng_state({**state, "torch": state["torch"].to(torch.int64)})
    assert torch.equal(torch.rand(3), expected)


def test_resume_reads_the_checkpoint_onto_the_cpu(tiny_synth, tmp_path, monkeypatch):
    from monodiff9d.training import loop

    pose_trainer(tiny_config(tiny_synth, tmp_path / "a", max_steps=1, ckpt_every=1)).fit()
    seen = []
    real = loop.load_training_checkpoint

    def spy(path, format, map_location="cpu", **kw):
        seen.append(str(map_location))
        return real(path, format, map_location, **kw)

    monkeypatch.setattr(loop, "load_training_checkpoint", spy)
    pose_trainer(tiny_config(tiny_synth, tmp_path / "a", max_steps=2), resume=tmp_path / "a/checkpoints/last.pt")
    assert seen == ["cpu"]
