"""``monodiff9d env``: the JSON report, the caches it reads, and the local checkpoints it lists."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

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


def test_hf_hub_cache_dir_follows_huggingface_hubs_rules(tmp_path, monkeypatch):
    """The one lookup of the hub cache (``monodiff9d env``'s, and the depth backends' for hub ids): which variable
    wins, empty ones skipped, ``~`` and then ``$NAME`` / ``${NAME}`` expanded, the names read from the same
    mapping."""
    monkeypatch.setenv("HOME", str(tmp_path / "user"))

    def find(**env: str) -> str:
        return environment.hf_hub_cache_dir(env).as_posix()

    user = (tmp_path / "user").as_posix()
    assert find() == f"{user}/.cache/huggingface/hub"
    assert find(XDG_CACHE_HOME="/x") == "/x/huggingface/hub"
    assert find(XDG_CACHE_HOME="/x", HF_HOME="/h") == "/h/hub"
    assert find(HF_HOME="/h", HUGGINGFACE_HUB_CACHE="/legacy") == "/legacy"
    assert find(HUGGINGFACE_HUB_CACHE="/legacy", HF_HUB_CACHE="/a") == "/a"
    assert find(HF_HUB_CACHE="", HF_HOME="/h") == "/h/hub"  # empty counts as unset (huggingface_hub: the cwd)
    assert find(HF_HUB_CACHE="~/hub") == f"{user}/hub"
    assert find(XDG_CACHE_HOME="~/c") == f"{user}/c/huggingface/hub"
    assert find(HF_HOME="$ROOT/hf", ROOT="/r") == "/r/hf/hub"
    assert find(HF_HUB_CACHE="${ROOT}x/$NOPE", ROOT="/r") == "/rx/$NOPE"  # an unknown name is left as written


def test_hf_hub_cache_dir_agrees_with_huggingface_hub(tmp_path):
    """The same cases through ``huggingface_hub.constants`` itself (reloaded per case in a fresh interpreter, as it
    reads the environment at import)."""
    pytest.importorskip("huggingface_hub")
    cases = [
        {},
        {"XDG_CACHE_HOME": "~/c"},
        {"HF_HOME": "$ROOT/hf", "ROOT": str(tmp_path)},
        {"HUGGINGFACE_HUB_CACHE": "~/legacy", "HF_HOME": "/h"},
        {"HF_HUB_CACHE": "${ROOT}/x/$NOPE", "HUGGINGFACE_HUB_CACHE": "/legacy", "ROOT": str(tmp_path)},
    ]
    code = """
import importlib, json, os, sys
import huggingface_hub.constants as c
from monodiff9d import environment
names = ("HF_HUB_CACHE", "HUGGINGFACE_HUB_CACHE", "HF_HOME", "XDG_CACHE_HOME")
got = []
for case in json.loads(sys.argv[1]):
    for name in names:
        os.environ.pop(name, None)
    os.environ.update(case)
    got.append([str(environment.hf_hub_cache_dir()), os.path.normpath(importlib.reload(c).HF_HUB_CACHE)])
print(json.dumps(got))
"""
    src = str(Path(environment.__file__).resolve().parents[1])
    path = os.pathsep.join([src, *filter(None, [os.environ.get("PYTHONPATH")])])
    env = {**os.environ, "HOME": str(tmp_path / "user"), "PYTHONPATH": path}
    r = subprocess.run([sys.executable, "-c", code, json.dumps(cases)], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    for case, (ours, theirs) in zip(cases, json.loads(r.stdout), strict=True):
        assert ours == theirs, case


def test_torch_cache_location_follows_torchs_rules(tmp_path):
    home = str(tmp_path)
    assert environment.torch_hub_checkpoints_dir({"TORCH_HOME": "/t"}).as_posix() == "/t/hub/checkpoints"
    assert environment.torch_hub_checkpoints_dir({"XDG_CACHE_HOME": home}) == tmp_path / "torch" / "hub" / "checkpoints"


def test_local_checkpoint_listing_is_capped(tmp_path):
    for i in range(5):
        (tmp_path / "runs" / f"r{i}").mkdir(parents=True)
        (tmp_path / "runs" / f"r{i}" / "model.pt").write_bytes(b"")
    got = environment.local_checkpoints(tmp_path, limit=3)
    assert len(got["files"]) == 3 and got["truncated"] is True
    (tmp_path / "bare").mkdir()
    assert environment.local_checkpoints(tmp_path / "bare")["files"] == []  # a folder with neither runs/ nor weights/
    with pytest.raises(NotADirectoryError, match="missing"):  # not "no checkpoints": there is no folder to look in
        environment.local_checkpoints(tmp_path / "missing")
