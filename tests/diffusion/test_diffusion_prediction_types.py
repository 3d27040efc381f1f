"""The three parameterisations of the network output (epsilon, x0, velocity): targets and sampling."""

from __future__ import annotations

import pytest
import torch

from monodiff9d.diffusion.config import DiffusionConfig
from monodiff9d.diffusion.loss import training_targets
from monodiff9d.diffusion.sampling import sample_poses
from monodiff9d.diffusion.schedule import alphas_cumprod, make_train_scheduler
from monodiff9d.geometry.rotations import random_rotations
from monodiff9d.model.pose import pack_pose


def _pose(B=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    size = 0.1 + 0.2 * torch.rand(B, 3, generator=g, dtype=torch.float64)
    t_rel = 0.05 * torch.randn(B, 3, generator=g, dtype=torch.float64)
    import numpy as np

    R = torch.from_numpy(random_rotations(B, np.random.default_rng(seed)))
    return size, t_rel, R


class OracleNet(torch.nn.Module):
    """Knows the clean pose x0 and returns exactly the configured target for any (x_t, t)."""

    def __init__(self, x0: torch.Tensor, config: DiffusionConfig) -> None:
        super().__init__()
        self.x0, self.kind = x0, config.prediction_type
        self.a = alphas_cumprod(config).double()

    def forward(self, x_t, t, cond):
        a = self.a[t.long()][:, None]
        x0 = self.x0.repeat_interleave(x_t.shape[0] // self.x0.shape[0], 0)
        eps = (x_t - a.sqrt() * x0) / (1 - a).sqrt()
        return {"epsilon": eps, "sample": x0, "v_prediction": a.sqrt() * eps - (1 - a).sqrt() * x0}[self.kind]


@pytest.mark.parametrize("kind", ["epsilon", "sample", "v_prediction"])
def test_training_target_matches_the_parameterisation(kind):
    cfg = DiffusionConfig(prediction_type=kind)
    size, t_rel, R = _pose()
    centroid = torch.zeros(3, 3, dtype=torch.float64)
    tg = training_targets(make_train_scheduler(cfg), size, t_rel, R, centroid, torch.Generator().manual_seed(1))
    x0 = pack_pose(size, t_rel, R)
    a = alphas_cumprod(cfg).double()[tg.timesteps][:, None]
    torch.testing.assert_close(tg.x_t, a.sqrt() * x0 + (1 - a).sqrt() * tg.noise)
    want = {"epsilon": tg.noise, "sample": x0, "v_prediction": a.sqrt() * tg.noise - (1 - a).sqrt() * x0}[kind]
    torch.testing.assert_close(tg.target, want)


@pytest.mark.parametrize("kind", ["epsilon", "sample", "v_prediction"])
@pytest.mark.parametrize(("spacing", "steps"), [("leading", 2), ("trailing", 2), ("trailing", 10)])
def test_an_exact_network_samples_the_clean_pose(kind, spacing, steps):
    cfg = DiffusionConfig(prediction_type=kind, timestep_spacing=spacing, sampling_steps=steps)
    size, t_rel, R = _pose()
    x0 = pack_pose(size, t_rel, R)
    out = sample_poses(
        OracleNet(x0, cfg),
        None,
        None,
        cfg,
        torch.Generator().manual_seed(2),
        centroid=torch.zeros(3, 3, dtype=torch.float64),
    )
    torch.testing.assert_close(out.size, size, atol=1e-6, rtol=0)
    torch.testing.assert_close(out.translation, t_rel, atol=1e-6, rtol=0)
    torch.testing.assert_close(out.rotation, R, atol=1e-6, rtol=0)


def test_bad_prediction_type():
    with pytest.raises(ValueError, match="prediction_type"):
        DiffusionConfig(prediction_type="score")
