"""The output-folder rule (:mod:`monodiff9d.outputs`) for ``train``, ``train-depth`` and ``train-segmenter``.

A non-empty ``out_dir`` is refused unless ``--resume`` (continue its run) or ``--force`` (start over, only in a
folder a monodiff9d command wrote); both together are refused. The rule lives in the CLI: Trainer objects built
directly (benchmarks, tests) write where they are told.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from monodiff9d.cli.main import main
from monodiff9d.outputs import MARKER
from tiny_models import TINY_DEPTH_SETS, TINY_MODEL

REPO = Path(__file__).resolve().parents[2]


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # see tests/conftest.py


def _files(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


@pytest.fixture
def train(tiny_synth, tmp_path):
    model = ", ".join(f"{k}: {list(v) if isinstance(v, tuple) else v}" for k, v in TINY_MODEL.items())
    cfg = tmp_path / "c.yaml"
    cfg.write_text(
        f"model: {{preset: compact, {model}}}\ndata: {{synthetic_root: {tiny_synth}, batch_sizes: [2], "
        f"num_workers: 0}}\nout_dir: {tmp_path / 'run'}\nmax_steps: 2\nval_every: null\nckpt_every: 1\n"
        "log_every: 1\ntensorboard: false\n"
    )
    return ["train", "--config", str(cfg), "--no-progress"]


def test_train_refuses_a_run_folder_then_force_starts_over_and_resume_continues(train, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(train) == 0
    first = _files(out)
    assert MARKER in first and "checkpoints/step_00000002.pt" in first
    capsys.readouterr()

    # again without a flag: refused, naming the folder and both ways on; nothing touched
    assert main(train) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"monodiff9d train: error: out_dir {out}: exists and is not empty")
    assert "use --resume to continue its run, or --force to start over" in err and len(err.splitlines()) == 1
    assert _files(out) == first

    # --force: the earlier run's files go, the run starts at step 0
    assert main([*train, "--force", "--set", "max_steps=1"]) == 0
    assert "from step 0 to 1" in capsys.readouterr().out
    assert _files(out) == sorted(
        [MARKER, "checkpoints/last.pt", "checkpoints/step_00000001.pt", "model.pt", "train_log.csv"]
    )
    assert (out / "train_log.csv").read_text().splitlines()[1:][0].startswith("1,")

    # --resume: the folder is accepted and the run continues
    assert main([*train, "--resume"]) == 0
    assert "from step 1 to 2" in capsys.readouterr().out
    assert [r.split(",")[0] for r in (out / "train_log.csv").read_text().splitlines()[1:]] == ["1", "2"]

    # both: refused by the parser
    with pytest.raises(SystemExit) as e:
        main([*train, "--resume", "--force"])
    assert e.value.code == 2 and "argument --force: not allowed with argument --resume" in capsys.readouterr().err


def test_force_never_empties_a_folder_monodiff9d_did_not_write_and_resume_marks_an_old_run(train, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main([*train, "--force"]) == 2
    assert f"out_dir {out}: not a folder monodiff9d wrote" in capsys.readouterr().err
    assert _files(out) == ["notes.txt"]

    # a run written before the marker existed: --resume continues it and marks the folder
    (out / "notes.txt").unlink()
    assert main([*train, "--set", "max_steps=1"]) == 0
    (out / MARKER).unlink()
    assert main([*train, "--resume"]) == 0
    assert (out / MARKER).is_file()


def test_a_missing_or_empty_out_dir_is_used(train, tmp_path):
    (tmp_path / "run").mkdir()
    assert main([*train, "--set", "max_steps=1"]) == 0
    assert main([*train, "--set", "max_steps=1", "--set", f"out_dir={tmp_path / 'new' / 'deep'}"]) == 0
    assert (tmp_path / "new" / "deep" / MARKER).is_file()


DEPTH_SETS = [*TINY_DEPTH_SETS, "max_steps=1"]


@pytest.mark.parametrize(("command", "config"), [("train-depth", "depth.yaml"), ("train-segmenter", "segmenter.yaml")])
def test_train_depth_and_train_segmenter_follow_the_same_rule(command, config, tiny_synth, tmp_path, capsys):
    out = tmp_path / "run"
    argv = [command, "--config", str(REPO / "configs" / config), "--no-progress"]
    argv += ["--set", f"data_root={tiny_synth}", "--set", f"out_dir={out}"]
    out.mkdir()
    (out / "train_log.csv").write_text("step,loss\n")
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"monodiff9d {command}: error: out_dir {out}: exists and is not empty" in err and "--force" in err
    assert main([*argv, "--force"]) == 2  # not marked: never emptied
    assert "not a folder monodiff9d wrote" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main([*argv, "--force", "--resume"])
    assert e.value.code == 2
    assert _files(out) == ["train_log.csv"]
    if command == "train-depth":  # a forced start over a marked folder (one tiny step)
        (out / MARKER).write_text("written by monodiff9d train-depth\n")
        (out / "old.txt").write_text("x")
        assert main([*argv, *(a for s in DEPTH_SETS for a in ("--set", s)), "--force"]) == 0
        assert "from step 0 to 1" in capsys.readouterr().out and not (out / "old.txt").exists()
        assert (out / "depth_net.pt").is_file() and (out / MARKER).is_file()


def _marked_run(folder: Path, command: str) -> Path:
    (folder / "checkpoints").mkdir(parents=True)
    (folder / MARKER).write_text(f"written by monodiff9d {command}\n")
    (folder / "checkpoints" / "last.pt").write_bytes(b"an earlier run's checkpoint")
    return folder


def test_a_run_that_cannot_start_claims_no_folder_and_force_empties_nothing(train, tmp_path, capsys):
    missing = tmp_path / "no_data"
    out = tmp_path / "run"
    # The data root is read before the folder is claimed: no folder, no marker left behind.
    assert main([*train, "--set", f"data.synthetic_root={missing}"]) == 2
    assert str(missing) in capsys.readouterr().err and not out.exists()
    # --force over an earlier run: refused for the data, and the earlier run is still there.
    _marked_run(out, "train")
    assert main([*train, "--force", "--set", f"data.synthetic_root={missing}"]) == 2
    assert str(missing) in capsys.readouterr().err
    assert _files(out) == [MARKER, "checkpoints/last.pt"]


@pytest.mark.parametrize(("command", "config"), [("train-depth", "depth.yaml"), ("train-segmenter", "segmenter.yaml")])
def test_frame_set_runs_read_their_frames_before_claiming(command, config, tmp_path, capsys):
    out = tmp_path / "run"
    argv = [command, "--config", str(REPO / "configs" / config), "--no-progress"]
    assert main([*argv, "--set", f"data_root={tmp_path / 'none'}", "--set", f"out_dir={out}"]) == 2
    assert str(tmp_path / "none") in capsys.readouterr().err and not out.exists()


def test_force_never_deletes_the_config_of_the_run(train, tmp_path, capsys):
    out = _marked_run(tmp_path / "run", "train")
    config = out / "config.yaml"
    config.write_text(Path(train[2]).read_text())
    assert main(["train", "--config", str(config), "--no-progress", "--force"]) == 2
    err = capsys.readouterr().err
    assert f"out_dir {out}: holds {config}, an input of this run; --force never deletes an input" in err
    assert _files(out) == [MARKER, "checkpoints/last.pt", "config.yaml"]


def test_training_commands_never_replace_each_others_runs(train, tmp_path, capsys):
    depth_run = _marked_run(tmp_path / "depth_run", "train-depth")
    (depth_run / "depth_net.pt").write_bytes(b"trained")
    before = _files(depth_run)
    for extra in ([], ["--force"]):
        assert main([*train, *extra, "--set", f"out_dir={depth_run}"]) == 2
        err = capsys.readouterr().err
        assert f"out_dir {depth_run}: holds the output of monodiff9d train-depth" in err and len(err.splitlines()) == 1
    # --resume of a train checkpoint into the train-depth run: refused too (and its marker is never relabelled)
    assert main([*train, "--set", "max_steps=1"]) == 0
    ckpt = tmp_path / "run" / "checkpoints" / "last.pt"
    capsys.readouterr()
    assert main([*train, "--resume", str(ckpt), "--set", f"out_dir={depth_run}"]) == 2
    assert "holds the output of monodiff9d train-depth, not of train" in capsys.readouterr().err
    assert _files(depth_run) == before
    assert (depth_run / MARKER).read_text() == "written by monodiff9d train-depth\n"
