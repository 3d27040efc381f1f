"""``monodiff9d env``: the JSON report, the caches it reads, and the local checkpoints it lists."""

from __future__ import annotations

import json

import pytest

from monodiff9d import environment
from monodiff9d.cli.main import main


@pytest.fixture
def fake_machine(tmp_path, monkeypatch):
    hf = tmp_path / "hf_hub"
    snap = hf / "models--facebook--dpt-dinov2-small-nyu" / "snapshots" / "x"
    snap.mkdir(parents=True)
    (snap / "config.json").write_text("{}")
    (hf / "models--bert-base-uncased" / "snapshots" / "y").mkdir(parents=True)  # not a depth/DINOv2 model
    (hf / "models--LiheYoung--depth_anything_vitl14").mkdir(parents=True)
    monkeypatch.setenv("HF_HUB_CACHE", str(hf))

    torch_home = tmp_path / "torch_home"
    (torch_home / "hub" / "checkpoints").mkdir(parents=True)
    (torch_home / "hub" / "checkpoints" / "resnet18-f37072fd.pth").write_bytes(b"0")
    (torch_home / "hub" / "checkpoints" / "notes.txt").write_text("not weights")
    monkeypatch.setenv("TORCH_HOME", str(torch_home))

    root = tmp_path / "project"
    for rel in (
        "runs/depth/depth_net.pt",
        "runs/segmenter/segmenter.pt",
        "runs/compact/checkpoints/last.pt",
        "runs/compact/model.pt",
        "weights/epoch_300.pth",
        "runs/a/b/c/d/e/f/too_deep.pt",
    ):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(b"0" * 1024)
    (root / "elsewhere").mkdir()
    (root / "elsewhere" / "ignored.pt").write_bytes(b"0")
    return root


def test_env_json_lists_versions_devices_and_weights(fake_machine, capsys):
    assert main(["env", "--json", "--root", str(fake_machine)]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert set(facts) == {"platform", "versions", "torch", "weights"}
    assert set(environment.PACKAGES) | {"python"} == set(facts["versions"])
    assert facts["versions"]["monodiff9d"] != environment.NOT_INSTALLED
    t = facts["torch"]
    assert t["cpu_count"] >= 1
    if t["installed"]:
        assert {"cuda_available", "cuda_devices", "mps_available", "num_threads"} <= set(t)
        assert all({"name", "bf16"} <= set(d) for d in t["cuda_devices"])
    w = facts["weights"]
    assert w["torchvision"]["files"] == ["resnet18-f37072fd.pth"]
    models = {m["id"]: m["snapshots"] for m in w["huggingface"]["models"]}
    assert models == {"facebook/dpt-dinov2-small-nyu": 1, "LiheYoung/depth_anything_vitl14": 0}
    assert set(w["efficientnet_lite0"]) == {"path", "error"}
    local = {f["path"]: f["kind"] for f in w["local"]["files"]}
    assert local == {
        "runs/compact/checkpoints/last.pt": "training checkpoint",
        "runs/compact/model.pt": "pose model",
        "runs/depth/depth_net.pt": "depth network",
        "runs/segmenter/segmenter.pt": "segmenter",
        "weights/epoch_300.pth": "weights",
    }  # too_deep.pt lies below the scan depth, elsewhere/ is not searched
    assert w["local"]["truncated"] is False


def test_env_text_names_what_it_found(fake_machine, capsys):
    assert main(["env", "--root", str(fake_machine)]) == 0
    out = capsys.readouterr().out
    for text in ("versions:", "numpy", "torch:", "resnet18-f37072fd.pth", "facebook/dpt-dinov2-small-nyu"):
        assert text in out
    assert "runs/depth/depth_net.pt (depth network" in out
    assert "bert" not in out


def test_cache_locations_follow_the_libraries_rules(tmp_path):
    home = str(tmp_path)
    assert environment.hf_hub_cache_dir({"HF_HUB_CACHE": "/a"}).as_posix() == "/a"
    assert environment.hf_hub_cache_dir({"HF_HOME": "/h"}).as_posix() == "/h/hub"
    assert environment.hf_hub_cache_dir({"XDG_CACHE_HOME": home}) == tmp_path / "huggingface" / "hub"
    assert environment.torch_hub_checkpoints_dir({"TORCH_HOME": "/t"}).as_posix() == "/t/hub/checkpoints"
    assert environment.torch_hub_checkpoints_dir({"XDG_CACHE_HOME": home}) == tmp_path / "torch" / "hub" / "checkpoints"


def test_local_checkpoint_listing_is_capped(tmp_path):
    for i in range(5):
        (tmp_path / "runs" / f"r{i}").mkdir(parents=True)
        (tmp_path / "runs" / f"r{i}" / "model.pt").write_bytes(b"")
    got = environment.local_checkpoints(tmp_path, limit=3)
    assert len(got["files"]) == 3 and got["truncated"] is True
    assert environment.local_checkpoints(tmp_path / "missing")["files"] == []
