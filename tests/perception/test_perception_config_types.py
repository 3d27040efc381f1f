"""The perception networks' configs and backend options are type-checked like the training configs: each bad value
is a ValueError naming its key (the shared monodiff9d.config_check), not a truncation or a later crash. The training
configs themselves: tests/training/test_config.py."""

from __future__ import annotations

import pytest

from monodiff9d.perception.depth.simulated import SimulatedLVMConfig
from monodiff9d.perception.depth.trained import DepthNetConfig
from monodiff9d.perception.segment.trained import SegmenterNetConfig


@pytest.mark.parametrize(
    ("cls", "kw", "message"),
    [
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


def test_a_bad_backend_option_names_the_option():
    from monodiff9d import perception

    with pytest.raises(ValueError, match=r"warp_terms: expected an integer, got 2\.5"):
        perception.depth_source("simulated-lvm", warp_terms=2.5)
