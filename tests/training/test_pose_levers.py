"""The pose training step's levers (``benchmarks/pose_step.py``): frozen RGB stages and BatchNorm, channels_last,
float32 depthwise convolutions under ``cpu_amp``, the crop size; their checks, and exact resume with them on."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from test_pose import TINY, tiny_config

from monodiff9d.data.batch import ObjectBatch
from monodiff9d.model.backbones import rgb_stages
from monodiff9d.model.config import ModelConfig
from monodiff9d.model.weights import load_checkpoint
from monodiff9d.pipeline import MonoDiff9DPipeline
from monodiff9d.training.loop import Trainer
from monodiff9d.training.pose import PoseTrainConfig, PoseTraining

#: The tiny network with the release backbone (the packaged ImageNet Lite0) on small crops.
LITE = {"model": ModelConfig.preset("compact", **TINY, rgb_backbone="efficientnet_lite0", crop_size=64)}
LITE_INIT = {**LITE, "rgb_backbone_init": "imagenet"}


def batch(cfg: PoseTrainConfig, n: int = 4) -> ObjectBatch:
    """A synthetic training batch of the real layout."""
    g = torch.Generator().manual_seed(0)
    S = cfg.model.crop_size
    rotation, _ = torch.linalg.qr(torch.randn(n, 3, 3, generator=g))
    return ObjectBatch(
        rgb=torch.randn(n, 3, S, S, generator=g),
        points=torch.randn(n, 256, 3, generator=g) * 0.05 + torch.tensor([0.0, 0.0, 1.0]),
        category=torch.randint(1, 7, (n,), generator=g),
        rotation=rotation,
        translation=torch.tensor([[0.0, 0.0, 1.0]]).repeat(n, 1),
        size=torch.full((n, 3), 0.1),
        handle_visible=torch.ones(n, dtype=torch.bool),
    )


def trainer(tmp_path, **kw) -> Trainer:
    return Trainer(PoseTraining(tiny_config(tmp_path, tmp_path / "run", **kw)))


def snapshot(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def test_frozen_stages_do_not_change_after_a_step_and_the_others_do(tmp_path):
    tr = trainer(tmp_path, **LITE_INIT, freeze_rgb_stages=3)
    backbone = tr.net.encoder.rgb_backbone
    stages = rgb_stages(backbone)
    frozen = [p for stage in stages[:3] for m in stage for p in m.parameters()]
    trained = [p for stage in stages[3:] for m in stage for p in m.parameters()]
    optimised = {id(p) for g in tr.optimizer.param_groups for p in g["params"]}
    assert not any(id(p) in optimised for p in frozen) and all(id(p) in optimised for p in trained)
    before = [snapshot(m) for stage in stages for m in stage]
    tr.train_step(batch(tr.cfg))
    after = [snapshot(m) for stage in stages for m in stage]
    same = [all(torch.equal(b[k], a[k]) for k in b) for b, a in zip(before, after, strict=True)]
    n_frozen = sum(len(stage) for stage in stages[:3])
    assert all(same[:n_frozen])  # weights and BatchNorm statistics: frozen stages stay in eval mode
    assert not any(same[n_frozen:])  # every later stage trained
    assert all(p.grad is None for p in frozen)


@pytest.mark.parametrize("freeze_bn", [False, True])
def test_frozen_batchnorm_keeps_its_running_statistics_and_trains_its_affine(tmp_path, freeze_bn):
    tr = trainer(tmp_path, **LITE_INIT, freeze_bn=freeze_bn)
    bn = tr.net.encoder.rgb_backbone.net.blocks[3][0].bn1
    stats, weight, seen = bn.running_mean.clone(), bn.weight.detach().clone(), int(bn.num_batches_tracked)
    tr.train_step(batch(tr.cfg))
    assert torch.equal(bn.running_mean, stats) == freeze_bn
    assert int(bn.num_batches_tracked) == seen + (0 if freeze_bn else 1)
    assert not torch.equal(bn.weight, weight)  # the affine parameters train either way


def test_channels_last_gives_the_same_loss_as_the_default_layout(tmp_path):
    losses = {}
    for cl in (False, True):
        tr = trainer(tmp_path, **LITE, channels_last=cl)
        w = tr.net.encoder.rgb_backbone.net.conv_stem.weight
        assert w.is_contiguous(memory_format=torch.channels_last) == cl
        b = batch(tr.cfg)
        losses[cl] = [tr.train_step(b)[0] for _ in range(3)]
    assert losses[True][0] == pytest.approx(losses[False][0], rel=1e-5)  # the same weights: rounding only
    # Adam (lr 1e-3, normalised steps) lets the rounding grow a little over the next steps
    assert losses[True][1:] == pytest.approx(losses[False][1:], rel=5e-3)


def test_float32_depthwise_under_cpu_amp_changes_the_loss_by_rounding_only(tmp_path):
    losses = {}
    for name, kw in {
        "fp32": {},
        "bf16": {"cpu_amp": True},
        "bf16-dw32": {"cpu_amp": True, "float32_depthwise": True},
    }.items():
        tr = trainer(tmp_path, **LITE, **kw)
        b = batch(tr.cfg)
        losses[name] = tr.train_step(b)[0]
    assert losses["bf16"] == pytest.approx(losses["fp32"], rel=0.02)
    assert losses["bf16-dw32"] == pytest.approx(losses["fp32"], rel=0.02)


def test_resume_with_every_lever_on_is_bitwise(tiny_synth, tmp_path):
    levers = dict(
        **LITE_INIT,
        cpu_amp=True,
        channels_last=True,
        float32_depthwise=True,
        freeze_bn=True,
        freeze_rgb_stages=4,
        max_steps=4,
        ckpt_every=2,
    )
    full = Trainer(PoseTraining(tiny_config(tiny_synth, tmp_path / "full", **levers))).fit()
    first = Trainer(PoseTraining(tiny_config(tiny_synth, tmp_path / "part", **{**levers, "max_steps": 2}))).fit()
    resumed = Trainer(
        PoseTraining(tiny_config(tiny_synth, tmp_path / "part", **levers)), resume=tmp_path / "part/checkpoints/last.pt"
    ).fit()
    assert [s.step for s in first + resumed] == [1, 2, 3, 4]
    assert [s.loss for s in first + resumed] == [s.loss for s in full]
    a = torch.load(tmp_path / "full/checkpoints/last.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "part/checkpoints/last.pt", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    # Another set of frozen stages is another optimiser: refused, naming the file.
    other = tiny_config(tiny_synth, tmp_path / "part", **{**levers, "freeze_rgb_stages": 2})
    with pytest.raises(ValueError, match=r"last\.pt: its weights or optimiser state do not fit"):
        Trainer(PoseTraining(other), resume=tmp_path / "part/checkpoints/last.pt")


def test_the_crop_size_comes_from_the_yaml_and_travels_with_the_weights(tiny_synth, tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text(
        "model: {preset: compact, crop_size: 96, depth: 1, global_dim: 32, pose_embed_dim: 16, time_dim: 16,\n"
        "  fusion_heads: 4, num_heads: 4, head_hidden: [32], pointnet_widths: [16, 32], tnet_conv_widths: [16, 32],\n"
        "  tnet_fc_widths: [16]}\n"
        f"data: {{synthetic_root: {tiny_synth}, val_root: {tiny_synth}, batch_sizes: [4], num_workers: 0, "
        "val_frames: 2}\n"
        f"out_dir: {tmp_path / 'run'}\nmax_steps: 2\nval_every: 2\nckpt_every: 2\ntensorboard: false\n"
    )
    cfg = PoseTrainConfig.load(f)
    assert cfg.model.crop_size == 96 and cfg.sample_config().crop_size == 96
    task = PoseTraining(cfg)
    tr = Trainer(task)
    shapes = []
    tr.net.encoder.register_forward_pre_hook(lambda m, args: shapes.append(tuple(args[0].shape[-2:])))
    tr.fit()  # trains and validates (through the pipeline) on 96 px crops
    assert shapes and set(shapes) == {(96, 96)}
    pipe = MonoDiff9DPipeline.from_pretrained(tmp_path / "run/model.pt", device="cpu")
    assert pipe.sample.crop_size == 96 and load_checkpoint(tmp_path / "run/model.pt").config.crop_size == 96


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({**LITE_INIT, "freeze_rgb_stages": 10}, r"freeze_rgb_stages: expected an integer in \[0, 9\] .*got 10"),
        ({**LITE_INIT, "freeze_rgb_stages": -1}, r"freeze_rgb_stages: expected an integer in \[0, 9\] .*got -1"),
        ({"freeze_rgb_stages": 6}, r"freeze_rgb_stages: expected an integer in \[0, 5\] .*tiny_cnn\), got 6"),
        ({**LITE, "freeze_rgb_stages": 2}, r"freeze_rgb_stages: .*pretrained weights; set rgb_backbone_init"),
        ({**LITE, "freeze_bn": True}, r"freeze_bn: .*pretrained weights; set rgb_backbone_init"),
    ],
)
def test_bad_lever_values_name_the_field(tmp_path, kw, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(tmp_path, tmp_path / "o", **kw)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("freeze_rgb_stages: 2.5\n", r"freeze_rgb_stages: expected an integer, got 2\.5"),
        ("freeze_bn: 'yes'\n", r"freeze_bn: expected true or false, got 'yes'"),
        ("channels_last: 1\n", r"channels_last: expected true or false, got 1"),
        ("float32_depthwise: null\n", r"float32_depthwise: expected true or false, got None"),
        ("model: {crop_size: 16}\n", r"ModelConfig\.crop_size: expected an integer >= 32 \(pixels\), got 16"),
    ],
)
def test_bad_lever_values_in_a_file_name_the_file_and_the_key(tmp_path, text, message):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ValueError, match=r"^" + str(f).replace(".", r"\.") + ": " + message):
        PoseTrainConfig.load(f)


def test_the_release_config_loads_with_its_levers():
    cfg = PoseTrainConfig.load(Path(__file__).resolve().parents[2] / "configs" / "release_pose.yaml")
    assert cfg.model.rgb_backbone == "efficientnet_lite0" and cfg.rgb_backbone_init == "imagenet"
    assert cfg.diffusion.prediction_type == "sample"  # the x0 preset
    assert cfg.cpu_amp and cfg.channels_last and cfg.float32_depthwise
    assert cfg.freeze_bn and cfg.freeze_rgb_stages == 3 and cfg.model.crop_size == 192  # bf16 goes with frozen BN
    # trained the paper's way: the release depth network's precomputed depth, masks with the segmenter's errors
    assert cfg.data.synthetic_root == "data/release" and cfg.data.depth == "synthetic_trained_depth.npy"
    assert cfg.data.train_masks == "gt_noisy" and cfg.max_steps % (2 * cfg.optim.step_size) == 0
