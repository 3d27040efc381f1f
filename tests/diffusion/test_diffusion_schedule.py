"""DiffusionConfig, presets and the diffusers schedulers built from them."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from diffusers import DDIMScheduler, DDPMScheduler

from monodiff9d.diffusion import (
    PRESETS,
    DiffusionConfig,
    alphas_cumprod,
    make_sampling_scheduler,
    make_train_scheduler,
    preset,
)
from monodiff9d.diffusion import config as config_module
from monodiff9d.diffusion import loss as loss_module
from monodiff9d.diffusion import sampling as sampling_module
from monodiff9d.diffusion import schedule as schedule_module
from monodiff9d.diffusion.config import MAX_HYPOTHESES, check_num_hypotheses


def test_paper_preset_is_official_behaviour():
    cfg = preset("paper")
    assert (cfg.beta_schedule, cfg.timestep_spacing, cfg.sampling_steps) == ("linear", "leading", 2)
    assert cfg.clip_sample and cfg.clip_sample_range == 1.0 and cfg.set_alpha_to_one
    assert not cfg.project_rotation and cfg.loss == "official" and cfg.num_hypotheses == 1
    assert cfg.num_train_timesteps == 1000 and cfg.eta == 0.0


def test_presets_are_frozen_data():
    assert set(PRESETS) >= {"paper", "paper_cosine", "improved"}
    with pytest.raises(dataclasses.FrozenInstanceError):
        PRESETS["paper"].sampling_steps = 5  # type: ignore[misc]
    with pytest.raises(TypeError):
        PRESETS["new"] = DiffusionConfig()  # type: ignore[index]
    assert preset("paper", sampling_steps=4).sampling_steps == 4
    assert preset("paper").sampling_steps == 2
    assert preset("improved").timestep_spacing == "trailing" and preset("improved").project_rotation
    assert preset("paper_cosine").beta_schedule == "squaredcos_cap_v2"
    with pytest.raises(ValueError, match=r"unknown diffusion preset 'nope'.*paper"):
        preset("nope")


@pytest.mark.parametrize(
    "bad",
    [
        {"beta_schedule": "cosine"},
        {"timestep_spacing": "linspace"},
        {"loss": "l1"},
        {"aggregate_translation": "mode"},
        {"sampling_steps": 0},
        {"sampling_steps": 1001},
        {"num_hypotheses": 0},
        {"beta_start": 0.1, "beta_end": 0.01},
        {"clip_sample_range": 0.0},
        {"eta": -1.0},
    ],
)
def test_config_validation(bad):
    with pytest.raises(ValueError):
        DiffusionConfig(**bad)


def test_steps_and_hypotheses_have_one_bound_each():
    """S in [1, T] and K in [1, MAX_HYPOTHESES], the same check (and message) for the config, the scheduler and the
    sampler; 2.5 or True is not a number of steps."""
    cfg = DiffusionConfig()
    assert cfg.check_steps(1000) == 1000 and check_num_hypotheses(MAX_HYPOTHESES) == MAX_HYPOTHESES == 256
    steps = r"expected an integer in \[1, 1000\], got 1001 \(at most the 1000 timesteps the diffusion was trained"
    with pytest.raises(ValueError, match="DiffusionConfig.sampling_steps: " + steps):
        DiffusionConfig(sampling_steps=1001)
    with pytest.raises(ValueError, match="num_steps: " + steps):
        make_sampling_scheduler(cfg, num_steps=1001)
    with pytest.raises(ValueError, match=r"num_steps: expected an integer, got 2\.5"):
        make_sampling_scheduler(cfg, num_steps=2.5)
    with pytest.raises(ValueError, match=r"--steps: expected an integer in \[1, 1000\], got 0$"):
        cfg.check_steps(0, "--steps")
    hyps = r"expected an integer in \[1, 256\], got 257 \(at most 256: all hypotheses of all objects"
    with pytest.raises(ValueError, match="DiffusionConfig.num_hypotheses: " + hyps):
        DiffusionConfig(num_hypotheses=257)
    with pytest.raises(ValueError, match="--hypotheses: expected an integer, got True"):
        check_num_hypotheses(True, "--hypotheses")


def test_leading_spacing_official_timesteps():
    s = make_sampling_scheduler(DiffusionConfig())
    assert isinstance(s, DDIMScheduler)
    assert s.timesteps.tolist() == [500, 0] and s.timesteps.dtype == torch.int64
    assert float(s.final_alpha_cumprod) == 1.0


def test_trailing_spacing_starts_at_999():
    s = make_sampling_scheduler(DiffusionConfig(timestep_spacing="trailing"))
    assert s.timesteps.tolist() == [999, 499]
    s4 = make_sampling_scheduler(DiffusionConfig(timestep_spacing="trailing"), num_steps=4)
    assert s4.timesteps.tolist() == [999, 749, 499, 249]


@pytest.mark.parametrize("steps", [1, 2, 5, 10, 50])
def test_sampling_steps_configurable(steps):
    s = make_sampling_scheduler(DiffusionConfig(sampling_steps=steps))
    assert len(s.timesteps) == steps
    assert s.timesteps.tolist() == list(range(0, 1000, 1000 // steps))[::-1]
    assert make_sampling_scheduler(DiffusionConfig(), num_steps=steps).timesteps.tolist() == s.timesteps.tolist()
    with pytest.raises(ValueError):
        make_sampling_scheduler(DiffusionConfig(), num_steps=0)


def test_schedulers_are_fresh_objects():
    cfg = DiffusionConfig()
    a, b = make_sampling_scheduler(cfg, 2), make_sampling_scheduler(cfg, 2)
    assert a is not b
    a.set_timesteps(10)
    assert b.timesteps.tolist() == [500, 0]
    assert make_train_scheduler(cfg) is not make_train_scheduler(cfg)
    assert isinstance(make_train_scheduler(cfg), DDPMScheduler)


def test_no_module_level_schedulers():
    for mod in (config_module, schedule_module, loss_module, sampling_module):
        for name, value in vars(mod).items():
            assert not isinstance(value, DDIMScheduler | DDPMScheduler | torch.Generator), f"{mod.__name__}.{name}"


def test_linear_alphas_values():
    a = alphas_cumprod(DiffusionConfig())
    assert a.shape == (1000,) and a.dtype == torch.float32
    expected = torch.cumprod(1 - torch.linspace(1e-4, 0.02, 1000, dtype=torch.float32), 0)
    torch.testing.assert_close(a, expected, atol=0, rtol=0)
    assert a[500].item() == pytest.approx(0.077796653, rel=1e-6)


def test_cosine_schedule():
    cfg = DiffusionConfig(beta_schedule="squaredcos_cap_v2")
    a = alphas_cumprod(cfg)
    assert a.shape == (1000,)
    assert torch.all(a[1:] < a[:-1]) and torch.all((a > 0) & (a < 1))

    # The cosine alpha-bar of Nichol & Dhariwal: f(t) / f(0), f(t) = cos²((t/T + s) / (1 + s) · π/2), s = 0.008.
    def f(t: float) -> float:
        return math.cos((t / 1000 + 0.008) / 1.008 * math.pi / 2) ** 2

    for t in (0, 100, 500, 900):
        assert a[t].item() == pytest.approx(f(t + 1) / f(0), rel=1e-4)
    assert not torch.allclose(a, alphas_cumprod(DiffusionConfig()))
    s = make_sampling_scheduler(cfg)
    assert s.timesteps.tolist() == [500, 0]
    torch.testing.assert_close(s.alphas_cumprod, a)
