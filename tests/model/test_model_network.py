"""MonoDiff9DNet on the compact preset: shapes, ablation switches, gradients, determinism, attention form."""

from __future__ import annotations

import pytest
import torch

from monodiff9d.model.config import ModelConfig
from monodiff9d.model.encoder import Condition, expand
from monodiff9d.model.layers import ChannelAttention, sinusoidal_embedding
from monodiff9d.model.network import MonoDiff9DNet
from monodiff9d.model.pose import POSE_DIM

B, N, S = 3, 64, 192


def make_inputs(seed: int = 0, batch: int = B) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    rgb = torch.randn(batch, 3, S, S, generator=g)
    points = torch.tensor([0.05, -0.02, 0.6]) + 0.05 * torch.randn(batch, N, 3, generator=g)
    return rgb, points


def build(seed: int = 0, **overrides) -> MonoDiff9DNet:
    torch.manual_seed(seed)
    return MonoDiff9DNet(ModelConfig.preset("compact", **overrides)).eval()


@pytest.fixture(scope="module")
def net() -> MonoDiff9DNet:
    return build()


def test_forward_shapes(net):
    rgb, points = make_inputs()
    with torch.no_grad():
        cond = net.encode(rgb, points)
        assert cond.rgb.shape == cond.points.shape == (B, 128)
        assert cond.centroid.shape == (B, 3)
        torch.testing.assert_close(cond.centroid, points.mean(dim=1))
        eps = net(torch.randn(B, POSE_DIM), torch.tensor([0, 10, 999]), cond)
    assert eps.shape == (B, POSE_DIM) and eps.dtype == torch.float32
    assert torch.isfinite(eps).all()


def test_eval_is_deterministic_and_pure(net):
    rgb, points = make_inputs()
    x = torch.randn(B, POSE_DIM)
    t = torch.tensor([5, 500, 900])
    with torch.no_grad():
        a = net(x, t, net.encode(rgb, points))
        b = net(x.clone(), t.clone(), net.encode(rgb.clone(), points.clone()))
    assert torch.equal(a, b)


def test_timestep_matters_and_scalar_t_broadcasts(net):
    rgb, points = make_inputs()
    x = torch.randn(B, POSE_DIM)
    with torch.no_grad():
        cond = net.encode(rgb, points)
        e0 = net(x, torch.zeros(B), cond)
        e1 = net(x, torch.full((B,), 700.0), cond)
        e_scalar = net(x, torch.tensor(700), cond)
    assert not torch.allclose(e0, e1)
    torch.testing.assert_close(e1, e_scalar, rtol=0, atol=0)


def test_expand_repeats_each_object(net):
    rgb, points = make_inputs()
    with torch.no_grad():
        cond = net.encode(rgb, points)
        k = 4
        ck = expand(cond, k)
        assert len(ck) == B * k
        assert torch.equal(ck.rgb[k : 2 * k], cond.rgb[1:2].expand(k, -1))
        assert torch.equal(ck.centroid[-1], cond.centroid[-1])
        x = torch.randn(B * k, POSE_DIM)
        t = torch.full((B * k,), 250)
        eps = net(x, t, ck)
        # Row b*k + j is object b: same as running that object alone.
        one = Condition(cond.rgb[1:2].expand(k, -1), cond.points[1:2].expand(k, -1), cond.centroid[1:2].expand(k, -1))
        torch.testing.assert_close(eps[k : 2 * k], net(x[k : 2 * k], t[:k], one), rtol=1e-5, atol=1e-6)
    assert cond.expand(1) is cond
    with pytest.raises(ValueError):
        cond.expand(0)


def test_input_validation(net):
    rgb, points = make_inputs()
    with torch.no_grad():
        cond = net.encode(rgb, points)
        with pytest.raises(ValueError, match="x_t"):
            net(torch.zeros(B, 12), torch.zeros(B), cond)
        with pytest.raises(ValueError, match="t must be"):
            net(torch.zeros(B, POSE_DIM), torch.zeros(B + 1), cond)
        with pytest.raises(ValueError, match="pass t"):
            net(torch.zeros(B, POSE_DIM), None, cond)
        with pytest.raises(ValueError, match="rgb"):
            net.encode(rgb[:, :2], points)
        with pytest.raises(ValueError, match="points"):
            net.encode(rgb, points[:2])
        with pytest.raises(ValueError, match="regression twin"):
            net.regress(cond)


def names(model: torch.nn.Module) -> list[str]:
    return [n for n, _ in model.named_parameters()]


def test_skip_switch_changes_architecture():
    concat, residual, none = (build(skip=s) for s in ("concat", "residual", "none"))
    assert any(".skips." in n for n in names(concat))
    for m in (residual, none):
        assert not any(".skips." in n for n in names(m))
        assert all(d.skips is None for d in m.denoisers.values())
    W = concat.config.denoiser_width
    per_skip = 2 * W * W + W
    assert concat.num_parameters() - none.num_parameters() == 3 * concat.config.num_skips * per_skip
    assert residual.num_parameters() == none.num_parameters()
    # Same weights, different wiring -> different outputs.
    none.load_state_dict(residual.state_dict())
    rgb, points = make_inputs()
    x, t = torch.randn(B, POSE_DIM), torch.full((B,), 100)
    with torch.no_grad():
        assert not torch.allclose(residual(x, t, residual.encode(rgb, points)), none(x, t, none.encode(rgb, points)))


def test_block_type_mlp_has_no_attention():
    m = build(block_type="mlp")
    assert not any(".attn." in n for n in names(m.denoisers))
    assert any(".attn." in n for n in names(m.encoder))  # the fusion blocks keep theirs
    assert len(m.denoisers["size"].blocks) == m.config.depth


def test_fusion_off_uses_raw_globals():
    m = build(fusion=False)
    assert not hasattr(m.encoder, "rgb_self") and not hasattr(m.encoder, "points_cross")
    rgb, points = make_inputs()
    with torch.no_grad():
        cond = m.encode(rgb, points)
        torch.testing.assert_close(cond.rgb, m.encoder.rgb_backbone(rgb), rtol=0, atol=0)
        centred = points - points.mean(dim=1, keepdim=True)
        torch.testing.assert_close(cond.points, m.encoder.pointnet(centred), rtol=0, atol=0)


def test_timestep_condition_off_ignores_t():
    m = build(timestep_condition=False)
    assert m.time_embed is None
    assert m.config.denoiser_width == 2 * 128 + 64
    rgb, points = make_inputs()
    x = torch.randn(B, POSE_DIM)
    with torch.no_grad():
        cond = m.encode(rgb, points)
        a = m(x, torch.zeros(B), cond)
        b = m(x, torch.full((B,), 999), cond)
        c = m(x, None, cond)
    assert torch.equal(a, b) and torch.equal(a, c)


def test_regression_twin():
    m = build(diffusion=False)
    assert m.time_embed is None and all(d.embed is None for d in m.denoisers.values())
    rgb, points = make_inputs()
    with torch.no_grad():
        cond = m.encode(rgb, points)
        x0 = m.regress(cond)
        assert x0.shape == (B, POSE_DIM)
        with pytest.raises(ValueError, match="regress"):
            m(torch.zeros(B, POSE_DIM), torch.zeros(B), cond)


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"fusion": False},
        {"timestep_condition": False},
        {"block_type": "mlp"},
        {"skip": "residual"},
        {"skip": "none"},
        {"diffusion": False},
        {"rgb_backbone": "resnet18"},  # 512-d ResNet feature projected to global_dim = 128
        {"rgb_backbone": "efficientnet_lite0"},  # 1280-d, projected to 128
    ],
    ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "default",
)
def test_every_parameter_gets_a_gradient(overrides):
    """One training-style backward reaches every parameter: nothing unused, so DDP needs no search."""
    m = build(**overrides).train()
    rgb, points = make_inputs(batch=2)
    cond = m.encode(rgb, points)
    out = m(torch.randn(2, POSE_DIM), torch.tensor([3, 800]), cond) if m.config.diffusion else m.regress(cond)
    out.square().mean().backward()
    no_grad = [n for n, p in m.named_parameters() if p.grad is None]
    assert no_grad == []
    zero = [n for n, p in m.named_parameters() if not p.grad.abs().sum() > 0]
    assert zero == []


def official_channel_attention(att: ChannelAttention, x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
    """The official Cross_Attention forward, restated on (B, 1, C) tokens with its permutes."""
    Bn, C = x1.shape
    H = att.num_heads
    x1, x2 = x1.unsqueeze(1), x2.unsqueeze(1)
    q = att.q(x1).reshape(Bn, 1, H, C // H).permute(0, 2, 3, 1)
    k = att.k(x2).reshape(Bn, 1, H, C // H).permute(0, 2, 3, 1)
    v = att.v(x2).reshape(Bn, 1, H, C // H).permute(0, 2, 3, 1)
    attn = torch.softmax((q @ k.transpose(-2, -1)) * att.scale, dim=-1)
    return att.proj((attn @ v).transpose(1, 2).reshape(Bn, 1, C)).squeeze(1)


def test_channel_attention_matches_the_official_formula():
    torch.manual_seed(0)
    att = ChannelAttention(64, 8)
    x1, x2 = torch.randn(5, 64), torch.randn(5, 64)
    torch.testing.assert_close(att(x1, x2), official_channel_attention(att, x1, x2), rtol=1e-6, atol=1e-6)
    # It is not the single-token shortcut (softmax over one key = 1 would give proj(v(x2))).
    assert not torch.allclose(att(x1, x2), att.proj(att.v(x2)), atol=1e-3)


def test_sinusoidal_embedding_layout():
    t = torch.tensor([0.0, 1.0, 500.0])
    e = sinusoidal_embedding(t, 8)
    assert e.shape == (3, 8)
    torch.testing.assert_close(e[0], torch.tensor([1.0] * 4 + [0.0] * 4))  # cos first, then sin
    freqs = 10000.0 ** (-torch.arange(4) / 4)
    torch.testing.assert_close(e[2], torch.cat([(500 * freqs).cos(), (500 * freqs).sin()]))
    torch.testing.assert_close(sinusoidal_embedding(torch.tensor([7]), 8), sinusoidal_embedding(torch.tensor([7.0]), 8))


def test_timestep_embedding_stays_float32_under_bfloat16_autocast(net):
    """The sinusoid's arguments reach ~1000 rad: rounded to bfloat16 they scramble cos and sin (errors ~1); the
    network computes them in float32 whatever the condition's dtype, so autocast only rounds the linear layer."""
    rgb, points = make_inputs()
    t = torch.tensor([500, 999, 1])
    with torch.no_grad():
        cond = net.encode(rgb, points)
        want = net.time_embed(t.float())
        with torch.autocast("cpu", dtype=torch.bfloat16):
            half = Condition(cond.rgb.bfloat16(), cond.points.bfloat16(), cond.centroid)
            got = net.condition_vector(t, half)[:, : net.config.time_dim]
    assert got.dtype == torch.bfloat16
    assert float((got.float() - want).abs().max()) < 0.05
