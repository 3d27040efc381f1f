"""The model: and diffusion: sections are type-checked like the rest of a training config: each bad value is
a ValueError naming its key, not a truncation (2.5 heads) or a crash deep in the network's constructor."""

from __future__ import annotations

import pytest

from monodiff9d.diffusion.config import DiffusionConfig
from monodiff9d.model.config import ModelConfig
from monodiff9d.training.pose import PoseTrainConfig


@pytest.mark.parametrize(
    ("section", "kw", "message"),
    [
        ("model", {"num_heads": 2.5}, "model.num_heads: expected an integer, got 2.5"),
        ("model", {"fusion": "yes"}, "model.fusion: expected true or false, got 'yes'"),
        ("model", {"mlp_ratio": "2"}, "model.mlp_ratio: expected a number, got '2'"),
        ("model", {"tiny_cnn_widths": [16, "x"]}, "model.tiny_cnn_widths: expected a list of integers"),
        ("model", {"rgb_backbone": "vgg"}, "model.rgb_backbone: expected one of"),
        ("diffusion", {"sampling_steps": 2.0}, "diffusion.sampling_steps: expected an integer, got 2.0"),
        ("diffusion", {"eta": float("nan")}, "diffusion.eta: expected a number, got nan"),
        ("diffusion", {"clip_sample": 1}, "diffusion.clip_sample: expected true or false, got 1"),
        ("diffusion", {"prediction_type": "noise"}, "diffusion.prediction_type: expected one of"),
    ],
)
def test_bad_values_name_their_key(section, kw, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(".", r"\.")):
        PoseTrainConfig.from_dict({section: {"preset": "compact" if section == "model" else "x0", **kw}})


def test_the_presets_and_their_round_trip_pass():
    for name in ("paper", "compact"):
        m = ModelConfig.preset(name)
        assert ModelConfig.from_dict(m.to_dict()) == m
    d = DiffusionConfig.from_dict({"preset": "paper"})
    assert DiffusionConfig.from_dict(d.to_dict()) == d
