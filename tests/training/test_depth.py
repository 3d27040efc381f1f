"""Training the synthetic-trained depth network through the harness: the loss and schedule, the frames and their
augmentation, a learning check on generated scenes, and the ``train-depth`` CLI with an exact resume."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from monodiff9d import perception
from monodiff9d.cli.main import main as cli_main
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.geometry.camera import Intrinsics
from monodiff9d.perception.depth.evaluate import evaluate_depth
from monodiff9d.perception.depth.trained import DepthNetConfig, focal_in_net_pixels
from monodiff9d.training.depth import (
    DepthFrameSet,
    DepthTrainConfig,
    DepthTraining,
    batch_plan,
    nearest_resize_depth,
    silog_loss,
    stack_pairs,
)
from monodiff9d.training.loop import Trainer
from monodiff9d.training.lr import warmup_cosine
from synth_child import generate_in_child
from tiny_models import TINY_DEPTH_SETS

REPO = Path(__file__).resolve().parents[2]
TINY = {"encoder": "tiny_cnn", "pretrained": False, "tiny_cnn_widths": (8, 12, 16, 24, 32)}
TINY["decoder_widths"] = (24, 16, 12, 8, 8)


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # see tests/conftest.py


@pytest.fixture(scope="module")
def synth(tmp_path_factory) -> Path:
    """A tiny generated set (train 2 scenes x 2 frames, val 1 x 1), rendered in a child process (Mesa's LLVM and
    triton cannot share this one; see tests/data/conftest.py)."""
    configs = [
        {"split": "train", "scenes": 2, "frames_per_scene": 2, "objects": [3, 5], "seed": 21},
        {"split": "val", "scenes": 1, "frames_per_scene": 1, "objects": [2, 3], "seed": 22},
    ]
    return generate_in_child(tmp_path_factory.mktemp("depth_synth"), *configs)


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


def test_lr_schedule_and_batch_plan_are_pure_functions(synth):
    def lr_at(step: int) -> float:
        return 1e-3 * warmup_cosine(step, warmup_steps=10, max_steps=110, min_factor=1e-5 / 1e-3)

    assert math.isclose(lr_at(0), 1e-4) and math.isclose(lr_at(9), 1e-3)
    assert math.isclose(lr_at(10), 1e-3) and math.isclose(lr_at(60), (1e-3 + 1e-5) / 2)
    assert math.isclose(lr_at(110), 1e-5)
    # the run's scheduler: the decoder (the logged group) at lr, the encoder at encoder_lr_scale times it
    cfg = DepthTrainConfig(
        net=DepthNetConfig(**TINY), data_root=str(synth), lr=1e-3, lr_min=1e-5, warmup_steps=10, max_steps=110
    )
    task = DepthTraining(cfg)
    opt = task.make_optimizer(task.build_network(pretrained=False))
    sched = task.make_lr_scheduler(opt)
    for step in range(111):
        assert math.isclose(opt.param_groups[0]["lr"], lr_at(step), rel_tol=1e-12)
        assert math.isclose(opt.param_groups[1]["lr"], 0.1 * lr_at(step), rel_tol=1e-12)
        opt.step()
        sched.step()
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


STEPS = 150


def test_training_lowers_the_depth_error(synth, tmp_path):
    """150 steps (batch 4, tiny CNN at 128x96, about 10 s) on the 4 generated training frames: their AbsRel falls
    to at most half the untrained network's and below 0.15, and the object-pixel error falls too (seen with the
    randomised generator 2.0 frames, rooms and per-frame cameras: AbsRel 0.564 -> 0.048 and 43.6 -> 3.4 cm in 200
    steps; 40 steps, enough for generator 1.x's frames, reached only 0.365)."""
    frames = nocs_frames(synth, "synthetic", "train")
    tr = Trainer(DepthTraining(_train_config(synth, tmp_path / "run", max_steps=STEPS)))
    before = evaluate_depth(tr.task.estimator(tr.net), frames)
    logs = tr.fit()
    after = evaluate_depth(tr.task.estimator(tr.net), frames)
    assert len(logs) == STEPS and tr.step == STEPS
    assert after.abs_rel <= 0.5 * before.abs_rel and after.abs_rel < 0.15, (before.format(), after.format())
    assert after.object_mae_cm < before.object_mae_cm
    assert np.mean([g.loss for g in logs[-5:]]) < np.mean([g.loss for g in logs[:5]])
    # the exported weights are the trained network, with its provenance
    est = perception.depth_estimator("synthetic-trained", checkpoint=tmp_path / "run" / "depth_net.pt")
    img, cam = frames[0].read_color(), frames[0].read_intrinsics()
    np.testing.assert_array_equal(est(img, cam), tr.task.estimator(tr.net)(img, cam))
    prov = est.metadata["training"]
    assert prov["steps"] == STEPS and prov["seed"] == 0 and prov["frames"] == 4
    assert prov["data_root"] == str(synth.resolve()) and prov["camera"]["fx"] == 577.5
    assert "git_commit" in prov and prov["train_config"]["max_steps"] == STEPS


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
    # The target is the exact depth (_depth_clean.png beside the sensor-like _depth.png) at the canonical focal length
    # (the frame has its own camera: the generator jitters the focal length).
    scale = np.float32(net.focal_px / focal_in_net_pixels(cam, (480, 640), (48, 64)))
    np.testing.assert_allclose(a.depth[0], nearest_resize_depth(frames[0].read_clean_depth(), (48, 64)) * scale)
    assert not np.array_equal(frames[0].read_clean_depth(), frames[0].read_sensor_depth())
    # augmentation: seeded, flips the image and its depth together
    aug = DepthFrameSet(frames, net, augment=DepthTrainConfig(net=net, color_jitter=False))
    x1, d1 = stack_pairs([aug[(0, s)] for s in range(8)])  # as the run's loader collates a step's items
    x2, d2 = stack_pairs([aug[(0, s)] for s in range(8)])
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
    assert rows[0] == "step,loss,lr,samples_per_s" and rows[-1].startswith("2,")
    assert (out / "val_log.csv").read_text().splitlines()[0] == "step,abs_rel,rmse_m,object_mae_cm,scale"
    assert cli_main([*argv, "--set", "max_steps=4", "--resume"]) == 0
    assert "from step 2 to 4" in capsys.readouterr().out
    resumed = torch.load(out / "checkpoints" / "last.pt", weights_only=True)
    assert resumed["step"] == 4 and resumed["provenance"]["steps"] == 4
    # the same four steps without the interruption: the same weights, bitwise
    straight = tmp_path / "straight"
    assert cli_main([*argv, "--set", "max_steps=4", "--set", f"out_dir={straight}"]) == 0
    uninterrupted = torch.load(straight / "checkpoints" / "last.pt", weights_only=True)
    assert uninterrupted["model"].keys() == resumed["model"].keys()
    for k, v in uninterrupted["model"].items():
        assert torch.equal(resumed["model"][k], v), k
    # a config error names the file and the key, through the CLI's error path
    assert cli_main([*argv, "--set", "net.encoder=vgg"]) == 2
    assert "net.encoder" in capsys.readouterr().err
    # resuming with another network is refused
    assert cli_main([*argv, "--set", "max_steps=6", "--set", "net.decoder_widths=[24, 16, 12, 8, 4]", "--resume"]) == 2
    assert "the checkpoint's net config differs" in capsys.readouterr().err


def test_a_checkpoint_of_the_earlier_layout_loads_as_weights_but_does_not_resume(synth, tmp_path):
    """Before the one harness a depth training checkpoint held the network's config under ``config`` and the provenance
    under ``training`` (format v1): its weights still load; a run refuses to resume from it, saying why."""
    from monodiff9d.perception.depth.trained import DEPTH_TRAIN_FORMAT_V1, DepthNet, SyntheticTrainedDepth

    cfg = _train_config(synth, tmp_path / "run", max_steps=2)
    net = DepthNet(cfg.net)
    old = tmp_path / "old_last.pt"
    torch.save(
        {
            "format": DEPTH_TRAIN_FORMAT_V1,
            "version": "0.1.0",
            "step": 2,
            "model": net.state_dict(),
            "optimizer": {},
            "config": cfg.net.to_dict(),
            "training": {"seed": 0, "steps": 2},
        },
        old,
    )
    est = SyntheticTrainedDepth(old)
    assert est.metadata["training"] == {"seed": 0, "steps": 2} and est.config == cfg.net
    with pytest.raises(
        ValueError, match=r"old_last\.pt: format 'monodiff9d-depth-train-v1': a checkpoint of an earlier"
    ):
        Trainer(DepthTraining(cfg), resume=old)
    # a checkpoint of this layout loads as weights too, with its provenance
    Trainer(DepthTraining(cfg)).fit()
    new = SyntheticTrainedDepth(tmp_path / "run" / "checkpoints" / "last.pt")
    assert new.metadata["training"]["steps"] == 2 and new.config == cfg.net
