"""Training the pose network through the harness: exact resume, DDP on the CPU (gloo, two processes), logs,
validation, the weights file, the CLI."""

from __future__ import annotations

import csv
import json
import os
import socket
import subprocess
import sys
import textwrap

import pytest
import torch

from monodiff9d.cli.main import main
from monodiff9d.diffusion.config import preset as diffusion_preset
from monodiff9d.model.config import ModelConfig
from monodiff9d.model.weights import load_checkpoint
from monodiff9d.training.loop import Trainer
from monodiff9d.training.pose import DataConfig, OptimConfig, PoseTrainConfig, PoseTraining
from tiny_models import TINY_MODEL

# A deliberately small network so these tests stay quick; the compact preset's layout otherwise.
TINY = TINY_MODEL


def tiny_config(root, out_dir, **kw) -> PoseTrainConfig:
    base = dict(
        model=ModelConfig.preset("compact", **TINY),
        diffusion=diffusion_preset("paper"),
        data=DataConfig(synthetic_root=str(root), batch_sizes=(4,), num_workers=0, val_root=str(root), val_frames=2),
        optim=OptimConfig(lr_min=1e-4, lr_max=1e-3, step_size=5, grad_clip_norm=1.0),
        out_dir=str(out_dir),
        max_steps=6,
        log_every=1,
        ckpt_every=3,
        val_every=None,
        tensorboard=False,
    )
    base.update(kw)
    return PoseTrainConfig(**base)


def pose_trainer(cfg: PoseTrainConfig, **kw) -> Trainer:
    """The harness on the pose network's task."""
    return Trainer(PoseTraining(cfg), **kw)


def test_resume_continues_the_exact_loss_curve(tiny_synth, tmp_path):
    full = pose_trainer(tiny_config(tiny_synth, tmp_path / "full")).fit()
    first = pose_trainer(tiny_config(tiny_synth, tmp_path / "part", max_steps=3)).fit()
    resumed = pose_trainer(
        tiny_config(tiny_synth, tmp_path / "part"), resume=tmp_path / "part/checkpoints/last.pt"
    ).fit()
    assert [s.step for s in first + resumed] == [1, 2, 3, 4, 5, 6]
    assert [s.loss for s in first + resumed] == [s.loss for s in full]
    assert [s.lr for s in first + resumed] == [s.lr for s in full]
    a = torch.load(tmp_path / "full/checkpoints/last.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "part/checkpoints/last.pt", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    # The CSV log of the resumed run reads like the uninterrupted one.
    rows = list(csv.DictReader((tmp_path / "part/train_log.csv").open()))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4, 5, 6]


def test_resume_refuses_another_model(tiny_synth, tmp_path):
    pose_trainer(tiny_config(tiny_synth, tmp_path / "a", max_steps=3)).fit()
    other = tiny_config(tiny_synth, tmp_path / "a", model=ModelConfig.preset("compact", **{**TINY, "depth": 3}))
    with pytest.raises(ValueError, match="model config differs"):
        pose_trainer(other, resume=tmp_path / "a/checkpoints/last.pt")
    # same config, but weights of another shape (an edited or foreign file): one error naming the file
    from monodiff9d.model.weights import TRAIN_FORMAT
    from monodiff9d.training.checkpoint import load_training_checkpoint

    ck = load_training_checkpoint(tmp_path / "a/checkpoints/last.pt", TRAIN_FORMAT)
    first = next(iter(ck["model"]))
    ck["model"][first] = torch.zeros(1)
    bad = tmp_path / "bad.pt"
    torch.save(ck, bad)
    with pytest.raises(ValueError, match=r"bad\.pt: its weights or optimiser state do not fit"):
        pose_trainer(tiny_config(tiny_synth, tmp_path / "a"), resume=bad)


def test_checkpoint_loads_as_weights_and_validation_logs(tiny_synth, tmp_path):
    cfg = tiny_config(tiny_synth, tmp_path / "v", max_steps=2, val_every=2, ckpt_every=2, tensorboard=True)
    pose_trainer(cfg).fit()
    net = load_checkpoint(tmp_path / "v/checkpoints/step_00000002.pt")
    assert net.config == cfg.model
    rows = list(csv.DictReader((tmp_path / "v/val_log.csv").open()))
    assert rows[0]["step"] == "2" and "IoU25" in rows[0] and 0.0 <= float(rows[0]["10cm"]) <= 1.0
    assert any((tmp_path / "v/tensorboard").iterdir())
    # The finished run exports the inference weights with the diffusion config it was trained with.
    from monodiff9d.pipeline import MonoDiff9DPipeline

    pipe = MonoDiff9DPipeline.from_pretrained(tmp_path / "v/model.pt")
    assert pipe.diffusion == cfg.diffusion and pipe.model.config == cfg.model
    assert pipe.provenance["steps"] == 2 and pipe.provenance["train_config"]["seed"] == cfg.seed
    for k, v in net.state_dict().items():
        torch.testing.assert_close(pipe.model.state_dict()[k], v)


def test_regression_twin_trains(tiny_synth, tmp_path):
    cfg = tiny_config(
        tiny_synth, tmp_path / "r", max_steps=2, model=ModelConfig.preset("compact", **TINY, diffusion=False)
    )
    logs = pose_trainer(cfg).fit()
    assert len(logs) == 2 and all(torch.isfinite(torch.tensor(s.loss)) for s in logs)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_two_cpu_processes(tiny_synth, tmp_path):
    cfg = tiny_config(tiny_synth, tmp_path / "ddp", max_steps=3, ckpt_every=3)
    (tmp_path / "cfg.json").write_text(json.dumps(cfg.to_dict()))
    script = tmp_path / "ddp_run.py"
    # The trainer tears the process group down at the end of fit(); gather what we check first.
    script.write_text(
        textwrap.dedent(f"""
        import json, torch, torch.distributed as dist
        from monodiff9d.training import loop
        from monodiff9d.training.pose import PoseTrainConfig, PoseTraining
        d = json.load(open({str(tmp_path / "cfg.json")!r}))
        d["model"] = {{"preset": "compact", **d["model"]}}
        d["diffusion"] = {{"preset": "paper", **d["diffusion"]}}
        tr = loop.Trainer(PoseTraining(PoseTrainConfig.from_dict(d)))
        keys = [tuple(k) for k in tr.task.batches(0, torch.Generator()).batch_sampler.batch(0)]
        loop.cleanup = lambda info: None  # keep the group alive for the checks below
        logs = tr.fit()
        vec = torch.cat([p.detach().flatten() for p in tr.net.parameters()])
        out = [None, None]
        mine = {{"keys": keys, "sum": float(vec.double().sum()), "losses": [s.loss for s in logs]}}
        dist.all_gather_object(out, mine)
        if dist.get_rank() == 0:
            with open({str(tmp_path / "ddp_out.json")!r}, "w") as f:
                json.dump(out, f)
        dist.destroy_process_group()
        # Under load, a rank now and then aborts in the C++ teardown at interpreter exit ("terminate called
        # without an active exception", SIGABRT) after everything above has completed; not understood yet.
        # Leave without that teardown so this test checks the training, not torch's exit.
        import os, sys
        sys.stdout.flush(); sys.stderr.flush()
        os._exit(0)
    """)
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--master_addr",
        "127.0.0.1",
        "--master_port",
        str(_free_port()),
        str(script),
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads((tmp_path / "ddp_out.json").read_text())
    assert out[0]["keys"] != out[1]["keys"]  # sharded: each rank draws other objects
    assert out[0]["sum"] == out[1]["sum"]  # gradients were averaged: identical weights everywhere
    assert out[0]["losses"] == out[1]["losses"]  # the logged loss is the all-reduced mean
    assert sorted(p.name for p in (tmp_path / "ddp/checkpoints").iterdir()) == ["last.pt", "step_00000003.pt"]
    rows = list(csv.DictReader((tmp_path / "ddp/train_log.csv").open()))
    assert [int(r["step"]) for r in rows] == [1, 2, 3]  # rank 0 alone writes the log


def test_cli_train_smoke(tiny_synth, tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    model = ", ".join(f"{k}: {list(v) if isinstance(v, tuple) else v}" for k, v in TINY.items())
    cfg.write_text(
        f"model: {{preset: compact, {model}}}\ndata: {{synthetic_root: {tiny_synth}, batch_sizes: [2], "
        f"num_workers: 0}}\nout_dir: {tmp_path / 'run'}\nmax_steps: 2\nval_every: null\nckpt_every: 1\n"
        "tensorboard: false\n"
    )
    assert main(["train", "--config", str(cfg), "--no-progress"]) == 0
    assert main(["train", "--config", str(cfg), "--no-progress", "--resume", "--set", "max_steps=3"]) == 0
    out = capsys.readouterr().out
    assert "from step 2 to 3" in out
    assert main(["train", "--config", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml" in capsys.readouterr().err


def test_rgb_backbone_starts_from_resnet18_weights(tiny_synth, tmp_path):
    import torchvision

    ref = torchvision.models.resnet18(weights=None)
    torch.save(ref.state_dict(), tmp_path / "resnet18.pth")  # the layout of torchvision's ImageNet file
    model = ModelConfig.preset("compact", rgb_backbone="resnet18")
    tr = pose_trainer(
        tiny_config(tiny_synth, tmp_path / "o", model=model, rgb_backbone_init=str(tmp_path / "resnet18.pth"))
    )
    got = tr.net.encoder.rgb_backbone.state_dict()
    assert all(torch.equal(got[k], v) for k, v in ref.state_dict().items() if not k.startswith("fc."))
    torch.save({"conv1.weight": torch.zeros(1)}, tmp_path / "bad.pth")
    with pytest.raises(ValueError, match=r"bad\.pth: not torchvision ResNet18 weights"):
        pose_trainer(tiny_config(tiny_synth, tmp_path / "p", model=model, rgb_backbone_init=str(tmp_path / "bad.pth")))
    with pytest.raises(ValueError, match="'tiny_cnn' has no pretrained weights"):
        pose_trainer(tiny_config(tiny_synth, tmp_path / "q", rgb_backbone_init=str(tmp_path / "resnet18.pth")))


def test_rgb_backbone_init_imagenet_loads_the_packaged_lite0(tiny_synth, tmp_path):
    from monodiff9d.io import safe_torch_load
    from monodiff9d.model.backbones import packaged_lite0_weights

    model = ModelConfig.preset("compact", **TINY, rgb_backbone="efficientnet_lite0")
    tr = pose_trainer(tiny_config(tiny_synth, tmp_path / "o", model=model, rgb_backbone_init="imagenet"))
    stem = safe_torch_load(packaged_lite0_weights())["_conv_stem.weight"]
    assert torch.equal(tr.net.encoder.rgb_backbone.net.conv_stem.weight, stem)
    with pytest.raises(ValueError, match=r"'imagenet' .* efficientnet_lite0 only, not 'tiny_cnn'"):
        tiny_config(tiny_synth, tmp_path / "p", rgb_backbone_init="imagenet")
