"""The synthetic-trained depth network: the estimator's contract (shapes, metres, the camera), its checkpoints and
their errors, the loss and schedule, a learning check on generated scenes, and the ``train-depth`` CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from monodiff9d import perception
from monodiff9d.cli.main import main as cli_main
from monodiff9d.data.nocs import nocs_frames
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
from monodiff9d.training.depth import (
    DepthFrameSet,
    DepthTrainConfig,
    DepthTrainer,
    batch_plan,
    evaluate_depth,
    load_depth_config,
    lr_at,
    nearest_resize_depth,
    silog_loss,
)
from tiny_models import TINY_DEPTH_SETS

REPO = Path(__file__).resolve().parents[3]
TINY = {"encoder": "tiny_cnn", "pretrained": False, "tiny_cnn_widths": (8, 12, 16, 24, 32)}
TINY["decoder_widths"] = (24, 16, 12, 8, 8)


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # see tests/conftest.py


GENERATE = """
import json, sys
from monodiff9d.data.synthetic import SynthConfig, generate
for cfg in json.loads(sys.argv[2]):
    generate(sys.argv[1], SynthConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()}))
"""


@pytest.fixture(scope="module")
def synth(tmp_path_factory) -> Path:
    """A tiny generated set (train 2 scenes x 2 frames, val 1 x 1), rendered in a child process (Mesa's LLVM and
    triton cannot share this one; see tests/data/conftest.py)."""
    pytest.importorskip("monodiff9d.data.synthetic")
    out = tmp_path_factory.mktemp("depth_synth")
    configs = [
        {"split": "train", "scenes": 2, "frames_per_scene": 2, "objects": [3, 5], "seed": 21},
        {"split": "val", "scenes": 1, "frames_per_scene": 1, "objects": [2, 3], "seed": 22},
    ]
    proc = subprocess.run(
        [sys.executable, "-c", GENERATE, str(out), json.dumps(configs)], capture_output=True, text=True, timeout=300
    )
    if proc.returncode != 0:
        if "OpenGL" in proc.stderr or "EGL" in proc.stderr:
            pytest.skip(f"synthetic generator unavailable: {proc.stderr.strip().splitlines()[-1]}")
        raise RuntimeError(f"synthetic generator failed:\n{proc.stderr}")
    return out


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
    cam = _cam(h, w)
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
    cfg = load_depth_config(REPO / "configs" / "depth.yaml")
    assert cfg.net.encoder == "efficientnet_lite0" and cfg.net.pretrained and cfg.freeze_encoder_bn
    assert math.isclose(cfg.net.focal_px, 577.5 * cfg.net.input_width / 640)
    cfg = load_depth_config(REPO / "configs" / "depth.yaml", {"net.input_width": 128, "batch_size": 2})
    assert cfg.net.input_width == 128 and cfg.batch_size == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("net: {encoder: tiny_cnn}\nbatch_sise: 4\n")
    with pytest.raises(ValueError, match=rf"{bad}: unknown top-level key\(s\) \['batch_sise'\]"):
        load_depth_config(bad)


# --------------------------------------------------------------------------------------------------------------
# Loss, schedule, sampling


def test_silog_loss_known_values():
    target = torch.rand(2, 1, 6, 8) + 0.5
    lam = 0.85
    # a global scale error c: g = log c everywhere -> sqrt((1 - lam) log^2 c)
    c = 1.3
    loss = silog_loss(target * c, target, lam=lam)
    assert math.isclose(float(loss), math.sqrt((1 - lam) * math.log(c) ** 2 + 1e-8), rel_tol=1e-5)
    assert float(silog_loss(target * c, target, lam=1.0)) < 1e-3  # lambda 1: fully scale-invariant
    assert math.isclose(
        float(silog_loss(target * c, target, silog_weight=0, log_l1_weight=1)), math.log(c), rel_tol=1e-5
    )
    # pixels without a target (0) count for nothing, however wrong the prediction is there
    t2 = target.clone()
    t2[:, :, :3] = 0
    p2 = target * c
    p2[:, :, :3] = 100.0
    assert math.isclose(float(silog_loss(p2, t2, lam=lam)), float(loss), rel_tol=1e-5)
    # a batch with no target at all gives 0 (and a gradient of zeros, not NaN)
    p = (target * c).requires_grad_()
    z = silog_loss(p, torch.zeros_like(target))
    z.backward()
    assert float(z.detach()) == 0 and torch.isfinite(p.grad).all()


def test_lr_schedule_and_batch_plan_are_pure_functions():
    cfg = DepthTrainConfig(net=DepthNetConfig(**TINY), lr=1e-3, lr_min=1e-5, warmup_steps=10, max_steps=110)
    assert math.isclose(lr_at(0, cfg), 1e-4) and math.isclose(lr_at(9, cfg), 1e-3)
    assert math.isclose(lr_at(10, cfg), 1e-3) and math.isclose(lr_at(60, cfg), (1e-3 + 1e-5) / 2)
    assert math.isclose(lr_at(110, cfg), 1e-5)
    a = [batch_plan(5, 3, s, seed=7) for s in range(5)]
    assert a == [batch_plan(5, 3, s, seed=7) for s in range(5)]
    seen = [i for idx, _ in a for i in idx]
    assert sorted(seen[:5]) == list(range(5)) and sorted(seen[5:10]) == list(range(5))  # each epoch sees all
    assert batch_plan(5, 3, 0, seed=8) != a[0]


def test_nearest_depth_resize_invents_no_value():
    d = np.zeros((480, 640), np.float32)
    d[:, 320:] = 2.0
    d[100:200, 100:200] = 0.5
    r = nearest_resize_depth(d, (192, 256))
    assert r.shape == (192, 256) and set(np.unique(r)) == {0.0, 0.5, 2.0}


# --------------------------------------------------------------------------------------------------------------
# Training


def _train_config(root: Path, out: Path, **kw) -> DepthTrainConfig:
    base = {
        "net": DepthNetConfig(**{**TINY, "input_width": 128, "input_height": 96, "focal_px": 577.5 * 128 / 640}),
        "data_root": str(root),
        "batch_size": 4,
        "max_steps": 40,
        "lr": 3e-3,
        "warmup_steps": 5,
        "encoder_lr_scale": 1.0,
        "out_dir": str(out),
        "ckpt_every": 1000,
        "val_every": None,
    }
    return DepthTrainConfig(**{**base, **kw})


def test_training_lowers_the_depth_error(synth, tmp_path):
    """40 steps (batch 4, tiny CNN at 128x96, about 3 s) on the 4 generated training frames: their AbsRel falls
    to at most half the untrained network's and below 0.15 (seen: 0.267 -> 0.038), and the object-pixel error
    falls too (seen: 20.4 -> 8.9 cm)."""
    frames = nocs_frames(synth, "synthetic", "train")
    tr = DepthTrainer(_train_config(synth, tmp_path / "run"))
    before = evaluate_depth(tr.estimator(), frames)
    logs = tr.fit()
    after = evaluate_depth(tr.estimator(), frames)
    assert len(logs) == 40 and tr.step == 40
    assert after.abs_rel <= 0.5 * before.abs_rel and after.abs_rel < 0.15, (before.format(), after.format())
    assert after.object_mae_cm < before.object_mae_cm
    assert np.mean([g.loss for g in logs[-5:]]) < np.mean([g.loss for g in logs[:5]])
    # the exported weights are the trained network, with its provenance
    est = perception.depth_estimator("synthetic-trained", checkpoint=tmp_path / "run" / "depth_net.pt")
    img, cam = frames[0].read_color(), frames[0].read_intrinsics()
    np.testing.assert_array_equal(est(img, cam), tr.estimator()(img, cam))
    prov = est.metadata["training"]
    assert prov["steps"] == 40 and prov["seed"] == 0 and prov["frames"] == 4
    assert prov["data_root"] == str(synth.resolve()) and prov["camera"]["fx"] == 577.5
    assert "git_commit" in prov and prov["train_config"]["max_steps"] == 40


def test_frame_set_targets_follow_the_focal_length(synth):
    """The training target is the depth for the network's canonical focal length: a camera with twice the focal
    length (the same pixels) halves it."""
    frames = nocs_frames(synth, "synthetic", "train")[:1]
    net = DepthNetConfig(**{**TINY, "input_width": 64, "input_height": 48, "focal_px": 577.5 * 64 / 640})
    a = DepthFrameSet(frames, net)
    cam = frames[0].read_intrinsics()
    wide = nocs_frames(
        synth, "synthetic", "train", intrinsics=Intrinsics(2 * cam.fx, 2 * cam.fy, cam.cx, cam.cy, 640, 480)
    )
    b = DepthFrameSet(wide[:1], net)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    ok = (a.depth > 0) & (b.depth > 0)
    assert ok.mean() > 0.5
    np.testing.assert_allclose(b.depth[ok], a.depth[ok] / 2, rtol=1e-6)
    np.testing.assert_allclose(a.depth[0], nearest_resize_depth(frames[0].read_sensor_depth(), (48, 64)))
    # augmentation: seeded, flips the image and its depth together
    cfg = DepthTrainConfig(net=net, color_jitter=False)
    x1, d1 = a.batch([0] * 8, list(range(8)), cfg)
    x2, d2 = a.batch([0] * 8, list(range(8)), cfg)
    assert torch.equal(x1, x2) and torch.equal(d1, d2)
    x0, d0 = torch.from_numpy(a.rgb[0]).permute(2, 0, 1).float() / 255, torch.from_numpy(a.depth[0])[None]
    kinds = []
    for i in range(8):
        if torch.equal(x1[i], x0) and torch.equal(d1[i], d0):
            kinds.append("same")
        else:
            assert torch.equal(x1[i], x0.flip(-1)) and torch.equal(d1[i], d0.flip(-1))
            kinds.append("mirrored")
    assert set(kinds) == {"same", "mirrored"}


def test_cli_trains_two_steps_and_resumes_exactly(synth, tmp_path, capsys):
    out = tmp_path / "cli"
    sets = [
        f"data_root={synth}",
        f"out_dir={out}",
        *TINY_DEPTH_SETS,
        "warmup_steps=1",
        "val_every=2",  # after TINY_DEPTH_SETS' val_every=null: the later --set wins
        "val_frames=1",
        "ckpt_every=1",
    ]
    argv = ["train-depth", "--config", str(REPO / "configs" / "depth.yaml"), "--no-progress"]
    argv += [a for s in sets for a in ("--set", s)]
    assert cli_main([*argv, "--set", "max_steps=2"]) == 0
    assert "done: step 2" in capsys.readouterr().out
    assert (out / "depth_net.pt").is_file() and (out / "checkpoints" / "step_00000002.pt").is_file()
    rows = (out / "train_log.csv").read_text().splitlines()
    assert rows[0] == "step,loss,lr,images_per_s" and rows[-1].startswith("2,")
    assert (out / "val_log.csv").read_text().splitlines()[0] == "step,abs_rel,rmse_m,object_mae_cm,scale"
    assert cli_main([*argv, "--set", "max_steps=4", "--resume"]) == 0
    assert "from step 2 to 4" in capsys.readouterr().out
    resumed = torch.load(out / "checkpoints" / "last.pt", weights_only=True)
    assert resumed["step"] == 4 and resumed["training"]["steps"] == 4
    # the same four steps without the interruption: the same weights
    straight = tmp_path / "straight"
    assert cli_main([*argv, "--set", "max_steps=4", "--set", f"out_dir={straight}"]) == 0
    uninterrupted = torch.load(straight / "checkpoints" / "last.pt", weights_only=True)
    for k, v in uninterrupted["model"].items():
        torch.testing.assert_close(resumed["model"][k], v, rtol=1e-5, atol=1e-6, msg=k)
    # a config error names the file and the key, through the CLI's error path
    assert cli_main([*argv, "--set", "net.encoder=vgg"]) == 2
    assert "net.encoder" in capsys.readouterr().err
    # resuming with another network is refused
    assert cli_main([*argv, "--set", "max_steps=6", "--set", "net.decoder_widths=[24, 16, 12, 8, 4]", "--resume"]) == 2
    assert "network config differs" in capsys.readouterr().err
