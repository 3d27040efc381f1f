"""A tiny generated set of 160 x 120 scenes and a segmenter trained on it for a few dozen steps, shared (once per
session) by the segmenter's perception tests and its training tests. Imported into tests/conftest.py."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from synth_child import generate_in_child

#: A small detector: 128 x 96 inputs, small anchors and samplers.
TINY_NET = {
    "min_size": 96,
    "max_size": 128,
    "anchor_sizes": ((8, 12), (16, 24), (32, 48), (64, 112)),
    "rpn_batch_size_per_image": 64,
    "box_batch_size_per_image": 64,
}
LEARN_STEPS = 40


@pytest.fixture(scope="session")
def seg_root(tmp_path_factory) -> Path:
    """Generated 160 x 120 scenes; rendered in a child process (Mesa's LLVM and triton, which
    torchvision.ops imports, must not share a process)."""
    configs = [
        {"split": "train", "scenes": 4, "frames_per_scene": 2, "objects": [2, 4], "seed": 3},
        {"split": "val", "scenes": 1, "frames_per_scene": 2, "objects": [2, 4], "seed": 4},
    ]
    cam = {"fx": 144.375, "fy": 144.375, "cx": 79.5, "cy": 59.5, "width": 160, "height": 120}  # CAMERA25 / 4
    return generate_in_child(tmp_path_factory.mktemp("segsynth"), *configs, intrinsics=cam)


@pytest.fixture(scope="session")
def seg_trained(seg_root, tmp_path_factory):
    """A few dozen steps on the tiny train split, no augmentation, on one torch thread: (trainer, step logs)."""
    from monodiff9d.perception.segment.trained import SegmenterNetConfig
    from monodiff9d.training.loop import Trainer
    from monodiff9d.training.segmenter import SegmenterTrainConfig, SegmenterTraining

    cfg = SegmenterTrainConfig(
        net=SegmenterNetConfig(**TINY_NET),
        data_root=str(seg_root),
        out_dir=str(tmp_path_factory.mktemp("segrun")),
        val_dataset=None,
        batch_size=2,
        num_workers=0,
        min_mask_pixels=4,
        flip_probability=0.0,
        color_jitter=0.0,
        lr=0.01,
        warmup_steps=5,
        max_steps=LEARN_STEPS,
        log_every=5,
        ckpt_every=LEARN_STEPS,
        seed=0,
    )
    n = torch.get_num_threads()
    torch.set_num_threads(1)  # two threads stall badly when the CPU is shared with other jobs
    try:
        trainer = Trainer(SegmenterTraining(cfg))
        return trainer, trainer.fit()
    finally:
        torch.set_num_threads(n)
