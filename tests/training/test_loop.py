"""The one training harness (:mod:`monodiff9d.training.loop`), first on a toy task (a linear model on seeded data, so
every behaviour is checked in milliseconds), then on each of the three networks: bitwise-equal resume, TensorBoard,
the device check and DDP (two CPU ranks under torchrun)."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
import torch
from torch import nn

from monodiff9d.io import atomic_torch_save, safe_torch_load
from monodiff9d.training.config import RunConfig
from monodiff9d.training.interrupt import StopRequest, TrainingInterrupted
from monodiff9d.training.loop import CsvLog, StepBatchSampler, Trainer, TrainingTask, step_loader
from tiny_models import TINY_DEPTH_NET

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # see tests/conftest.py


# ---------------------------------------------------------------------------------------------------------------
# A toy task: y = w.x + noise, SGD with momentum, a decaying LR, a per-rank generator and the global RNG both used
# ---------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ToyConfig(RunConfig):
    tensorboard: bool = False
    log_every: int = 1
    ckpt_every: int = 3
    max_steps: int = 6
    width: int = 4
    lr: float = 0.05
    batch: int = 4
    nan_at: int | None = None  # the loss becomes NaN at this (1-based) step
    grad_clip_norm: float | None = None
    num_workers: int = 0


class ToyData(torch.utils.data.Dataset):
    """Sample ``k``: ``x`` drawn from a generator seeded by ``k``, ``y = x . w_true``."""

    def __init__(self, width: int) -> None:
        self.w = torch.arange(1.0, width + 1)

    def __len__(self) -> int:
        return 10**9

    def __getitem__(self, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.randn(len(self.w), generator=torch.Generator().manual_seed(int(k)))
        return x, (x * self.w).sum(0, keepdim=True)


def _stack(items):
    return torch.stack([x for x, _ in items]), torch.stack([y for _, y in items])


class ToyTask(TrainingTask):
    checkpoint_format: ClassVar[str] = "toy-train-v1"
    resume_sections: ClassVar[tuple[str, ...]] = ("width",)
    weights_name: ClassVar[str] = "toy.pt"
    loss_parts: ClassVar[tuple[str, ...]] = ("mse",)
    old_formats: ClassVar[dict[str, str]] = {"toy-train-v0": "an old toy checkpoint; start over"}

    def setup(self, info) -> None:
        super().setup(info)
        self.gen = torch.Generator().manual_seed(self.config.seed * 100 + info.rank)
        self.calls = 0

    def generators(self):
        return {"noise": self.gen}

    def build_network(self, pretrained: bool) -> nn.Module:
        return nn.Linear(self.config.width, 1)

    def make_optimizer(self, net):
        return torch.optim.SGD(net.parameters(), lr=self.config.lr, momentum=0.9)

    def make_lr_scheduler(self, optimizer):
        return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: 1.0 / (1.0 + 0.1 * s))

    def batches(self, start_step, generator):
        b = self.config.batch
        sampler = StepBatchSampler(
            lambda g: list(range(g * b, (g + 1) * b)),
            start_step,
            self.config.max_steps,
            self.info.rank,
            self.info.world_size,
        )
        return step_loader(
            ToyData(self.config.width),
            sampler,
            collate_fn=_stack,
            num_workers=self.config.num_workers,
            generator=generator,
        )

    def batch_size(self, batch) -> int:
        return len(batch[0])

    def loss(self, module, batch):
        self.calls += 1
        x, y = batch
        x = x + 0.01 * torch.randn(x.shape, generator=self.gen)  # the task's own stream
        mse = ((module(x) - y) ** 2).mean() * (1 + 0.01 * torch.rand(()))  # and the global RNG
        if self.config.nan_at is not None and self.calls == self.config.nan_at:
            mse = mse * float("nan")
        return mse, {"mse": float(mse.detach())}

    def evaluate(self, net):
        return {"weight_error": float((net.weight.detach()[0] - torch.arange(1.0, self.config.width + 1)).norm())}

    def export(self, net, path, provenance):
        return atomic_torch_save({"model": net.state_dict(), "provenance": dict(provenance)}, path)


def toy(tmp_path, name="run", **kw) -> ToyConfig:
    return ToyConfig(out_dir=str(tmp_path / name), **kw)


def _rows(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(path.open()))


def _without(rows, *keys):
    return [{k: v for k, v in r.items() if k not in keys} for r in rows]


# ---------------------------------------------------------------------------------------------------------------
# The harness on the toy task
# ---------------------------------------------------------------------------------------------------------------


def test_the_toy_task_learns(tmp_path):
    cfg = toy(tmp_path, max_steps=60, ckpt_every=60, val_every=60)
    logs = Trainer(ToyTask(cfg)).fit()
    assert logs[-1].loss < 0.05 * logs[0].loss
    (row,) = _rows(tmp_path / "run/val_log.csv")
    assert float(row["weight_error"]) < 0.5


def test_resume_is_bitwise_and_the_logs_read_as_one_run(tmp_path):
    full = Trainer(ToyTask(toy(tmp_path, "full", val_every=2))).fit()
    first = Trainer(ToyTask(toy(tmp_path, "part", val_every=2, max_steps=4))).fit()
    # an interrupted run may have logged rows past its last checkpoint (step 3): the resume drops them
    with (tmp_path / "part/train_log.csv").open("a") as f:
        f.write("5,9.9,9.9,9.9,9.9\ngarbage\n")
    resumed = Trainer(
        ToyTask(toy(tmp_path, "part", val_every=2)), resume=tmp_path / "part/checkpoints/step_00000003.pt"
    )
    assert resumed.step == 3
    rest = resumed.fit()
    assert [s.step for s in first[:3] + rest] == [s.step for s in full] == [1, 2, 3, 4, 5, 6]
    assert [s.loss for s in first[:3] + rest] == [s.loss for s in full]
    assert [s.lr for s in first[:3] + rest] == [s.lr for s in full]
    a = safe_torch_load(tmp_path / "full/checkpoints/last.pt")
    b = safe_torch_load(tmp_path / "part/checkpoints/last.pt")
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert a["optimizer"]["state"].keys() == b["optimizer"]["state"].keys()
    for i in a["optimizer"]["state"]:
        assert all(
            torch.equal(a["optimizer"]["state"][i][n], b["optimizer"]["state"][i][n])
            for n in a["optimizer"]["state"][i]
        )
    assert torch.equal(a["generators"]["noise_rank0"], b["generators"]["noise_rank0"])
    assert torch.equal(a["rng"]["torch"], b["rng"]["torch"])
    rate = "samples_per_s"
    assert _without(_rows(tmp_path / "part/train_log.csv"), rate) == _without(
        _rows(tmp_path / "full/train_log.csv"), rate
    )
    assert _rows(tmp_path / "part/val_log.csv") == _rows(tmp_path / "full/val_log.csv")
    assert [r["step"] for r in _rows(tmp_path / "full/val_log.csv")] == ["2", "4", "6"]


def test_checkpoints_hold_the_whole_run_and_the_weights_its_provenance(tmp_path):
    cfg = toy(tmp_path, ckpt_every=2, max_steps=5, seed=3)
    Trainer(ToyTask(cfg)).fit()
    names = sorted(p.name for p in (tmp_path / "run/checkpoints").iterdir())
    assert names == ["last.pt", "step_00000002.pt", "step_00000004.pt", "step_00000005.pt"]
    ck = safe_torch_load(tmp_path / "run/checkpoints/last.pt")
    assert ck["format"] == "toy-train-v1" and ck["step"] == 5 and ck["config"] == cfg.resolved().to_dict()
    assert set(ck) >= {"model", "optimizer", "scheduler", "rng", "generators", "extra", "provenance", "version"}
    assert ck["scheduler"]["last_epoch"] == 5 and list(ck["generators"]) == ["noise_rank0"]
    assert len(ck["extra"]["rng_per_rank"]) == 1 and ck["extra"]["train_seconds"] > 0
    prov = safe_torch_load(tmp_path / "run/toy.pt")["provenance"]
    assert prov["steps"] == 5 and prov["seed"] == 3 and prov["train_config"]["max_steps"] == 5
    assert prov["world_size"] == 1 and prov["device"] == "cpu" and "git_commit" in prov
    assert set(prov["versions"]) >= {"torch", "monodiff9d"}
    assert not list((tmp_path / "run").rglob("*.tmp"))


def test_a_run_trained_in_parts_records_each_part(tmp_path, monkeypatch):
    import monodiff9d.training.loop as loop

    Trainer(ToyTask(toy(tmp_path, max_steps=2, ckpt_every=1))).fit()
    ck2 = safe_torch_load(tmp_path / "run/checkpoints/step_00000002.pt")
    (part,) = ck2["provenance"]["parts"]
    assert (part["from_step"], part["to_step"], part["threads"]) == (0, 2, torch.get_num_threads())
    assert part["git_commit"] == ck2["provenance"]["git_commit"] and part["train_seconds"] >= 0
    # the next part: another process of other code (a later session's commit), from step 2 to 4
    old = "2000-01-01T00:00:00+0000"
    monkeypatch.setattr(loop, "code_provenance", lambda: {"git_commit": "f" * 40, "versions": {}, "saved_at": old})
    Trainer(ToyTask(toy(tmp_path, max_steps=4)), resume=tmp_path / "run/checkpoints/step_00000002.pt").fit()
    prov = safe_torch_load(tmp_path / "run/toy.pt")["provenance"]
    assert prov["saved_at"] > old  # when the file was written, not when the process read its code
    parts = prov["parts"]
    assert [(p["from_step"], p["to_step"]) for p in parts] == [(0, 2), (2, 4)]
    assert parts[0]["git_commit"] == part["git_commit"] and parts[1]["git_commit"] == "f" * 40
    # a checkpoint from before parts were recorded stands for one part of its own code
    del ck2["provenance"]["parts"]
    torch.save(ck2, tmp_path / "legacy.pt")
    t = Trainer(ToyTask(toy(tmp_path, "other", max_steps=3)), resume=tmp_path / "legacy.pt")
    t.fit()
    old, new = t.provenance()["parts"]
    assert (old["from_step"], old["to_step"], old["git_commit"]) == (0, 2, part["git_commit"])
    assert (new["from_step"], new["to_step"]) == (2, 3)


def test_a_stop_request_checkpoints_that_step_and_a_resume_finishes(tmp_path):
    class Stop:
        def __init__(self, stop, at):
            self.stop, self.at = stop, at

        def __call__(self, total, initial, **kw):
            self.n = initial
            return self

        def update(self, k):
            self.n += k
            if self.n == self.at:
                self.stop.request(signal.SIGTERM)

        def set_postfix(self, **kw):
            pass

        def close(self):
            pass

    stop = StopRequest()
    with pytest.raises(TrainingInterrupted) as e:
        Trainer(ToyTask(toy(tmp_path, ckpt_every=100)), progress=Stop(stop, 2)).fit(stop=stop)
    assert (e.value.step, e.value.signum, e.value.exit_code) == (2, signal.SIGTERM, 143)
    assert e.value.checkpoint == tmp_path / "run/checkpoints/step_00000002.pt" and e.value.checkpoint.is_file()
    assert not (tmp_path / "run/toy.pt").exists()  # an unfinished run has no weights file
    logs = Trainer(ToyTask(toy(tmp_path, ckpt_every=100)), resume=e.value.checkpoint).fit()
    assert [s.step for s in logs] == [3, 4, 5, 6] and (tmp_path / "run/toy.pt").is_file()


def test_a_nan_loss_stops_the_run_naming_the_step(tmp_path):
    with pytest.raises(FloatingPointError, match="loss is nan at step 4"):
        Trainer(ToyTask(toy(tmp_path, nan_at=4))).fit()
    assert safe_torch_load(tmp_path / "run/checkpoints/last.pt")["step"] == 3  # the last good checkpoint stays


def test_resume_refuses_what_is_not_this_run(tmp_path):
    Trainer(ToyTask(toy(tmp_path, max_steps=3))).fit()
    last = tmp_path / "run/checkpoints/last.pt"
    with pytest.raises(ValueError, match=r"last\.pt: the checkpoint's width config differs from this run's"):
        Trainer(ToyTask(toy(tmp_path, width=5)), resume=last)
    ck = safe_torch_load(last)
    for fmt, message in (
        (
            "other-v1",
            r"other\.pt: not a checkpoint of this training run \(expected format 'toy-train-v1', got 'other-v1'",
        ),
        ("toy-train-v0", r"other\.pt: format 'toy-train-v0': an old toy checkpoint; start over"),
    ):
        torch.save({**ck, "format": fmt}, tmp_path / "other.pt")
        with pytest.raises(ValueError, match=message):
            Trainer(ToyTask(toy(tmp_path)), resume=tmp_path / "other.pt")
    torch.save({**ck, "generators": {}}, tmp_path / "nogen.pt")
    with pytest.raises(ValueError, match=r"nogen\.pt: no noise-generator state for rank 0"):
        Trainer(ToyTask(toy(tmp_path)), resume=tmp_path / "nogen.pt")
    torch.save({**ck, "model": {"weight": torch.zeros(3)}}, tmp_path / "shape.pt")
    with pytest.raises(ValueError, match=r"shape\.pt: its weights or optimiser state do not fit"):
        Trainer(ToyTask(toy(tmp_path)), resume=tmp_path / "shape.pt")
    (tmp_path / "trunc.pt").write_bytes(last.read_bytes()[:100])
    with pytest.raises(ValueError, match=r"trunc\.pt: not a checkpoint that loads safely"):
        Trainer(ToyTask(toy(tmp_path)), resume=tmp_path / "trunc.pt")


def test_a_resumed_run_follows_its_own_schedule(tmp_path):
    """The LR of the first resumed step comes from this run's schedule, not from the checkpoint's optimiser."""
    Trainer(ToyTask(toy(tmp_path, max_steps=3))).fit()
    task = ToyTask(toy(tmp_path))
    task.make_lr_scheduler = lambda opt: torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 2.0)
    logs = Trainer(task, resume=tmp_path / "run/checkpoints/last.pt").fit()
    assert [s.lr for s in logs] == [2 * 0.05] * 3


def test_the_device_check_names_the_device(tmp_path):
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(ValueError, match=r"device: 'cuda' requested, but this machine has no CUDA device"):
        Trainer(ToyTask(toy(tmp_path, device="cuda")))
    with pytest.raises(ValueError, match=r"device: expected null .* got 'meta'"):
        toy(tmp_path, device="meta")
    assert not (tmp_path / "run").exists()


def test_tensorboard_gets_every_logged_scalar(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    Trainer(ToyTask(toy(tmp_path, tensorboard=True, val_every=3))).fit()
    acc = EventAccumulator(str(tmp_path / "run/tensorboard"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"train/loss", "train/lr", "train/samples_per_s", "train/mse", "val/weight_error"} <= tags
    assert [e.step for e in acc.Scalars("train/loss")] == [1, 2, 3, 4, 5, 6]
    assert [e.step for e in acc.Scalars("val/weight_error")] == [3, 6]


def test_csv_log_keeps_rows_up_to_the_checkpoint_and_flushes_each(tmp_path):
    path = tmp_path / "log.csv"
    log = CsvLog(path, ["step", "a"])
    for i in range(1, 5):
        log.write([i, i * 10])
        assert path.read_text().splitlines()[-1] == f"{i},{i * 10}"  # on disk before the next row
    log.close()
    with CsvLog(path, ["step", "a"], keep_until=2) as log:
        log.write([3, 33])
    assert path.read_text().splitlines() == ["step,a", "1,10", "2,20", "3,33"]


def test_workers_ignore_the_stop_signals(tmp_path):
    """A DataLoader worker of the harness survives a SIGTERM or SIGINT sent to the whole process group."""

    class Handlers(torch.utils.data.Dataset):
        def __len__(self):
            return 1

        def __getitem__(self, k):
            return (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT))

    loader = step_loader(
        Handlers(),
        StepBatchSampler(lambda g: [0], 0, 1),
        collate_fn=lambda b: b[0],
        num_workers=1,
        generator=torch.Generator(),
    )
    assert next(iter(loader)) == (signal.SIG_IGN, signal.SIG_IGN)


# ---------------------------------------------------------------------------------------------------------------
# The three networks on the harness: bitwise resume, TensorBoard, the device check
# ---------------------------------------------------------------------------------------------------------------


def _pose(root: Path, out: Path, **kw):
    from test_pose import tiny_config

    from monodiff9d.training.pose import PoseTraining

    return PoseTraining(tiny_config(root, out, **{"tensorboard": True, "ckpt_every": 2, "max_steps": 4, **kw}))


def _depth(root: Path, out: Path, **kw):
    from monodiff9d.perception.depth.trained import DepthNetConfig
    from monodiff9d.training.depth import DepthTrainConfig, DepthTraining

    net = DepthNetConfig(**TINY_DEPTH_NET, focal_px=57.75)
    base = dict(batch_size=2, max_steps=4, ckpt_every=2, log_every=1, warmup_steps=1, val_every=None)
    return DepthTraining(DepthTrainConfig(net=net, data_root=str(root), out_dir=str(out), **{**base, **kw}))


def _segmenter(root: Path, out: Path, **kw):
    from monodiff9d.perception.segment.trained import SegmenterNetConfig
    from monodiff9d.training.segmenter import SegmenterTrainConfig, SegmenterTraining
    from segmenter_fixtures import TINY_NET

    base = dict(
        val_dataset=None,
        batch_size=2,
        num_workers=1,
        min_mask_pixels=4,
        train_min_sizes=(80, 96),
        warmup_steps=1,
        max_steps=4,
        ckpt_every=2,
        log_every=1,
        backbone_init=None,
    )
    net = SegmenterNetConfig(**TINY_NET)
    return SegmenterTraining(SegmenterTrainConfig(net=net, data_root=str(root), out_dir=str(out), **{**base, **kw}))


TASKS = {"pose": _pose, "depth": _depth, "segmenter": _segmenter}


@pytest.fixture
def root_of(request):
    def get(name: str) -> Path:
        return request.getfixturevalue("seg_root" if name == "segmenter" else "tiny_synth")

    return get


@pytest.mark.parametrize("name", list(TASKS))
def test_each_network_resumes_bitwise_and_logs_to_tensorboard(name, root_of, tmp_path):
    make, root = TASKS[name], root_of(name)
    straight = Trainer(make(root, tmp_path / "a")).fit()
    Trainer(make(root, tmp_path / "b", max_steps=2)).fit()
    rest = Trainer(make(root, tmp_path / "b"), resume=tmp_path / "b/checkpoints/last.pt").fit()
    assert [s.step for s in rest] == [3, 4] and [s.loss for s in rest] == [s.loss for s in straight[2:]]
    a = safe_torch_load(tmp_path / "a/checkpoints/last.pt")["model"]
    b = safe_torch_load(tmp_path / "b/checkpoints/last.pt")["model"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert list((tmp_path / "a/tensorboard").glob("events.out.tfevents.*"))
    assert (tmp_path / "a" / make(root, tmp_path / "c").weights_name).is_file()


@pytest.mark.parametrize("name", list(TASKS))
def test_each_network_checks_its_device(name, root_of, tmp_path):
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(ValueError, match=r"device: 'cuda:1' requested, but this machine has no CUDA device"):
        Trainer(TASKS[name](root_of(name), tmp_path / "x", device="cuda:1"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


DDP_SCRIPT = """
import json, os, sys, torch, torch.distributed as dist
sys.path[:0] = {paths!r}
from test_loop import TASKS
from pathlib import Path
from monodiff9d.training import loop

task = TASKS[{name!r}](Path({root!r}), Path({out!r}))
tr = loop.Trainer(task)
keys = tr.task.batches(0, torch.Generator()).batch_sampler.batch(0)
loop.cleanup = lambda info: None  # keep the group alive for the checks below
logs = tr.fit()
vec = torch.cat([p.detach().flatten() for p in tr.net.parameters()])
out = [None, None]
dist.all_gather_object(out, {{"keys": repr(keys), "sum": float(vec.double().sum()), "losses": [s.loss for s in logs]}})
if dist.get_rank() == 0:
    Path({result!r}).write_text(json.dumps(out))
dist.destroy_process_group()
sys.stdout.flush(); sys.stderr.flush()
os._exit(0)  # see test_pose.test_ddp_two_cpu_processes: leave without torch's C++ teardown
"""


@pytest.mark.slow
@pytest.mark.parametrize("name", ["depth", "segmenter"])
def test_each_network_trains_under_ddp(name, root_of, tmp_path):
    """Two CPU ranks (gloo): each draws its own shard, the gradients are averaged (identical weights), the logged
    loss is the ranks' mean, and rank 0 alone writes the log and the checkpoints (the pose network's own DDP test is in
    test_pose.py)."""
    script = tmp_path / "ddp.py"
    tests = str(Path(__file__).resolve().parents[1])
    script.write_text(
        DDP_SCRIPT.format(
            paths=[str(REPO / "src"), tests, str(Path(__file__).parent)],
            name=name,
            root=str(root_of(name)),
            out=str(tmp_path / "ddp"),
            result=str(tmp_path / "result.json"),
        )
    )
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1"]
    cmd += ["--master_port", str(_free_port()), str(script)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads((tmp_path / "result.json").read_text())
    assert out[0]["keys"] != out[1]["keys"]
    assert out[0]["sum"] == out[1]["sum"] and math.isfinite(out[0]["sum"])
    assert out[0]["losses"] == out[1]["losses"]
    assert [int(r["step"]) for r in _rows(tmp_path / "ddp/train_log.csv")] == [1, 2, 3, 4]
    ck = safe_torch_load(tmp_path / "ddp/checkpoints/last.pt")
    assert ck["provenance"]["world_size"] == 2 and len(ck["extra"]["rng_per_rank"]) == 2
    assert np.isfinite(out[0]["losses"]).all()


def test_a_loader_that_fails_while_a_stop_is_under_way_stops_at_the_last_complete_step(tmp_path):
    """A worker that a group signal reached before it could ignore it (in its first moments) makes the next batch an
    error; with a stop already requested, the run stops after the last complete step, with its checkpoint."""
    stop = StopRequest()

    class Dying(ToyTask):
        def batches(self, start_step, generator):
            inner = iter(super().batches(start_step, generator))

            def gen():
                yield next(inner)
                yield next(inner)
                stop.signum = signal.SIGTERM  # the signal lands after the end-of-step poll of step 2
                raise RuntimeError("DataLoader worker (pid 1) is killed by signal: Terminated.")

            return gen()

    with pytest.raises(TrainingInterrupted) as e:
        Trainer(Dying(toy(tmp_path, ckpt_every=100))).fit(stop=stop)
    assert (e.value.step, e.value.signum) == (2, signal.SIGTERM) and e.value.checkpoint.is_file()
    # without a stop request the loader's error is the run's error
    with pytest.raises(RuntimeError, match="is killed by signal"):
        Trainer(Dying(toy(tmp_path, "other", ckpt_every=100))).fit(stop=StopRequest())
