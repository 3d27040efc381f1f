"""Checkpoints: atomic, weights_only, exact optimiser/scheduler/RNG round trip, clear errors."""

from __future__ import annotations

import os
import pickle
import re

import pytest
import torch

from monodiff9d.io import atomic_torch_save, safe_torch_load
from monodiff9d.training.checkpoint import load_training_checkpoint, save_training_checkpoint, set_rng_state


def _setup():
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.SiLU(), torch.nn.Linear(8, 2))
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    sched = torch.optim.lr_scheduler.CyclicLR(opt, base_lr=1e-6, max_lr=1e-4, step_size_up=5, cycle_momentum=False)
    return model, opt, sched


def _train(model, opt, sched, steps, gen):
    losses = []
    for _ in range(steps):
        x = torch.randn(16, 4, generator=gen)
        loss = model(x).pow(2).mean() + 0.01 * torch.randn((), generator=gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(loss.item())
    return losses


def test_resume_is_exact(tmp_path):
    model, opt, sched = _setup()
    gen = torch.Generator().manual_seed(1)
    full = _train(model, opt, sched, 12, gen)

    model, opt, sched = _setup()
    gen = torch.Generator().manual_seed(1)
    first = _train(model, opt, sched, 7, gen)
    path = save_training_checkpoint(
        tmp_path / "ck.pt",
        format="test-train-v1",
        model=model,
        optimizer=opt,
        scheduler=sched,
        step=7,
        config={"a": 1},
        generators={"g": gen},
    )
    model2, opt2, sched2 = _setup()
    ck = load_training_checkpoint(path, "test-train-v1")
    model2.load_state_dict(ck["model"])
    opt2.load_state_dict(ck["optimizer"])
    sched2.load_state_dict(ck["scheduler"])
    gen2 = torch.Generator()
    gen2.set_state(ck["generators"]["g"])
    set_rng_state(ck["rng"])
    rest = _train(model2, opt2, sched2, 5, gen2)
    assert ck["step"] == 7 and ck["config"] == {"a": 1}
    assert first + rest == full


def test_wrong_format_is_refused(tmp_path):
    torch.save({"something": 1}, tmp_path / "other.pt")
    with pytest.raises(
        ValueError, match=r"other\.pt: not a checkpoint of this training run \(expected format 'a-v1', "
    ):
        load_training_checkpoint(tmp_path / "other.pt", "a-v1")
    model, opt, sched = _setup()
    kw = dict(model=model, optimizer=opt, scheduler=sched, step=0, config={})
    save_training_checkpoint(tmp_path / "b.pt", format="b-v1", **kw)
    with pytest.raises(ValueError, match=r"b\.pt: not a checkpoint of this training run .*got 'b-v1'"):
        load_training_checkpoint(tmp_path / "b.pt", "a-v1")
    with pytest.raises(ValueError, match=r"b\.pt: format 'b-v1': made before the change"):
        load_training_checkpoint(tmp_path / "b.pt", "a-v1", old_formats={"b-v1": "made before the change"})
    torch.save({"format": "a-v1", "model": {}}, tmp_path / "damaged.pt")
    with pytest.raises(ValueError, match=r"damaged\.pt: a damaged checkpoint \(no 'optimizer'\)"):
        load_training_checkpoint(tmp_path / "damaged.pt", "a-v1")


class _Evil:
    def __reduce__(self):
        return (print, ("executed",))


def test_unsafe_checkpoint_is_refused(tmp_path):
    f = tmp_path / "evil.pt"
    torch.save({"x": _Evil()}, f)
    message = (
        "evil.pt: not a checkpoint that loads safely (refused by torch.load(weights_only=True), nothing in it was "
        "run: Unsupported global: GLOBAL print was not an allowed global by default.)"
    )
    with pytest.raises(ValueError, match=re.escape(message)):
        safe_torch_load(f)
    with pytest.raises(FileNotFoundError, match=r"missing\.pt"):
        safe_torch_load(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(pickle.dumps([1, 2])[:3])
    with pytest.raises(ValueError, match=r"junk\.pt"):
        safe_torch_load(tmp_path / "junk.pt")


def test_atomic_write_leaves_no_temporary(tmp_path):
    model, opt, sched = _setup()
    save_training_checkpoint(
        tmp_path / "c.pt", format="test-train-v1", model=model, optimizer=opt, scheduler=sched, step=0, config={}
    )
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]


def test_atomic_torch_save_keeps_the_old_file_on_failure_and_normal_permissions(tmp_path):
    target = tmp_path / "w.pt"
    old = os.umask(0o022)
    try:
        assert atomic_torch_save({"a": torch.ones(2)}, target) == target
    finally:
        os.umask(old)
    assert target.stat().st_mode & 0o777 == 0o644
    with pytest.raises((pickle.PicklingError, AttributeError, TypeError)):
        atomic_torch_save({"f": lambda: 0}, target)  # not picklable: torch.save fails part-way
    torch.testing.assert_close(safe_torch_load(target)["a"], torch.ones(2))
    assert [p.name for p in tmp_path.iterdir()] == ["w.pt"]
