"""The depth-network and segmenter training configs are type-checked like the pose training config: each bad
value is a ValueError naming its key (the shared monodiff9d.config_check), not a truncation or a later crash."""

from __future__ import annotations

from pathlib import Path

import pytest

from monodiff9d.perception.depth.simulated import SimulatedLVMConfig
from monodiff9d.perception.depth.trained import DepthNetConfig
from monodiff9d.perception.segment.trained import SegmenterNetConfig
from monodiff9d.training.depth import DepthTrainConfig, load_depth_config
from monodiff9d.training.segmenter import SegmenterTrainConfig, load_segmenter_config

REPO = Path(__file__).resolve().parents[2]


def test_the_shipped_configs_pass():
    assert load_depth_config(REPO / "configs" / "depth.yaml").max_steps == 800
    assert load_segmenter_config(REPO / "configs" / "segmenter.yaml").max_steps == 2000
    assert SegmenterTrainConfig(train_min_sizes=[256, 320]).train_min_sizes == (256, 320)


@pytest.mark.parametrize(
    ("cls", "kw", "message"),
    [
        (DepthTrainConfig, {"seed": "x"}, "seed: expected an integer"),
        (DepthTrainConfig, {"lr": "1e-3"}, "lr: expected a number, got '1e-3' (YAML"),
        (DepthTrainConfig, {"hflip": 1}, "hflip: expected true or false"),
        (DepthTrainConfig, {"max_steps": 2.7}, "max_steps: expected"),
        (SegmenterTrainConfig, {"train_min_sizes": [2.5]}, "train_min_sizes: expected a list of integers"),
        (SegmenterTrainConfig, {"device": 3}, "device: expected a string or null"),
        (SegmenterTrainConfig, {"lr": float("nan")}, "lr: expected a number"),
        # the net: sections and the backend options
        (DepthNetConfig, {"min_depth": "x"}, "net.min_depth: expected a number, got 'x'"),
        (DepthNetConfig, {"pretrained": "no"}, "net.pretrained: expected true or false"),
        (DepthNetConfig, {"input_width": 256.0}, "net.input_width: expected an integer"),
        (SegmenterNetConfig, {"fpn_channels": 2.5}, "net.fpn_channels: expected an integer, got 2.5"),
        (SegmenterNetConfig, {"box_score_thresh": "0.5"}, "net.box_score_thresh: expected a number"),
        (SimulatedLVMConfig, {"warp_terms": 2.5}, "simulated-lvm: warp_terms: expected an integer"),
        (SimulatedLVMConfig, {"scale_sigma": "big"}, "simulated-lvm: scale_sigma: expected a number"),
    ],
)
def test_bad_values_name_their_key(cls, kw, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        cls(**kw)


def test_a_bad_value_in_a_file_names_the_file(tmp_path):
    bad = tmp_path / "depth.yaml"
    bad.write_text((REPO / "configs" / "depth.yaml").read_text() + "\nseed: x\n")
    with pytest.raises(ValueError, match=r"depth\.yaml.*seed: expected an integer"):
        load_depth_config(bad)


def test_a_bad_backend_option_names_the_option():
    from monodiff9d import perception

    with pytest.raises(ValueError, match=r"warp_terms: expected an integer, got 2\.5"):
        perception.depth_source("simulated-lvm", warp_terms=2.5)
