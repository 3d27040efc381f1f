"""Parity of the schedulers, the DDIM loop and the loss with the official code's recorded arrays.

The network is not under test here (its parity is tested with the network): the DDIM loop is fed the
recorded predicted noises through ``RecordedEpsNet``, a stand-in that replays ``eval_step{k}_eps_*``.
Everything else (schedulers, clipping, the loop, centroid handling, the loss) is the real code.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch import nn

from monodiff9d.diffusion import (
    make_sampling_scheduler,
    make_train_scheduler,
    noise_loss,
    preset,
    sample_poses,
    training_targets,
)
from monodiff9d.model.pose import pack_pose, unpack_pose

PREFIXES = ["", "w2_"]  # W1 and W2 weights


@pytest.fixture(scope="module")
def golden(golden_dir):
    with np.load(golden_dir / "official_model_golden.npz") as z:
        arrays = {k: torch.from_numpy(z[k]) for k in z.files if not k.startswith(("input_", "bntrain_rgb"))}
    return arrays


@pytest.fixture(scope="module")
def meta(golden_dir):
    return json.loads((golden_dir / "official_model_golden_meta.json").read_text())


def packed(g: dict[str, torch.Tensor], stem: str) -> torch.Tensor:
    """The three recorded parts ``{stem}_s``, ``{stem}_t``, ``{stem}_R`` as one (B, 15) pose vector."""
    return pack_pose(g[f"{stem}_s"], g[f"{stem}_t"], g[f"{stem}_R"])


class RecordedEpsNet(nn.Module):
    """PARITY-TEST STAND-IN for the network: replays the official model's recorded eps for each timestep.

    It also checks that the DDIM loop feeds it the inputs the official model saw (step 0: the initial
    noise; step 1: step 0's prev_sample) and the timesteps 500 then 0.
    """

    def __init__(self, eps_by_t: dict[int, torch.Tensor], x_by_t: dict[int, torch.Tensor]) -> None:
        super().__init__()
        self.eps_by_t, self.x_by_t = eps_by_t, x_by_t
        self.seen: list[int] = []

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, cond: object) -> torch.Tensor:
        step = int(t[0])
        assert torch.all(t == step) and t.dtype == torch.int64
        torch.testing.assert_close(x_t, self.x_by_t[step], atol=1e-6, rtol=0)
        self.seen.append(step)
        return self.eps_by_t[step]


def test_scheduler_configs_match_recorded(meta):
    cfg = preset("paper")
    ddim, ddpm = make_sampling_scheduler(cfg), make_train_scheduler(cfg)
    for key, value in meta["ddim_config"].items():
        if key != "_use_default_values":
            assert ddim.config[key] == value, key
    for key, value in meta["ddpm_config"].items():
        if key != "_use_default_values":
            assert ddpm.config[key] == value, key
    assert ddim.timesteps.tolist() == meta["ddim_timesteps"] == [500, 0]
    assert ddim.num_inference_steps == meta["ddim_num_inference_steps"]
    assert float(ddim.final_alpha_cumprod) == meta["ddim_final_alpha_cumprod"] == 1.0


def test_alphas_cumprod_and_timesteps(golden):
    cfg = preset("paper")
    a = make_train_scheduler(cfg).alphas_cumprod
    assert a.dtype == torch.float32
    torch.testing.assert_close(a, golden["ddpm_alphas_cumprod"], atol=0, rtol=0)
    torch.testing.assert_close(make_sampling_scheduler(cfg).alphas_cumprod, a, atol=0, rtol=0)
    assert make_sampling_scheduler(cfg).timesteps.tolist() == golden["ddim_timesteps"].tolist() == [500, 0]


@pytest.mark.parametrize("p", PREFIXES)
def test_ddim_sampling_reproduces_official(golden, p):
    g = golden
    B = g["eval_noise_s"].shape[0]
    noise = packed(g, "eval_noise")
    eps = {500: packed(g, f"{p}eval_step0_eps"), 0: packed(g, f"{p}eval_step1_eps")}
    prev0 = packed(g, f"{p}eval_step0_prev")
    net = RecordedEpsNet(eps, {500: noise, 0: prev0})
    centroid = g[f"{p}eval_centroid"]

    out = sample_poses(net, None, None, preset("paper"), noise=noise, centroid=centroid, return_steps=True)

    assert net.seen == [500, 0]
    assert [s.timestep for s in out.steps] == [500, 0]
    for k, step in enumerate(out.steps):
        torch.testing.assert_close(step.pred_x0, packed(g, f"{p}eval_step{k}_x0"), atol=1e-6, rtol=0)
        torch.testing.assert_close(step.prev_sample, packed(g, f"{p}eval_step{k}_prev"), atol=1e-6, rtol=0)
    # Leading spacing + set_alpha_to_one: the last step returns its clipped x0.
    torch.testing.assert_close(out.steps[1].prev_sample, out.steps[1].pred_x0, atol=0, rtol=0)

    # Final outputs: no SO(3) projection in the paper preset; translation = step-1 x0 + centroid.
    torch.testing.assert_close(out.size, g[f"{p}eval_pred_size"], atol=1e-6, rtol=0)
    torch.testing.assert_close(out.translation, g[f"{p}eval_pred_translation"], atol=1e-6, rtol=0)
    torch.testing.assert_close(out.rotation, g[f"{p}eval_pred_rotation"], atol=1e-6, rtol=0)
    _, t1, _ = unpack_pose(packed(g, f"{p}eval_step1_x0"))
    torch.testing.assert_close(out.translation, t1 + centroid, atol=1e-6, rtol=0)
    assert out.hypotheses.shape == (B, 1, 15)
    assert torch.all(out.translation_std == 0) and torch.all(out.rotation_spread_deg == 0)


def test_training_noising_reproduces_official(golden):
    g = golden
    targets = training_targets(
        make_train_scheduler(preset("paper")),
        g["train_gt_s"],
        g["train_gt_t"],
        g["train_gt_R"],
        g["eval_centroid"],  # the official translation gt is gt_t - mean(points)
        None,
        timesteps=g["train_timesteps"],
        noise=packed(g, "train_delta"),
    )
    assert targets.timesteps.tolist() == [0, 137, 500, 999]
    torch.testing.assert_close(targets.x_t, packed(g, "train_xt"), atol=1e-6, rtol=0)


@pytest.mark.parametrize(
    ("pred", "recorded"),
    [
        ("train_pred", "train_loss"),
        ("w2_train_pred", "w2_train_loss"),
        ("bntrain_pred", "bntrain_loss"),
        ("w2_bntrain_pred", "w2_bntrain_loss"),
    ],
)
def test_official_loss_reproduces_official(golden, meta, pred, recorded):
    g = golden
    eps_pred = pack_pose(g[f"{pred}_size1"], g[f"{pred}_translation1"], g[f"{pred}_rotation1"])
    loss = noise_loss(eps_pred, packed(g, "train_delta"), "official")
    torch.testing.assert_close(loss, g[recorded], atol=2e-6, rtol=0)
    if recorded in meta:
        assert loss.item() == pytest.approx(meta[recorded], abs=2e-6)
    if recorded == "train_loss":
        assert loss.item() == pytest.approx(4.5334573, abs=1e-6)
    if recorded == "w2_train_loss":
        assert loss.item() == pytest.approx(5.803918, abs=1e-6)
