"""``convert-official`` end to end on a fake official checkpoint, and our weights file format."""

from __future__ import annotations

import argparse
import dataclasses

import pytest
import torch

import monodiff9d
from monodiff9d.cli import convert_official
from monodiff9d.model import official as O
from monodiff9d.model.config import ModelConfig
from monodiff9d.model.network import MonoDiff9DNet
from monodiff9d.model.weights import FORMAT, load_checkpoint, read_checkpoint, save_checkpoint


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="monodiff9d")
    convert_official.add_parser(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(argv)


@pytest.fixture(scope="module")
def fake_checkpoint(golden_dir, tmp_path_factory):
    """An official-format file: every manifest entry (stride-0 tensors holding their index), wrapped as
    gorilla's save_checkpoint does, with DataParallel's ``module.`` prefixes. A few hundred bytes per entry."""
    manifest = O.read_manifest(golden_dir / "model_manifest.json")
    sd = {}
    for e in manifest:
        dtype = torch.int64 if e.dtype == "int64" else torch.float32
        sd[f"module.{e.key}"] = torch.full((), e.index, dtype=dtype).expand(e.shape)
    path = tmp_path_factory.mktemp("official") / "epoch_300.pth"
    torch.save({"meta": {"epoch": 300, "iter": 123}, "model": sd, "optimizer": {"state": {}, "param_groups": []}}, path)
    return path, manifest


def test_convert_official_round_trip(fake_checkpoint, tmp_path, capsys):
    src, manifest = fake_checkpoint
    out = tmp_path / "weights" / "paper.pt"
    args = parse(["convert-official", str(src), str(out)])
    assert args.run(args) == 0
    assert "96 unused LayerNorm entries dropped, 606 written (394,436,248 parameters)" in capsys.readouterr().out
    assert sorted(p.name for p in out.parent.iterdir()) == ["paper.pt"]  # no temporary file left behind

    raw = torch.load(out, map_location="cpu", weights_only=True)
    assert raw["format"] == FORMAT == "monodiff9d-weights-v1"
    assert raw["version"] == monodiff9d.__version__
    assert raw["config"] == dataclasses.asdict(ModelConfig.preset("paper"))
    expected = {k: v.shape for k, v in O.build_meta_model().state_dict().items()}
    assert {k: v.shape for k, v in raw["model"].items()} == expected
    for e in manifest:
        ours = O.map_key(e.key)
        if ours is not None:
            assert int(raw["model"][ours].reshape(-1)[0]) == e.index, e.key
    assert read_checkpoint(out)["config"] == ModelConfig.preset("paper")

    # OUT exists: refused without --force, replaced with it.
    with pytest.raises(FileExistsError):
        args.run(args)
    forced = parse(["convert-official", str(src), str(out), "--force"])
    assert forced.run(forced) == 0


def test_convert_official_force_replaces_only_its_own_earlier_output(fake_checkpoint, tmp_path, tiny_weights):
    from monodiff9d.model.weights import weights_writer

    src, _ = fake_checkpoint
    theirs = tmp_path / "notes.pt"
    theirs.write_bytes(b"not a weights file")
    trained = tmp_path / "model.pt"  # what train exports: monodiff9d's, of another command
    trained.write_bytes(tiny_weights.read_bytes())
    assert weights_writer(theirs) is None and weights_writer(trained) == ""
    for out, message in (
        (theirs, "monodiff9d did not write it"),
        (trained, "holds the output of another monodiff9d command"),
        (src, "is an input of this run"),
    ):
        before = out.read_bytes()
        args = parse(["convert-official", str(src), str(out), "--force"])
        with pytest.raises(FileExistsError, match=message):
            args.run(args)
        assert out.read_bytes() == before
    converted = tmp_path / "paper.pt"
    args = parse(["convert-official", str(src), str(converted)])
    assert args.run(args) == 0 and weights_writer(converted) == "convert-official"


def test_convert_official_rejects_a_wrong_checkpoint(tmp_path):
    bad = tmp_path / "other.pth"
    torch.save({"model": {"encoder.weight": torch.zeros(2, 2)}}, bad)
    args = parse(["convert-official", str(bad), str(tmp_path / "out.pt")])
    with pytest.raises(ValueError, match=r"unexpected: encoder\.weight"):
        args.run(args)
    assert not (tmp_path / "out.pt").exists()
    missing = parse(["convert-official", str(tmp_path / "nope.pth"), str(tmp_path / "out.pt")])
    with pytest.raises(FileNotFoundError):
        missing.run(missing)


def test_checkpoint_round_trip_compact(tmp_path):
    torch.manual_seed(0)
    net = MonoDiff9DNet(ModelConfig.preset("compact", skip="residual")).eval()
    path = tmp_path / "compact.pt"
    save_checkpoint(path, net)
    back = load_checkpoint(path)
    assert back.config == net.config and not back.training
    rgb, pts = torch.randn(2, 3, 192, 192), 0.05 * torch.randn(2, 100, 3)
    x, t = torch.randn(2, 15), torch.tensor([1, 600])
    with torch.no_grad():
        assert torch.equal(net(x, t, net.encode(rgb, pts)), back(x, t, back.encode(rgb, pts)))


def test_read_checkpoint_rejects_other_files(tmp_path):
    p = tmp_path / "x.pt"
    torch.save({"a.weight": torch.zeros(1)}, p)
    with pytest.raises(ValueError, match="convert-official"):
        read_checkpoint(p)
    with pytest.raises(FileNotFoundError):
        read_checkpoint(tmp_path / "none.pt")


def test_a_failed_write_names_the_file_and_leaves_nothing(tmp_path, monkeypatch):
    """torch's zip writer reports a full disk as a RuntimeError; the save names the file, removes its temporary."""
    import torch

    from monodiff9d.io import atomic_torch_save

    def full_disk(obj, f):
        f.write(b"partial")
        raise RuntimeError("[enforce fail at inline_container.cc:664] . PytorchStreamWriter failed writing file")

    monkeypatch.setattr(torch, "save", full_disk)
    with pytest.raises(OSError, match=r"out\.pt: could not write the file .*disk full"):
        atomic_torch_save({"a": 1}, tmp_path / "out.pt")
    assert list(tmp_path.iterdir()) == []
