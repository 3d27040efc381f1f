"""A tiny generated set of 160 x 120 scenes and a segmenter trained on it for a few dozen steps, shared (once per
session) by the segmenter's perception tests and its training tests. Imported into tests/conftest.py."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

#: A small detector: 128 x 96 inputs, small anchors and samplers.
TINY_NET = {
    "min_size": 96,
    "max_size": 128,
    "anchor_sizes": ((8, 12), (16, 24), (32, 48), (64, 112)),
    "rpn_batch_size_per_image": 64,
    "box_batch_size_per_image": 64,
}
LEARN_STEPS = 40

GENERATE = """
import json, sys
from monodiff9d.data.synthetic import SynthConfig, generate
from monodiff9d.geometry.camera import Intrinsics
cam = Intrinsics(144.375, 144.375, 79.5, 59.5, 160, 120)  # CAMERA25 / 4
for cfg in json.loads(sys.argv[2]):
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()}
    generate(sys.argv[1], SynthConfig(intrinsics=cam, **kw))
"""


@pytest.fixture(scope="session")
def seg_root(tmp_path_factory) -> Path:
    """Generated 160 x 120 scenes; rendered in a child process (Mesa's LLVM and triton, which
    torchvision.ops imports, must not share a process)."""
    pytest.importorskip("monodiff9d.data.synthetic")
    out = tmp_path_factory.mktemp("segsynth")
    configs = [
        {"split": "train", "scenes": 4, "frames_per_scene": 2, "objects": [2, 4], "seed": 3},
        {"split": "val", "scenes": 1, "frames_per_scene": 2, "objects": [2, 4], "seed": 4},
    ]
    proc = subprocess.run(
        [sys.executable, "-c", GENERATE, str(out), json.dumps(configs)], capture_output=True, text=True, timeout=300
    )
    if proc.returncode != 0:
        if "OpenGL" in proc.stderr or "EGL" in proc.stderr:
            pytest.skip(f"synthetic generator unavailable: {proc.stderr.strip().splitlines()[-1]}")
        raise RuntimeError(f"synthetic generator failed:\n{proc.stderr}")
    return out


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
