"""The offline Hugging Face hub-cache lookup on fake cache folders: which cache is read, what counts as a hub id,
and which folder a folder / hub id / revision resolves to (or the error naming what is missing)."""

from __future__ import annotations

from pathlib import Path

import pytest

from monodiff9d import environment
from monodiff9d.perception.depth.hub import hub_cache_dir, is_hub_id, resolve_model_folder

COMMIT = "0123456789abcdef0123456789abcdef01234567"
ENV = ("HF_HUB_CACHE", "HUGGINGFACE_HUB_CACHE", "HF_HOME", "XDG_CACHE_HOME")


@pytest.fixture
def clean_env(monkeypatch, tmp_path):
    for var in ENV:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "user"))
    return monkeypatch


def _repo(cache: Path, hub_id: str = "org/model", ref: str | None = "main") -> Path:
    """A cached repository with one snapshot (holding config.json) and, when ``ref`` is given, refs/<ref>."""
    repo = cache / ("models--" + hub_id.replace("/", "--"))
    snap = repo / "snapshots" / COMMIT
    snap.mkdir(parents=True)
    (snap / "config.json").write_text("{}")
    if ref is not None:
        (repo / "refs").mkdir()
        (repo / "refs" / ref).write_text(COMMIT + "\n")
    return snap


def test_hub_cache_dir_is_the_given_folder_or_the_environments(clean_env, tmp_path):
    """The lookup rules are environment.hf_hub_cache_dir's, tested in tests/cli/test_env.py; here only that a given
    folder wins and that otherwise the environment's folder is the one used."""
    clean_env.setenv("HF_HOME", str(tmp_path / "home"))
    assert hub_cache_dir() == environment.hf_hub_cache_dir() == tmp_path / "home" / "hub"
    assert hub_cache_dir("~/given") == tmp_path / "user" / "given"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("facebook/dpt-dinov2-large-nyu", True),
        ("Intel/zoedepth-nyu", True),
        ("depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf", True),
        ("./model", False),
        ("../model", False),
        ("/abs/model", False),
        ("a/b/c", False),
        ("model", False),
        ("org/", False),
    ],
)
def test_is_hub_id(text, expected):
    assert is_hub_id(text) is expected


def test_a_folder_is_used_as_is(tmp_path):
    folder, source = resolve_model_folder(tmp_path, None, "main", "x")
    assert folder == tmp_path and source == {"model_path": str(tmp_path)}


def test_hub_id_by_branch_and_by_commit(tmp_path):
    snap = _repo(tmp_path / "hub")
    folder, source = resolve_model_folder("org/model", tmp_path / "hub", "main", "x")
    assert folder == snap
    assert source == {"model_path": str(snap), "hub_id": "org/model", "revision": "main", "commit": COMMIT}
    folder, source = resolve_model_folder("org/model", tmp_path / "hub", COMMIT, "x")
    assert folder == snap and source["commit"] == COMMIT and source["revision"] == COMMIT


def test_hub_id_from_the_environment(clean_env, tmp_path):
    snap = _repo(tmp_path / "home" / "hub")
    clean_env.setenv("HF_HOME", str(tmp_path / "home"))
    assert resolve_model_folder("org/model", None, "main", "x")[0] == snap


def test_errors_name_what_is_missing(tmp_path):
    (tmp_path / "file.bin").write_bytes(b"x")
    with pytest.raises(FileNotFoundError, match=r"^be: model='.*file\.bin' is a file; expected a folder"):
        resolve_model_folder(tmp_path / "file.bin", None, "main", "be")
    with pytest.raises(FileNotFoundError, match=r"^be: model folder '.*nowhere' does not exist"):
        resolve_model_folder(tmp_path / "nowhere", None, "main", "be")
    cache = tmp_path / "hub"
    with pytest.raises(FileNotFoundError, match=r"is neither a folder nor a hub id .*\(no models--org--model/\)"):
        resolve_model_folder("org/model", cache, "main", "be")
    _repo(cache, ref=None)
    with pytest.raises(FileNotFoundError, match=r"has no revision 'main' \(.*refs/main is missing\); nothing is"):
        resolve_model_folder("org/model", cache, "main", "be")
    other = "f" * 40
    with pytest.raises(FileNotFoundError, match=rf"points at commit {other} but .*snapshots/{other} is missing"):
        resolve_model_folder("org/model", cache, other, "be")
