"""The synthetic-trained depth network: the estimator's contract (shapes, metres, the camera), its checkpoints and
their errors, the configs. Its training is tested in tests/training/test_depth.py."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from monodiff9d import perception
from monodiff9d.geometry.camera import Intrinsics
from monodiff9d.perception.adapters import EstimatorDepth
from monodiff9d.perception.depth.trained import (
    DEPTH_FORMAT,
    DepthNet,
    DepthNetConfig,
    SyntheticTrainedDepth,
    focal_in_net_pixels,
    save_depth_weights,
)
from monodiff9d.training.depth import DepthTrainConfig

REPO = Path(__file__).resolve().parents[3]
TINY = {"encoder": "tiny_cnn", "pretrained": False, "tiny_cnn_widths": (8, 12, 16, 24, 32)}
TINY["decoder_widths"] = (24, 16, 12, 8, 8)


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # see tests/conftest.py


def _image(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([128 + 100 * np.sin(xx / 9 + c) * np.cos(yy / 7 - c) for c in range(3)], axis=-1)
    return np.clip(base + rng.normal(0, 15, (h, w, 3)), 0, 255).astype(np.uint8)


def _cam(h: int, w: int, f: float = 60.0) -> Intrinsics:
    return Intrinsics(f, f, (w - 1) / 2, (h - 1) / 2, w, h)


def _net(seed: int = 0, **kw) -> DepthNet:
    torch.manual_seed(seed)
    net = DepthNet(DepthNetConfig(**{**TINY, "input_width": 64, "input_height": 48, **kw}))
    with torch.no_grad():  # a random head gives a near-constant depth; make it vary per pixel
        net.head.weight.mul_(20.0)
    return net.eval()


@pytest.fixture
def checkpoint(tmp_path) -> Path:
    return save_depth_weights(tmp_path / "depth_net.pt", _net(), {"seed": 0, "data_root": "nowhere"})


# --------------------------------------------------------------------------------------------------------------
# The estimator


@pytest.mark.parametrize("hw", [(45, 61), (97, 131), (480, 640)])
def test_estimator_shapes_units_dtype(checkpoint, hw):
    est = perception.depth_estimator("synthetic-trained", checkpoint=checkpoint)
    assert isinstance(est, perception.DepthEstimator) and est.name == "synthetic-trained-depth"
    h, w = hw
    # the focal length in proportion to the image (60 px at 61 px wide): 60 px across 640 would be a 159-degree
    # pinhole, which the camera validator refuses
    cam = _cam(h, w, f=60.0 * w / 61)
    d = est(_image(h, w), cam)
    assert d.shape == (h, w) and d.dtype == np.float32 and np.isfinite(d).all()
    # metres in the network's range, scaled by the focal correction
    scale = focal_in_net_pixels(cam, (h, w), est.config.input_size) / est.config.focal_px
    assert d.min() >= 0.1 * scale * 0.999 and d.max() <= 10.0 * scale * 1.001
    assert d.std() > 0  # not a constant map
    # the data-pipeline wrapper and a mixed-size batch give the same maps (to float rounding: a batch of two
    # runs other convolution kernels)
    src = perception.depth_source("synthetic-trained", checkpoint=checkpoint)
    assert isinstance(src, EstimatorDepth)
    other = _image(33, 40, seed=1)
    batch = est.estimate_batch([_image(h, w), other], [cam, _cam(33, 40)])
    np.testing.assert_allclose(batch[0], d, rtol=1e-5)
    np.testing.assert_allclose(batch[1], est(other, _cam(33, 40)), rtol=1e-5)


def test_estimator_rejects_bad_input(checkpoint):
    est = SyntheticTrainedDepth(checkpoint)
    with pytest.raises(ValueError, match=r"uint8 RGB"):
        est(np.zeros((10, 12, 3), np.float32), _cam(10, 12))
    with pytest.raises(ValueError, match=r"intrinsics are for a 24x20 image but the image is 12x10"):
        est(_image(10, 12), _cam(20, 24))


def test_focal_correction_is_the_focal_ratio(checkpoint):
    """Same image, a camera with twice the focal length: twice the depth (f_test / f_train)."""
    est = SyntheticTrainedDepth(checkpoint)
    img = _image(45, 61)
    d1 = est(img, _cam(45, 61, f=60.0))
    d2 = est(img, _cam(45, 61, f=120.0))
    np.testing.assert_allclose(d2, 2 * d1, rtol=1e-6)
    # the camera the network was trained for (focal_px in network pixels) leaves the prediction as it is
    cfg = est.config
    cam = Intrinsics(cfg.focal_px * 61 / cfg.input_width, cfg.focal_px * 45 / cfg.input_height, 30, 22, 61, 45)
    assert math.isclose(focal_in_net_pixels(cam, (45, 61), cfg.input_size), cfg.focal_px)
    with torch.inference_mode():
        x = est.preprocess(img)[None]
        raw = torch.nn.functional.interpolate(est.net(x), size=(45, 61), mode="bilinear", align_corners=False)
    np.testing.assert_allclose(est(img, cam), raw[0, 0].numpy(), rtol=1e-6)


def test_checkpoint_round_trip_through_the_registry(tmp_path):
    net = _net(seed=3)
    img, cam = _image(50, 70, seed=2), _cam(50, 70)
    before = SyntheticTrainedDepth.from_network(net)(img, cam)
    path = save_depth_weights(tmp_path / "w.pt", net, {"seed": 3, "git_commit": "abc"})
    est = perception.depth_estimator("synthetic-trained", checkpoint=str(path))
    np.testing.assert_array_equal(est(img, cam), before)
    # deterministic: again, and through a second load
    np.testing.assert_array_equal(est(img, cam), before)
    np.testing.assert_array_equal(SyntheticTrainedDepth(path)(img, cam), before)
    md = est.metadata
    assert md["checkpoint"] == str(path) and md["format"] == DEPTH_FORMAT
    assert md["config"] == net.config.to_dict() and md["training"] == {"seed": 3, "git_commit": "abc"}
    assert md["input_size"] == (48, 64) and "focal" in md["focal_correction"]


def test_bad_checkpoints_name_the_file(tmp_path, checkpoint):
    with pytest.raises(ValueError, match=r"checkpoint= is required.*train-depth"):
        perception.depth_estimator("synthetic-trained")
    missing = tmp_path / "nope.pt"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        SyntheticTrainedDepth(missing)
    with pytest.raises(FileNotFoundError, match=r"is a folder"):
        SyntheticTrainedDepth(tmp_path)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(checkpoint.read_bytes()[: checkpoint.stat().st_size // 2])
    with pytest.raises(ValueError, match=rf"{truncated}: not a checkpoint that loads safely \(RuntimeError"):
        SyntheticTrainedDepth(truncated)
    pose = tmp_path / "pose.pt"
    torch.save({"format": "monodiff9d-weights-v1", "model": {}, "config": {}}, pose)
    with pytest.raises(ValueError, match=rf"{pose}: not a depth-network checkpoint \(a MonoDiff9D pose-network"):
        SyntheticTrainedDepth(pose)
    bare = tmp_path / "bare.pt"
    torch.save(_net().state_dict(), bare)
    with pytest.raises(ValueError, match=rf"{bare}: not a depth-network checkpoint \(a file with no 'format'"):
        SyntheticTrainedDepth(bare)
    ck = torch.load(checkpoint, weights_only=True)
    ck["config"]["decoder_widths"] = [32, 16, 12, 8, 8]
    mismatched = tmp_path / "mismatched.pt"
    torch.save(ck, mismatched)
    with pytest.raises(ValueError, match=rf"{mismatched}: the weights do not match the network config"):
        SyntheticTrainedDepth(mismatched)
    ck["config"]["encoder"] = "resnet50"
    torch.save(ck, mismatched)
    with pytest.raises(ValueError, match=rf"{mismatched}: bad network config.*net.encoder"):
        SyntheticTrainedDepth(mismatched)


def test_imagenet_start_of_the_lite0_encoder():
    from monodiff9d.io import safe_torch_load
    from monodiff9d.model.backbones import lite0_timm_state_dict, packaged_lite0_weights

    net = DepthNet(DepthNetConfig(input_width=64, input_height=48))
    assert net.load_imagenet() == packaged_lite0_weights()
    ref = lite0_timm_state_dict(safe_torch_load(packaged_lite0_weights()), "packaged")
    got = net.encoder.backbone.net.state_dict()
    assert "conv_head.weight" not in got  # the 1280-channel head is dropped
    for key in ("conv_stem.weight", "blocks.6.0.conv_pwl.weight", "bn1.running_var"):
        torch.testing.assert_close(got[key], ref[key])
    feats = net.encoder(torch.rand(1, 3, 48, 64))
    assert [f.shape[1] for f in feats] == [16, 24, 40, 112, 320]
    assert DepthNet(DepthNetConfig(**TINY)).load_imagenet() is None


def test_configs_validate_and_the_shipped_recipe_loads(tmp_path):
    with pytest.raises(ValueError, match=r"net\.encoder"):
        DepthNetConfig(encoder="resnet18")
    with pytest.raises(ValueError, match="decoder_widths: expected five"):
        DepthNetConfig(decoder_widths=(8, 8))
    with pytest.raises(ValueError, match="min_depth < max_depth"):
        DepthNetConfig(min_depth=2.0, max_depth=1.0)
    with pytest.raises(ValueError, match="freeze_encoder_bn"):
        DepthTrainConfig(net=DepthNetConfig(**TINY), freeze_encoder_bn=True)
    cfg = DepthTrainConfig.load(REPO / "configs" / "depth.yaml")
    assert cfg.net.encoder == "efficientnet_lite0" and cfg.net.pretrained and cfg.freeze_encoder_bn
    assert math.isclose(cfg.net.focal_px, 577.5 * cfg.net.input_width / 640)
    cfg = DepthTrainConfig.load(REPO / "configs" / "depth.yaml", {"net.input_width": 128, "batch_size": 2})
    assert cfg.net.input_width == 128 and cfg.batch_size == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("net: {encoder: tiny_cnn}\nbatch_sise: 4\n")
    with pytest.raises(ValueError, match=rf"{bad}: unknown top-level key\(s\) \['batch_sise'\]"):
        DepthTrainConfig.load(bad)


def test_damaged_weights_inside_a_valid_file_name_the_file(tmp_path, checkpoint):
    ck = torch.load(checkpoint, weights_only=True)
    key = next(k for k, v in ck["model"].items() if v.is_floating_point())
    nan = {**ck, "model": {**ck["model"], key: torch.full_like(ck["model"][key], float("nan"))}}
    torch.save(nan, tmp_path / "nan.pt")
    with pytest.raises(ValueError, match=rf"nan\.pt: weight '{key}' holds \d+ non-finite"):
        SyntheticTrainedDepth(tmp_path / "nan.pt")
    half = {**ck, "model": {k: v.half() if v.is_floating_point() else v for k, v in ck["model"].items()}}
    torch.save(half, tmp_path / "half.pt")
    assert SyntheticTrainedDepth(tmp_path / "half.pt").net.head.weight.dtype == torch.float32
