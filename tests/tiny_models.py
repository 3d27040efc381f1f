"""A tiny randomly initialised pose network of the compact layout (fast), shared by the tests that need one.

Imported by basename (``from tiny_models import TINY_MODEL``): pytest puts ``tests/`` on ``sys.path`` for the root
conftest.
"""

from __future__ import annotations

#: ``--set`` overrides that make ``configs/depth.yaml`` a tiny depth network trained on a few 64x48 inputs.
TINY_DEPTH_SETS = (
    "net.encoder=tiny_cnn",
    "net.pretrained=false",
    "net.tiny_cnn_widths=[8, 12, 16, 24, 32]",
    "net.decoder_widths=[24, 16, 12, 8, 8]",
    "net.input_width=64",
    "net.input_height=48",
    "net.focal_px=57.75",
    "freeze_encoder_bn=false",
    "batch_size=2",
    "val_every=null",
    "threads=1",
    "cpu_amp=false",  # the release config's bfloat16 autocast; the tiny networks' tests pin float32
)

#: A tiny depth network (``DepthNetConfig`` fields) at a 64 x 48 input, for tests that need a depth weights file.
TINY_DEPTH_NET = {
    "encoder": "tiny_cnn",
    "pretrained": False,
    "tiny_cnn_widths": (8, 12, 16, 24, 32),
    "decoder_widths": (24, 16, 12, 8, 8),
    "input_width": 64,
    "input_height": 48,
}

TINY_MODEL = {
    "depth": 1,
    "global_dim": 32,
    "pose_embed_dim": 16,
    "time_dim": 16,
    "fusion_heads": 4,
    "num_heads": 4,
    "head_hidden": (32,),
    "pointnet_widths": (16, 32),
    "tnet_conv_widths": (16, 32),
    "tnet_fc_widths": (16,),
}


def tiny_pose_net(**overrides):
    """The tiny network (seeded), in eval mode."""
    import torch

    from monodiff9d.model.config import ModelConfig
    from monodiff9d.model.network import MonoDiff9DNet

    torch.manual_seed(0)
    return MonoDiff9DNet(ModelConfig.preset("compact", **TINY_MODEL, **overrides)).eval()
