"""The model side of the pose training step's levers: the backbones' stages, float32 depthwise convolutions under
autocast, the channels_last layout of the RGB backbone and the crop size the network records."""

from __future__ import annotations

import pickle

import pytest
import torch
from torch import nn

from monodiff9d.diffusion.config import preset as diffusion_preset
from monodiff9d.model.backbones import (
    EfficientNetLite0,
    build_rgb_backbone,
    float32_depthwise,
    freeze_rgb_stages,
    rgb_stages,
    rgb_train_mode,
)
from monodiff9d.model.config import BACKBONE_STAGES, RGB_BACKBONES, ModelConfig
from monodiff9d.model.network import MonoDiff9DNet
from monodiff9d.pipeline import MonoDiff9DPipeline, model_sample
from tiny_models import TINY_MODEL


@pytest.mark.parametrize("name", RGB_BACKBONES)
def test_the_stages_cover_the_backbone_in_input_order(name):
    cfg = ModelConfig.preset("compact", rgb_backbone=name)
    backbone = build_rgb_backbone(cfg)
    stages = rgb_stages(backbone)
    assert len(stages) == cfg.rgb_stages
    in_stages = {id(p) for stage in stages for m in stage for p in m.parameters()}
    assert in_stages == {id(p) for p in backbone.parameters()}  # every parameter, each in one stage
    if name == "efficientnet_lite0":
        assert cfg.rgb_stages == BACKBONE_STAGES[name] == 9
        assert stages[0] == (backbone.net.conv_stem, backbone.net.bn1) and stages[1] == (backbone.net.blocks[0],)


def test_freezing_stages_takes_their_parameters_out_and_keeps_them_in_eval_mode():
    backbone = build_rgb_backbone("efficientnet_lite0")
    freeze_rgb_stages(backbone, 3)
    stages = rgb_stages(backbone)
    assert not any(p.requires_grad for stage in stages[:3] for m in stage for p in m.parameters())
    assert all(p.requires_grad for stage in stages[3:] for m in stage for p in m.parameters())
    backbone.train()
    rgb_train_mode(backbone, frozen_stages=3)
    bns = [m for m in backbone.modules() if isinstance(m, nn.BatchNorm2d)]
    frozen = {id(m) for stage in stages[:3] for s in stage for m in s.modules()}
    assert all(m.training == (id(m) not in frozen) for m in bns)
    rgb_train_mode(backbone, frozen_stages=3, freeze_bn=True)
    assert not any(m.training for m in bns)
    with pytest.raises(ValueError, match=r"expected 0\.\.9 stages, got 10"):
        freeze_rgb_stages(backbone, 10)


def test_float32_depthwise_under_autocast_keeps_the_weights_and_undoes():
    torch.manual_seed(0)
    backbone = EfficientNetLite0().train()
    keys = list(backbone.state_dict())
    assert float32_depthwise(build_rgb_backbone("resnet18")) == 0  # nothing to change
    assert float32_depthwise(backbone) == 16  # one conv_dw per block
    assert float32_depthwise(backbone) == 0  # already done
    assert list(backbone.state_dict()) == keys
    dw = backbone.net.blocks[1][0].conv_dw
    x = torch.randn(2, dw.in_channels, 16, 16)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = dw(x.bfloat16())
        assert out.dtype == torch.float32
        pw = backbone.net.blocks[1][0].conv_pw
        assert pw(torch.randn(2, pw.in_channels, 16, 16)).dtype == torch.bfloat16  # the pointwise ones stay bfloat16
    assert dw(x).dtype == torch.float32  # without autocast: the plain convolution
    pickle.loads(pickle.dumps(backbone))  # a module holding one still pickles
    assert float32_depthwise(backbone, enabled=False) == 16
    assert type(dw).__name__ == "Conv2dSame" and list(backbone.state_dict()) == keys


@pytest.mark.parametrize("train", [True, False])
def test_channels_last_is_the_same_function(train):
    torch.manual_seed(0)
    cfg = ModelConfig.preset("compact", **TINY_MODEL, rgb_backbone="efficientnet_lite0", crop_size=64)
    net = MonoDiff9DNet(cfg).train(train)
    rgb, points = torch.randn(3, 3, 64, 64), torch.randn(3, 128, 3)
    x_t, t = torch.randn(3, 15), torch.tensor([0, 400, 999])
    ref = net(x_t, t, net.encode(rgb, points))
    net.encoder.use_channels_last()
    w = net.encoder.rgb_backbone.net.conv_stem.weight
    assert w.is_contiguous(memory_format=torch.channels_last) and not w.is_contiguous()
    got = net(x_t, t, net.encode(rgb, points))
    torch.testing.assert_close(got, ref, rtol=1e-4, atol=1e-5)
    assert set(net.state_dict()) == set(MonoDiff9DNet(cfg).state_dict())
    net.encoder.use_channels_last(False)
    assert net.encoder.rgb_backbone.net.conv_stem.weight.is_contiguous() and not net.encoder.rgb_channels_last


def test_the_crop_size_is_the_networks_and_the_pipeline_cuts_at_it():
    net = MonoDiff9DNet(ModelConfig.preset("compact", **TINY_MODEL, crop_size=96)).eval()
    assert model_sample(net).crop_size == 96
    pipe = MonoDiff9DPipeline(net, diffusion_preset("x0"))
    assert pipe.sample.crop_size == 96 and pipe.sample.num_points == 1024
    assert ModelConfig.preset("paper").crop_size == 192
    assert (
        ModelConfig.from_dict({k: v for k, v in ModelConfig().to_dict().items() if k != "crop_size"}).crop_size == 192
    )


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (16, r"ModelConfig\.crop_size: expected an integer >= 32 \(pixels\), got 16"),
        (96.0, r"model\.crop_size: expected an integer, got 96\.0"),
        (True, r"model\.crop_size: expected an integer, got True"),
    ],
)
def test_a_bad_crop_size_names_the_field(value, message):
    with pytest.raises(ValueError, match=message):
        ModelConfig.preset("compact", crop_size=value)
