"""ModelConfig: presets as data, derived widths, validation, dict round trip."""

from __future__ import annotations

import dataclasses
import json

import pytest

from monodiff9d.model.config import PRESETS, ModelConfig


def test_paper_preset_widths():
    cfg = ModelConfig.preset("paper")
    assert cfg == ModelConfig()  # the defaults are the paper's values
    assert cfg.time_cond_dim == 128
    assert cfg.condition_dim == 128 + 2 * 512 == 1152
    assert cfg.denoiser_width == cfg.time_dim + 2 * cfg.global_dim + cfg.pose_embed_dim == 1408
    assert cfg.mlp_hidden == 2816
    assert cfg.fusion_mlp_hidden == 1024
    assert cfg.num_skips == 3
    assert cfg.backbone_width == 512
    assert cfg.denoiser_width % cfg.num_heads == 0 and cfg.denoiser_width // cfg.num_heads == 88


def test_compact_preset_is_narrow_and_shallow():
    cfg = ModelConfig.preset("compact")
    assert cfg.denoiser_width == 32 + 2 * 128 + 64 == 352
    assert cfg.depth == 3 and cfg.num_skips == 1
    assert cfg.rgb_backbone == "tiny_cnn" and cfg.tiny_cnn_stem_stride == 2 and cfg.feature_transform


@pytest.mark.parametrize(
    ("overrides", "condition", "width"),
    [
        ({"timestep_condition": False}, 1024, 1280),
        ({"diffusion": False}, 1024, 1024),
        ({"fusion": False}, 1152, 1408),
        ({"block_type": "mlp"}, 1152, 1408),
    ],
)
def test_ablation_widths(overrides, condition, width):
    cfg = ModelConfig.preset("paper", **overrides)
    assert cfg.condition_dim == condition
    assert cfg.denoiser_width == width


def test_preset_overrides_and_frozen():
    cfg = ModelConfig.preset("compact", skip="residual")
    assert cfg.skip == "residual" and cfg.depth == 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.depth = 5  # type: ignore[misc]
    assert set(PRESETS) == {"paper", "compact"}
    with pytest.raises(TypeError):
        PRESETS["compact"]["depth"] = 5  # type: ignore[index]


@pytest.mark.parametrize("name", ["paper", "compact"])
def test_dict_round_trip_through_json(name):
    cfg = ModelConfig.preset(name, skip="none")
    back = ModelConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))  # tuples come back as lists
    assert back == cfg


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"depth": 6}, "odd"),
        ({"num_heads": 7}, "divisible by num_heads"),
        ({"fusion_heads": 7}, "divisible by fusion_heads"),
        ({"skip": "dense"}, "skip"),
        ({"block_type": "conv"}, "block_type"),
        ({"rgb_backbone": "vit"}, "rgb_backbone"),
        ({"time_dim": 127}, "even"),
        ({"global_dim": 0}, "positive"),
    ],
)
def test_invalid_configs_raise(overrides, match):
    with pytest.raises(ValueError, match=match):
        ModelConfig.preset("paper", **overrides)


def test_unknown_preset_and_field():
    with pytest.raises(ValueError, match="unknown model preset"):
        ModelConfig.preset("huge")
    with pytest.raises(ValueError, match="unknown field"):
        ModelConfig.from_dict({"depth": 3, "width": 10})
