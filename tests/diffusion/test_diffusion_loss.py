"""The noise losses (known values, gradients) and the training targets of the forward process."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from monodiff9d.diffusion import (
    DiffusionConfig,
    make_train_scheduler,
    noise_loss,
    training_targets,
)
from monodiff9d.model.pose import pack_pose


def test_official_loss_known_value():
    eps = torch.zeros(2, 15)
    d = torch.zeros(2, 15)
    d[0, 0:3] = torch.tensor([3.0, 4.0, 0.0])  # ||ds|| = 5, 0 -> mean 2.5
    d[1, 3:6] = torch.tensor([0.0, 0.0, 2.0])  # ||dt|| = 0, 2 -> mean 1
    dR = torch.zeros(2, 3, 3)
    dR[0, 0, 0] = 1.0  # column 0 of object 0: norm 1
    dR[0, :, 2] = torch.tensor([2.0, 2.0, 1.0])  # column 2 of object 0: norm 3
    dR[1, 1, :] = torch.tensor([6.0, 6.0, 6.0])  # a row: three columns of norm 6
    d[:, 6:] = dR.reshape(2, 9)
    # rotation: mean over the 2 x 3 column norms (1, 0, 3, 6, 6, 6) = 22 / 6
    expected = 2.5 + 1.0 + 22.0 / 6.0
    assert noise_loss(eps + d, eps, "official").item() == pytest.approx(expected, rel=1e-6)
    assert noise_loss(eps, eps + d).item() == pytest.approx(expected, rel=1e-6)  # default = official


def test_official_rotation_term_is_column_norm():
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(5, 15, generator=g), torch.randn(5, 15, generator=g)
    R1, R0 = a[:, 6:].reshape(5, 3, 3), b[:, 6:].reshape(5, 3, 3)
    ref = (
        torch.norm(a[:, :3] - b[:, :3], dim=1).mean()
        + torch.norm(a[:, 3:6] - b[:, 3:6], dim=1).mean()
        + torch.norm(R1 - R0, dim=1).mean()
    )
    torch.testing.assert_close(noise_loss(a, b, "official"), ref)
    # ... which differs from the row norm
    row = torch.norm(R1 - R0, dim=2).mean()
    assert not torch.isclose(torch.norm(R1 - R0, dim=1).mean(), row)


def test_squared_loss_known_value():
    eps = torch.zeros(2, 15)
    pred = torch.zeros(2, 15)
    pred[0, 0] = 2.0
    pred[1, 14] = 1.0
    pred[1, 4] = -3.0
    # per-object squared norms 4 and 10 -> batch mean 7
    assert noise_loss(pred, eps, "squared").item() == pytest.approx(7.0)
    g = torch.Generator().manual_seed(1)
    a, b = torch.randn(4, 15, generator=g), torch.randn(4, 15, generator=g)
    torch.testing.assert_close(noise_loss(a, b, "squared"), 15 * torch.nn.functional.mse_loss(a, b))


@pytest.mark.parametrize("kind", ["official", "squared"])
def test_loss_gradcheck(kind):
    g = torch.Generator().manual_seed(2)
    a = torch.randn(3, 15, generator=g, dtype=torch.float64, requires_grad=True)
    b = torch.randn(3, 15, generator=g, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda x: noise_loss(x, b, kind), (a,))


def test_loss_gradient_values():
    a = torch.zeros(1, 15, requires_grad=True)
    b = torch.zeros(1, 15)
    b[0, 0:3] = torch.tensor([3.0, 4.0, 0.0])
    noise_loss(a, b, "official").backward()
    # d||a - b|| / da = (a - b) / ||a - b|| on the size part; the other parts are at 0 (subgradient 0).
    torch.testing.assert_close(a.grad[0, :3], torch.tensor([-0.6, -0.8, 0.0]))
    assert torch.all(a.grad[0, 3:] == 0) and torch.isfinite(a.grad).all()
    a.grad = None
    noise_loss(a, b, "squared").backward()
    torch.testing.assert_close(a.grad[0, :3], torch.tensor([-6.0, -8.0, 0.0]))


def test_loss_validation():
    with pytest.raises(ValueError):
        noise_loss(torch.zeros(2, 15), torch.zeros(2, 15), "l1")
    with pytest.raises(ValueError):
        noise_loss(torch.zeros(2, 14), torch.zeros(2, 14))
    with pytest.raises(ValueError):
        noise_loss(torch.zeros(2, 15), torch.zeros(3, 15))


def _labels(B: int, dtype=torch.float32):
    g = torch.Generator().manual_seed(5)
    size = torch.rand(B, 3, generator=g, dtype=dtype) * 0.3
    t = torch.tensor([0.05, -0.02, 0.6], dtype=dtype) + 0.01 * torch.randn(B, 3, generator=g, dtype=dtype)
    R = torch.linalg.qr(torch.randn(B, 3, 3, generator=g, dtype=dtype)).Q
    c = t + 0.005 * torch.randn(B, 3, generator=g, dtype=dtype)
    return size, t, R, c


def test_training_targets_forward_process():
    sched = make_train_scheduler(DiffusionConfig())
    size, t, R, c = _labels(6)
    out = training_targets(sched, size, t, R, c, torch.Generator().manual_seed(0))
    assert out.x_t.shape == (6, 15) and out.noise.shape == (6, 15) and out.timesteps.shape == (6,)
    assert out.timesteps.dtype == torch.int64
    a = sched.alphas_cumprod[out.timesteps][:, None]
    x0 = pack_pose(size, t - c, R)  # translation relative to the point centroid
    torch.testing.assert_close(out.x_t, a.sqrt() * x0 + (1 - a).sqrt() * out.noise)


def test_training_targets_reproducible_and_seeded():
    sched = make_train_scheduler(DiffusionConfig())
    size, t, R, c = _labels(4)
    a = training_targets(sched, size, t, R, c, torch.Generator().manual_seed(7))
    b = training_targets(sched, size, t, R, c, torch.Generator().manual_seed(7))
    d = training_targets(sched, size, t, R, c, torch.Generator().manual_seed(8))
    for x, y in zip(a, b, strict=True):
        assert torch.equal(x, y)
    assert not torch.equal(a.noise, d.noise)


def test_training_timesteps_uniform_over_range():
    cfg = DiffusionConfig(num_train_timesteps=10)
    sched = make_train_scheduler(cfg)
    size, t, R, c = _labels(4000)
    out = training_targets(sched, size, t, R, c, torch.Generator().manual_seed(0))
    counts = torch.bincount(out.timesteps, minlength=10)
    assert out.timesteps.min() == 0 and out.timesteps.max() == 9 and counts.numel() == 10
    assert counts.min() > 300 and counts.max() < 500  # 400 expected per value
    assert abs(out.noise.mean().item()) < 0.02 and abs(out.noise.std().item() - 1) < 0.02


def test_training_targets_follow_dtype_and_explicit_inputs():
    sched = make_train_scheduler(DiffusionConfig())
    size, t, R, c = _labels(3, torch.float64)
    ts = torch.tensor([0, 999, 500])
    noise = torch.ones(3, 15, dtype=torch.float64)
    out = training_targets(sched, size, t, R, c, None, timesteps=ts, noise=noise)
    assert out.x_t.dtype == torch.float64 and out.noise is noise
    a = sched.alphas_cumprod.double()
    torch.testing.assert_close(out.x_t[1], a[999].sqrt() * pack_pose(size, t - c, R)[1] + (1 - a[999]).sqrt())
    with pytest.raises(ValueError):
        training_targets(sched, size, t, R, c, None)  # no generator and nothing to replace it
    with pytest.raises(ValueError):
        training_targets(sched, size, t, R, c, None, timesteps=ts[:2], noise=noise)


class TinyEpsNet(nn.Module):
    """A real (tiny) epsilon predictor: a linear map of [x_t, t / T, condition]."""

    def __init__(self, cond_dim: int = 4) -> None:
        super().__init__()
        self.lin = nn.Linear(15 + 1 + cond_dim, 15)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.lin(torch.cat([x_t, t.to(x_t.dtype)[:, None] / 1000.0, cond], dim=-1))


@pytest.mark.parametrize("kind", ["official", "squared"])
def test_noise_loss_trains_a_real_network(kind):
    torch.manual_seed(0)  # module initialisation only
    net = TinyEpsNet()
    cfg = DiffusionConfig(loss=kind)
    sched = make_train_scheduler(cfg)
    size, t, R, c = _labels(8)
    cond = torch.zeros(8, 4)
    gen = torch.Generator().manual_seed(3)
    opt = torch.optim.SGD(net.parameters(), lr=0.05)
    losses = []
    for _ in range(60):
        targets = training_targets(sched, size, t, R, c, gen)  # as the trainer's step: noise, predict, compare
        loss = noise_loss(net(targets.x_t, targets.timesteps, cond), targets.target, cfg.loss)
        assert loss.ndim == 0 and targets.x_t.shape == (8, 15)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert all(math.isfinite(v) for v in losses)
    assert sum(losses[-10:]) < sum(losses[:10])  # learning reduces the noise error
