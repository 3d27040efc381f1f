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
