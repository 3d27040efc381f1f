"""The output-folder rule (monodiff9d.outputs): refuse, replace only what monodiff9d wrote, stage."""

import pytest

from monodiff9d.outputs import MARKER, check_output_dir, claim_output_dir, staged_output_dir


def test_missing_and_empty_folders_are_used(tmp_path):
    assert check_output_dir(tmp_path / "new", force=False, command="predict") is False
    (tmp_path / "empty").mkdir()
    assert check_output_dir(tmp_path / "empty", force=False, command="predict") is False


def test_non_empty_folder_is_refused_naming_flag_and_contents(tmp_path):
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(FileExistsError, match=r"--report .*a\.txt.*--force"):
        check_output_dir(tmp_path, force=False, command="evaluate-results", flag="--report")


def test_force_never_deletes_a_folder_monodiff9d_did_not_write(tmp_path):
    (tmp_path / "precious.txt").write_text("x")
    with pytest.raises(FileExistsError, match=MARKER):
        claim_output_dir(tmp_path, force=True, command="train")
    assert (tmp_path / "precious.txt").read_text() == "x"


def test_a_file_is_not_a_folder(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(NotADirectoryError, match="--out"):
        check_output_dir(tmp_path / "f", force=True, command="predict")


def test_claim_then_force_replaces_the_old_run(tmp_path):
    out = claim_output_dir(tmp_path / "run", force=False, command="train")
    (out / "old.csv").write_text("stale")
    with pytest.raises(FileExistsError):
        claim_output_dir(out, force=False, command="train")
    claim_output_dir(out, force=True, command="train")
    assert sorted(p.name for p in out.iterdir()) == [MARKER]


def test_staged_output_is_exactly_this_runs_and_an_error_keeps_the_old(tmp_path):
    target = tmp_path / "out"
    with staged_output_dir(target, force=False, command="predict") as d:
        (d / "first.json").write_text("1")
        assert not target.exists()  # nothing visible until the run finishes
    with staged_output_dir(target, force=True, command="predict") as d:
        (d / "second.json").write_text("2")
    assert sorted(p.name for p in target.iterdir()) == [MARKER, "second.json"]
    with pytest.raises(KeyboardInterrupt), staged_output_dir(target, force=True, command="predict") as d:
        (d / "third.json").write_text("3")
        raise KeyboardInterrupt
    assert sorted(p.name for p in target.iterdir()) == [MARKER, "second.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no partial or old sibling left


def test_staged_refuses_before_writing(tmp_path):
    (tmp_path / "keep").write_text("x")
    with pytest.raises(FileExistsError), staged_output_dir(tmp_path, force=False, command="predict"):
        raise AssertionError("the body must not run")


# --- --force never deletes an input of the run ---------------------------------------------------------------------


def _marked(folder, command="predict"):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / MARKER).write_text(f"written by monodiff9d {command}\n")
    (folder / "old.json").write_text("{}")
    return folder


def _tree(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_force_never_replaces_a_folder_that_holds_an_input(tmp_path):
    out = _marked(tmp_path / "out")
    (out / "photo.png").write_bytes(b"the user's photo")
    before = _tree(tmp_path)
    for inputs in ([out / "photo.png"], [out], [tmp_path / "elsewhere.png", out / "photo.png"]):
        with pytest.raises(FileExistsError, match=r"--out .*photo\.png|an input of this run"):
            claim_output_dir(out, force=True, command="predict", inputs=inputs)
        with (
            pytest.raises(FileExistsError, match="--force never deletes an input"),
            staged_output_dir(out, force=True, command="predict", inputs=inputs),
        ):
            raise AssertionError("the body must not run")
    assert _tree(tmp_path) == before and (out / "photo.png").read_bytes() == b"the user's photo"
    # an input beside the folder, or one whose folder holds the output, is no reason to refuse
    (tmp_path / "beside.png").write_bytes(b"x")
    assert check_output_dir(out, force=True, command="predict", inputs=[tmp_path / "beside.png", tmp_path]) is True


def test_an_input_reached_through_a_link_counts_where_it_lies(tmp_path):
    out = _marked(tmp_path / "out")
    (out / "data").mkdir()
    (tmp_path / "link").symlink_to(out / "data")
    with pytest.raises(FileExistsError, match="input"):
        check_output_dir(out, force=True, command="evaluate", inputs=[tmp_path / "link"])
    (out / "inside_link").symlink_to(tmp_path / "link")  # a link in the folder is deleted with it
    with pytest.raises(FileExistsError, match="input"):
        check_output_dir(out, force=True, command="evaluate", inputs=[out / "inside_link"])


def test_paths_named_finds_the_paths_in_arguments_and_configs(tmp_path):
    from monodiff9d.outputs import paths_named

    (tmp_path / "a.png").write_bytes(b"")
    (tmp_path / "root").mkdir()
    args = {
        "inputs": [str(tmp_path / "a.png"), "*.png"],
        "depth_option": [("checkpoint", str(tmp_path / "root"))],
        "camera": "real275",
        "steps": 3,
        "out": str(tmp_path),
        "bad": "nul\0byte",
        "long": "x" * 5000,
        "data": {"synthetic_root": str(tmp_path / "root"), "missing": str(tmp_path / "nope")},
    }
    assert paths_named(args, exclude=("out",)) == [tmp_path / "a.png", tmp_path / "root", tmp_path / "root"]


# --- --force never deletes an output of another command ----------------------------------------------------------


def test_force_replaces_only_what_the_same_command_wrote(tmp_path):
    from monodiff9d.outputs import folder_writer

    run = _marked(tmp_path / "run", "train-depth")
    (run / "depth_net.pt").write_bytes(b"trained")
    assert folder_writer(run) == "train-depth"
    for force in (False, True):
        for command in ("predict", "train", "train-segmenter", "evaluate"):
            with pytest.raises(FileExistsError, match=r"--out .*holds the output of monodiff9d train-depth"):
                check_output_dir(run, force=force, command=command)
    with pytest.raises(FileExistsError, match="train-depth"), staged_output_dir(run, force=True, command="predict"):
        raise AssertionError("the body must not run")
    assert (run / "depth_net.pt").read_bytes() == b"trained"
    assert check_output_dir(run, force=True, command="train-depth") is True
    # a marker that names no command is monodiff9d's, of an unknown command: nobody's to replace
    (run / MARKER).write_text("\n")
    assert folder_writer(run) == ""
    with pytest.raises(FileExistsError, match="another monodiff9d command"):
        check_output_dir(run, force=True, command="train-depth")


def test_a_marker_is_never_relabelled(tmp_path):
    from monodiff9d.outputs import check_writer, folder_writer, mark_output_dir

    run = _marked(tmp_path / "run", "train")
    with pytest.raises(FileExistsError, match="monodiff9d train, not of demo"):
        mark_output_dir(run, "demo")
    with pytest.raises(FileExistsError, match="monodiff9d train"):
        check_writer(run, "train-depth", flag="out_dir")
    assert folder_writer(run) == "train"
    mark_output_dir(run, "train")
    old = tmp_path / "old_run"  # a run written before the marker: any command may adopt it (--resume does)
    old.mkdir()
    check_writer(old, "train")
    mark_output_dir(old, "train")
    assert folder_writer(old) == "train"


def test_a_claimed_folder_records_its_command(tmp_path):
    from monodiff9d.outputs import folder_writer

    out = claim_output_dir(tmp_path / "r", force=False, command="train-segmenter")
    assert (out / MARKER).read_text() == "written by monodiff9d train-segmenter\n"
    assert folder_writer(out) == "train-segmenter"
    with staged_output_dir(tmp_path / "p", force=False, command="evaluate-results") as d:
        (d / "report.md").write_text("r")
    assert folder_writer(tmp_path / "p") == "evaluate-results"


# --- file options ------------------------------------------------------------------------------------------------


def _writer(path):
    from monodiff9d.outputs import json_writer

    return json_writer(path)


def test_a_file_option_replaces_only_its_own_earlier_output(tmp_path):
    import json

    from monodiff9d.outputs import check_output_file

    def check(path, **kw):
        return check_output_file(path, command="depth precompute", flag="--summary", written_by=_writer, **kw)

    assert check(tmp_path / "new.json", force=False) is False
    theirs = tmp_path / "notes.json"
    theirs.write_text('{"mine": 1}')
    for force in (False, True):
        with pytest.raises(FileExistsError, match=r"--summary .*notes\.json: exists and monodiff9d did not write it"):
            check(theirs, force=force, own_replaced=True)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"written_by": "written by monodiff9d evaluate"}))
    with pytest.raises(FileExistsError, match="holds the output of monodiff9d evaluate"):
        check(other, force=True)
    ours = tmp_path / "ours.json"
    ours.write_text(json.dumps({"written_by": "written by monodiff9d depth precompute", "done": 1}))
    with pytest.raises(FileExistsError, match="use --force"):
        check(ours, force=False)
    assert check(ours, force=True) is True and check(ours, force=False, own_replaced=True) is True
    with pytest.raises(FileExistsError, match="an input of this run"):
        check(ours, force=True, inputs=[tmp_path / "x", ours])
    assert check(ours, force=True, inputs=[tmp_path]) is True  # a folder input may hold the file (ROOT/summary)
    with pytest.raises(IsADirectoryError, match="--summary"):
        check(tmp_path, force=True)
    (tmp_path / "big.json").write_bytes(b" " * (17 << 20))  # larger than any output of ours: not read
    assert _writer(tmp_path / "big.json") is None
    (tmp_path / "link.json").symlink_to(ours)
    with pytest.raises(FileExistsError, match="did not write"):
        check(tmp_path / "link.json", force=True)


# --- names -------------------------------------------------------------------------------------------------------


def test_a_long_legal_name_stages_and_a_name_too_long_is_refused_naming_the_option(tmp_path):
    import os

    from monodiff9d.io import atomic_write_text
    from monodiff9d.outputs import check_name, hidden_sibling, name_max

    limit = name_max(tmp_path)
    target = tmp_path / ("a" * (limit - 5))
    assert len(os.fsencode(hidden_sibling(target, "partial").name)) <= limit
    assert hidden_sibling(target, "partial") != hidden_sibling(tmp_path / ("a" * (limit - 6)), "partial")
    assert hidden_sibling(tmp_path / "out", "partial").name == ".out.partial"
    with staged_output_dir(target, force=False, command="predict") as d:
        (d / "x.json").write_text("1")
    with staged_output_dir(target, force=True, command="predict") as d:
        (d / "y.json").write_text("2")
    assert sorted(p.name for p in target.iterdir()) == [MARKER, "y.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [target.name]
    atomic_write_text(tmp_path / ("b" * limit), "a file name of the longest legal length")
    assert (tmp_path / ("b" * limit)).read_text().startswith("a file")

    too_long = tmp_path / ("c" * (limit + 1))
    for call in (
        lambda: check_output_dir(too_long, force=False, command="predict"),
        lambda: claim_output_dir(too_long / "run", force=True, command="train", flag="out_dir"),
        lambda: check_name(too_long, "--summary"),
    ):
        with pytest.raises(ValueError, match=rf"(--out|out_dir|--summary) {too_long}.* bytes long"):
            call()
    assert sorted(p.name for p in tmp_path.iterdir()) == [target.name, "b" * limit]


# --- staging: signals, leftovers, a failed swap --------------------------------------------------------------------


def test_a_signal_while_signals_are_deferred_arrives_after(tmp_path):
    import os
    import signal

    from monodiff9d.outputs import signals_deferred
    from monodiff9d.training.interrupt import Interrupted, raise_on_signals

    steps = []
    with pytest.raises(Interrupted) as e, raise_on_signals():
        with signals_deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            steps.append("the block went on")
        steps.append("not reached")
    assert steps == ["the block went on"] and e.value.signum == signal.SIGTERM


def test_a_killed_runs_staging_leftover_is_cleared_but_nothing_else(tmp_path):
    target = tmp_path / "out"
    left = _marked(tmp_path / ".out.partial")  # what a SIGKILL leaves
    (tmp_path / ".out.old").mkdir()  # or an empty one
    with staged_output_dir(target, force=False, command="predict") as d:
        (d / "a.json").write_text("1")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and not left.exists()
    theirs = tmp_path / ".out.partial"
    theirs.mkdir()
    (theirs / "keep.txt").write_text("not ours")
    with (
        pytest.raises(FileExistsError, match=r"\.out\.partial is in the way"),
        staged_output_dir(target, force=True, command="predict"),
    ):
        raise AssertionError("the body must not run")
    assert (theirs / "keep.txt").read_text() == "not ours"


def test_a_swap_that_fails_half_way_puts_the_earlier_output_back(tmp_path, monkeypatch):
    from pathlib import Path

    target = tmp_path / "out"
    with staged_output_dir(target, force=False, command="predict") as d:
        (d / "first.json").write_text("1")
    rename = Path.rename
    calls = []

    def failing(self, dst):
        calls.append(self.name)
        if len(calls) == 2:  # the staged folder into the target's place
            raise OSError("disk gone")
        return rename(self, dst)

    monkeypatch.setattr(Path, "rename", failing)
    with pytest.raises(OSError, match="disk gone"), staged_output_dir(target, force=True, command="predict") as d:
        (d / "second.json").write_text("2")
    monkeypatch.undo()
    assert sorted(p.name for p in target.iterdir()) == [MARKER, "first.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_signal_as_the_staging_folder_is_made_removes_it(tmp_path, monkeypatch):
    """A SIGTERM that arrives while the staging folder is being made is deferred to the end of that block: it must
    still remove the folder (it was raised before the clean-up was armed, and the folder stayed; seen once under
    load in tests/cli/test_signals.py)."""
    import os
    import signal

    import monodiff9d.outputs as outputs
    from monodiff9d.training.interrupt import Interrupted, raise_on_signals

    marked = outputs._mark

    def mark_then_signal(folder, command):
        marked(folder, command)
        os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(outputs, "_mark", mark_then_signal)
    out = tmp_path / "outs" / "out"
    with pytest.raises(Interrupted), raise_on_signals(), staged_output_dir(out, force=False, command="predict"):
        pytest.fail("the body must not run")
    assert list((tmp_path / "outs").iterdir()) == []
