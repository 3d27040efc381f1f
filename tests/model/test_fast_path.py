"""The inference fast path (``monodiff9d.model.fastpath``) computes the same network as the plain code.

Without autograd the modules take exact rewrites of their forward; with autograd (training) the plain code runs.
Here both are run on the same weights and inputs, for both presets and every ablation switch, and compared at the
official-parity tolerance: ``max|fast - plain| <= 1e-5 * max|plain| + 1e-6`` per output (float32). The BatchNorm
statistics are randomised so that folding them into the convolutions is exercised, and the fused channel softmax
is forced on at every batch size (it is normally taken only for large batches).
"""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from monodiff9d.model import fastpath, layers
from monodiff9d.model.config import ModelConfig
from monodiff9d.model.encoder import Condition
from monodiff9d.model.network import MonoDiff9DNet
from monodiff9d.model.pose import POSE_DIM

RTOL, ATOL = 1e-5, 1e-6
CHUNK_ROWS = fastpath.chunk_rows  # before the fixture below replaces it


def close(fast: torch.Tensor, plain: torch.Tensor, what: str) -> None:
    err = float((fast - plain).abs().max())
    scale = float(plain.abs().max())
    assert err <= RTOL * scale + ATOL, f"{what}: max |fast - plain| = {err:.3g} at scale {scale:.3g}"


def randomise_batchnorm(net: torch.nn.Module, seed: int = 0) -> None:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                n = m.num_features
                m.running_mean.copy_(0.2 * torch.randn(n, generator=g))
                m.running_var.copy_(0.5 + torch.rand(n, generator=g))
                m.weight.copy_(0.5 + torch.rand(n, generator=g))
                m.bias.copy_(0.1 * torch.randn(n, generator=g))


def build(preset: str = "compact", **overrides) -> MonoDiff9DNet:
    torch.manual_seed(0)
    net = MonoDiff9DNet(ModelConfig.preset(preset, **overrides)).eval()
    randomise_batchnorm(net)
    return net


def inputs(batch: int, n_points: int = 256, seed: int = 1) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    rgb = torch.randn(batch, 3, 192, 192, generator=g)
    points = torch.tensor([0.05, -0.02, 0.6]) + 0.05 * torch.randn(batch, n_points, 3, generator=g)
    x = torch.randn(batch, POSE_DIM, generator=g)
    t = torch.randint(0, 1000, (batch,), generator=g)
    return rgb, points, x, t


def run(net: MonoDiff9DNet, rgb, points, x, t) -> dict[str, torch.Tensor]:
    cond = net.encode(rgb, points)
    out = net(x, t, cond) if net.config.diffusion else net.regress(cond)
    return {"c_rgb": cond.rgb, "c_point": cond.points, "centroid": cond.centroid, "output": out}


def compare(net: MonoDiff9DNet, batch: int = 3, n_points: int = 256) -> None:
    args = inputs(batch, n_points)
    plain = {k: v.detach() for k, v in run(net, *args).items()}  # autograd on: the training code
    with torch.no_grad():
        fast = run(net, *args)
        with fastpath.disabled():
            plain_no_grad = run(net, *args)
    for k in plain:
        close(fast[k], plain[k], k)
        assert torch.equal(plain_no_grad[k], plain[k]), f"{k}: fastpath.disabled() is not the plain code"


@pytest.fixture(autouse=True)
def fused_softmax_always(monkeypatch):
    """The fused softmax at every batch size, and the batch split into chunks of two objects at most."""
    monkeypatch.setattr(layers, "FAST_SOFTMAX_MIN_LOGITS", 0)
    monkeypatch.setattr(fastpath, "chunk_rows", lambda per_row, elements: 2)


ABLATIONS = [
    {},
    {"fusion": False},
    {"timestep_condition": False},
    {"block_type": "mlp"},
    {"skip": "residual"},
    {"skip": "none"},
    {"diffusion": False},
    {"feature_transform": False},
    {"tiny_cnn_stem_stride": 4},
    {"rgb_backbone": "resnet18"},
    {"pointnet_widths": (32,)},  # a single shared layer after the feature transform
]


@pytest.mark.parametrize("overrides", ABLATIONS, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "compact")
def test_fast_path_is_the_plain_network(overrides):
    compare(build(**overrides))


def test_fast_path_at_batch_one_unchunked_and_without_the_fused_softmax(monkeypatch):
    net = build()
    compare(net, batch=1)
    monkeypatch.setattr(fastpath, "chunk_rows", lambda per_row, elements: 1 << 30)
    compare(net, batch=5)
    monkeypatch.setattr(layers, "FAST_SOFTMAX_MIN_LOGITS", 1 << 62)
    compare(net, batch=5)


def test_chunk_rows():
    assert CHUNK_ROWS(1024 * 1024, fastpath.POINTS_CHUNK_ELEMENTS) == 2  # paper PointNet: 2 objects
    assert CHUNK_ROWS(10**9, 100) == 1
    assert CHUNK_ROWS(0, 100) == 100


@pytest.mark.slow
def test_fast_path_is_the_plain_network_paper_preset():
    net = build("paper")
    compare(net, batch=2, n_points=128)


def test_train_mode_without_autograd_keeps_batch_statistics():
    """In train mode BatchNorm normalises with the batch's statistics: nothing is folded, the rest is fast."""
    net = build().train()
    rgb, points, x, t = inputs(4)
    state = {k: v.clone() for k, v in net.state_dict().items()}
    plain = run(net, rgb, points, x, t)
    net.load_state_dict(state)  # the same running statistics before the second pass
    with torch.no_grad():
        fast = run(net, rgb, points, x, t)
    for k in plain:
        close(fast[k], plain[k].detach(), k)


def test_folded_weights_follow_the_parameters():
    """The cached folded convolutions are rebuilt after an in-place update, a state-dict load or new statistics."""
    net = build()
    rgb = inputs(2)[0]
    backbone = net.encoder.rgb_backbone

    def check() -> None:
        with torch.no_grad():
            fast = backbone(rgb)
            with fastpath.disabled():
                plain = backbone(rgb)
        close(fast, plain, "backbone")

    check()
    with torch.no_grad():
        backbone.stages[0][0].weight.mul_(-2.0)  # an optimiser step, in place
    check()
    other = build()
    randomise_batchnorm(other, seed=5)
    net.load_state_dict(other.state_dict())
    check()
    net.load_state_dict(build().state_dict(), assign=True)  # new tensors
    check()
    backbone.train()
    with torch.no_grad():
        backbone(rgb)  # updates the running statistics
    backbone.eval()
    check()


def test_fused_channel_softmax_matches_the_formula():
    g = torch.Generator().manual_seed(0)
    for scale in (1e-3, 1.0, 30.0):  # from nearly uniform to nearly one-hot weights, both signs of a
        a, k, v = (scale * torch.randn(3, 4, 17, generator=g, dtype=torch.float64) for _ in range(3))
        want = ((a.unsqueeze(-1) * k.unsqueeze(-2)).softmax(-1) @ v.unsqueeze(-1)).squeeze(-1)
        got = layers._channel_softmax_fast(a.float(), k.float(), v.float()).double()
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5 * float(v.abs().max()))
    ties = torch.ones(1, 1, 5)  # every logit equal: the plain mean of v
    v = torch.arange(5.0).view(1, 1, 5)
    torch.testing.assert_close(layers._channel_softmax_fast(ties, ties, v), torch.full((1, 1, 5), 2.0))


def test_linear_relu_is_relu_of_the_layer():
    torch.manual_seed(0)
    layer = torch.nn.Linear(24, 40)
    x = torch.randn(3, 100, 24)
    with torch.no_grad():
        torch.testing.assert_close(fastpath.linear_relu(x, layer), F.relu(layer(x)), rtol=1e-6, atol=1e-6)
        layer.bias = None
        torch.testing.assert_close(fastpath.linear_relu(x, layer), F.relu(layer(x)), rtol=1e-6, atol=1e-6)


def test_fast_path_under_bfloat16_autocast_runs():
    net = build()
    rgb, points, x, t = inputs(2)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        cond = net.encode(rgb, points)
        eps = net(x, t, cond)
    assert isinstance(cond, Condition) and torch.isfinite(eps).all()
