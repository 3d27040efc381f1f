"""LR schedule, step-indexed sharded sampling and the YAML config."""

from __future__ import annotations

import itertools

import pytest
import torch

from monodiff9d.data.loaders import MixedBatchSampler
from monodiff9d.training.loop import StepBatchSampler
from monodiff9d.training.lr import cyclic_lr, make_lr_scheduler
from monodiff9d.training.pose import OptimConfig, PoseTrainConfig


def test_cyclic_lr_equals_torch_cyclic_lr():
    cfg = OptimConfig(lr_min=1e-6, lr_max=1e-4, step_size=7)
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.Adam([p], lr=1e-4)
    ref = torch.optim.lr_scheduler.CyclicLR(opt, base_lr=1e-6, max_lr=1e-4, step_size_up=7, cycle_momentum=False)
    for step in range(40):
        assert cyclic_lr(step, cfg) == pytest.approx(ref.get_last_lr()[0], rel=1e-12, abs=1e-18)
        opt.step()
        ref.step()


def test_known_values_and_official_restart():
    cfg = OptimConfig(lr_min=1e-6, lr_max=1e-4, step_size=20_000)
    assert cyclic_lr(0, cfg) == pytest.approx(1e-6)
    assert cyclic_lr(20_000, cfg) == pytest.approx(1e-4)
    assert cyclic_lr(40_000, cfg) == pytest.approx(1e-6)
    off = OptimConfig(lr_min=1e-6, lr_max=1e-4, step_size=10_000, restart_every=200_000)
    assert cyclic_lr(210_000, off) == pytest.approx(0.8 * 1e-4)
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.Adam([p], lr=1.0)
    sched = make_lr_scheduler(opt, cfg)
    for _ in range(20_000 // 2):
        opt.step()
        sched.step()
    assert sched.get_last_lr()[0] == pytest.approx(cyclic_lr(10_000, cfg))


def test_step_sampler_reproduces_the_epoch_sampler_and_shards():
    base = MixedBatchSampler([10, 7], [3, 2], batches_per_epoch=4, seed=5)
    epochs = []
    for e in range(3):
        base.set_epoch(e)
        epochs.extend(list(base))
    single = list(StepBatchSampler(base.global_batch, 0, 12))
    assert single == epochs
    # Resuming at step 5 gives the same batches as the uninterrupted sequence.
    assert list(StepBatchSampler(base.global_batch, 5, 12)) == epochs[5:]
    # Two ranks: disjoint, interleaved shards of the same global sequence.
    r0 = list(StepBatchSampler(base.global_batch, 0, 6, 0, 2))
    r1 = list(StepBatchSampler(base.global_batch, 0, 6, 1, 2))
    assert list(itertools.chain.from_iterable(zip(r0, r1, strict=True))) == epochs
    with pytest.raises(ValueError, match="rank 2 outside world size 2"):
        StepBatchSampler(base.global_batch, 0, 1, 2, 2)
    with pytest.raises(ValueError, match="0 <= start_step <= end_step"):
        StepBatchSampler(base.global_batch, 5, 4)


def test_yaml_config_with_presets_and_overrides(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text(
        "model: {preset: compact, depth: 5}\ndiffusion: {preset: paper, sampling_steps: 4}\n"
        "data: {synthetic_root: x, batch_sizes: [8]}\noptim: {lr_max: 1.0e-3}\nmax_steps: 10\n"
    )
    cfg = PoseTrainConfig.load(f, {"optim.lr_min": 1e-5, "seed": 3})
    assert cfg.model.depth == 5 and cfg.model.rgb_backbone == "tiny_cnn"
    assert cfg.diffusion.sampling_steps == 4 and cfg.diffusion.timestep_spacing == "leading"
    assert cfg.data.batch_sizes == (8,) and cfg.optim.lr_max == 1e-3 and cfg.optim.lr_min == 1e-5
    assert cfg.seed == 3 and cfg.max_steps == 10
    assert PoseTrainConfig.from_dict(cfg.to_dict() | {"model": {"preset": "compact", "depth": 5}}).model == cfg.model


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("nonsense: 1\n", "unknown top-level key"),
        ("optim: {lr_min: 1.0, lr_max: 0.1}\n", "lr_min <= lr_max"),
        ("data: {augment: wild}\n", "data.augment"),
        ("model: {preset: huge}\n", "unknown model preset"),
        ("diffusion: {preset: huge}\n", "unknown diffusion preset"),
        ("data: {bogus: 1}\n", "unknown data key"),
        ("- a\n- b\n", "expected a mapping"),
        ("a: [\n", "not valid YAML"),
    ],
)
def test_bad_configs_name_the_file(tmp_path, text, message):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ValueError, match=message) as e:
        PoseTrainConfig.load(f)
    assert "bad.yaml" in str(e.value)


def test_missing_config_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such config file"):
        PoseTrainConfig.load(tmp_path / "none.yaml")
