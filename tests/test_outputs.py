"""The output-folder rule (monodiff9d.outputs): refuse, replace only what monodiff9d wrote, stage."""

import pytest

from monodiff9d.outputs import MARKER, check_output_dir, claim_output_dir, staged_output_dir


def test_missing_and_empty_folders_are_used(tmp_path):
    assert check_output_dir(tmp_path / "new", force=False) is False
    (tmp_path / "empty").mkdir()
    assert check_output_dir(tmp_path / "empty", force=False) is False


def test_non_empty_folder_is_refused_naming_flag_and_contents(tmp_path):
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(FileExistsError, match=r"--report .*a\.txt.*--force"):
        check_output_dir(tmp_path, force=False, flag="--report")


def test_force_never_deletes_a_folder_monodiff9d_did_not_write(tmp_path):
    (tmp_path / "precious.txt").write_text("x")
    with pytest.raises(FileExistsError, match=MARKER):
        claim_output_dir(tmp_path, force=True, command="train")
    assert (tmp_path / "precious.txt").read_text() == "x"


def test_a_file_is_not_a_folder(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(NotADirectoryError, match="--out"):
        check_output_dir(tmp_path / "f", force=True)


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
