"""DDIM sampling with real tiny networks: steps, spacing, projection, hypotheses, seeding, aggregation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch
from torch import nn

from monodiff9d.diffusion import (
    DiffusionConfig,
    denoise,
    expand_condition,
    make_sampling_scheduler,
    preset,
    sample_poses,
)
from monodiff9d.geometry import random_rotations, rotation_about_y
from monodiff9d.model.pose import pack_pose


@dataclass
class Cond:
    """A stand-in for the network's Condition: per-object features and the point centroid."""

    feat: torch.Tensor  # (B, C)
    centroid: torch.Tensor  # (B, 3)
    name: str = "cond"


class TinyEpsNet(nn.Module):
    """A real (tiny) epsilon predictor, ``Linear([x_t, t / T, feat]) -> eps``, that counts its calls."""

    def __init__(self, cond_dim: int = 4, with_expand: bool = True) -> None:
        super().__init__()
        gen = torch.Generator().manual_seed(0)
        self.lin = nn.Linear(15 + 1 + cond_dim, 15)
        with torch.no_grad():
            self.lin.weight.copy_(torch.randn(self.lin.weight.shape, generator=gen) * 0.5)
            self.lin.bias.copy_(torch.randn(15, generator=gen) * 0.1)
        self.calls: list[tuple[int, tuple[int, ...]]] = []
        self.expand_calls = 0
        if not with_expand:
            self.expand = None  # type: ignore[assignment]

    def expand(self, cond: Cond, k: int) -> Cond:
        self.expand_calls += 1
        return Cond(cond.feat.repeat_interleave(k, 0), cond.centroid.repeat_interleave(k, 0), cond.name)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, cond: Cond) -> torch.Tensor:
        assert t.dtype == torch.int64 and t.shape == (x_t.shape[0],) and cond.feat.shape[0] == x_t.shape[0]
        self.calls.append((int(t[0]), tuple(x_t.shape)))
        return self.lin(torch.cat([x_t, t.to(x_t.dtype)[:, None] / 1000.0, cond.feat], dim=-1))


class OracleEpsNet(nn.Module):
    """The exact epsilon for a known clean pose: ``eps = (x_t - sqrt(a_t) x0*) / sqrt(1 - a_t)``.

    With it, DDIM must return ``x0*`` for every spacing and step count (the x0 prediction is exact).
    """

    def __init__(self, x0: torch.Tensor, alphas_cumprod: torch.Tensor, k: int) -> None:
        super().__init__()
        self.register_buffer("x0", x0.repeat_interleave(k, 0))
        self.register_buffer("a", alphas_cumprod.clone())  # float32, as the scheduler holds it

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, cond: object) -> torch.Tensor:
        # The square roots in float32 as the scheduler takes them: 1/sqrt(a_999) ~ 160 amplifies any mismatch.
        a = self.a[t][:, None]
        return (x_t - a.sqrt().to(x_t.dtype) * self.x0) / (1 - a).sqrt().to(x_t.dtype)


def make_cond(B: int = 3, dtype=torch.float32) -> Cond:
    g = torch.Generator().manual_seed(11)
    return Cond(torch.randn(B, 4, generator=g, dtype=dtype), torch.tensor([0.05, -0.02, 0.6], dtype=dtype).repeat(B, 1))


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def assert_so3(R: torch.Tensor, atol: float = 1e-5) -> None:
    eye = torch.eye(3, dtype=R.dtype).expand(R.shape)
    torch.testing.assert_close(R @ R.transpose(-1, -2), eye, atol=atol, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(R.shape[:-2], dtype=R.dtype), atol=atol, rtol=0)


def test_paper_sampling_shapes_and_timesteps():
    net, cond = TinyEpsNet(), make_cond(3)
    out = sample_poses(net, cond, None, preset("paper"), gen())
    assert [c[0] for c in net.calls] == [500, 0]
    assert out.timesteps.tolist() == [500, 0]
    assert out.hypotheses.shape == (3, 1, 15)
    assert out.size.shape == (3, 3) and out.translation.shape == (3, 3) and out.rotation.shape == (3, 3, 3)
    assert out.translation_std.shape == out.size_std.shape == out.rotation_spread_deg.shape == (3,)
    # paper preset: raw rotation and translation = final x0 + centroid, clipped to [-1, 1]
    torch.testing.assert_close(out.rotation, out.hypotheses[:, 0, 6:].reshape(3, 3, 3), atol=0, rtol=0)
    torch.testing.assert_close(out.translation, out.hypotheses[:, 0, 3:6] + cond.centroid, atol=0, rtol=0)
    assert out.hypotheses.abs().max() <= 1.0
    assert torch.linalg.det(out.rotation).sub(1).abs().max() > 1e-3  # not a rotation: never projected


def test_project_rotation_gives_proper_rotations():
    cfg = preset("paper", project_rotation=True)
    out = sample_poses(TinyEpsNet(), make_cond(5), None, cfg, gen(1))
    assert_so3(out.rotation)
    assert_so3(out.hypothesis_rotation())
    raw = sample_poses(TinyEpsNet(), make_cond(5), None, preset("paper"), gen(1))
    torch.testing.assert_close(out.hypotheses, raw.hypotheses, atol=0, rtol=0)  # projection is post-processing


def test_trailing_spacing_and_step_count():
    net = TinyEpsNet()
    out = sample_poses(net, make_cond(2), None, DiffusionConfig(timestep_spacing="trailing", sampling_steps=4), gen())
    assert [c[0] for c in net.calls] == [999, 749, 499, 249]
    assert out.timesteps.tolist() == [999, 749, 499, 249]
    net = TinyEpsNet()
    sample_poses(net, make_cond(2), None, DiffusionConfig(sampling_steps=7), gen())
    assert len(net.calls) == 7


@pytest.mark.parametrize("spacing", ["leading", "trailing"])
@pytest.mark.parametrize("steps", [1, 2, 5])
@pytest.mark.parametrize("schedule", ["linear", "squaredcos_cap_v2"])
def test_oracle_network_recovers_pose(spacing, steps, schedule):
    cfg = DiffusionConfig(beta_schedule=schedule, timestep_spacing=spacing, sampling_steps=steps, num_hypotheses=3)
    sched = make_sampling_scheduler(cfg)
    B = 4
    rng = np.random.default_rng(0)
    R = torch.as_tensor(random_rotations(B, rng), dtype=torch.float64)
    size = torch.tensor([[0.1, 0.2, 0.15]], dtype=torch.float64).repeat(B, 1)
    t_rel = torch.tensor([[0.01, -0.02, 0.03]], dtype=torch.float64).repeat(B, 1)
    centroid = torch.tensor([[0.1, 0.0, 0.7]], dtype=torch.float64).repeat(B, 1)
    net = OracleEpsNet(pack_pose(size, t_rel, R), sched.alphas_cumprod, cfg.num_hypotheses)
    out = sample_poses(net, None, sched, cfg, gen(3), centroid=centroid)
    torch.testing.assert_close(out.size, size, atol=1e-6, rtol=0)
    torch.testing.assert_close(out.translation, t_rel + centroid, atol=1e-6, rtol=0)
    torch.testing.assert_close(out.rotation, R, atol=1e-6, rtol=0)
    assert torch.all(out.translation_std < 1e-6) and torch.all(out.rotation_spread_deg < 1e-4)


def test_multi_hypothesis_one_batched_call_per_step():
    B, K = 3, 6
    net, cond = TinyEpsNet(), make_cond(B)
    out = sample_poses(net, cond, None, preset("improved", num_hypotheses=K), gen())
    assert net.calls == [(999, (B * K, 15)), (499, (B * K, 15))]
    assert net.expand_calls == 1
    assert out.hypotheses.shape == (B, K, 15) and out.num_hypotheses == K
    assert torch.all(out.translation_std > 0) and torch.all(out.rotation_spread_deg > 0)
    assert_so3(out.rotation)
    # aggregates: median translation and size of the hypotheses, centroid added back
    torch.testing.assert_close(out.translation, out.hypothesis_translation().quantile(0.5, dim=1))
    torch.testing.assert_close(out.size, out.hypothesis_size().quantile(0.5, dim=1))


def test_hypotheses_are_independent_per_object():
    """Hypothesis k of object b sees object b's condition: equal to running object b alone with that noise."""
    B, K = 2, 4
    cond = make_cond(B)
    noise = torch.randn(B, K, 15, generator=gen(5))
    cfg = DiffusionConfig(num_hypotheses=K, aggregate_translation="mean")
    out = sample_poses(TinyEpsNet(), cond, None, cfg, noise=noise)
    for b in range(B):
        single = Cond(cond.feat[b : b + 1].repeat(K, 1), cond.centroid[b : b + 1].repeat(K, 1))
        ref = sample_poses(TinyEpsNet(), single, None, DiffusionConfig(), noise=noise[b][:, None, :])
        torch.testing.assert_close(out.hypotheses[b], ref.hypotheses[:, 0], atol=1e-6, rtol=0)
    torch.testing.assert_close(out.translation, out.hypothesis_translation().mean(dim=1))


def test_expand_fallback_for_conditions_without_expand():
    B, K = 2, 3
    cond = make_cond(B)
    a = sample_poses(TinyEpsNet(), cond, None, DiffusionConfig(num_hypotheses=K), gen(2))
    net = TinyEpsNet(with_expand=False)
    b = sample_poses(net, cond, None, DiffusionConfig(num_hypotheses=K), gen(2))
    torch.testing.assert_close(a.hypotheses, b.hypotheses, atol=0, rtol=0)
    assert torch.equal(expand_condition(None, torch.arange(2), 2), torch.tensor([0, 0, 1, 1]))
    assert expand_condition(None, {"x": torch.arange(2)}, 2)["x"].tolist() == [0, 0, 1, 1]
    with pytest.raises(TypeError):
        expand_condition(None, object(), 2)


def test_reproducible_by_seed():
    cfg = preset("improved", num_hypotheses=4)
    a = sample_poses(TinyEpsNet(), make_cond(3), None, cfg, gen(42))
    b = sample_poses(TinyEpsNet(), make_cond(3), None, cfg, gen(42))
    c = sample_poses(TinyEpsNet(), make_cond(3), None, cfg, gen(43))
    for field in ("hypotheses", "size", "translation", "rotation", "translation_std", "rotation_spread_deg"):
        assert torch.equal(getattr(a, field), getattr(b, field)), field
    assert not torch.equal(a.hypotheses, c.hypotheses)


def test_explicit_noise_matches_generator():
    B, K = 3, 2
    cfg = DiffusionConfig(num_hypotheses=K)
    drawn = sample_poses(TinyEpsNet(), make_cond(B), None, cfg, gen(9))
    noise = torch.randn((B, K, 15), generator=gen(9))
    given = sample_poses(TinyEpsNet(), make_cond(B), None, cfg, noise=noise)
    torch.testing.assert_close(drawn.hypotheses, given.hypotheses, atol=0, rtol=0)
    with pytest.raises(ValueError):
        sample_poses(TinyEpsNet(), make_cond(B), None, cfg, noise=noise[:, :1])
    with pytest.raises(ValueError):
        sample_poses(TinyEpsNet(), make_cond(B), None, cfg)  # neither generator nor noise


def test_hypotheses_are_bounded_before_anything_is_drawn():
    """K = 200000 would expand every condition 200000 times: refused up front, naming num_hypotheses."""
    with pytest.raises(ValueError, match=r"num_hypotheses: expected an integer in \[1, 256\], got 200000"):
        sample_poses(TinyEpsNet(), make_cond(2), None, DiffusionConfig(), gen(0), num_hypotheses=200_000)
    with pytest.raises(ValueError, match=r"num_hypotheses: expected an integer, got 2\.5"):
        sample_poses(TinyEpsNet(), make_cond(2), None, DiffusionConfig(), gen(0), num_hypotheses=2.5)
    out = sample_poses(TinyEpsNet(), make_cond(2), None, DiffusionConfig(), gen(0), num_hypotheses=256)
    assert out.num_hypotheses == 256


def test_centroid_from_condition_or_argument():
    cond = make_cond(2)
    a = sample_poses(TinyEpsNet(), cond, None, DiffusionConfig(), gen(0))
    shift = torch.tensor([[1.0, 2.0, 3.0]]).repeat(2, 1)
    b = sample_poses(TinyEpsNet(), cond, None, DiffusionConfig(), gen(0), centroid=cond.centroid + shift)
    torch.testing.assert_close(b.translation, a.translation + shift)
    torch.testing.assert_close(b.hypotheses, a.hypotheses)
    with pytest.raises(ValueError, match="centroid"):
        sample_poses(TinyEpsNet(), cond.feat, None, DiffusionConfig(), gen(0))


def test_follows_input_dtype():
    out = sample_poses(
        TinyEpsNet().double(), make_cond(2, torch.float64), None, DiffusionConfig(num_hypotheses=2), gen()
    )
    assert out.hypotheses.dtype == out.translation.dtype == out.rotation.dtype == torch.float64


def test_symmetric_objects_aggregate_y_axes():
    B, K = 3, 5
    cats = torch.tensor([1, 3, 6])  # bottle (symmetric), camera, mug with hidden handle
    hv = torch.tensor([True, True, False])
    out = sample_poses(TinyEpsNet(), make_cond(B), None, preset("improved", num_hypotheses=K), gen(4), categories=cats,
                       handle_visible=hv)  # fmt: skip
    assert out.symmetric.tolist() == [True, False, True]
    Rh = out.hypothesis_rotation()
    y = Rh[..., :, 1].mean(dim=1)
    for b in (0, 2):
        torch.testing.assert_close(out.rotation[b, :, 1], y[b] / y[b].norm(), atol=1e-5, rtol=0)
    off = preset("improved", num_hypotheses=K, symmetric_aggregation=False)
    plain = sample_poses(TinyEpsNet(), make_cond(B), None, off, gen(4), categories=cats, handle_visible=hv)
    assert plain.symmetric.tolist() == [False, False, False]
    torch.testing.assert_close(plain.rotation[1], out.rotation[1])


def test_symmetric_aggregate_ignores_hypothesis_turns_end_to_end():
    """Hypotheses that differ only by turns about y: zero symmetric spread, nonzero geodesic spread."""
    K = 6
    rng = np.random.default_rng(8)
    R0 = random_rotations(1, rng)[0]
    Rk = torch.as_tensor(R0 @ rotation_about_y(np.linspace(0, 2.5, K)), dtype=torch.float64)  # (K, 3, 3)
    x0 = pack_pose(torch.full((K, 3), 0.1, dtype=torch.float64), torch.zeros(K, 3, dtype=torch.float64), Rk)
    cfg = DiffusionConfig(num_hypotheses=K, timestep_spacing="trailing")
    sched = make_sampling_scheduler(cfg)

    class PerHypothesisOracle(OracleEpsNet):
        def __init__(self) -> None:
            super().__init__(x0, sched.alphas_cumprod, 1)  # row k = hypothesis k of the single object

    centroid = torch.zeros(1, 3, dtype=torch.float64)
    sym = sample_poses(PerHypothesisOracle(), None, sched, cfg, gen(), centroid=centroid,
                       symmetric=torch.tensor([True]))  # fmt: skip
    asym = sample_poses(PerHypothesisOracle(), None, sched, cfg, gen(), centroid=centroid)
    assert sym.rotation_spread_deg[0] < 1e-4 and asym.rotation_spread_deg[0] > 10
    torch.testing.assert_close(sym.rotation[0, :, 1], torch.as_tensor(R0[:, 1]), atol=1e-6, rtol=0)


def test_denoise_plain_loop_and_scheduler_checks():
    cfg = DiffusionConfig(sampling_steps=3)
    sched = make_sampling_scheduler(cfg)
    net, cond = TinyEpsNet(), make_cond(2)
    x = torch.randn(2, 15, generator=gen(0))
    record: list = []
    y = denoise(net, x, cond, sched, record=record)
    assert [r.timestep for r in record] == [666, 333, 0]
    assert record[0].sample is x and torch.equal(record[-1].prev_sample, y)
    for r in record:
        assert r.pred_x0.abs().max() <= 1.0  # clip_sample
    from diffusers import DDIMScheduler

    with pytest.raises(ValueError, match="set_timesteps"):
        denoise(net, x, cond, DDIMScheduler())
    with pytest.raises(ValueError):
        denoise(net, x[:, :14], cond, sched)


def test_scheduler_argument_and_eta_noise_from_generator():
    cfg = DiffusionConfig(eta=1.0, sampling_steps=4)
    a = sample_poses(TinyEpsNet(), make_cond(2), None, cfg, gen(1))
    b = sample_poses(TinyEpsNet(), make_cond(2), None, cfg, gen(1))
    assert torch.equal(a.hypotheses, b.hypotheses)
    det = sample_poses(TinyEpsNet(), make_cond(2), None, cfg.replace(eta=0.0), gen(1))
    assert not torch.equal(a.hypotheses, det.hypotheses)
    sched = make_sampling_scheduler(cfg.replace(eta=0.0))
    via_sched = sample_poses(TinyEpsNet(), make_cond(2), sched, cfg.replace(eta=0.0), gen(1))
    assert torch.equal(via_sched.hypotheses, det.hypotheses)
    with pytest.raises(TypeError, match="scheduler must be a DDIM scheduler"):
        sample_poses(TinyEpsNet(), make_cond(2), cfg, DiffusionConfig(), gen(1))
    with pytest.raises(TypeError, match="config must be a DiffusionConfig"):
        sample_poses(TinyEpsNet(), make_cond(2), sched, None, gen(1))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_runs_on_the_inputs_device():
    from monodiff9d.diffusion import make_train_scheduler, noise_loss, training_targets

    dev = torch.device("cuda")
    net, cond = TinyEpsNet().to(dev), make_cond(3)
    cond = Cond(cond.feat.to(dev), cond.centroid.to(dev))
    g = torch.Generator(device=dev).manual_seed(0)
    cats = torch.tensor([1, 3, 6], device=dev)
    out = sample_poses(net, cond, None, preset("improved", num_hypotheses=4), g, categories=cats)
    assert out.rotation.device.type == out.translation.device.type == out.rotation_spread_deg.device.type == "cuda"
    sched = make_train_scheduler(DiffusionConfig())
    R = torch.eye(3, device=dev).repeat(3, 1, 1)
    tt = training_targets(sched, cond.centroid, cond.centroid, R, cond.centroid, g)
    assert tt.x_t.device.type == tt.timesteps.device.type == "cuda"
    assert noise_loss(net(tt.x_t, tt.timesteps, cond), tt.noise).device.type == "cuda"


def test_with_the_real_network_compact():
    """End to end with MonoDiff9DNet (compact preset): its Condition, its t handling, K hypotheses batched."""
    network = pytest.importorskip("monodiff9d.model.network")
    from monodiff9d.model.config import ModelConfig

    torch.manual_seed(0)  # module initialisation only
    net = network.MonoDiff9DNet(ModelConfig.preset("compact")).eval()
    g = gen(0)
    B, K = 2, 3
    rgb = torch.randn(B, 3, 64, 64, generator=g)
    points = torch.tensor([0.05, -0.02, 0.6]) + 0.05 * torch.rand(B, 128, 3, generator=g)
    batch_sizes: list[int] = []
    net.register_forward_pre_hook(lambda _m, args: batch_sizes.append(args[0].shape[0]))
    with torch.no_grad():
        cond = net.encode(rgb, points)
    out = sample_poses(net, cond, None, preset("improved", num_hypotheses=K), g, categories=torch.tensor([1, 5]))
    assert batch_sizes == [B * K, B * K]  # one batched call per DDIM step
    torch.testing.assert_close(out.centroid, points.mean(dim=1))
    assert out.hypotheses.shape == (B, K, 15) and torch.isfinite(out.hypotheses).all()
    assert_so3(out.rotation)


def test_unit_scale_is_divided_out_for_training_and_multiplied_back_after_sampling():
    from monodiff9d.diffusion.loss import training_targets
    from monodiff9d.diffusion.schedule import make_train_scheduler

    cfg = preset("x0", size_scale=0.1, translation_scale=0.05, clip_sample_range=10.0, project_rotation=False)
    assert preset("x0").prediction_type == "sample" and preset("x0").project_rotation
    g = torch.Generator().manual_seed(0)
    B = 5
    size = torch.rand(B, 3, generator=g, dtype=torch.float64) * 0.3 + 0.05
    t_rel = (torch.rand(B, 3, generator=g, dtype=torch.float64) - 0.5) * 0.1
    R = torch.from_numpy(random_rotations(B, np.random.default_rng(0)))
    centroid = torch.rand(B, 3, generator=g, dtype=torch.float64) + torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64)
    scale = cfg.pose_scale(dtype=torch.float64)
    x0_units = pack_pose(size, t_rel, R) / scale
    # Training: x0 in the diffused units is what is noised, and (x0 prediction) what the target is.
    tg = training_targets(make_train_scheduler(cfg), size, t_rel + centroid, R, centroid, g, scale=scale)
    torch.testing.assert_close(tg.target, x0_units)
    # Sampling with an oracle x0 network gives the metric pose back.
    out = sample_poses(lambda x, t, c: x0_units, None, None, cfg, g, centroid=centroid)
    torch.testing.assert_close(out.size, size)
    torch.testing.assert_close(out.translation, t_rel + centroid)
    torch.testing.assert_close(out.rotation, R)
    # The official unit scale changes nothing (parity).
    assert torch.equal(preset("paper").pose_scale(), torch.ones(15))
